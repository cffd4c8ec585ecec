"""The report's tests beside P(improvement): exact Mann–Whitney U p-values, Holm's step-down
adjustment, and the verdict families they are adjusted in (benchmarks/core/stats.py,
benchmarks/reporting/significance.py)."""

from __future__ import annotations

import importlib.util
import itertools
import math

import numpy as np
import pytest

from benchmarks import suites
from benchmarks.core import stats
from benchmarks.reporting import significance


def test_holm_by_hand() -> None:
    # Sorted: 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04; the step-down
    # keeps each at least the one before it, so the last becomes 0.06 too.
    adjusted = stats.holm_adjust([0.01, 0.04, 0.03, 0.005])
    assert adjusted == pytest.approx([0.03, 0.06, 0.06, 0.02])
    # Capped at 1; one p-value is its own adjustment; ties keep their order.
    assert stats.holm_adjust([0.5, 0.6, 0.7]) == pytest.approx([1.0, 1.0, 1.0])
    assert stats.holm_adjust([0.2]) == [0.2]
    assert stats.holm_adjust([0.01, 0.01]) == pytest.approx([0.02, 0.02])
    assert stats.holm_adjust([]) == []
    with pytest.raises(ValueError, match="finite"):
        stats.holm_adjust([0.1, math.nan])


@pytest.mark.skipif(importlib.util.find_spec("statsmodels") is None, reason="no statsmodels")
def test_holm_is_statsmodels_holm() -> None:
    from statsmodels.stats.multitest import multipletests

    p = np.random.default_rng(1).uniform(0, 0.2, size=9)
    _, theirs, _, _ = multipletests(p, alpha=0.05, method="holm")
    assert stats.holm_adjust(p.tolist()) == pytest.approx(theirs.tolist())


def test_mann_whitney_known_values() -> None:
    from scipy.stats import mannwhitneyu

    # Five below five: U = 0, and only that split and its mirror are as extreme: 2/252.
    assert stats.mann_whitney_p([1, 2, 3, 4, 5], [6, 7, 8, 9, 10]) == pytest.approx(2 / 252)
    # One pair out of order: U = 1; P(U <= 1) = 2/252, two-sided 4/252.
    assert stats.mann_whitney_p([1, 2, 3, 4, 6], [5, 7, 8, 9, 10]) == pytest.approx(4 / 252)
    x = [0.3, 1.2, -0.5, 2.2, 0.9]
    y = [1.5, 2.8, 0.1, 3.3, 2.9, 1.9]
    exact = mannwhitneyu(x, y, alternative="two-sided", method="exact").pvalue
    assert stats.mann_whitney_p(x, y) == exact
    # Non-finite scores are left out; an empty side has no test.
    assert stats.mann_whitney_p([*x, math.nan], y) == exact
    assert math.isnan(stats.mann_whitney_p([math.nan], y))


def test_mann_whitney_with_ties_enumerates_every_split() -> None:
    x = [500.0, 500.0, 500.0, 400.0, 300.0]
    y = [500.0, 100.0, 120.0, 130.0, 500.0]

    def u(a: list[float], b: list[float]) -> float:
        return sum((i > j) + 0.5 * (i == j) for i in a for j in b)

    pooled = x + y
    observed = u(x, y)
    splits = [
        u([pooled[i] for i in part], [pooled[i] for i in range(10) if i not in part])
        for part in itertools.combinations(range(10), 5)
    ]
    low = np.mean([s <= observed + 1e-9 for s in splits])
    high = np.mean([s >= observed - 1e-9 for s in splits])
    assert stats.mann_whitney_p(x, y) == pytest.approx(min(1.0, 2 * min(low, high)))
    # All tied: nothing to tell apart.
    assert stats.mann_whitney_p([1.0] * 5, [1.0] * 5) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("one", "others", "expected"),
    [
        # Midranks of [1, 1, 2, 3, 4]: 1.5, 1.5, 3, 4, 5. The lone 1 sits at 1.5: at or below it
        # 2 of 5 positions, at or above 5 of 5, so p = 2 × 2/5.
        ([1.0], [1.0, 2.0, 3.0, 4.0], 0.8),
        # A lone 500 among CartPole's 500s and three 9s: midranks 5, 5, 5, 2, 2, 2; p = 1.
        ([500.0], [500.0, 500.0, 9.0, 9.0, 9.0], 1.0),
        # A lone 0 below 1 and 1: 0 at rank 1 of 3 (1, 2.5, 2.5): p = 2 × 1/3.
        ([0.0], [1.0, 1.0], 2 / 3),
        # A lone 13 tied with the top of 2, 3, 5, 8, 13: midrank 5.5, 2 of 6 at or above it.
        ([13.0], [13.0, 2.0, 3.0, 5.0, 8.0], 2 / 3),
    ],
)
def test_mann_whitney_with_ties_and_one_run_a_side(
    one: list[float], others: list[float], expected: float
) -> None:
    # A cell with one finished run beside a tie: scipy's permutation test refuses one value.
    assert stats.mann_whitney_p(one, others) == pytest.approx(expected)
    assert stats.mann_whitney_p(others, one) == pytest.approx(expected)


