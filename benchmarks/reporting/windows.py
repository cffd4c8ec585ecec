"""The replication's window scores (benchmarks/PROTOCOL.md, "Replication at the paper's
settings"): per run, the *early AUC* and the *late AUC* of the greedy-evaluation curve, and
whether the run reaches its env's Gymnasium ``reward_threshold`` early.

- Early AUC: the AUC's trapezoid restricted to [0, f·budget], divided by f·budget; late AUC: the
  same over [f·budget, budget]. The curve is the AUC's (held flat from step 0 to the first
  evaluation; a window boundary between two evaluations takes the interpolated value):
  :meth:`benchmarks.run_folders.RunResult.window_auc`. f is the suite's ``early_fraction``
  (0.2 for the paper suites: the claims' "first 20% of training iterations").
- Threshold count: how many runs of a variant score at least the env's ``reward_threshold``
  (read from the env's registration: CartPole-v1 475, Acrobot-v1 −100) at some evaluation at or
  before f·budget.

Example:
    >>> reward_threshold("CartPole-v1"), reward_threshold("Acrobot-v1")
    (475.0, -100.0)
    >>> import numpy as np
    >>> r = RunResult("CartPole-v1", "CBDQ", 0, "", np.array([100, 200, 500]),
    ...               np.array([100.0, 480.0, 500.0]), 1.0, True)
    >>> window_scores(r, 1_000, 0.2)
    {'early_auc': 195.0, 'late_auc': 496.25, 'reached': True}
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from benchmarks.core.stats import iqm_text
from benchmarks.run_folders import RunResult
from benchmarks.suites import Suite

WINDOW_SCORES = ("early_auc", "late_auc")


def reward_threshold(env_id: str) -> float | None:
    """The env's registered ``reward_threshold`` (Gymnasium's spec); None where it has none."""
    import gymnasium as gym

    try:
        threshold = gym.spec(env_id).reward_threshold
    except gym.error.Error:
        return None
    return None if threshold is None else float(threshold)


def window_scores(run: RunResult, budget: int, fraction: float) -> dict[str, Any]:
    """A run's early and late AUC, and whether it reaches its env's threshold by
    ``fraction · budget`` (None where the env has no threshold)."""
    threshold = reward_threshold(run.env_id)
    return {
        "early_auc": run.early_eval_auc(budget, fraction),
        "late_auc": run.late_eval_auc(budget, fraction),
        "reached": None if threshold is None else run.reaches(threshold, fraction * budget),
    }


def run_score(run: RunResult, score: str, budget: int, fraction: float) -> float:
    """One of a run's scores by name: ``final``, ``auc``, ``early_auc`` or ``late_auc``."""
    if score == "final":
        return run.final
    if score == "auc":
        return run.auc()
    if score == "early_auc":
        return run.early_eval_auc(budget, fraction)
    if score == "late_auc":
        return run.late_eval_auc(budget, fraction)
    raise ValueError(f"unknown score {score!r}")


def threshold_count(
    results: list[RunResult], env_id: str, variant: str, budget: int, fraction: float
) -> tuple[int, int] | None:
    """(runs that reach the threshold by ``fraction · budget``, runs); None without a threshold.

    Example:
        >>> threshold_count([], "CartPole-v1", "CBDQ", 100, 0.2)
        (0, 0)
    """
    threshold = reward_threshold(env_id)
    if threshold is None:
        return None
    rows = [r for r in results if r.env_id == env_id and r.variant == variant]
    return sum(r.reaches(threshold, fraction * budget) for r in rows), len(rows)


def windows_markdown(
    suite: Suite, results: list[RunResult], envs: list[str], reps: int
) -> list[str]:
    """The report's section: early and late AUC (IQM [95% CI]) and the threshold counts."""
    fraction = suite.early_fraction
    budgets = {e.env_id: e.total_timesteps for e in suite.envs}
    lines = [
        f"## Early and late AUC, and the threshold count (first {fraction:.0%} of the budget)",
        "",
        f"*Early AUC*: the AUC's trapezoid over [0, {fraction:g}·budget] divided by that "
        f"window's length; *late AUC*: the same over [{fraction:g}·budget, budget]. The curve "
        "is held flat from step 0 to the first evaluation, as for the AUC, and a window "
        "boundary between two evaluations takes the value interpolated there. *Reached*: runs "
        "that score at least the env's Gymnasium `reward_threshold` at some evaluation at or "
        f"before {fraction:g}·budget.",
        "",
    ]
    for score, title in (("early_auc", "Early AUC"), ("late_auc", "Late AUC")):
        lines += [f"### {title} (IQM [95% CI])", "", "| Variant | " + " | ".join(envs) + " |"]
        lines.append("|---" * (len(envs) + 1) + "|")
        for variant in suite.variants:
            cells = []
            for env in envs:
                rows = [r for r in results if r.env_id == env and r.variant == variant.name]
                values = np.array(
                    [run_score(r, score, budgets[env], fraction) for r in rows], dtype=np.float64
                )
                cells.append(iqm_text(values, reps, n_label="n="))
            lines.append(f"| {variant.name} | " + " | ".join(cells) + " |")
        lines.append("")
    thresholds = {env: reward_threshold(env) for env in envs}
    with_threshold = [env for env in envs if thresholds[env] is not None]
    if with_threshold:
        header = [f"{env} (≥ {thresholds[env]:g})" for env in with_threshold]
        lines += [
            f"### Runs that reach the reward threshold by {fraction:g}·budget",
            "",
            "| Variant | " + " | ".join(header) + " |",
        ]
        lines.append("|---" * (len(with_threshold) + 1) + "|")
        for variant in suite.variants:
            cells = []
            for env in with_threshold:
                count = threshold_count(results, env, variant.name, budgets[env], fraction)
                cells.append("–" if count is None or not count[1] else f"{count[0]} of {count[1]}")
            lines.append(f"| {variant.name} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def window_columns(run: RunResult, budget: int, fraction: float) -> list[str]:
    """runs.csv's extra cells for a suite with ``early_fraction``."""
    scores = window_scores(run, budget, fraction)
    reached = "" if scores["reached"] is None else str(int(scores["reached"]))
    return [
        "nan" if math.isnan(scores["early_auc"]) else f"{scores['early_auc']:.3f}",
        "nan" if math.isnan(scores["late_auc"]) else f"{scores['late_auc']:.3f}",
        reached,
    ]


WINDOW_COLUMNS = ["early_auc_eval_return", "late_auc_eval_return", "reached_threshold_early"]
