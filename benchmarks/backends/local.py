"""The local backend: this machine's cores, one subprocess per run (``--jobs`` at a time).

Example:
    >>> import argparse
    >>> options_from(argparse.Namespace(jobs=2))
    LocalOptions(jobs=2)
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

from benchmarks.execute import Job, run_local
from benchmarks.tuning import StudySettings, tune


@dataclass(frozen=True)
class LocalOptions:
    """``jobs``: runs at once (``benchmarks.run``), or seeds of a trial at once
    (``benchmarks.tune``), as each CLI's ``--jobs`` says."""

    jobs: int = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Nothing to add: each CLI's own ``--jobs`` is all the local backend reads."""


def options_from(args: argparse.Namespace) -> LocalOptions:
    return LocalOptions(jobs=args.jobs)


def run_suite(jobs: list[Job], runs_dir: str, options: LocalOptions) -> list[dict[str, Any]]:
    """Run the jobs in place (each job's run folder already lies under ``runs_dir``)."""
    return run_local(jobs, options.jobs)


def tune_study(
    settings: StudySettings, trials: int, storage: str, runs_dir: str, options: LocalOptions
) -> Any:
    return tune(settings, trials, storage, runs_dir, options.jobs)
