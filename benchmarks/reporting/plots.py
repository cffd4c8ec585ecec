"""The report's figures: learning curves (mean over seeds with a 95% bootstrap band, n in the
legend), binned training-episode curves and belief heatmaps, written with matplotlib's Agg backend.
"""

from __future__ import annotations

import textwrap
import warnings
from typing import Any

import numpy as np

from benchmarks.run_folders import RunResult
from benchmarks.suites import Suite


def plot_mean_and_band(
    series: list[tuple[str, np.ndarray, np.ndarray]], ylabel: str, title: str, path: str
) -> bool:
    """One line per (label, x, curves (runs, points)): the mean over runs and a 95% bootstrap
    band of that mean. Points where no run has a value (NaN) are left out of both."""
    if not series:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, x, curves in series:
        rng = np.random.default_rng(0)
        boot = curves[rng.integers(0, len(curves), size=(1000, len(curves)))]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN points
            mean = np.nanmean(curves, axis=0)
            low, high = np.nanquantile(np.nanmean(boot, axis=1), [0.025, 0.975], axis=0)
        ax.plot(x, mean, label=f"{label} (n={len(curves)})")
        ax.fill_between(x, low, high, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel, fontsize=9)
    # Long env ids (cbd/MetaDrive-SROYCTRYS-v0) would run the title off the figure.
    ax.set_title(textwrap.fill(title, width=60), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_curves(results: list[RunResult], suite: Suite, env_id: str, path: str) -> bool:
    """Greedy eval returns over training, for every variant that has runs of ``env_id``."""
    series = []
    for variant in suite.variants:
        runs = [r for r in results if r.variant == variant.name and r.env_id == env_id]
        if not runs:
            continue
        n = min(len(r.eval_returns) for r in runs)
        curves = np.array([r.eval_returns[:n] for r in runs])
        series.append((variant.name, runs[0].eval_steps[:n], curves))
    return plot_mean_and_band(
        series, "eval return (greedy)", f"{env_id}: mean and 95% CI over seeds", path
    )


def binned_training_curve(run: RunResult, budget: int, n_bins: int) -> np.ndarray:
    """Mean training-episode return in each of ``n_bins`` equal step windows (NaN if empty)."""
    edges = np.linspace(0.0, float(budget), n_bins + 1)
    which = np.clip(np.searchsorted(edges, run.train_steps, side="left") - 1, 0, n_bins - 1)
    sums = np.bincount(which, weights=run.train_returns, minlength=n_bins)
    counts = np.bincount(which, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def plot_training_curves(
    results: list[RunResult], suite: Suite, env_id: str, budget: int, path: str, n_bins: int = 20
) -> bool:
    """Training-episode returns binned by step: the mean over seeds and a 95% bootstrap band."""
    centres = (np.arange(n_bins) + 0.5) * budget / n_bins
    series = []
    for variant in suite.variants:
        runs = [r for r in results if r.variant == variant.name and r.env_id == env_id]
        runs = [r for r in runs if len(r.train_returns)]
        if runs:
            curves = np.array([binned_training_curve(r, budget, n_bins) for r in runs])
            series.append((variant.name, centres, curves))
    return plot_mean_and_band(
        series,
        f"training-episode return (mean per 1/{n_bins} of the budget)",
        f"{env_id}: training episodes, mean and 95% CI over seeds",
        path,
    )


def plot_beliefs(summary: dict[str, Any], title: str, path: str) -> bool:
    """Per-category action preferences P_k(a) as a heatmap, from a store's summary
    (:func:`benchmarks.reporting.results_data.belief_summary`); a Gaussian store draws nothing.

    Example:
        >>> import os, tempfile
        >>> summary = {"kind": "frequency", "categories": [
        ...     {"category": 0, "count": 7, "probs": [0.75, 0.25]},
        ...     {"category": 2, "count": 3, "probs": [0.5, 0.5]}]}
        >>> plot_beliefs(summary, "P_k(a)", os.path.join(tempfile.mkdtemp(), "b.png"))
        True
        >>> plot_beliefs({"kind": "gaussian", "categories": []}, "P_k(a)", "unused.png")
        False
    """
    used = [c for c in summary.get("categories", []) if c["count"] > 0]
    if summary.get("kind") != "frequency" or not used:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    probs = np.array([r["probs"] for r in used])
    fig, ax = plt.subplots(figsize=(max(4.5, 1.5 + 0.8 * probs.shape[1]), 1.2 + 0.3 * len(used)))
    im = ax.imshow(probs, aspect="auto", cmap="viridis", vmin=0.0, vmax=1.0)
    ax.set_xticks(range(probs.shape[1]))
    ax.set_xlabel("action")
    ax.set_yticks(range(len(used)))
    ax.set_yticklabels([f"k={r['category']} (n={r['count']})" for r in used], fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label="P_k(a)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
