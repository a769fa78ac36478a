"""The local executor's worker pool never hangs: a worker that exits, is killed or raises
ends the run with one clear error, the workers are stopped, and a Ctrl-C sent to the whole
process group while they start prints no traceback from them.

Every case runs in a subprocess under a timeout (in its own session, killed as a group if
it times out), so that a hang fails the test instead of hanging the suite. The timeouts are
hang guards only: no outcome depends on timing.
"""

import contextlib
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from .conftest import default_sigint
from .plugin_pkg import write_package, write_planner

ROOT = Path(__file__).resolve().parents[1]


def _run(args, timeout, **kw):
    """Run ``args`` (in a new session) to completion; fail if it takes over ``timeout`` s."""
    p = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        **kw,
    )
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)  # the process and any worker it left
        out, err = p.communicate()
        pytest.fail(f"hung for {timeout} s\nstdout:\n{out}\nstderr:\n{err}")
    return p.returncode, out, err


def _python(code, timeout):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return _run([sys.executable, "-c", textwrap.dedent(code)], timeout, cwd=ROOT, env=env)


# -- through the CLI ------------------------------------------------------------------------
DIED = r"a worker process died \({}\) while computing run \(row 0, seed [01]\) of planner 'p'"
CLI_CASES = {
    "os-exit": DIED.format("exit code 3"),
    "sigkill": DIED.format("killed by signal SIGKILL"),
    "raises": r"plugin planner '.*' .*at step 2: plan\(\) failed \(RuntimeError: plan boom\)",
}


@pytest.mark.parametrize("how", sorted(CLI_CASES))
def test_a_worker_that_dies_or_raises_ends_the_cli_run_with_exit_2(tmp_path, how):
    site = write_package(tmp_path / "site", "user_pkg_dies")
    pl = write_planner(tmp_path / "p.toml", "user_pkg_dies:Echo", misbehave=how)
    exp = tmp_path / "exp.toml"
    exp.write_text(f'planners = ["{pl}"]\nseeds = 2\nsteps = 5\n')
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "scc_opt", "run", str(exp), "--out", str(out), "--workers", "2"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    code, _, err = _run(cmd, timeout=180, cwd=tmp_path, env=env)
    assert code == 2, err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("scc-opt: error: ") and re.search(CLI_CASES[how], last), err
    if how != "raises":
        assert last.endswith("; no results written"), last
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp.toml", "p.toml", "site"]


# -- LocalExecutor.map_unordered, with runs that misbehave before any numerics -------------
WHERE = r"while computing run \(row 0, seed 1\) of planner 'misbehaving'; no results written"
CASES = {
    "os-exit": ("WorkerError", r"a worker process died \(exit code 3\) " + WHERE),
    "sigkill": ("WorkerError", r"a worker process died \(killed by signal SIGKILL\) " + WHERE),
    "sys-exit": ("WorkerError", r"a worker process exited \(SystemExit: 4\) " + WHERE),
    "raise": ("PlanningError", r"misbehaving\.toml: build boom"),
    "crash": ("RuntimeError", r"a bug"),
    "unreadable": (
        "WorkerError",
        r"a run's result could not be read from its worker process \(TypeError: .*'b'\);"
        " no results written",
    ),
    # the pool's own thread then waits for the rest of that result: the parent notices
    "half-result": ("WorkerError", r"a worker process died \(exit code 5\) " + WHERE),
}

# one case, then the processes still running: the pool must have stopped every worker
SCRIPT = """
    import multiprocessing, sys
    from scc_opt.runner.executors import LocalExecutor
    from scc_opt.runner.runspec import RunSpec
    from tests.pool_tasks import Misbehaving, specs

    def case(how):
        runs = specs(how)
        if how == "ignores-sigterm":  # the waiting worker must be killed (SIGKILL)
            runs = [RunSpec("b", 0, 0, 5, False, Misbehaving("wait-no-term"), None)]
            runs += specs("os-exit")[1:]
        try:
            list(LocalExecutor(2).map_unordered(runs))
        except Exception as exc:
            print(f"{how}|{type(exc).__name__}|{exc}|{multiprocessing.active_children()}")
        else:
            print(f"{how}|no error")
        sys.stdout.flush()
"""


def _outcomes(stdout):
    return [line.split("|") for line in stdout.splitlines() if "|" in line]


@pytest.mark.parametrize("how", [*CASES, "ignores-sigterm"])
def test_a_misbehaving_worker_ends_map_unordered_with_its_error(how):
    code, out, err = _python(SCRIPT + f"    case({how!r})\n", timeout=120)
    assert code == 0, err
    assert "Traceback" not in err, err
    ((name, kind, message, left),) = _outcomes(out)
    kind_expected, pattern = CASES["os-exit" if how == "ignores-sigterm" else how]
    assert (name, kind, left) == (how, kind_expected, "[]"), out
    assert re.fullmatch(pattern, message), message


