"""Executors: where the (row, seed) runs of an experiment are computed.

Every run is shipped as a small picklable :class:`RunSpec` (the row's planner spec and
scenario, the seed, the number of steps) and returns a plain dict of numbers
(:func:`execute`). A run depends on its spec only, so every executor gives the same
numbers; :func:`run_specs` hands results back as they complete and the caller aggregates
them in row/seed order.

:class:`LocalExecutor`
    The default: in this process (``workers=1``) or a pool of ``workers`` spawned processes.
:class:`DaskExecutor`
    Dask distributed: an existing scheduler (``scheduler="tcp://host:8786"``), an existing
    ``Client``, or a ``LocalCluster`` started for the sweep. Needs the ``dask`` extra
    (``pip install "scc-opt[dask]"``).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import ConfigError, WorkerError

if TYPE_CHECKING:  # a worker process imports this module: the numerical stack comes with
    import numpy as np  # the specs it is sent (it starts fast), not with this module

    from .model import Scenario
    from .planning.config import PlannerSpec

__all__ = [
    "RunSpec",
    "Executor",
    "LocalExecutor",
    "DaskExecutor",
    "execute",
    "get_executor",
    "make_specs",
    "run_specs",
]


@dataclass(frozen=True)
class RunSpec:
    """One (row, seed) run of an experiment: everything a worker needs to compute it.

    Attributes
    ----------
    batch : str
        Identifies the experiment run the spec belongs to (a worker builds a row's planner
        once per batch and reuses it for that row's seeds).
    row, seed : int
        The row index in ``Experiment.rows`` and the seed.
    steps : int
        Closed-loop steps.
    keep_trace : bool
        Also return the state, subcarrier and cumulative cost traces (for the figures).
    planner : PlannerSpec
        The row's planner.
    scenario : Scenario
        The row's scenario.
    """

    batch: str
    row: int
    seed: int
    steps: int
    keep_trace: bool
    planner: PlannerSpec
    scenario: Scenario

    @property
    def task(self) -> tuple[int, int]:
        """``(row, seed)``."""
        return (self.row, self.seed)


def make_specs(exp, tasks: Iterable[tuple[int, int]] | None = None) -> list[RunSpec]:
    """The specs of an experiment's runs (all, or the ``(row, seed)`` pairs of ``tasks``).

    The first seed of each row keeps its traces (the figures plot it).
    """
    batch = uuid.uuid4().hex
    first = exp.seeds[0]
    if tasks is None:
        tasks = [(i, s) for i in range(len(exp.rows)) for s in exp.seeds]
    return [
        RunSpec(batch, i, s, exp.steps, s == first, exp.rows[i].planner, exp.rows[i].scenario)
        for i, s in tasks
    ]


# planners built in this process: {(batch, row): planner}; cleared when a new batch comes
_PLANNERS: dict[tuple[str, int], Any] = {}


def execute(spec: RunSpec, planners: dict | None = None) -> dict:
    """Compute one run; returns its numbers as a plain dict (picklable, JSON-able).

    Parameters
    ----------
    spec : RunSpec
        The run.
    planners : dict, optional
        Cache of built planners keyed by ``(batch, row)`` (default: this process's).

    Returns
    -------
    dict
        ``row``, ``seed``, ``control_cost``, ``sensing_cost``, ``total_cost``,
        ``mean_subcarriers``, ``plan_times``, ``solve_times``, ``status_counts``,
        ``gap_max``, ``nodes_mean`` and, with ``keep_trace``, ``trace``.
    """
    cache = _PLANNERS if planners is None else planners
    key = (spec.batch, spec.row)
    planner = cache.get(key)
    if planner is None:  # build once per process and row (convex programs are built here)
        if any(b != spec.batch for b, _ in cache):
            cache.clear()
        planner = cache[key] = spec.planner.build(spec.scenario)
    if hasattr(spec.scenario, "uav_names"):  # a fleet (design.md, "Fleet")
        from .fleet_simulation import fleet_result

        return fleet_result(spec, planner)
    import numpy as np

    from .simulation import simulate

    run = simulate(spec.scenario, planner, spec.seed, spec.steps)
    out = run_numbers(spec, run)
    if spec.scenario.sensing.varying:
        out["snr_zones"] = snr_zones(run.snr, run.k, spec.scenario.sensing.snr)
    if spec.keep_trace:
        out["trace"] = {
            "x": run.x,
            "x_des": spec.scenario.desired(np.arange(spec.steps + 1)),
            "k": run.k,
            "cum_control": np.cumsum(run.control_costs),
            "cum_sensing": np.cumsum(run.sensing_costs),
            "snr": run.snr,
        }
    return out


#: SNR zones of a varying channel, by the SNR met against the nominal one, in dB
#: (design.md, "Channel models"): below -3 dB, within +-3 dB, above +3 dB.
SNR_ZONES = (("low", -math.inf, -3.0), ("nominal", -3.0, 3.0), ("high", 3.0, math.inf))


def snr_zones(snr: np.ndarray, k: np.ndarray, nominal: float) -> dict:
    """Steps and the sum of ``k`` in each of :data:`SNR_ZONES` (``snr``, ``k``: (T,))."""
    import numpy as np

    rel_db = 10.0 * np.log10(np.asarray(snr, float) / nominal)
    out = {}
    for name, lo, hi in SNR_ZONES:
        sel = (rel_db >= lo) & (rel_db < hi)
        out[name] = {"steps": int(sel.sum()), "k_sum": int(np.asarray(k)[sel].sum())}
    return out


def run_numbers(spec: RunSpec, run) -> dict:
    """The numbers every run result has (a :class:`~scc_opt.simulation.Run` or a fleet run):
    ``row``, ``seed``, the three costs, ``mean_subcarriers``, the time arrays,
    ``status_counts``, ``gap_max`` and ``nodes_mean``."""
    import numpy as np

    return {
        "row": spec.row,
        "seed": spec.seed,
        "control_cost": run.control_cost,
        "sensing_cost": run.sensing_cost,
        "total_cost": run.total_cost,
        "mean_subcarriers": run.mean_subcarriers,
        "plan_times": run.plan_times,
        "solve_times": run.solve_times,
        "status_counts": run.status_counts(),
        "gap_max": float(np.nanmax(run.gaps)) if np.any(np.isfinite(run.gaps)) else math.nan,
        "nodes_mean": float(run.nodes.mean()),
    }


class Executor:
    """Base class: :meth:`map_unordered` computes specs and yields results as they finish."""

    name = "executor"

    def describe(self) -> str:
        """A short description for the CLI's status line."""
        return self.name

    def map_unordered(self, specs: list[RunSpec]) -> Iterator[dict]:  # pragma: no cover
        raise NotImplementedError


#: How long the local pool waits for worker processes to exit (after a shutdown request,
#: SIGTERM or SIGKILL) and for the pool's own thread to notice a dead worker, in seconds.
#: Bounds on the clean-up only: what a run returns or raises does not depend on them.
_EXIT_GRACE_S = 5.0
#: How often the parent checks its worker processes while it waits for results, in seconds.
_POLL_S = 0.5


@contextlib.contextmanager
def _sigint_held():
    """SIGINT blocked in this thread for the block: a Ctrl-C meanwhile is delivered at its end.

    A process spawned meanwhile starts with SIGINT blocked (the signal mask is inherited),
    so a Ctrl-C sent to the whole process group while its interpreter starts cannot raise
    ``KeyboardInterrupt`` there (the worker's initializer ignores SIGINT, then unblocks it).
    """
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


# in a worker process: (board, slot); the board holds (pid, row, seed) per worker, row -1
# while the worker computes nothing, so that the parent can name the run a dead worker had
_BOARD: tuple[Any, int] | None = None


def _init_worker(board=None, slots=None) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C is handled by the parent, which stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):  # started blocked (see _sigint_held)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _exit_with_parent()
    if board is not None:
        global _BOARD
        with slots.get_lock():
            slot = slots.value
            slots.value += 1
        board[3 * slot : 3 * slot + 3] = [os.getpid(), -1, -1]
        _BOARD = (board, slot)


def _exit_with_parent() -> None:
    """In a worker process: exit as soon as the parent is gone (say, killed with SIGKILL,
    which leaves it no time to stop its workers) instead of computing on, orphaned."""
    import multiprocessing as mp
    import multiprocessing.connection as mpc
    import threading

    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:  # pragma: no cover - not a spawned child
        return

    def watch() -> None:
        mpc.wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="scc-opt-parent-watch", daemon=True).start()


