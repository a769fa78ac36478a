"""Executors: where the (row, seed) runs of an experiment are computed.

An executor computes :class:`~.runspec.RunSpec` s with :func:`~.runs.execute`. A run depends
on its spec only, so every executor gives the same numbers; :func:`run_specs` hands
results back as they complete and the caller aggregates them in row/seed order.

:class:`LocalExecutor`
    The default: in this process (``workers=1``) or a pool of ``workers`` spawned processes.
:class:`DaskExecutor`
    Dask distributed: an existing scheduler (``scheduler="tcp://host:8786"``), an existing
    ``Client``, or a ``LocalCluster`` started for the sweep. Needs the ``dask`` extra
    (``pip install "scc-opt[dask]"``).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any

from ..core.errors import ConfigError, WorkerError
from .runspec import RunSpec, make_specs

if TYPE_CHECKING:  # a worker process imports this module: the numerical stack comes with
    from .experiment import Experiment  # the specs it is sent (it starts fast), not with it

__all__ = [
    "Executor",
    "LocalExecutor",
    "DaskExecutor",
    "get_executor",
    "run_specs",
    "run_experiment",
]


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
    """SIGINT held for the block: a Ctrl-C meanwhile raises ``KeyboardInterrupt`` at its end.

    Two things hold it. This thread blocks SIGINT, so a process spawned meanwhile starts
    with it blocked (the signal mask is inherited) and a Ctrl-C sent to the whole process
    group while its interpreter starts cannot raise ``KeyboardInterrupt`` there (the
    worker's initializer ignores SIGINT, then unblocks it). And, in the main thread,
    Python's handler only notes the signal meanwhile: the kernel hands a process-wide
    SIGINT to any thread that does not block it (a BLAS thread, say), and Python would then
    raise ``KeyboardInterrupt`` in the main thread in the middle of the block, say between
    starting a worker and sending it its start-up data (the worker then dies with a
    traceback of its own).
    """
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    noted: list[int] = []
    main = threading.current_thread() is threading.main_thread()
    handler = signal.signal(signal.SIGINT, lambda *_: noted.append(1)) if main else None
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
        if main:
            signal.signal(signal.SIGINT, handler)  # a SIGINT still pending is noted first
            if noted and callable(handler):
                handler(signal.SIGINT, None)  # Python's default handler: KeyboardInterrupt
            elif noted and handler == signal.SIG_DFL:  # pragma: no cover - Python sets one
                os.kill(os.getpid(), signal.SIGINT)


# in a worker process: (board, slot); the board holds (pid, row, seed) per worker, row -1
# while the worker computes nothing, so that the parent can name the run a dead worker had
_BOARD: tuple[Any, int] | None = None


def _init_worker(board=None, slots=None) -> None:
    # The environment is the parent's, thread settings included (no OMP_NUM_THREADS here): a
    # BLAS may round differently with another thread count (OpenBLAS 0.3.23 of numpy 1.26
    # does, on coupled-n10), and a run's numbers must not depend on the worker count.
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
    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:  # pragma: no cover - not a spawned child
        return

    def watch() -> None:
        mpc.wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="scc-opt-parent-watch", daemon=True).start()


def execute(spec: RunSpec, planners: dict | None = None) -> dict:
    """:func:`.runs.execute`: one run -> its numbers. Imported on first use, deliberately: a
    worker process imports this module, and the numerical stack comes with the run."""
    from .runs import execute as execute_run

    return execute_run(spec, planners)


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

        ctx = mp.get_context("spawn")
        self.specs = {s.task: s for s in specs}
        with _sigint_held():  # not interrupted midway (sharedctypes runs code from strings)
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

        ready = set(mpc.wait([p.sentinel for p in self.processes], timeout=0))
        return [p for p in self.processes if p.sentinel in ready]

    def results(self) -> Iterator[dict]:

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


def run_experiment(
    exp: Experiment,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    executor=None,
    *,
    saved: dict[tuple[int, int], dict] | None = None,
    on_result: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Run every (row, seed); returns per-run results in row-major, seed order.

    Parameters
    ----------
    exp : Experiment
        The experiment.
    workers : int
        Local worker processes (1: in this process), or the workers of the ``LocalCluster``
        that ``executor="dask"`` starts.
    progress : callable, optional
        ``progress(done, total)`` after each run.
    executor : str or Executor, optional
        ``"local"`` (default), ``"dask"`` (a ``LocalCluster``), or an
        :class:`~scc_opt.runner.executors.Executor` such as ``DaskExecutor(scheduler=ADDRESS)``.
        The numbers do not depend on it.
    saved : dict, optional
        ``{(row, seed): result}`` of runs already done (a resumed run): not rerun.
    on_result : callable, optional
        Called with each new result as it arrives (in completion order).
    """
    tasks = exp.tasks
    results = {t: saved[t] for t in tasks if saved and t in saved}
    todo = [t for t in tasks if t not in results]
    runner = get_executor(executor, workers=workers)
    done = len(results)

    def arrived(result: dict) -> None:
        nonlocal done
        done += 1
        if on_result is not None:
            on_result(result)
        if progress is not None:
            progress(done, len(tasks))

    results.update(run_specs(runner, make_specs(exp, todo), arrived))
    return [results[t] for t in tasks]
