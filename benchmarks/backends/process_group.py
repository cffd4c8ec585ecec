"""A trial's script in a process group of its own, ended with the trial, however the trial ends.

A Ray worker that is killed (``SIGKILL`` when Tune gives up on a trial, the node's memory monitor,
a lost node) runs no ``finally`` and no ``atexit``; a script it started would run on into a
scratch folder that is never uploaded. So the script does not start as the worker's child but
under a small watchdog (``python -m benchmarks.backends.process_group PARENT_PID COMMAND...``):

* the watchdog leads a new session and process group (``start_new_session=True``), and the
  script, with anything it starts (vector-env workers, simulators), runs in that group;
* it waits for the script, checking every :data:`POLL_S` seconds that its parent is still
  ``PARENT_PID``: once the parent is gone (the process is re-parented), it ends the group;
* on the parent's side, :func:`run_in_group` ends the group when the script returns (leftover
  processes of a script that crashed), on an exception or cancellation of the waiting thread,
  and at interpreter exit (:func:`end_all`, registered with ``atexit`` on the first call).

Ending a group is ``SIGTERM``, a grace period of :data:`GRACE_S` seconds, then ``SIGKILL``.
POSIX only (process groups).

Example:
    >>> import subprocess, sys
    >>> run_in_group([sys.executable, "-c", "print('hi')"], ".", subprocess.PIPE, None)
    0
"""

from __future__ import annotations

import atexit
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import IO, Any

from benchmarks.core.paths import REPO_ROOT

POLL_S = 0.5
"""How often the watchdog checks its parent."""
GRACE_S = 10.0
"""How long a group has between ``SIGTERM`` and ``SIGKILL``."""

_live: set[int] = set()
_lock = threading.Lock()
_at_exit: list[bool] = []  # whether end_all is registered


def group_alive(pgid: int) -> bool:
    """Whether any process of the group ``pgid`` still exists (zombies of our own children
    aside: they are reaped by whoever waits on them)."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a process of the group belongs to someone else: it exists
        return True
    return True


def end_group(pgid: int, grace_s: float = GRACE_S, reap: Callable[[], Any] | None = None) -> None:
    """``SIGTERM`` every process of the group, then ``SIGKILL`` what is left after ``grace_s``.
    ``reap`` (a ``Popen.poll``) collects our own child of the group, which else stays a zombie
    and keeps the group alive."""
    try:
        os.killpg(pgid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        if reap is not None:
            reap()
        if not group_alive(pgid):
            return
        time.sleep(0.05)
    try:
        os.killpg(pgid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def end_all() -> None:
    """End every group :func:`run_in_group` started that is still running."""
    with _lock:
        groups = list(_live)
    for pgid in groups:
        end_group(pgid, grace_s=2.0)


def run_in_group(
    command: Sequence[str],
    cwd: str,
    stdout: IO[Any] | int | None,
    env: Mapping[str, str] | None,
) -> int:
    """Run ``command`` under the watchdog in a process group of its own; return its exit status.
    The group is ended when this returns or raises, and when this process dies."""
    watchdog = [sys.executable, "-m", "benchmarks.backends.process_group", str(os.getpid())]
    environ = dict(os.environ if env is None else env)
    # The watchdog runs this module: it must find the checkout that runs the trial.
    paths = [p for p in environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != REPO_ROOT]
    environ["PYTHONPATH"] = os.pathsep.join([REPO_ROOT, *paths])
    with _lock:
        if not _at_exit:
            atexit.register(end_all)
            _at_exit.append(True)
    proc = subprocess.Popen(
        [*watchdog, *command],
        cwd=cwd,
        stdout=stdout,
        stderr=subprocess.STDOUT,
        env=environ,
        start_new_session=True,
    )
    with _lock:
        _live.add(proc.pid)  # the watchdog leads the group: its pid is the group's id
    try:
        return proc.wait()
    finally:
        end_group(proc.pid, reap=proc.poll)
        proc.wait()
        with _lock:
            _live.discard(proc.pid)


def watch(parent: int, command: Sequence[str], poll_s: float = POLL_S) -> int:
    """The watchdog: run ``command`` in this process's group until it exits, or until this
    process's parent is no longer ``parent``; then end the group."""
    script = subprocess.Popen(list(command))
    while True:
        try:
            return script.wait(timeout=poll_s)
        except subprocess.TimeoutExpired:
            if os.getppid() != parent:
                break
    # The trial's process is gone. The watchdog outlives the SIGTERM it sends its own group.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    os.killpg(0, signal.SIGTERM)
    try:
        script.wait(timeout=GRACE_S)
    except subprocess.TimeoutExpired:
        pass
    os.killpg(0, signal.SIGKILL)
    return 1  # not reached: SIGKILL ends the watchdog too


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 2 or not args[0].isdigit():
        print("usage: python -m benchmarks.backends.process_group PARENT_PID COMMAND...")
        return 2
    return watch(int(args[0]), args[1:])


if __name__ == "__main__":
    sys.exit(main())
