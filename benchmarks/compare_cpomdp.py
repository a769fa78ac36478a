"""Our N-step control objectives against cpomdp's expected free energy (EFE).

cpomdp (PyPI, MIT) is an independent active-inference library for linear-Gaussian
models. It is not a dependency of scc_opt; install it in a separate environment:

    python3 -m venv /tmp/cpvenv
    /tmp/cpvenv/bin/pip install cpomdp==0.5.0
    /tmp/cpvenv/bin/pip install -e .
    /tmp/cpvenv/bin/python benchmarks/compare_cpomdp.py

Without cpomdp the script prints a note and exits 0.

What it builds. The paper scenario's model in cpomdp: ``LinearGaussianModel`` with our
``A``, ``B``, ``C = [I 0]``, ``Q`` and ``R(k*)`` at ``k* = 32`` (alpha = 1e-3). What cpomdp
0.5.0 offers, read from its source (``cpomdp/efe.py``, ``cpomdp/selection.py``):

* its EFE is ``G = pragmatic - epistemic`` (cross-entropy minus information gain, which
  its docs show equal to risk + ambiguity up to a constant), with the preference a
  ``Preference(target, precision)`` over *readings* ``o = C x``, not states;
* ``policy_efe`` takes one preference for the whole horizon; there is no per-step goal;
* there is no control prior (no action cost) in the EFE; ``effort`` exists only on the
  LQR path (``StateGoal`` / ``LQRController``);
* its searches are a grid over constant scalar actions (``EFESelector``, p = 1 only) and
  exhaustive enumeration of a finite action set (``EnumeratedEFESearch``); there is no
  continuous optimiser, and our input is 2-D over 10 steps.

So each step ``tau`` of a 10-step policy is scored by cpomdp's own rollout arithmetic
(``policy_efe_trace`` on that step, its belief carried on by cpomdp's predict-only Kalman
contraction) against that step's preference, and the sum is minimised by
``scipy.optimize.minimize(method="trust-exact")`` with the gradient and Hessian of that
sum from JAX autodiff (cpomdp's EFE is pure JAX). The goal enters as:

* ``obs``: cpomdp as shipped with the paper's sensor, preference over readings
  ``N(C x_des(tau), (C Q_goal^-1 C')^-1)`` per step (the reading marginal of our goal
  prior);
* ``state``: a second cpomdp model whose readings are the whole state (``C = I``, reading
  noise ``blockdiag(R(k*), I)``), the only way to put cpomdp's preference on states:
  ``N(x_des(tau), Q_goal^-1)`` per step. Under fixed noise the covariance terms do not
  depend on the policy, so that reading noise moves ``G`` by a constant only.

``+ prior`` adds the control prior ``N(0, R_goal^-1)``, i.e. ``1/2 u' R_goal u`` per step;
that term is computed here, not by cpomdp. A self-check compares the per-step sum with
cpomdp's ``policy_efe`` on a constant preference.

What it measures. 50 closed-loop beliefs (a ``ce-n10`` run of the paper scenario, seed 0,
every 12th step): max over beliefs of ``|u0_cpomdp - u0_ours|`` for ``ce-n10``
(``certainty_equivalent``) and ``efe-n10`` (``efe``); and ``efe-n10`` on the same scenario
with ``Q`` and ``W`` scaled by 1e-8. Then the closed-loop total cost of a loop driven by
the ``state + prior`` minimiser (our simulator and Kalman filter, k = k*) against
``ce-n10`` on seeds 0 and 1.
"""

import dataclasses
import sys
import time

import numpy as np

try:
    import cpomdp
    import jax
    import jax.numpy as jnp
    from cpomdp.efe import policy_efe, policy_efe_trace
except ImportError as exc:  # not a dependency of scc_opt
    print(f"compare_cpomdp: skipped, cpomdp is not importable ({exc}).")
    print("Install it in a separate venv: pip install cpomdp==0.5.0")
    sys.exit(0)

from scipy.optimize import minimize

import scc_opt as so
from scc_opt.model import Dynamics
from scc_opt.planning.base import Plan, Planner, PlannerOptions

N = 10
EVERY = 12
N_BELIEFS = 50
SEEDS = (0, 1)


def cpomdp_models(sc, k):
    """(obs model, state model) in cpomdp for scenario ``sc`` at ``k`` subcarriers."""
    d = sc.dynamics
    R = np.asarray(sc.sensing.R(k))
    prior = cpomdp.Belief(mean=sc.x0, cov=sc.W0)
    common = dict(control_matrix=d.B, dynamics_noise=d.Q, prior=prior)
    obs = cpomdp.LinearGaussianModel(d.A, observation_matrix=d.C, observation_noise=R, **common)
    r_state = np.eye(4)
    r_state[:2, :2] = R
    state = cpomdp.LinearGaussianModel(
        d.A, observation_matrix=np.eye(4), observation_noise=r_state, **common
    )
    return obs, state