def _run_name(spec: RunSpec) -> str:
    name = getattr(spec.planner, "name", None)
    return f"run (row {spec.row}, seed {spec.seed})" + (f" of planner '{name}'" if name else "")


def _execute_in_worker(spec: RunSpec) -> dict:
    """:func:`execute` in a worker process; a ``SystemExit`` (or another exception that is
    not an ``Exception``) becomes a :class:`WorkerError` instead of reaching the parent."""
    board, slot = _BOARD if _BOARD is not None else (None, 0)
    if board is not None:
        board[3 * slot + 2] = spec.seed
        board[3 * slot + 1] = spec.row
    try:
        return execute(spec)
    except Exception:
        raise
    except BaseException as exc:
        raise WorkerError(
            f"a worker process exited ({type(exc).__name__}: {exc}) while computing"
            f" {_run_name(spec)}; no results written"
        ) from None
    finally:
        if board is not None:
            board[3 * slot + 1] = -1


def _how_it_ended(exitcode: int) -> str:
    if exitcode < 0:
        try:
            return f"killed by signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


class _WorkerPool:
    """A ``ProcessPoolExecutor`` of spawned workers whose clean-up never waits on a worker.

    :meth:`results` yields the results as they complete and raises a run's own exception;
    a worker that dies becomes a :class:`WorkerError` naming the run it was computing.
    :meth:`stop` cancels what is pending, stops the workers (SIGTERM, then SIGKILL) and the
    pool's thread, each wait bounded.
    """

    def __init__(self, workers: int, specs: list[RunSpec]):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("spawn")
        self.specs = {s.task: s for s in specs}
        self.board = ctx.Array("q", [0, -1, -1] * workers, lock=False)
        slots = ctx.Value("i", 0)
        self.pool = ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_init_worker, initargs=(self.board, slots)
        )
        self.futures: dict = {}
        self.processes: list = []
        self.manager = self.result_queue = None
        self.signalled: set[int] = set()  # workers this parent had to terminate or kill
        self.stopped = False

    def start(self) -> None:
        """Submit every run; the workers are spawned here, with SIGINT blocked."""
        from concurrent.futures.process import BrokenProcessPool

        with _sigint_held():
            try:
                for spec in self.specs.values():
                    self.futures[self.pool.submit(_execute_in_worker, spec)] = spec
            except BrokenProcessPool:
                pass  # a worker died already: the runs submitted say so (see results)
            finally:  # the processes spawned so far (all: no worker is started later)
                self.processes = list((getattr(self.pool, "_processes", None) or {}).values())
                self.manager = getattr(self.pool, "_executor_manager_thread", None)
                self.result_queue = getattr(self.pool, "_result_queue", None)

    def _dead(self) -> list:
        import multiprocessing.connection as mpc

        ready = set(mpc.wait([p.sentinel for p in self.processes], timeout=0))
        return [p for p in self.processes if p.sentinel in ready]

    def results(self) -> Iterator[dict]:
        import queue
        from concurrent.futures.process import BrokenProcessPool

        arrived: queue.SimpleQueue = queue.SimpleQueue()  # futures, as they complete
        for fut in self.futures:
            fut.add_done_callback(arrived.put)
        left = len(self.futures)
        dead_since = None
        while left:
            try:
                fut = arrived.get(timeout=_POLL_S)
            except queue.Empty:
                if self._dead():
                    # the pool's thread reports a dead worker at once; it cannot when the
                    # worker died writing a result (it waits for the rest): give up then
                    dead_since = time.monotonic() if dead_since is None else dead_since
                    if time.monotonic() - dead_since > _EXIT_GRACE_S:
                        raise self.died(None) from None
                continue
            left -= 1
            try:
                result = fut.result()
            except BrokenProcessPool as exc:
                raise self.died(exc) from None
            yield result

    def died(self, exc) -> WorkerError:
        """The error for a broken pool: which worker died, how, and what it was computing."""
        first = self._dead()  # the worker that died (and maybe some the pool stopped since)
        self.stop(graceful=False)  # every worker has exited now: the exit codes are known
        dead = [p for p in first if p.exitcode is not None and p.pid not in self.signalled]
        # once a worker died, the pool terminates (SIGTERM) the others
        own = [p for p in dead if p.exitcode != -signal.SIGTERM]
        # the traceback (in quotes) of what broke the pool, if it was not a dead worker
        cause = [
            line.strip()
            for line in str(getattr(exc, "__cause__", None) or "").splitlines()
            if line.strip() not in ("", "'''")
        ]
        if not own and cause:  # the pool could not read what a worker sent back
            return WorkerError(
                f"a run's result could not be read from its worker process ({cause[-1]});"
                " no results written"
            )
        own = own or dead
        if not own:  # pragma: no cover - a broken pool has a dead worker
            return WorkerError(f"the worker processes stopped ({exc}); no results written")
        board = list(self.board)
        doing = {board[i]: (board[i + 1], board[i + 2]) for i in range(0, len(board), 3)}
        spec_of = {p.pid: self.specs.get(doing.get(p.pid, (-1, -1))) for p in own}
        # the first run in row/seed order among those the dead workers were computing
        p = min(own, key=lambda p: (spec_of[p.pid] is None, getattr(spec_of[p.pid], "task", ())))
        spec = spec_of[p.pid]
        if spec is not None:
            where = f"while computing {_run_name(spec)}"
        else:
            where = "between runs" if p.pid in doing else "while starting"
        more = f" ({len(own) - 1} more worker(s) died too)" if len(own) > 1 else ""
        how = _how_it_ended(p.exitcode)
        return WorkerError(f"a worker process died ({how}) {where}{more}; no results written")

    def stop(self, graceful: bool) -> None:
        """Cancel the pending runs and stop the workers and the pool's thread (bounded waits).

        ``graceful``: the workers are idle (every result is in): they are asked to exit
        first. Otherwise (an error, Ctrl-C, an abandoned iterator) they are terminated.
        """
        if self.stopped:
            return
        with _sigint_held():  # a second Ctrl-C waits until the workers are gone
            self.stopped = True
            self.pool.shutdown(wait=False, cancel_futures=True)
            dead = self._dead()
            alive = [p for p in self.processes if p not in dead]
            if graceful:
                alive = self._wait_exit(alive)
            for how in ("terminate", "kill"):
                for p in alive:
                    self.signalled.add(p.pid)
                    getattr(p, how)()
                alive = self._wait_exit(alive)
            manager = self.manager
            if manager is not None:
                manager.join(_POLL_S)
                writer = getattr(self.result_queue, "_writer", None)
                if manager.is_alive() and not alive and writer is not None:
                    # it waits for the rest of a result a dead worker began to write: this
                    # process holds the last open end of that pipe
                    writer.close()
                manager.join(_EXIT_GRACE_S)

    def _wait_exit(self, procs: list) -> list:
        """Wait (at most :data:`_EXIT_GRACE_S`) for ``procs`` to exit; those still alive."""
        import multiprocessing.connection as mpc

        deadline = time.monotonic() + _EXIT_GRACE_S
        alive = list(procs)
        while alive and (left := deadline - time.monotonic()) > 0:
            ready = set(mpc.wait([p.sentinel for p in alive], timeout=left))
            alive = [p for p in alive if p.sentinel not in ready]
        return alive