def test_stress_misbehaving_workers_never_hang():
    # 30 repetitions of the three ways a worker fails, at 2 workers; each repetition under
    # its own alarm (a hang ends the process at once, naming the repetition)
    reps = 30
    code = (
        SCRIPT
        + f"""
    import signal, time
    def hung(signum, frame):
        print(f"HUNG in repetition {{rep}}", flush=True)
        import os
        os._exit(1)
    signal.signal(signal.SIGALRM, hung)
    t0 = time.perf_counter()
    for rep in range({reps}):
        signal.alarm(60)
        for how in ("os-exit", "sigkill", "raise"):
            case(how)
        signal.alarm(0)
    print(f"{{time.perf_counter() - t0:.1f}} s")
    """
    )
    rc, out, err = _python(code, timeout=900)
    assert rc == 0 and "HUNG" not in out, out + err
    assert "Traceback" not in err, err
    outcomes = _outcomes(out)
    assert len(outcomes) == 3 * reps, out
    for name, kind, message, left in outcomes:
        assert kind == CASES[name][0] and re.fullmatch(CASES[name][1], message), message
        assert left == "[]", (name, left)


def test_sigint_to_the_process_group_while_workers_start_prints_no_traceback():
    # SIGINT to the whole group every few ms while the pool starts and runs: the workers
    # ignore it from their very start; this process counts them (no KeyboardInterrupt)
    code = """
    import os, signal, threading, time
    from scc_opt.runner.executors import LocalExecutor
    from tests.pool_tasks import specs

    seen = []
    signal.signal(signal.SIGINT, lambda *a: seen.append(1))
    stop = threading.Event()

    def storm():
        while not stop.is_set():
            os.killpg(0, signal.SIGINT)
            time.sleep(0.002)

    threading.Thread(target=storm, daemon=True).start()
    for _ in range(3):
        try:
            list(LocalExecutor(2).map_unordered(specs("raise")))
        except Exception as exc:
            print(f"{type(exc).__name__}|{exc}", flush=True)
    stop.set()
    print(f"signals|{len(seen)}", flush=True)
    """
    rc, out, err = _python(code, timeout=120)
    assert rc == 0, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = [line.split("|") for line in out.splitlines()]
    assert lines[:3] == [["PlanningError", "misbehaving.toml: build boom"]] * 3, out
    assert lines[3][0] == "signals" and int(lines[3][1]) > 0, out


def test_ctrl_c_to_the_process_group_stops_a_cli_run_with_workers(tmp_path):
    # about a minute of work on 2 cores: a signal that a loaded machine delivers seconds late
    # still lands mid-run (the run stops at once when it arrives)
    exp = tmp_path / "exp.toml"
    exp.write_text('planners = ["aif-one-step"]\nseeds = 200\nsteps = 6000\n')
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "scc_opt", "run", str(exp), "--out", str(out), "--workers", "2"]
    p = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT,
        start_new_session=True, preexec_fn=default_sigint,
    )  # fmt: skip
    try:
        first = p.stderr.readline()  # the status line: the workers start now
        assert "200 seeds" in first, first
        os.killpg(p.pid, signal.SIGINT)  # as a terminal does: the CLI and its workers
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == "scc-opt: interrupted; no results written"
    assert not out.exists()


def _running(pid):
    """Whether process ``pid`` exists and is not a zombie (Linux /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_workers_exit_when_their_parent_is_killed():
    code = """
    import multiprocessing, threading, time
    from scc_opt.runner.executors import LocalExecutor
    from tests.pool_tasks import specs

    def report():  # the workers' pids, once both started
        while len(multiprocessing.active_children()) < 2:
            time.sleep(0.05)
        print(" ".join(str(c.pid) for c in multiprocessing.active_children()), flush=True)

    threading.Thread(target=report, daemon=True).start()
    list(LocalExecutor(2).map_unordered(specs("wait")))  # runs that never end
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE, text=True,
        cwd=ROOT, env=env, start_new_session=True,
    )  # fmt: skip
    try:
        pids = [int(w) for w in p.stdout.readline().split()]
        assert len(pids) == 2 and all(_running(pid) for pid in pids), pids
        p.kill()  # SIGKILL: the parent cannot stop its workers
        p.wait(timeout=60)
        deadline = time.monotonic() + 60  # a hang guard: they exit at once
        while any(_running(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_running(pid) for pid in pids), "orphaned workers still run"
    finally:
        with contextlib.suppress(ProcessLookupError):  # what is left of its group
            os.killpg(p.pid, signal.SIGKILL)


def test_a_ctrl_c_that_another_thread_receives_waits_for_the_end_of_the_hold():
    # the kernel hands a process-wide SIGINT to any thread that does not block it (a BLAS
    # thread, say); Python then raises KeyboardInterrupt in the main thread. Sent to such a
    # thread explicitly, during the hold: it is raised when the hold ends, not inside it
    from scc_opt.runner.executors import _sigint_held

    other = threading.Event()
    helper = threading.Thread(target=other.wait, daemon=True)
    helper.start()  # before the hold: SIGINT is not blocked there
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    inside = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with _sigint_held():
                signal.pthread_kill(helper.ident, signal.SIGINT)
                for _ in range(20):  # Python runs its handlers between bytecodes
                    time.sleep(0.01)
                inside.append("done")
        assert inside == ["done"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    finally:
        signal.signal(signal.SIGINT, before)
        other.set()