class Objective:
    """The policy EFE of one cpomdp model, per-step preferences, optional control prior."""

    def __init__(self, model, precision, readout, R_goal, control_prior):
        self.readout = np.asarray(readout)  # maps x_des (4,) to the preferred reading
        self.precision = jnp.asarray(precision)
        self.R_goal = jnp.asarray(R_goal)
        self.control_prior = control_prior
        self.model = model
        self._pref_def = jax.tree_util.tree_structure(
            cpomdp.Preference(np.zeros(self.readout.shape[0]), precision)
        )
        self._bel_def = jax.tree_util.tree_structure(cpomdp.Belief(np.zeros(4), np.eye(4)))
        g = jax.jit(self._g)
        self.fun = lambda U, *a: float(g(U, *a))
        grad = jax.jit(jax.grad(self._g))
        self.jac = lambda U, *a: np.asarray(grad(U, *a))
        hess = jax.jit(jax.hessian(self._g))
        self.hess = lambda U, *a: np.asarray(hess(U, *a))

    def _g(self, U, m, W, targets):
        policy = U.reshape(N, 2)
        belief = jax.tree_util.tree_unflatten(self._bel_def, [m, W])
        total = 0.0
        for tau in range(N):
            pref = jax.tree_util.tree_unflatten(self._pref_def, [targets[tau], self.precision])
            tr = policy_efe_trace(self.model, belief, policy[tau : tau + 1], pref)
            total = total + tr.g[0]
            belief = jax.tree_util.tree_unflatten(
                self._bel_def, [tr.predicted_mean[0], tr.posterior_cov[0]]
            )
        if self.control_prior:
            total = total + 0.5 * jnp.sum((policy @ self.R_goal) * policy)
        return total

    def minimise(self, m, W, xdes):
        """argmin over the 10-step policy; returns (U (N, 2), scipy result)."""
        args = (jnp.asarray(m), jnp.asarray(W), jnp.asarray(xdes @ self.readout.T))
        res = minimize(
            self.fun,
            np.zeros(2 * N),
            args=args,
            jac=self.jac,
            hess=self.hess,
            method="trust-exact",
            options=dict(gtol=1e-10, maxiter=200, initial_trust_radius=1e3, max_trust_radius=1e4),
        )
        return res.x.reshape(N, 2), res


class CpomdpPlanner(Planner):
    """Closed-loop planner: the first input of an :class:`Objective`'s minimiser."""

    type_name = "cpomdp-efe"

    @dataclasses.dataclass(frozen=True)
    class Options(PlannerOptions):
        horizon: int = N

    def __init__(self, scenario, objective, name):
        super().__init__(scenario, name=name)
        self.objective = objective
        self.k = scenario.k_star()

    def plan(self, belief, step):
        xdes = self.scenario.desired(np.arange(step + 1, step + N + 1))
        U, res = self.objective.minimise(belief.mean, belief.cov, xdes)
        ks = np.full(N, self.k, dtype=int)
        return Plan(
            u=U[0],
            k_next=self.k,
            u_sequence=U,
            k_sequence=ks,
            status="optimal",
            objective=float(res.fun),
            solver="scipy trust-exact",
            iterations=int(res.nit),
        )


