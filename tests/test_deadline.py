"""Planner deadlines (design.md, "Statuses and fallback"): ``deadline_ms`` of the coupled
(exact), joint and fleet planners. "The deadline is reached" is made deterministic by a clock
that counts its calls (``scc_opt.core.clock.now`` replaced), never by real time."""

import numpy as np
import pytest

import scc_opt as so
from scc_opt.core import clock
from scc_opt.core.errors import ConfigError
from scc_opt.inference import Belief
from scc_opt.model.fleet import load_fleet
from scc_opt.planning.fleet.allocation import equal_split
from scc_opt.planning.fleet.planners import FleetCoupledOptions
from scc_opt.planning.joint import JointOptions
from scc_opt.planning.sensing.options import SensingOptions
from scc_opt.planning.sensing.program import CoupledSensing
from scc_opt.planning.sensing.rounding import local_search
from scc_opt.simulation.fleet import simulate_fleet
from scc_opt.simulation.single import simulate

PATH_LOSS = {"channel": "path-loss", "path_loss_exponent": 2}


class CountingClock:
    """``now()`` returns 0, 1, 2, ... (seconds): the i-th reading of the clock is ``i``."""

    def __init__(self):
        self.calls = 0

    def __call__(self):
        t = float(self.calls)
        self.calls += 1
        return t


@pytest.fixture
def counting(monkeypatch):
    c = CountingClock()
    monkeypatch.setattr(clock, "now", c)
    return c


def _belief(sc, scale=0.3):
    return Belief(np.array(sc.x0, dtype=float), scale * np.eye(4))


def _hard_program(sc, envelope=False):
    """A program whose exact search needs a few dozen nodes (39 here, on the paper scenario
    from ``0.3 I``, without the integer envelope; with it, 6 there: see HARD)."""
    return CoupledSensing(
        sc, 8, integer="exact", node_limit=5000, time_limit_s=600, envelope=envelope
    )


# (scenario, W, envelope) of exact searches that need a few dozen nodes
HARD = [
    (lambda: so.Scenario.paper(), 0.3 * np.eye(4), False),
    (lambda: so.load_scenario("paper", alpha=1e-2), np.eye(4), True),  # 40 nodes
]


# -- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [0, -5, 0.0, 3.6e6 + 1, "20", True, None.__class__, [20]])
@pytest.mark.parametrize(
    "make",
    [
        lambda d: SensingOptions(sensing="coupled", integer="exact", deadline_ms=d),
        lambda d: JointOptions(deadline_ms=d),
        lambda d: FleetCoupledOptions(integer="exact", deadline_ms=d),
    ],
)
def test_bad_deadlines_name_the_field(make, bad):
    with pytest.raises(ConfigError) as exc:
        make(bad)
    assert exc.value.field == "deadline_ms"


def test_a_deadline_only_where_it_is_read():
    for kw in (
        {"sensing": "goal-prior"},
        {"sensing": "coupled", "integer": "round"},
        {"sensing": "coupled", "integer": "relaxed"},
    ):
        with pytest.raises(ConfigError) as exc:
            so.load_planner("efe-n10", so.Scenario.paper(), deadline_ms=20, **kw)
        assert exc.value.field == "deadline_ms"
    with pytest.raises(ConfigError) as exc:
        FleetCoupledOptions(integer="round", deadline_ms=20)
    assert exc.value.field == "deadline_ms"
    cap = SensingOptions(sensing="coupled", integer="exact", deadline_ms=3.6e6)
    assert cap.deadline_ms == 3.6e6
    assert JointOptions(deadline_ms=20).deadline_ms == 20.0


# -- the search --------------------------------------------------------------------------------


