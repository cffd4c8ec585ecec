"""Where a suite's runs and a study's trials run: a backend, chosen by name (``--backend``).

A backend is a module with four functions, so that the CLIs never name one:

* ``add_arguments(parser)``: its own command-line options (none may import an optional engine);
* ``options_from(args)``: those options, read from the parsed command line;
* ``run_suite(jobs, runs_dir, options)``: run :class:`benchmarks.execute.Job` s, each run folder
  ending up at ``<runs_dir>/<job.run.rel_dir>``; returns a status per run (``run``, ``status``,
  ``seconds``);
* ``tune_study(settings, trials, storage, runs_dir, options)``: run the
  :class:`benchmarks.tuning.StudySettings` study until ``trials`` trials count; returns the study.

Example:
    >>> sorted(BACKENDS)
    ['local', 'ray']
    >>> get_backend("local").__name__
    'benchmarks.backends.local'
"""

from __future__ import annotations

import argparse
import importlib
from types import ModuleType

BACKENDS: dict[str, str] = {
    "local": "benchmarks.backends.local",
    "ray": "benchmarks.backends.ray",
}
"""Each backend's name and its module (imported when asked for: a backend's engine, such as Ray,
is imported only when one of its functions runs)."""


def get_backend(name: str) -> ModuleType:
    """The backend module called ``name``.

    Example:
        >>> get_backend("slurm")
        Traceback (most recent call last):
        ...
        ValueError: unknown backend 'slurm'; choose one of ['local', 'ray']
    """
    try:
        module = BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown backend {name!r}; choose one of {sorted(BACKENDS)}") from None
    return importlib.import_module(module)


def add_arguments(parser: argparse.ArgumentParser, help: str = "where the runs run") -> None:
    """``--backend`` and every backend's own options."""
    parser.add_argument("--backend", choices=tuple(BACKENDS), default="local", help=help)
    for name in BACKENDS:
        get_backend(name).add_arguments(parser)
