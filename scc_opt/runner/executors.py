"""Executors: where the (row, seed) runs of an experiment are computed.

An executor computes :class:`~.runs.RunSpec` s with :func:`~.runs.execute`. A run depends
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

import os
import signal
from collections.abc import Callable, Iterator

from ..core.errors import ConfigError
from .experiment import Experiment
from .runs import RunSpec, execute, make_specs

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


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C is handled by the parent, which terminates the pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalExecutor(Executor):
    """This process (``workers=1``) or a pool of ``workers`` spawned worker processes."""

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
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(self.workers, initializer=_init_worker)
        try:
            yield from pool.imap_unordered(execute, specs)
            pool.close()
        except BaseException:
            pool.terminate()  # Ctrl-C, a failed run or an abandoned iterator: stop the workers
            raise
        finally:
            pool.join()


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
    for result in executor.map_unordered(specs):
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