class SetClock:
    """``now()`` returns ``t``, which the test moves."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture
def manual(monkeypatch):
    c = SetClock()
    monkeypatch.setattr(clock, "now", c)
    return c


@pytest.mark.parametrize("hard", HARD, ids=["continuous", "envelope"])
@pytest.mark.parametrize("stop_after", [1, 3, 10])
def test_the_search_returns_its_incumbent_and_a_certificate_at_the_deadline(
    manual, monkeypatch, stop_after, hard
):
    make, W, envelope = hard
    sc = make()
    prog = _hard_program(sc, envelope)
    full = prog.solve(W)
    assert full.status == "optimal" and full.nodes > 10 + 1
    # the deadline passes during the relaxation of child node `stop_after` + 1 (the root
    # relaxes outside `_relax`)
    relax, calls = prog._relax, []

    def counted(*args):
        calls.append(1)
        if len(calls) > stop_after:
            manual.t = 10.0
        return relax(*args)

    monkeypatch.setattr(prog, "_relax", counted)
    res = prog.solve(W, deadline=1.0)
    assert res.status == "deadline"
    # the relaxation under way finishes; its unrelaxed siblings keep their parent's bound
    # and no node is expanded
    assert len(calls) == stop_after + 1
    assert res.bound <= full.objective + 1e-9 * abs(full.objective)  # certified lower bound
    assert res.bound <= res.objective and res.gap == res.objective - res.bound >= 0
    assert res.objective >= full.objective - 1e-9 * abs(full.objective)
    assert res.k.min() >= 1 and res.k.max() <= sc.sensing.K
    np.testing.assert_allclose(res.objective, prog.objective(W, res.k.astype(float) ** 2))
    assert res.nodes < full.nodes


def test_a_relaxation_stopped_at_the_deadline_keeps_a_certificate(counting):
    sc = so.Scenario.paper()
    W = 0.3 * np.eye(4)
    for budget in (None, 60):
        prog = CoupledSensing(sc, 8, integer="round", budget=budget)
        full = prog.solve(W)
        counting.calls = 0
        res = prog.solve(W, deadline=1.5)  # the Newton iterations stop at their second
        assert res.status == "deadline" and full.status == "optimal"
        assert res.bound <= full.bound + 1e-12 * abs(full.bound)
        assert res.bound <= res.objective and np.all(np.isfinite(res.k))
        assert budget is None or res.k.sum() <= budget


def test_no_deadline_gives_the_same_search():
    sc = so.Scenario.paper()
    a = _hard_program(sc).solve(0.3 * np.eye(4))
    b = _hard_program(sc).solve(0.3 * np.eye(4), deadline=clock.now() + 3600.0)
    assert a.status == b.status == "optimal"
    np.testing.assert_array_equal(a.k, b.k)
    assert (a.objective, a.bound, a.nodes) == (b.objective, b.bound, b.nodes)


# -- the planners ------------------------------------------------------------------------------


def test_coupled_planner_at_the_deadline_returns_the_incumbent(counting):
    sc = so.Scenario.paper()
    # plan() reads the clock (0), the rule (1) and the search before its first node (2)
    p = so.load_planner("coupled-n10-exact", sc, deadline_ms=1500)
    plan = p.plan(_belief(sc), 0)
    assert plan.status == "sensing:deadline"
    f = plan.info["sensing_objective"]
    assert plan.bound <= f and plan.gap == pytest.approx(f - plan.bound) and plan.gap >= 0
    assert np.all(np.isfinite(plan.u))
    full = so.load_planner("coupled-n10-exact", sc).plan(_belief(sc), 0)
    assert full.status == "optimal"
    assert plan.bound <= full.info["sensing_objective"] + 1e-9
    np.testing.assert_array_equal(plan.u, full.u)  # the control QP is the same


def test_coupled_planner_falls_back_to_the_goal_prior_rule(counting):
    sc = so.Scenario.paper()
    p = so.load_planner("coupled-n10-exact", sc, deadline_ms=500)  # passed at the rule
    plan = p.plan(_belief(sc), 0)
    assert plan.status == "sensing:fallback:deadline"
    k_star = sc.k_star(1, sc.sensing.K)
    assert plan.k_next == k_star and np.all(plan.k_sequence == k_star)
    assert np.all(np.isfinite(plan.u_sequence)) and plan.nodes == 0


def test_joint_planner_stops_the_scp_at_the_deadline(manual, monkeypatch):
    sc = so.Scenario.paper().replace(**PATH_LOSS)
    belief = _belief(sc)
    free = so.load_planner("joint-n10", sc).plan(belief, 0)
    assert free.info["scp_iterations"] >= 1
    # the deadline passes in the first SCP iteration's control block: its sensing block
    # cannot run, the SCP stops with the control step (accepted only if F decreased)
    p = so.load_planner("joint-n10", sc, deadline_ms=1000)
    linear = p.linear_term

    def late(*args):
        manual.t = 10.0
        return linear(*args)

    monkeypatch.setattr(p, "linear_term", late)
    plan = p.plan(belief, 0)
    assert plan.status == "deadline" and plan.info["scp_status"] == "deadline"
    assert plan.info["scp_iterations"] == 1
    hist = plan.info["scp_objective"]
    assert len(hist) == 2 and hist[1] <= hist[0] and plan.objective == hist[-1]
    assert plan.objective >= free.objective - 1e-9 * abs(free.objective)
    assert np.all(np.isfinite(plan.u_sequence))
    # passed before the first iteration (after the start): the start alone
    manual.t = 0.0
    p = so.load_planner("joint-n10", sc, deadline_ms=1000)
    decide = p.rule.decide

    def slow_start(*args, **kw):
        out = decide(*args, **kw)
        manual.t = 10.0
        return out

    monkeypatch.setattr(p.rule, "decide", slow_start)
    start = p.plan(belief, 0)
    assert start.status == "deadline" and start.info["scp_iterations"] == 0
    assert start.objective == start.info["scp_objective"][0]


def test_joint_planner_shrinks_no_trust_region_past_the_deadline(manual, monkeypatch):
    sc = so.Scenario.paper().replace(**PATH_LOSS)
    p = so.load_planner("joint-n10", sc, deadline_ms=1000)
    qp, calls = p._qp, []

    def rejected_late(*args):  # the first step is refused, and the deadline passes
        calls.append(1)
        manual.t = 10.0
        return None if len(calls) == 1 else qp(*args)

    monkeypatch.setattr(p, "_qp", rejected_late)
    plan = p.plan(_belief(sc), 0)
    assert len(calls) == 1  # no smaller trust region tried
    assert plan.status == "deadline" and plan.info["scp_status"] == "deadline"
    hist = plan.info["scp_objective"]
    assert len(hist) == 2 and hist[1] == hist[0] == plan.objective  # the start, kept
    assert np.all(np.isfinite(plan.u_sequence))


def test_the_local_search_starts_no_round_past_the_deadline(manual):
    target = np.array([5, 9, 2, 7])

    def evaluate(K):  # a separable convex cost: the search walks to `target`
        return ((np.atleast_2d(K) - target) ** 2).sum(axis=1).astype(float)

    k0 = np.array([1, 1, 1, 1])
    f0 = float(evaluate(k0)[0])
    k, f = local_search(evaluate, k0, f0, 1, 10, None)
    np.testing.assert_array_equal(k, target)
    assert f == 0.0
    manual.t = 5.0
    k, f = local_search(evaluate, k0, f0, 1, 10, None, deadline=5.0)  # reached: no round
    np.testing.assert_array_equal(k, k0)
    assert f == f0
    k, f = local_search(evaluate, k0, f0, 1, 10, None, deadline=6.0)  # not reached
    np.testing.assert_array_equal(k, target)


def test_joint_planner_falls_back_before_the_start(counting):
    sc = so.Scenario.paper().replace(**PATH_LOSS)
    plan = so.load_planner("joint-n10", sc, deadline_ms=500).plan(_belief(sc), 0)
    assert plan.status == "sensing:fallback:deadline"
    assert plan.info["scp_status"] == "skipped:sensing:fallback:deadline"
    assert np.all(plan.k_sequence == sc.k_star(1, sc.sensing.K))


@pytest.mark.parametrize(
    ("name", "scenario"), [("coupled-n10-exact", {}), ("joint-n10", PATH_LOSS)]
)
def test_an_unreached_deadline_gives_identical_plans(name, scenario):
    sc = so.Scenario.paper().replace(**scenario)
    runs = [
        simulate(sc, so.load_planner(name, sc, **kw), seed=3, steps=6)
        for kw in ({}, {"deadline_ms": 3.6e6})
    ]
    a, b = runs
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.k, b.k)
    assert a.total_cost == b.total_cost


# -- the fleet ---------------------------------------------------------------------------------


def _fleet_planner(fl, **kw):
    return so.load_planner("fleet-coupled-exact", fl, control="efe-one-step", integer="exact", **kw)


def test_fleet_search_at_the_deadline_and_its_fallbacks(monkeypatch):
    fl = load_fleet("fleet-4", K=16, slot_budget=20, uavs=3)
    beliefs = [_belief(sc, 0.3 + 0.1 * i) for i, sc in enumerate(fl.uavs)]
    p = _fleet_planner(fl, deadline_ms=500, horizon=3)
    assert p.horizon == 3
    # the deadline has passed at the allocation, before any plan: the equal split
    t = iter(np.arange(1000.0))
    monkeypatch.setattr(clock, "now", lambda: float(next(t)))
    first = p.plan(beliefs, 0)
    assert first.status == "sensing:fallback:deadline"
    cols = [equal_split(3, 20, 16, 1 + tau) for tau in range(p.horizon)]
    np.testing.assert_array_equal(first.k_schedule, np.stack(cols, axis=1))
    # with the search run (no deadline reached), then a deadline passed: the last schedule
    # shifted by one slot
    monkeypatch.setattr(clock, "now", lambda: 0.0)
    second = p.plan(beliefs, 1)
    assert not second.status.startswith("sensing:fallback")
    t = iter(np.arange(1000.0))
    monkeypatch.setattr(clock, "now", lambda: float(next(t)))
    third = p.plan(beliefs, 2)
    assert third.status == "sensing:fallback:deadline"
    shifted = np.hstack([second.k_schedule[:, 1:], second.k_schedule[:, -1:]])
    np.testing.assert_array_equal(third.k_schedule, shifted)
    assert np.all(third.k_schedule.sum(axis=0) <= 20)
    # a second fallback in a row shifts the fallback applied last
    fourth = p.plan(beliefs, 3)
    assert fourth.status == "sensing:fallback:deadline"
    np.testing.assert_array_equal(fourth.k_schedule, np.hstack([shifted[:, 1:], shifted[:, -1:]]))


def test_fleet_search_returns_its_incumbent_at_the_deadline(monkeypatch):
    fl = load_fleet("fleet-4", K=16, slot_budget=20, uavs=3)
    beliefs = [_belief(sc, 0.3 + 0.1 * i) for i, sc in enumerate(fl.uavs)]
    free = _fleet_planner(fl).plan(beliefs, 0)
    assert free.status == "optimal" and free.nodes > 2
    c = CountingClock()
    monkeypatch.setattr(clock, "now", c)
    # plan() reads 0, the allocation 1; the search stops at its first node check (>= 1.5)
    plan = _fleet_planner(fl, deadline_ms=1500).plan(beliefs, 0)
    assert plan.status == "sensing:deadline"
    assert plan.bound <= plan.objective and plan.bound <= free.objective + 1e-9
    assert plan.objective >= free.objective - 1e-9 * abs(free.objective)
    assert np.all(plan.k.sum() <= 20)


def test_fleet_closed_loop_with_an_unreached_deadline_is_unchanged():
    fl = load_fleet("fleet-4", K=16, slot_budget=20, uavs=3)
    a = simulate_fleet(fl, _fleet_planner(fl), seed=2, steps=4)
    b = simulate_fleet(fl, _fleet_planner(fl, deadline_ms=3.6e6), seed=2, steps=4)
    np.testing.assert_array_equal(a.k, b.k)
    assert a.total_cost == b.total_cost


# -- the reserve -------------------------------------------------------------------------------


def test_the_reserve_is_the_longest_recent_tail(manual):
    b = clock.DeadlineBudget(20.0)
    assert b.start() == pytest.approx(0.015)  # no tail yet: a quarter kept back
    manual.t = 0.021  # 6 ms past the search deadline
    b.finish()
    assert b.reserve_ms == pytest.approx(1.25 * 6.0)
    manual.t = 1.0
    assert b.start() == pytest.approx(1.0 + 1e-3 * (20.0 - 7.5))
    manual.t = 1.0125 + 0.004  # a 4 ms tail: the 6 ms one is still the longest
    b.finish()
    assert b.reserve_ms == pytest.approx(7.5)
    for i in range(clock.DeadlineBudget.WINDOW):  # 20 plans with 2 ms tails push it out
        manual.t = 2.0 + i
        stop = b.start()
        manual.t = stop + 0.002
        b.finish()
    assert b.reserve_ms == pytest.approx(2.5)
    manual.t = 100.0
    stop = b.start()
    manual.t = stop + 1.0  # a 1 s tail: the searches keep a quarter of the deadline
    b.finish()
    assert b.reserve_ms == pytest.approx(15.0)
    manual.t = 200.0
    assert b.start() == pytest.approx(200.0 + 0.005)
    manual.t = 200.001  # finished before its search deadline: no tail, the reserve stays
    b.finish()
    assert b.reserve_ms == pytest.approx(15.0)
    b.reset()
    assert b.reserve_ms == pytest.approx(5.0)
    none = clock.DeadlineBudget(None)
    assert none.start() is None
    none.finish()
    assert none.reserve_ms == 0.0


def test_a_planner_hands_down_its_deadline_less_the_reserve(manual, monkeypatch):
    sc = so.Scenario.paper()
    p = so.load_planner("coupled-n10-exact", sc, deadline_ms=20)
    seen = []
    decide = p.rule.decide

    def spy(W, mean=None, deadline=None):
        seen.append(deadline)
        out = decide(W, mean, deadline=None)  # the search runs to the end
        manual.t += 0.030  # ... and takes 30 ms: 10 ms past the deadline
        return out

    monkeypatch.setattr(p.rule, "decide", spy)
    p.plan(_belief(sc), 0)
    assert seen[0] == pytest.approx(0.015)  # a quarter kept back before any tail
    # 15 ms past it: 1.25 x 15 ms, capped so the search keeps a quarter of the deadline
    assert p.budget.reserve_ms == pytest.approx(15.0)
    manual.t = 5.0
    p.plan(_belief(sc), 1)
    assert seen[1] == pytest.approx(5.0 + 0.005)
    p.reset()
    manual.t = 9.0
    p.plan(_belief(sc), 0)
    assert seen[2] == pytest.approx(9.0 + 0.015)  # a new run starts from the initial reserve
