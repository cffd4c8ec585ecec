"""The report's statistics, rliable's definitions (benchmarks/PROTOCOL.md): the IQM, the
probability of improvement, their stratified-bootstrap CIs, and the wording rule that turns a
P(improvement) and its CI into "better", "worse" or "no difference shown at this budget"; beside
them, exact Mann–Whitney U tests of the per-seed scores and Holm's step-down adjustment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

# Fewer runs than this: no interval is printed as if it were a 95% CI (PROTOCOL.md).
MIN_RUNS_FOR_CI = 5
DEFAULT_REPS = 10_000
DEFAULT_BOOTSTRAP_SEED = 0
# The level of the Holm-adjusted tests: two-sided, as the 95% CIs beside them.
HOLM_ALPHA = 0.05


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


def mann_whitney_p(x: Sequence[float], y: Sequence[float]) -> float:
    """The exact two-sided Mann–Whitney U test's p-value for two samples of per-seed scores;
    NaN when a sample has no finite value (non-finite values are left out).

    Without ties this is ``scipy.stats.mannwhitneyu(x, y, method="exact")``. That method's
    distribution assumes no ties, so with tied scores (CartPole's 500s) the p-value comes from
    the exact permutation distribution of U instead: every split of the pooled scores into the
    two sample sizes (``scipy.stats.permutation_test`` on the midranks, whose sum in ``x`` is U
    plus a constant), which counts a tie one half as U does.

    Example:
        >>> mann_whitney_p([1, 2, 3, 4, 5], [6, 7, 8, 9, 10])  # U = 0: 2 of 252 splits as far
        0.007936507936507936
    """
    from scipy.stats import mannwhitneyu, permutation_test, rankdata

    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    a = a[np.isfinite(a)]
    b = b[np.isfinite(b)]
    if not len(a) or not len(b):
        return float("nan")
    pooled = np.concatenate([a, b])
    if len(np.unique(pooled)) == len(pooled):
        return float(mannwhitneyu(a, b, alternative="two-sided", method="exact").pvalue)
    ranks = rankdata(pooled)
    if min(len(a), len(b)) == 1:
        # scipy's permutation test wants two values a side. With one, the n + 1 splits put
        # that value at each pooled midrank once: the same two-sided p, enumerated.
        observed = ranks[0] if len(a) == 1 else ranks[-1]
        below = np.mean(ranks <= observed)
        above = np.mean(ranks >= observed)
        return float(min(1.0, 2.0 * min(below, above)))
    result = permutation_test(
        (ranks[: len(a)], ranks[len(a) :]),
        lambda u, v, axis: np.sum(u, axis=axis),
        permutation_type="independent",
        vectorized=True,
        n_resamples=np.inf,
        alternative="two-sided",
        batch=50_000,
    )
    return float(result.pvalue)


def holm_adjust(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given.

    With the m p-values sorted, p_(1) <= ... <= p_(m), the i-th becomes
    max over j <= i of min(1, (m - j + 1) p_(j)); rejecting every hypothesis whose adjusted
    p-value is at most α is Holm's procedure at level α (family-wise error at most α).

    Example:
        >>> holm_adjust([0.01, 0.04, 0.03, 0.005])
        [0.03, 0.06, 0.06, 0.02]
    """
    p = np.asarray(pvalues, dtype=np.float64)
    if np.any(~np.isfinite(p)):
        raise ValueError(f"Holm's adjustment needs finite p-values, got {p.tolist()}")
    m = len(p)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(np.argsort(p, kind="stable")):
        running = max(running, min(1.0, (m - rank) * float(p[i])))
        adjusted[i] = running
    return adjusted.tolist()


def iqm_text(values: np.ndarray, reps: int, n_label: str = "n = ", empty: str = "–") -> str:
    """A table cell of the finite ``values``: ``IQM [95% CI] (n)``, or with fewer than
    ``MIN_RUNS_FOR_CI`` runs the IQM and the range, saying there is no CI; ``empty`` without any.

    Example:
        >>> iqm_text(np.array([1.0, 2.0, np.nan]), reps=100, n_label="n=")
        '1.5 (n=2; range 1.0–2.0, no CI: n < 5)'
    """
    values = values[np.isfinite(values)]
    if not len(values):
        return empty
    value = iqm(values[:, None])
    if len(values) < MIN_RUNS_FOR_CI:
        return (
            f"{value:.1f} ({n_label}{len(values)}; range {values.min():.1f}–{values.max():.1f}, "
            f"no CI: n < {MIN_RUNS_FOR_CI})"
        )
    lo, hi = stratified_bootstrap_ci(iqm, values[:, None], reps=reps)
    return f"{value:.1f} [{lo:.1f}, {hi:.1f}] ({n_label}{len(values)})"


def format_p(p: float) -> str:
    """A p-value with three decimals, or in scientific notation below 0.001.

    Example:
        >>> format_p(0.031746), format_p(1.0), format_p(1.08e-05)
        ('0.032', '1.000', '1.1e-05')
    """
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def holm_words(adjusted: float, size: int, claim: bool, alpha: float = HOLM_ALPHA) -> str:
    """The Holm-adjusted p-value of a verdict, and for a claim ("better"/"worse") whether it
    survives the correction at ``alpha``.

    Example:
        >>> holm_words(0.127, 4, claim=True)
        'Holm-adjusted Mann–Whitney p 0.127 in a family of 4: does not survive the correction'
    """
    words = f"Holm-adjusted Mann–Whitney p {format_p(adjusted)} in a family of {size}"
    if not claim:
        return words
    if adjusted <= alpha:
        return words + f": survives the correction at α = {alpha:g}"
    return words + ": does not survive the correction"


def poi_words(
    p: float,
    ci: tuple[float, float],
    n: tuple[int, int],
    holm: tuple[float, int] | None = None,
) -> str:
    """The wording rule (PROTOCOL.md): "better"/"worse" only where the P(improvement) CI
    excludes 0.5, and only with at least ``MIN_RUNS_FOR_CI`` runs on each side. ``holm``
    (adjusted p-value, family size) adds the comparison's test, which does not change the word.

    Example:
        >>> poi_words(0.9, (0.6, 1.0), (10, 10))
        'better (P(improvement) 0.90 [0.60, 1.00], n=10 vs 10)'
        >>> poi_words(0.6, (0.3, 0.9), (10, 10))
        'no difference shown at this budget (P(improvement) 0.60 [0.30, 0.90], n=10 vs 10)'
        >>> words = poi_words(0.0, (0.0, 0.0), (5, 5), holm=(0.127, 4))
        >>> words.startswith("worse"), words.endswith("does not survive the correction)")
        (True, True)
    """
    if min(n) < MIN_RUNS_FOR_CI:
        word = "no difference shown at this budget"
        figure = f"n={n[0]} vs {n[1]}, too few runs for a CI"
    else:
        lo, hi = ci
        figure = f"P(improvement) {p:.2f} [{lo:.2f}, {hi:.2f}], n={n[0]} vs {n[1]}"
        word = (
            "better" if lo > 0.5 else "worse" if hi < 0.5 else "no difference shown at this budget"
        )
    if holm is not None:
        figure += "; " + holm_words(holm[0], holm[1], claim=word in ("better", "worse"))
    return f"{word} ({figure})"
