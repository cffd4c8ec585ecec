"""A run folder as data: :class:`RunResult` (the curves, SPS and timings of one run) and the
readers that fill it from ``<run dir>/metrics.jsonl`` and the files beside it.

The run-folder contract (file names, metric keys, the ``DONE`` schema, the readers of
``metrics.jsonl`` and ``DONE``) is :mod:`cleanrl_cbd.utils.runlog`, which the scripts write
with; the runner adds ``command.json``, ``stdout.log`` and ``provenance.json``
(:mod:`benchmarks.execute`). Tuning, the backends and the reports read runs through here.

Example:
    >>> import tempfile
    >>> run_dir = tempfile.mkdtemp()
    >>> with open(os.path.join(run_dir, METRICS_FILE), "w") as fh:
    ...     _ = fh.write('{"step": 50, "eval/episodic_return": 8.0}\\n')
    ...     _ = fh.write('{"step": 100, "eval/episodic_return": 10.0, "final": true}\\n')
    >>> run = load_run(run_dir, "CartPole-v1", "DQN", 0)
    >>> run.final, run.done
    (10.0, True)
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cleanrl_cbd.utils.runlog import (
    EVAL_KEY,
    FINAL_KEY,
    METRICS_FILE,
    PERF_PREFIX,
    SPS_KEY,
    STEP_KEY,
    TRAIN_KEY,
    is_done,
    read_metrics,
)

COMMAND_FILE = "command.json"
"""The runner's record of a run's command line and working directory."""
LOG_FILE = "stdout.log"
"""The script's stdout and stderr, as the runner captured them."""
CHECKPOINT_MANIFEST = "checkpoint.json"
"""A script checkpoint's manifest (``cleanrl_cbd.utils.checkpoint``), one per run folder."""
# The early window is the first STAGE_FRACTION of the budget, the late one the last.
STAGE_FRACTION = 1.0 / 3.0


@dataclass
class RunResult:
    """What the report needs from one run: its curves, SPS and timings, and (in ``record``) the
    manifest entry that describes it (config, command, provenance, file hashes, beliefs).

    Example:
        >>> r = RunResult("E", "V", 0, "", np.array([10, 20]), np.array([2.0, 4.0]), 1.0, True)
        >>> r.final, r.auc()
        (4.0, 2.5)
    """

    env_id: str
    variant: str
    seed: int
    run_dir: str
    eval_steps: np.ndarray
    eval_returns: np.ndarray
    sps: float
    done: bool
    command: list[str] = field(default_factory=list)
    train_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    train_returns: np.ndarray = field(default_factory=lambda: np.zeros(0))
    perf: dict[str, float] = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str, int]:
        """(env, variant, seed): one cell of a suite."""
        return (self.env_id, self.variant, self.seed)

    @property
    def final(self) -> float:
        return float(self.eval_returns[-1]) if len(self.eval_returns) else math.nan

    def auc(self) -> float:
        """Mean eval return over training: the trapezoidal area under the eval curve divided by
        the last evaluation's step (the budget: the scripts evaluate at the end).

        The curve starts at the first evaluation; it is held flat back to step 0.
        """
        if not len(self.eval_returns):
            return math.nan
        steps = np.concatenate([[0.0], self.eval_steps.astype(float)])
        returns = np.concatenate([[self.eval_returns[0]], self.eval_returns])
        area = np.sum(np.diff(steps) * (returns[1:] + returns[:-1]) / 2.0)
        return float(area / max(steps[-1], 1.0))

    def window_auc(self, start: float, end: float) -> float:
        """The AUC's trapezoid restricted to [start, end] (env steps), divided by its length.

        The curve is the AUC's: linear between evaluations, held flat from step 0 to the first
        evaluation (and after the last). A window boundary between two evaluations takes the
        value interpolated there. NaN without evaluations or for an empty window.

        Example (evaluations at 10k and 20k; the window [0, 15k] holds the flat part up to 10k
        and half of the ramp to 20k):
            >>> r = RunResult("E", "V", 0, "", np.array([10_000, 20_000]), np.array([0.0, 10.0]),
            ...               1.0, True)
            >>> r.window_auc(0, 15_000), r.window_auc(15_000, 20_000)
            (0.8333333333333334, 7.5)
        """
        if not len(self.eval_returns) or not end > start:
            return math.nan
        steps = np.concatenate([[0.0], self.eval_steps.astype(float)])
        returns = np.concatenate([[self.eval_returns[0]], self.eval_returns])
        inside = steps[(steps > start) & (steps < end)]
        grid = np.concatenate([[float(start)], inside, [float(end)]])
        values = np.interp(grid, steps, returns)
        area = np.sum(np.diff(grid) * (values[1:] + values[:-1]) / 2.0)
        return float(area / (end - start))

    def early_eval_auc(self, budget: int, fraction: float) -> float:
        """:meth:`window_auc` over the first ``fraction`` of the budget, [0, fraction·budget]."""
        return self.window_auc(0.0, fraction * budget)

    def late_eval_auc(self, budget: int, fraction: float) -> float:
        """:meth:`window_auc` over the rest of the budget, [fraction·budget, budget]."""
        return self.window_auc(fraction * budget, float(budget))

    def reaches(self, threshold: float, by_step: float) -> bool:
        """Whether some evaluation at or before ``by_step`` scores at least ``threshold``.

        Example:
            >>> r = RunResult("E", "V", 0, "", np.array([100, 200]), np.array([480.0, 500.0]),
            ...               1.0, True)
            >>> r.reaches(475.0, 100), r.reaches(490.0, 199), r.reaches(490.0, 200)
            (True, False, True)
        """
        early = self.eval_returns[self.eval_steps <= by_step]
        return bool(len(early) and np.max(early) >= threshold)

    def early_returns(self, budget: int) -> np.ndarray:
        """Returns of the training episodes that end at or before ``STAGE_FRACTION * budget``."""
        return self.train_returns[self.train_steps <= STAGE_FRACTION * budget]

    def late_returns(self, budget: int) -> np.ndarray:
        """Returns of the training episodes that end after ``(1 - STAGE_FRACTION) * budget``."""
        return self.train_returns[self.train_steps > (1.0 - STAGE_FRACTION) * budget]

    def early_auc(self, budget: int) -> float:
        """Mean training-episode return in the early window; NaN without episodes there."""
        return mean_or_nan(self.early_returns(budget))

    def late_mean(self, budget: int) -> float:
        """Mean training-episode return in the late window; NaN without episodes there."""
        return mean_or_nan(self.late_returns(budget))

    def late_std(self, budget: int) -> float:
        """Std (ddof=1) of the training-episode returns in the late window."""
        return sample_std(self.late_returns(budget))