def test_mann_whitney_with_one_run_a_side_agrees_with_scipy_without_ties() -> None:
    from scipy.stats import mannwhitneyu

    others = [2.0, 3.0, 5.0, 8.0, 13.0]
    for one in ([1.0], [4.0], [6.0], [20.0]):
        assert stats.mann_whitney_p(one, others) == pytest.approx(
            mannwhitneyu(one, others, alternative="two-sided", method="exact").pvalue
        )


def test_the_verdict_families_of_the_fair_suites() -> None:
    assert significance.groups(suites.SUITES["fair-classic"]) == {
        "baselines": ("DQN", "Double DQN", "Expected SARSA"),
        "ablations": ("CBDQ one category", "CBDQ uniform prior", "CBDQ shuffled categories"),
    }
    assert significance.groups(suites.SUITES["classic"]) == {
        "baselines": ("DQN", "Double DQN", "Dueling DQN")
    }


def test_holm_runs_within_each_family_only() -> None:
    far = ([1.0, 2.0, 3.0, 4.0, 5.0], [6.0, 7.0, 8.0, 9.0, 10.0])  # p = 2/252
    near = ([1.0, 2.0, 3.0, 4.0, 6.0], [5.0, 7.0, 8.0, 9.0, 10.0])  # p = 4/252
    samples = {
        ("B", "final", "E1"): far,
        ("B", "final", "E2"): near,
        ("B", "auc", "E1"): far,
        ("A", "final", "E1"): far,
    }
    tests = significance.family_tests({"baselines": ("B",), "ablations": ("A",)}, samples)
    final = tests["B"]["final"]
    assert final["E1"].adjusted == pytest.approx(4 / 252)  # 2 x 2/252
    assert final["E2"].adjusted == pytest.approx(4 / 252)  # max(2 x 2/252, 1 x 4/252)
    assert final["E1"].size == 2 and final["E1"].survives
    # Each of the other families holds one comparison: its p-value is not adjusted.
    assert tests["B"]["auc"]["E1"].adjusted == pytest.approx(2 / 252)
    assert tests["A"]["final"]["E1"].size == 1
    sizes = significance.family_sizes(tests)
    assert sizes == {("baselines", "final"): 2, ("baselines", "auc"): 1, ("ablations", "final"): 1}


def test_a_verdict_says_whether_it_survives() -> None:
    worse = stats.poi_words(0.0, (0.0, 0.0), (5, 5), holm=(0.127, 4))
    assert worse == (
        "worse (P(improvement) 0.00 [0.00, 0.00], n=5 vs 5; Holm-adjusted Mann–Whitney p "
        "0.127 in a family of 4: does not survive the correction)"
    )
    better = stats.poi_words(1.0, (1.0, 1.0), (5, 5), holm=(0.032, 4))
    assert better.startswith("better (") and better.endswith(
        ": survives the correction at α = 0.05)"
    )
    tie = stats.poi_words(0.6, (0.2, 1.0), (5, 5), holm=(1.0, 4))
    assert tie.endswith("; Holm-adjusted Mann–Whitney p 1.000 in a family of 4)")
    few = stats.poi_words(1.0, (1.0, 1.0), (3, 3), holm=(0.1, 2))
    assert few.startswith("no difference shown at this budget (n=3 vs 3, too few runs for a CI;")


@pytest.mark.parametrize(
    ("suite", "says", "does_not_say"),
    [
        ("fair-mujoco", "has no rule for multiple comparisons", "CLAIMS.md"),
        ("paper-classic", "CLAIMS.md", "has no rule"),
        ("paper-mujoco", "CLAIMS.md", "has no rule"),
    ],
)
def test_the_holm_section_says_where_the_protocol_fixes_its_families(
    suite: str, says: str, does_not_say: str
) -> None:
    one = ([1.0, 2.0, 3.0, 4.0, 5.0], [6.0, 7.0, 8.0, 9.0, 10.0])
    spec = suites.SUITES[suite]
    other = spec.baselines[0]
    tests = significance.family_tests(
        {"baselines": (other,)}, {(other, "final", spec.envs[0].env_id): one}
    )
    text = "\n".join(
        significance.holm_markdown(spec, [spec.envs[0].env_id], {"baselines": (other,)}, tests)
    )
    assert says in text and does_not_say not in text
    assert "final: 1 comparison (one per env and variant)." in text
