"""Mann–Whitney tests of the report's comparisons, Holm-adjusted within each verdict family.

Each comparison of the report (the CBD variant against one other variant, on one environment
and one score) gets an exact two-sided Mann–Whitney U test of the per-seed scores
(:func:`benchmarks.core.stats.mann_whitney_p`). A *verdict family* is one question asked on one
score: the CBD variant against its baselines (PROTOCOL.md's question 1), or against its
ablations (question 2, for suites that have them), on the final score or on the AUC. Holm's
step-down adjustment (:func:`benchmarks.core.stats.holm_adjust`) runs within each family, over every
(environment, variant) comparison it holds.

The protocol's statistics were fixed before the runs and hold no multiple-comparison rule; these
tests stand beside them. "Better" and "worse" still follow the P(improvement) CI, and a verdict
whose test does not survive the correction says so.

Example:
    >>> from benchmarks.suites import SUITES
    >>> groups(SUITES["fair-mujoco"])
    {'baselines': ('SAC',), 'ablations': ('CBDSAC one category',)}
    >>> samples = {("B", "final", "E1"): ([1, 2, 3, 4, 5], [6, 7, 8, 9, 10]),
    ...            ("B", "final", "E2"): ([1, 2, 3, 4, 6], [5, 7, 8, 9, 10])}
    >>> tests = family_tests({"baselines": ("B",)}, samples)
    >>> [round(tests["B"]["final"][env].adjusted, 4) for env in ("E1", "E2")]
    [0.0159, 0.0159]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from benchmarks.core.stats import HOLM_ALPHA, format_p, holm_adjust, mann_whitney_p
from benchmarks.suites import Suite, ablation_names

SCORES = {"final": "final", "auc": "AUC"}
GROUP_WORDS = {"baselines": "baselines", "ablations": "ablations"}


@dataclass(frozen=True)
class Comparison:
    """One comparison's test: its p-value, its Holm-adjusted p-value and its family."""

    p: float
    adjusted: float
    group: str
    score: str
    size: int

    @property
    def survives(self) -> bool:
        """Whether Holm's procedure rejects the null hypothesis at ``HOLM_ALPHA``."""
        return self.adjusted <= HOLM_ALPHA


# {other variant: {score: {env: Test}}}
Comparisons = dict[str, dict[str, dict[str, Comparison]]]


def groups(suite: Suite) -> dict[str, tuple[str, ...]]:
    """The other variants by question: the baselines, then the ablations (if any)."""
    ablations = ablation_names(suite)
    found = {
        "baselines": tuple(b for b in suite.baselines if b not in ablations),
        "ablations": ablations,
    }
    return {name: members for name, members in found.items() if members}


def family_tests(
    families: dict[str, tuple[str, ...]],
    samples: dict[tuple[str, str, str], tuple[Sequence[float], Sequence[float]]],
) -> Comparisons:
    """Test every comparison in ``samples`` ((variant, score, env) -> (CBD's per-seed scores,
    the variant's)) and Holm-adjust within each (group, score) family. A comparison without a
    finite score on a side has no test and is not counted in its family."""
    tests: Comparisons = {}
    for group, members in families.items():
        for score in SCORES:
            keys = [k for k in samples if k[0] in members and k[1] == score]
            pvalues = {k: mann_whitney_p(*samples[k]) for k in keys}
            keys = [k for k in keys if pvalues[k] == pvalues[k]]  # NaN: no test
            adjusted = holm_adjust([pvalues[k] for k in keys])
            for k, adj in zip(keys, adjusted, strict=True):
                test = Comparison(pvalues[k], adj, group, score, len(keys))
                tests.setdefault(k[0], {}).setdefault(score, {})[k[2]] = test
    return tests


def family_sizes(tests: Comparisons) -> dict[tuple[str, str], int]:
    """(group, score) -> the number of comparisons in that family."""
    sizes = {}
    for per_score in tests.values():
        for per_env in per_score.values():
            for test in per_env.values():
                sizes[test.group, test.score] = test.size
    return sizes


def count_words(n: int) -> str:
    """'1 comparison', '12 comparisons'."""
    return f"{n} comparison" if n == 1 else f"{n} comparisons"


def holm_markdown(
    suite: Suite, envs: list[str], families: dict[str, tuple[str, ...]], tests: Comparisons
) -> list[str]:
    """The report's section: how the tests are made, each family's size, and a table laid out
    as the P(improvement) table, with each comparison's p-value and Holm-adjusted p-value."""
    if not tests:
        return []
    sizes = family_sizes(tests)
    listed = []
    for group, members in families.items():
        for score, label in SCORES.items():
            if (group, score) in sizes:
                listed.append(
                    f"- {suite.cbd} against its {GROUP_WORDS[group]} ({', '.join(members)}), "
                    f"{label}: {count_words(sizes[group, score])} (one per env and variant)."
                )
    verdicts = (
        "the P(improvement) CI, and a verdict below whose test does not survive the correction "
        "says so."
    )
    if suite.comparisons_rule:
        rule = f"{suite.comparisons_rule} *Better* and *worse* follow {verdicts}"
    else:
        rule = (
            "`benchmarks/PROTOCOL.md`, fixed before the runs, has no rule for multiple "
            "comparisons, so the tests stand beside its statistics: *better* and *worse* still "
            f"follow {verdicts}"
        )
    lines = [
        "## Mann–Whitney tests, Holm-adjusted within each verdict family",
        "",
        "Each comparison above also gets an exact two-sided Mann–Whitney U test of the per-seed "
        'scores (`scipy.stats.mannwhitneyu(..., method="exact")`; where scores tie, the exact '
        "permutation distribution of U, which counts a tie one half). The p-values are "
        f"Holm-adjusted (step-down) within each verdict family, at α = {HOLM_ALPHA:g}; a "
        "family is one question on one score:",
        "",
        *listed,
        "",
        rule,
        "",
        "| Variant | Score | " + " | ".join(envs) + " |",
        "|---|---" + "|---" * len(envs) + "|",
    ]
    for members in families.values():
        for other in members:
            for score in SCORES:
                per_env = tests.get(other, {}).get(score, {})
                cells = [
                    f"p {format_p(per_env[env].p)}, Holm {format_p(per_env[env].adjusted)}"
                    if env in per_env
                    else "–"
                    for env in envs
                ]
                lines.append(f"| {other} | {score} | " + " | ".join(cells) + " |")
    lines += ["", "Cells: the test's p-value, then its Holm-adjusted p-value.", ""]
    return lines