class LocalExecutor(Executor):
    """This process (``workers=1``) or a pool of ``workers`` spawned worker processes.

    In a pool, a run that raises stops the sweep with its exception; a worker process that
    dies (``os._exit``, a signal, ``SystemExit``) stops it with a :class:`WorkerError`.
    Either way, and on Ctrl-C, the workers are stopped before the error propagates.
    """

    name = "local"

    def __init__(self, workers: int = 1):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"expected an integer >= 1, got {workers!r}", field="--workers")
        self.workers = workers

    def describe(self) -> str:
        return f"{self.workers} worker(s)"

    def map_unordered(self, specs: list[RunSpec]) -> Iterator[dict]:
        if self.workers <= 1 or len(specs) <= 1:
            planners: dict = {}  # a fresh cache: nothing carries over between experiments
            for spec in specs:
                yield execute(spec, planners)
            return
        pool = _WorkerPool(self.workers, specs)
        complete = False
        try:
            pool.start()
            yield from pool.results()
            complete = True
        finally:
            pool.stop(graceful=complete)


def _dask():
    try:
        from dask import distributed
    except ImportError:
        raise ConfigError(
            "the dask executor needs Dask distributed: pip install 'scc-opt[dask]'",
            field="--executor",
        ) from None
    return distributed


class DaskExecutor(Executor):
    """Runs on Dask distributed; every (row, seed) run is one task.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``"tcp://10.0.0.5:8786"``). Without it (and without
        ``client``) a ``LocalCluster`` of ``n_workers`` single-threaded worker processes on
        127.0.0.1 is started for the sweep and closed after it.
    client : distributed.Client, optional
        An existing client to submit to (it is not closed).
    n_workers : int
        Workers of the ``LocalCluster`` (default 1).
    retries : int
        Dask ``retries`` of each task: how often a task that raised (e.g. an error on a
        broken worker) is rerun. A task whose worker process dies is rescheduled by the
        scheduler on another worker (up to ``distributed.scheduler.allowed-failures``
        deaths, 3 by default) before these retries count.
    """

    name = "dask"

    def __init__(
        self,
        scheduler: str | None = None,
        client=None,
        n_workers: int = 1,
        retries: int = 2,
    ):
        if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
            raise ConfigError(f"expected a scheduler address, got {scheduler!r}", "--scheduler")
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
            raise ConfigError(f"expected an integer >= 1, got {n_workers!r}", field="--workers")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ConfigError(f"expected an integer >= 0, got {retries!r}", field="retries")
        _dask()  # fail now if the extra is missing
        self.scheduler, self.client = scheduler, client
        self.n_workers, self.retries = n_workers, retries
        self._own: tuple | None = None

    def describe(self) -> str:
        if self.client is not None:
            return f"dask client {getattr(self.client.scheduler, 'address', '?')}"
        if self.scheduler:
            return f"dask scheduler {self.scheduler}"
        return f"dask LocalCluster of {self.n_workers} worker(s)"

    def connect(self):
        """Connect (or start the ``LocalCluster``) now; returns the client.

        Raises
        ------
        ConfigError
            The scheduler cannot be reached.
        """
        if self.client is not None:
            return self.client
        if self._own is not None:
            return self._own[0]
        distributed = _dask()
        if self.scheduler:
            try:
                client = distributed.Client(self.scheduler)  # distributed.comm.timeouts
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError(
                    f"cannot connect to the Dask scheduler at {self.scheduler!r}"
                    f" ({type(exc).__name__}: {' '.join(str(exc).split())[:200]})",
                    field="--scheduler",
                ) from None
            self._own = (client, None)
        else:
            cluster = distributed.LocalCluster(
                n_workers=self.n_workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            )
            self._own = (distributed.Client(cluster), cluster)
        return self._own[0]

    def close(self) -> None:
        """Close the client and the ``LocalCluster`` this executor started (if any)."""
        if self._own is None:
            return
        client, cluster = self._own
        self._own = None
        client.close()
        if cluster is not None:
            cluster.close()

    def map_unordered(self, specs: list[RunSpec]) -> Iterator[dict]:
        distributed = _dask()
        client = self.connect()
        futures = [
            client.submit(
                execute,
                spec,
                key=f"scc-opt-run-{spec.batch[:12]}-r{spec.row}-s{spec.seed}",
                pure=False,
                retries=self.retries,
            )
            for spec in specs
        ]
        try:
            for fut in distributed.as_completed(futures):
                result = fut.result()
                fut.release()
                yield result
        finally:
            client.cancel([f for f in futures if not f.done()])
            if self.client is None:
                self.close()


