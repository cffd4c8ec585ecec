"""The report's statistics, rliable's definitions (benchmarks/PROTOCOL.md): the IQM, the
probability of improvement, their stratified-bootstrap CIs, and the wording rule that turns a
P(improvement) and its CI into "better", "worse" or "no difference shown at this budget".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

# Fewer runs than this: no interval is printed as if it were a 95% CI (PROTOCOL.md).
MIN_RUNS_FOR_CI = 5
DEFAULT_REPS = 10_000
DEFAULT_BOOTSTRAP_SEED = 0


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean over all entries of a (runs, tasks) array (rliable's definition)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) averaged over tasks (rliable); x and y are (runs, tasks)."""
    from rliable import metrics

    return float(metrics.probability_of_improvement(x, y))


def stratified_bootstrap_ci(
    statistic: Callable[..., float],
    *score_arrays: np.ndarray,
    reps: int = DEFAULT_REPS,
    confidence: float = 0.95,
    seed: int = DEFAULT_BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """Percentile CI of ``statistic(*arrays)`` from rliable's stratified bootstrap.

    Each array is (runs, tasks), runs resampled within each task: one array goes through
    ``StratifiedBootstrap``, several (a pair) through ``StratifiedIndependentBootstrap``, both
    by ``rliable.library.get_interval_estimates``. rliable draws its resamples from numpy's
    global generator (its ``random_state`` argument does not reach them), so the global
    generator is seeded with ``seed`` for the call and restored afterwards.

    Example:
        >>> x = np.array([[1.0], [2.0], [3.0], [4.0], [5.0]])
        >>> low, high = stratified_bootstrap_ci(iqm, x, reps=1000)
        >>> bool(1.0 <= low <= 3.0 <= high <= 5.0)
        True
    """
    from rliable import library

    def func(*arrays: np.ndarray) -> np.ndarray:
        return np.array([statistic(*arrays)])

    scores = score_arrays[0] if len(score_arrays) == 1 else tuple(score_arrays)
    state = np.random.get_state()  # noqa: NPY002 (rliable draws from the global generator)
    np.random.seed(seed)  # noqa: NPY002
    try:
        _, intervals = library.get_interval_estimates(
            {"x": scores}, func, method="percentile", reps=reps, confidence_interval_size=confidence
        )
    finally:
        np.random.set_state(state)  # noqa: NPY002
    low, high = np.asarray(intervals["x"], dtype=np.float64).reshape(2)
    return float(low), float(high)


def bootstrap_ci(
    statistic: Callable[..., np.ndarray],
    *samples: Sequence[float],
    paired: bool = False,
    reps: int = DEFAULT_REPS,
    confidence: float = 0.95,
    seed: int = DEFAULT_BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """Percentile CI of ``statistic(*samples, axis=-1)`` from scipy's ``bootstrap``.

    ``paired=True`` resamples the i-th values of all samples together: for measurements taken
    side by side, such as two programs timed in the same round, so that what a round shares
    cancels in their ratio.

    Example:
        >>> ratio = lambda a, b, axis: np.median(a, axis=axis) / np.median(b, axis=axis)
        >>> low, high = bootstrap_ci(ratio, [9, 10, 11, 12, 13], [10, 10, 10, 12, 13], paired=True)
        >>> bool(0.8 < low <= 1.0 <= high < 1.2)
        True
    """
    from scipy.stats import bootstrap

    arrays = tuple(np.asarray(s, dtype=np.float64) for s in samples)
    if not arrays or any(a.ndim != 1 for a in arrays):
        raise ValueError(f"bootstrap_ci needs 1-D samples, got shapes {[a.shape for a in arrays]}")
    if paired and len({a.shape for a in arrays}) != 1:
        raise ValueError(f"paired samples need equal lengths, got {[len(a) for a in arrays]}")
    result = bootstrap(
        arrays,
        statistic,
        paired=paired,
        vectorized=True,
        n_resamples=reps,
        confidence_level=confidence,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def poi_words(p: float, ci: tuple[float, float], n: tuple[int, int]) -> str:
    """The wording rule (PROTOCOL.md): "better"/"worse" only where the P(improvement) CI
    excludes 0.5, and only with at least ``MIN_RUNS_FOR_CI`` runs on each side.

    Example:
        >>> poi_words(0.9, (0.6, 1.0), (10, 10))
        'better (P(improvement) 0.90 [0.60, 1.00], n=10 vs 10)'
        >>> poi_words(0.6, (0.3, 0.9), (10, 10))
        'no difference shown at this budget (P(improvement) 0.60 [0.30, 0.90], n=10 vs 10)'
    """
    if min(n) < MIN_RUNS_FOR_CI:
        return f"no difference shown at this budget (n={n[0]} vs {n[1]}, too few runs for a CI)"
    lo, hi = ci
    figure = f"P(improvement) {p:.2f} [{lo:.2f}, {hi:.2f}], n={n[0]} vs {n[1]}"
    if lo > 0.5:
        return f"better ({figure})"
    if hi < 0.5:
        return f"worse ({figure})"
    return f"no difference shown at this budget ({figure})"
