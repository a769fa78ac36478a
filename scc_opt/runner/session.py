"""One ``scc-opt run``: executor, saved runs, ``--resume``, progress; and ``scc-opt report``.

:class:`RunSession` is what the ``run`` command drives between loading the experiment and
writing the results folder:

1. :meth:`RunSession.open` checks everything that can be wrong (executor, scheduler,
   ``--resume`` fingerprints) before anything is written;
2. :meth:`RunSession.run` saves each run into the work folder as it completes (see
   :mod:`scc_opt.runner.runstore`) and shows the progress;
3. :meth:`RunSession.save_into` copies the saved runs into the new results folder,
   :meth:`RunSession.finish` removes the work folder.

An interrupted or crashed run leaves its work folder; ``scc-opt run EXP --resume`` then
computes only the missing runs. Without ``--resume`` a run starts over, as before.

:func:`rebuild_report` rewrites ``report.md`` and the figures of a results folder from its
saved runs, without computing anything.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..core.errors import ConfigError
from ..core.files import SAVED_RUNS
from .executors import DaskExecutor, get_executor, run_experiment
from .progress import Progress
from .runstore import RunStore, code_hash, experiment_hash, work_path

__all__ = ["RunSession"]


def _missing_dirs(path: Path) -> list[Path]:
    """The ancestors of ``path`` (and ``path``) that do not exist yet, outermost first."""
    out = []
    p = Path(path).absolute()
    while not p.exists():
        out.append(p)
        p = p.parent
    return out[::-1]


class RunSession:
    """The executor and the saved runs of one ``scc-opt run`` into ``out``.

    Use :meth:`open`; then :meth:`run`, pass :meth:`save_into` to
    :func:`~scc_opt.output.report.write_outputs` as its ``extra`` hook, and call :meth:`finish`.
    """

    def __init__(
        self, exp, out, executor, store, saved, manifest, quiet, note, resume_command=None
    ):
        self.exp, self.out, self.executor, self.store = exp, Path(out), executor, store
        self.saved, self.manifest, self.quiet, self.note = saved, manifest, quiet, note
        self.hash = manifest["experiment_hash"]
        self.resume_command = resume_command

    @classmethod
    def open(
        cls,
        exp,
        out: str | Path,
        *,
        executor: str | None = None,
        workers: int = 1,
        scheduler: str | None = None,
        resume: bool = False,
        quiet: bool = False,
        experiment_arg: str | None = None,
        seeds: int | None = None,
        steps: int | None = None,
        resume_command: str | None = None,
    ) -> RunSession:
        """Check the run's options and saved runs; nothing is written here.

        Parameters
        ----------
        exp : Experiment
            The loaded experiment.
        out : Path
            The results folder (already checked by ``check_output_dir``).
        executor, workers, scheduler
            See :func:`scc_opt.runner.executors.get_executor`.
        resume : bool
            Reuse the runs saved by an earlier, interrupted run of the same experiment.
        quiet : bool
            No progress and no status lines.
        experiment_arg, seeds, steps
            How the experiment was loaded (recorded, so that ``scc-opt report`` can reload it).
        resume_command : str, optional
            The command that resumes this run, shown when it stops leaving saved runs.

        Raises
        ------
        ConfigError
            A bad executor option, an unreachable scheduler, a work folder that is not ours,
            or saved runs of a different experiment or code version with ``resume``.
        """
        out = Path(out)
        runner = get_executor(executor, workers=workers, scheduler=scheduler)
        store = RunStore(work_path(out))
        if store.path.exists() and store.manifest() is None:
            raise ConfigError(
                f"{store.path} exists and was not made by scc-opt; refusing to use it as the"
                " work folder (move it away)",
                field="--out",
            )
        exp_hash = experiment_hash(exp)
        manifest = {
            "experiment_hash": exp_hash,
            "code_hash": code_hash([row.planner.type for row in exp.rows]),
            "experiment": str(Path(exp.source).resolve()) if exp.source else experiment_arg,
            "seeds": seeds,
            "steps": steps,
            "cwd": str(Path.cwd().resolve()),
            "tasks": len(exp.tasks),
        }
        saved: dict = {}
        note = ""
        if resume:
            done = RunStore(Path(out) / SAVED_RUNS)
            if store.manifest() is not None:
                store.check(exp_hash, manifest["code_hash"], "--resume")
                saved = store.load(exp_hash)
            elif done.manifest() is not None:  # a finished run: resuming redoes nothing
                done.check(exp_hash, manifest["code_hash"], "--resume")
                saved = done.load(exp_hash)
            else:
                note = f"nothing saved in {store.path}; running all runs"
            saved = {t: saved[t] for t in exp.tasks if t in saved}
            if not note:
                note = f"resuming: {len(saved)} of {manifest['tasks']} runs saved in {store.path}"
        elif store.manifest() is not None and store.run_files():
            note = (
                f"starting over: the {len(store.run_files())} runs saved in {store.path} are"
                " dropped (--resume reuses them)"
            )
        if isinstance(runner, DaskExecutor):
            runner.connect()  # an unreachable scheduler fails now, before anything is written
        return cls(exp, out, runner, store, saved, manifest, quiet, note, resume_command)

    def describe(self) -> str:
        """The executor, for the status line."""
        return self.executor.describe()

    def _say(self, text: str) -> None:
        if not self.quiet:
            print(f"scc-opt: {text}", file=sys.stderr)

    def run(self) -> list[dict]:
        """Compute the missing runs, saving each as it completes; all results in order."""
        if self.note:
            self._say(self.note)
        self._created = _missing_dirs(self.store.path)  # removed again by abandon()
        self.store.create(self.manifest, keep_runs=bool(self.saved))
        if self.saved and not all(f.exists() for f in self._saved_files()):
            for result in self.saved.values():  # saved in the results folder: copy them over
                self.store.save(result, self.hash)
        total = self.manifest["tasks"]
        progress = Progress(total, done=len(self.saved), enabled=None if not self.quiet else False)
        try:
            return run_experiment(
                self.exp,
                executor=self.executor,
                progress=progress,
                saved=self.saved,
                on_result=lambda r: self.store.save(r, self.hash),
            )
        except BaseException as exc:
            progress.close()
            n = len(self.store.run_files())
            if isinstance(exc, ConfigError):  # exit 2 (bad input, a run stopped): no trace
                self.abandon()
            elif n == 0:
                self.abandon()  # nothing to resume
            else:
                self.tell_kept()
            raise
        finally:
            progress.close()
            if isinstance(self.executor, DaskExecutor):
                self.executor.close()

    def tell_kept(self) -> None:
        """Name the work folder a stopped run leaves, its saved runs and the command that
        resumes the run (also with ``quiet``: it says what is left on disk)."""
        n, total = len(self.store.run_files()), self.manifest["tasks"]
        if not n:
            return
        how = self.resume_command or "the same command with --resume"
        if n < total:
            what = f"{n} of {total} runs are saved in {self.store.path}/; to compute only the"
            what += f" missing ones, run: {how}"
        else:
            what = f"all {n} runs are saved in {self.store.path}/; to write the results"
            what += f" without computing them again, run: {how}"
        print(f"scc-opt: {what}", file=sys.stderr)

    def _saved_files(self):
        return [self.store._file(r, s) for r, s in self.saved]

    def save_into(self, folder: Path) -> None:
        """``write_outputs`` hook: copy the manifest and the saved runs into ``folder``."""
        self.store.copy_to(Path(folder) / SAVED_RUNS, self.exp.tasks)

    def abandon(self) -> None:
        """Remove the work folder and the folders created for it (an exit with code 2
        leaves nothing behind)."""
        self.store.remove()
        for d in reversed(getattr(self, "_created", [])):
            if not d.exists():
                continue
            try:
                d.rmdir()
            except OSError:
                break  # not empty: someone else's files

    def finish(self) -> None:
        """Remove the work folder (the results folder now has the runs)."""
        self.store.remove()