def get_executor(
    executor: str | Executor | None = None,
    workers: int = 1,
    scheduler: str | None = None,
) -> Executor:
    """An executor from a name (``"local"``, ``"dask"``), an instance, or None (local).

    ``workers`` is the local pool size or the number of ``LocalCluster`` workers;
    ``scheduler`` (dask only) the address of a running scheduler.
    """
    if isinstance(executor, Executor):
        if scheduler is not None:
            raise ConfigError("give the scheduler to the executor itself", field="--scheduler")
        return executor
    if executor is None:
        executor = "dask" if scheduler is not None else "local"
    if executor == "local":
        if scheduler is not None:
            raise ConfigError("--scheduler needs --executor dask", field="--scheduler")
        return LocalExecutor(workers)
    if executor == "dask":
        return DaskExecutor(scheduler=scheduler, n_workers=workers)
    raise ConfigError(f"expected 'local' or 'dask', got {executor!r}", field="--executor")


def run_specs(
    executor: Executor,
    specs: list[RunSpec],
    on_result: Callable[[dict], None] | None = None,
) -> dict[tuple[int, int], dict]:
    """Run ``specs`` on ``executor``; returns ``{(row, seed): result}``.

    ``on_result(result)`` is called in this process as each result arrives (in completion
    order), e.g. to save it or to show progress.
    """
    out: dict[tuple[int, int], dict] = {}
    # closed at once if on_result raises: the executor's workers are stopped first
    with contextlib.closing(executor.map_unordered(specs)) as results:
        for result in results:
            out[(result["row"], result["seed"])] = result
            if on_result is not None:
                on_result(result)
    missing = [s.task for s in specs if s.task not in out]
    if missing:  # pragma: no cover - an executor that lost runs is a bug
        raise RuntimeError(f"the {executor.name} executor returned no result for {missing}")
    return out
