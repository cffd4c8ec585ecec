"""What a run ran on: the commit (and whether the tree was dirty), the machine and the versions.

:func:`provenance` is what the suite runner writes into every run folder as ``provenance.json``,
so that a reader can check each reported number against the code and the machine that made it.

Example:
    >>> record = provenance(["python", "cleanrl_cbd/cbd_dqn.py", "--seed", "1"])
    >>> sorted(record)[:4]
    ['code', 'command', 'cpu_count', 'cpu_model']
    >>> record["command"]
    'python cleanrl_cbd/cbd_dqn.py --seed 1'
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from typing import Any

from benchmarks.core.paths import REPO_ROOT

# Written by the runs themselves: a tree that differs only there is not dirty code.
RUN_DATA = (
    ":(exclude)benchmarks/tuned",
    ":(exclude)benchmarks/results",
    ":(exclude)benchmarks/runs",
)
VERSIONED = ("gymnasium", "numpy", "torch", "stable-baselines3", "scikit-learn")


def code_version(root: str = REPO_ROOT) -> str:
    """The commit ``root`` is at, ``+dirty`` when tracked files other than the run data differ
    from it, ``unknown`` outside a git checkout."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        status = ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *RUN_DATA]
        dirty = subprocess.run(
            status, cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def usable_cores() -> int:
    """The cores this process may run on (its affinity), else the cores online."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def versions(packages: Sequence[str] = VERSIONED) -> dict[str, str]:
    """Each package's installed version, or ``not installed``."""
    found = {}
    for package in packages:
        try:
            found[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found


def machine() -> dict[str, Any]:
    """Cores, CPU model, Python, the platform and the library versions."""
    return {
        "cpu_model": cpu_model(),
        "nproc": usable_cores(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        **versions(),
    }


def machine_description(record: dict[str, Any] | None = None) -> str:
    """A machine in one line, as reports and the overhead benchmarks name it: cores, CPU model,
    Python and torch (whose version says whether it is a CPU-only build).

    Example:
        >>> machine_description({"nproc": 2, "cpu_model": "AMD EPYC 7B13", "python": "3.12.3",
        ...                      "torch": "2.5.1+cpu"})
        '2 CPU cores (AMD EPYC 7B13), Python 3.12.3, torch 2.5.1+cpu'
    """
    m = machine() if record is None else record
    return (
        f"{m.get('nproc', '?')} CPU cores ({m.get('cpu_model', 'unknown CPU')}), "
        f"Python {m.get('python', '?')}, torch {m.get('torch', '?')}"
    )


def relative_command(command: Sequence[str], root: str = REPO_ROOT) -> str:
    """``command`` as a user would type it in ``root``: this interpreter as ``python`` and paths
    under ``root`` relative to it.

    Example:
        >>> relative_command([sys.executable, os.path.join(REPO_ROOT, "a.py"), "--x", "1"])
        'python a.py --x 1'
    """
    root = os.path.abspath(root)

    def relative(path: str) -> str:
        inside = path == root or path.startswith(root + os.sep)
        return os.path.relpath(path, root) if os.path.isabs(path) and inside else path

    words = []
    for word in command:
        if word == sys.executable:
            words.append("python")
        elif word.startswith("--") and "=" in word:
            flag, value = word.split("=", 1)
            words.append(f"{flag}={relative(value)}")
        else:
            words.append(relative(word))
    return shlex.join(words)


def provenance(command: Sequence[str], root: str = REPO_ROOT) -> dict[str, Any]:
    """Everything a reader needs to check a run: code, machine, versions, command, time."""
    return {
        "code": code_version(root),
        "command": relative_command(command, root),
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        **machine(),
    }
