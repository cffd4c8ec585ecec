"""A trial's script runs in a process group that ends with the trial
(benchmarks/backends/process_group.py): when the script returns, when the waiting code raises, and
when the process that started it (a Ray worker, here a plain subprocess) is killed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from benchmarks.backends import process_group
from benchmarks.core.paths import REPO_ROOT
from benchmarks.execute import Job, run_job

pytestmark = pytest.mark.skipif(os.name != "posix", reason="process groups are POSIX")

# A script that starts a child of its own (as a vector env's worker would), writes both pids and
# sleeps: only an ended group stops it.
SCRIPT = """
import json, subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"])
with open(sys.argv[1] + ".tmp", "w") as fh:
    json.dump({"script": __import__("os").getpid(), "child": child.pid}, fh)
__import__("os").replace(sys.argv[1] + ".tmp", sys.argv[1])
if sys.argv[2] == "exit":
    sys.exit(0)
time.sleep(300)
"""

# The "worker": runs one job through the Ray backend's launcher, as run_trainable does.
WORKER = """
import sys
from types import SimpleNamespace
sys.path.insert(0, {root!r})
from benchmarks.backends.process_group import run_in_group
from benchmarks.execute import Job, run_job
job = Job(SimpleNamespace(rel_dir="run"), {run_dir!r}, tuple(sys.argv[1:]))
run_job(job, {root!r}, run_in_group)
"""


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="utf-8") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return state not in ("Z", "X")


def wait_for(path: Path, timeout: float = 60.0) -> dict[str, int]:
    deadline = time.time() + timeout
    while not path.exists():
        assert time.time() < deadline, f"{path} never appeared"
        time.sleep(0.05)
    return json.loads(path.read_text())


def gone(pids: list[int], timeout: float) -> bool:
    deadline = time.time() + timeout
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    return not any(alive(p) for p in pids)


def kill_all(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_a_killed_worker_ends_its_script_and_the_scripts_children(tmp_path: Path) -> None:
    """The worker is SIGKILLed (no finally, no atexit runs): the watchdog sees its parent gone
    and ends the group, so nothing runs on into the scratch folder."""
    pids_file = tmp_path / "pids.json"
    run_dir = tmp_path / "run"
    worker = tmp_path / "worker.py"
    worker.write_text(WORKER.format(root=REPO_ROOT, run_dir=str(run_dir)))
    proc = subprocess.Popen(
        [sys.executable, str(worker), sys.executable, "-c", SCRIPT, str(pids_file), "sleep"]
    )
    pids: list[int] = []
    try:
        pids = list(wait_for(pids_file).values())
        assert all(alive(p) for p in pids)
        assert os.getpgid(pids[0]) != os.getpgid(proc.pid)  # a group of its own
        proc.kill()
        proc.wait()
        limit = process_group.POLL_S + process_group.GRACE_S + 5
        assert gone(pids, limit), "the script outlived its killed worker"
        assert (run_dir / "stdout.log").exists()  # the run went through run_job
    finally:
        kill_all(pids)
        proc.kill()


def test_the_group_ends_when_the_script_returns(tmp_path: Path) -> None:
    """A script that exits and leaves a child behind: the child does not outlive the run."""
    pids_file = tmp_path / "pids.json"
    job = Job(
        SimpleNamespace(rel_dir="run"),  # type: ignore[arg-type]
        str(tmp_path / "run"),
        (sys.executable, "-c", SCRIPT, str(pids_file), "exit"),
    )
    status = run_job(job, REPO_ROOT, process_group.run_in_group)
    pids = list(json.loads(pids_file.read_text()).values())
    try:
        assert status["status"] == "failed (0)"  # exit 0 but no DONE marker
        assert gone(pids, 5), "a child of the script outlived the run"
    finally:
        kill_all(pids)


def test_the_group_ends_when_the_waiting_code_raises(tmp_path: Path) -> None:
    """An exception in the thread that waits (a trial cancelled, an interrupt) ends the group at
    once, before any watchdog could notice."""
    pids_file = tmp_path / "pids.json"

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    pids: list[int] = []
    try:
        signal.setitimer(signal.ITIMER_REAL, 5.0)
        with pytest.raises(KeyboardInterrupt):
            process_group.run_in_group(
                [sys.executable, "-c", SCRIPT, str(pids_file), "sleep"], REPO_ROOT, None, None
            )
        pids = list(json.loads(pids_file.read_text()).values())
        assert gone(pids, 2), "the script outlived the exception"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        kill_all(pids)


def test_watchdog_usage_and_exit_status(tmp_path: Path) -> None:
    assert process_group.main(["x"]) == 2
    code = process_group.run_in_group(
        [sys.executable, "-c", "import sys; sys.exit(3)"], REPO_ROOT, None, None
    )
    assert code == 3