def main():
    t_start = time.perf_counter()
    sc = so.load_scenario("paper")
    k = sc.k_star()
    g = sc.goal
    print(
        f"cpomdp {cpomdp.__version__}, jax {jax.__version__}; paper scenario, "
        f"alpha = {g.alpha:g}, k* = {k}, N = {N}"
    )

    obs_model, state_model = cpomdp_models(sc, k)
    C = np.asarray(sc.dynamics.C)
    lam_obs = np.linalg.inv(C @ np.linalg.inv(g.Q_goal) @ C.T)
    variants = {
        "obs": Objective(obs_model, lam_obs, C, g.R_goal, False),
        "obs + prior": Objective(obs_model, lam_obs, C, g.R_goal, True),
        "state": Objective(state_model, g.Q_goal, np.eye(4), g.R_goal, False),
        "state + prior": Objective(state_model, g.Q_goal, np.eye(4), g.R_goal, True),
    }

    ce = so.load_planner("ce-n10", sc)
    efe = so.load_planner("efe-n10", sc)
    run = so.simulate(sc, ce, seed=0)
    steps = np.arange(N_BELIEFS) * EVERY

    # self-check: per-step sum == cpomdp's policy_efe when the preference is constant
    ob = variants["obs"]
    rng = np.random.default_rng(1)
    U = rng.normal(size=(N, 2))
    m, W = run.means[steps[5]], run.covs[steps[5]]
    tgt = C @ sc.desired(steps[5] + 1)
    ours = ob.fun(U.ravel(), jnp.asarray(m), jnp.asarray(W), jnp.asarray(np.tile(tgt, (N, 1))))
    ref = float(policy_efe(obs_model, cpomdp.Belief(m, W), U, cpomdp.Preference(tgt, lam_obs)).g)
    print(
        f"self-check: per-step sum vs cpomdp policy_efe, constant goal: "
        f"|diff| = {abs(ours - ref):.1e} (G = {ref:.6g})"
    )

    # a small-noise copy of the scenario for efe-n10 as Q, W -> 0
    eps = 1e-8
    sc_small = dataclasses.replace(
        sc, dynamics=Dynamics(dt=sc.dynamics.dt, Q=np.asarray(sc.dynamics.Q) * eps)
    )
    efe_small = so.load_planner("efe-n10", sc_small)

    du = {name: {"ce-n10": 0.0, "efe-n10": 0.0, "efe-n10 Q,W*1e-8": 0.0} for name in variants}
    worst_grad = dict.fromkeys(variants, 0.0)
    nit = {name: [] for name in variants}
    efe_vs_ce = 0.0
    for t in steps:
        m, W = run.means[t], run.covs[t]
        u_ce = ce.plan(so.Belief(m, W), int(t)).u
        u_efe = efe.plan(so.Belief(m, W), int(t)).u
        u_small = efe_small.plan(so.Belief(m, W * eps), int(t)).u
        efe_vs_ce = max(efe_vs_ce, np.abs(u_efe - u_ce).max())
        xdes = sc.desired(np.arange(t + 1, t + N + 1))
        for name, obj in variants.items():
            U, res = obj.minimise(m, W, xdes)
            u0 = U[0]
            d = du[name]
            d["ce-n10"] = max(d["ce-n10"], np.abs(u0 - u_ce).max())
            d["efe-n10"] = max(d["efe-n10"], np.abs(u0 - u_efe).max())
            d["efe-n10 Q,W*1e-8"] = max(d["efe-n10 Q,W*1e-8"], np.abs(u0 - u_small).max())
            worst_grad[name] = max(worst_grad[name], np.abs(res.jac).max())
            nit[name].append(res.nit)

    print()
    print(
        f"max |u0_cpomdp - u0_ours| over {len(steps)} closed-loop beliefs "
        f"(ce-n10 run, seed 0, steps 0..{steps[-1]} every {EVERY})"
    )
    print(
        "| cpomdp EFE goal | vs ce-n10 | vs efe-n10 | vs efe-n10 (Q, W x 1e-8) "
        "| max |grad| at argmin | trust-exact iters |"
    )
    print("|---|---|---|---|---|---|")
    for name in variants:
        d = du[name]
        print(
            f"| {name} | {d['ce-n10']:.1e} | {d['efe-n10']:.1e} | "
            f"{d['efe-n10 Q,W*1e-8']:.1e} | {worst_grad[name]:.1e} | "
            f"{min(nit[name])}-{max(nit[name])} |"
        )
    print(f"(ours: max |u0_efe-n10 - u0_ce-n10| = {efe_vs_ce:.1e})")
    print("minimiser: scipy.optimize.minimize(method='trust-exact'), gradient and Hessian by")
    print("JAX autodiff of cpomdp's EFE (cpomdp 0.5.0 has no continuous policy optimiser);")
    print("'+ prior' (1/2 u' R_goal u) is added here: cpomdp's EFE has no control prior;")
    print("'state' scores a cpomdp model with C = I: cpomdp's preference is over readings.")

    print()
    print("closed-loop total cost (control + sensing), paper scenario, 628 steps")
    print("| seed | ce-n10 | cpomdp state + prior | difference | cpomdp loop s |")
    print("|---|---|---|---|---|")
    cp = CpomdpPlanner(sc, variants["state + prior"], "cpomdp-state-prior")
    for seed in SEEDS:
        r_ce = run if seed == 0 else so.simulate(sc, ce, seed=seed)
        t0 = time.perf_counter()
        r_cp = so.simulate(sc, cp, seed=seed)
        dt = time.perf_counter() - t0
        print(
            f"| {seed} | {r_ce.total_cost:.6f} | {r_cp.total_cost:.6f} | "
            f"{r_cp.total_cost - r_ce.total_cost:.1e} | {dt:.0f} |"
        )
    print(f"\ntotal wall time {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