def mean_or_nan(values: np.ndarray) -> float:
    """The mean, or NaN for no values (rather than numpy's warning)."""
    return float(np.mean(values)) if len(values) else math.nan


def sample_std(values: np.ndarray) -> float:
    """Std with ddof=1; NaN for fewer than two values, which say nothing about spread."""
    return float(np.std(values, ddof=1)) if len(values) >= 2 else math.nan


def read_perf(records: list[dict[str, Any]]) -> dict[str, float]:
    """Seconds per section from the last record with ``perf/<section>_s`` keys."""
    for record in reversed(records):
        perf = {
            key[len(PERF_PREFIX) :].removesuffix("_s"): float(value)
            for key, value in record.items()
            if key.startswith(PERF_PREFIX)
        }
        if perf:
            return perf
    return {}


def read_json(path: str) -> Any:
    """A JSON file's content; None when it is missing."""
    if not os.path.exists(path):
        return None
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def load_run(run_dir: str, env_id: str, variant: str, seed: int) -> RunResult | None:
    """The curves, SPS and timings of one run folder; None without a ``metrics.jsonl``."""
    path = os.path.join(run_dir, METRICS_FILE)
    if not os.path.exists(path):
        return None
    records = read_metrics(path)
    evals = [(r[STEP_KEY], r[EVAL_KEY]) for r in records if EVAL_KEY in r]
    episodes = [(r[STEP_KEY], r[TRAIN_KEY]) for r in records if TRAIN_KEY in r and STEP_KEY in r]
    sps = [r[SPS_KEY] for r in records if SPS_KEY in r]
    command_file = read_json(os.path.join(run_dir, COMMAND_FILE)) or {}
    return RunResult(
        env_id=env_id,
        variant=variant,
        seed=seed,
        run_dir=run_dir,
        eval_steps=np.array([s for s, _ in evals], dtype=np.int64),
        eval_returns=np.array([v for _, v in evals], dtype=np.float64),
        sps=float(sps[-1]) if sps else math.nan,
        done=is_done(run_dir) or any(r.get(FINAL_KEY) for r in records),
        command=list(command_file.get("command", [])),
        train_steps=np.array([s for s, _ in episodes], dtype=np.int64),
        train_returns=np.array([v for _, v in episodes], dtype=np.float64),
        perf=read_perf(records),
    )
