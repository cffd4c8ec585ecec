"""The fair trial's second question, answered by its rule: do categories matter?

``benchmarks/PROTOCOL.md`` (question 2) fixes the rule before the runs. The ablations run the CBD
variant's tuned configuration with one change each, which removes the state information from
P_k. On an environment, categories **matter** when the CBD variant's P(improvement) over *each*
ablation has a 95% CI whose lower end is above 0.5, on the AUC score; they are shown **not** to
matter when an ablation is better (its P(improvement) over the CBD variant has a CI above 0.5:
the CBD variant's over it lies below 0.5); when every CI contains 0.5, **no difference is shown
at this budget**, which is not evidence of no effect. Any other mix (the CBD variant beats some
ablations and ties the rest) answers neither way. The same rule on the final score is reported
beside the AUC's.

Example:
    >>> better, tie = (0.9, (0.7, 1.0), (10, 10)), (0.5, (0.3, 0.7), (10, 10))
    >>> categories_decision({"one category": better, "uniform prior": better})
    'matter'
    >>> categories_decision({"one category": better, "uniform prior": tie})
    'not shown'
"""

from __future__ import annotations

from benchmarks.core.stats import HOLM_ALPHA, MIN_RUNS_FOR_CI, format_p
from benchmarks.reporting.significance import Comparisons
from benchmarks.suites import Suite, ablation_names

# One ablation's entry: P(improvement) of the CBD variant over it, its CI and (n_cbd, n_ablation).
Entry = tuple[float, tuple[float, float], tuple[int, int]]

DECISIONS = ("matter", "do not matter", "no difference shown", "not shown", "too few runs")


def categories_decision(entries: dict[str, Entry], min_runs: int = MIN_RUNS_FOR_CI) -> str:
    """The protocol's answer on one environment and score, one of :data:`DECISIONS`, from each
    ablation's entry (no entries, or fewer than ``min_runs`` runs on a side: no answer)."""
    if not entries or any(min(n) < min_runs for _, _, n in entries.values()):
        return "too few runs"
    lows = [ci[0] for _, ci, _ in entries.values()]
    highs = [ci[1] for _, ci, _ in entries.values()]
    if any(high < 0.5 for high in highs):
        return "do not matter"
    if all(low > 0.5 for low in lows):
        return "matter"
    if all(low <= 0.5 <= high for low, high in zip(lows, highs, strict=True)):
        return "no difference shown"
    return "not shown"


def _answer(cbd: str, decision: str, entries: dict[str, Entry], min_runs: int) -> str:
    if decision == "matter":
        return f"**yes**: {cbd} beats every ablation"
    if decision == "do not matter":
        better = [name for name, (_, ci, _) in entries.items() if ci[1] < 0.5]
        verb = "is" if len(better) == 1 else "are"
        return f"**no**: {' and '.join(better)} {verb} better than {cbd}"
    if decision == "no difference shown":
        return "**no difference shown at this budget**"
    if decision == "not shown":
        beaten = [name for name, (_, ci, _) in entries.items() if ci[0] > 0.5]
        tied = [name for name in entries if name not in beaten]
        return (
            f"**not shown**: {cbd} beats {' and '.join(beaten)}; no difference shown against "
            f"{' and '.join(tied)}"
        )
    return f"no answer (fewer than {min_runs} runs on a side, or an ablation missing)"


def claimed(decision: str, entries: dict[str, Entry]) -> list[str]:
    """The ablations an answer names as beaten by, or better than, the CBD variant.

    Example:
        >>> better = (0.9, (0.7, 1.0), (10, 10))
        >>> tie = (0.5, (0.3, 0.7), (10, 10))
        >>> claimed("not shown", {"one category": better, "uniform prior": tie})
        ['one category']
    """
    if decision == "matter":
        return list(entries)
    if decision == "do not matter":
        return [name for name, (_, ci, _) in entries.items() if ci[1] < 0.5]
    if decision == "not shown":
        return [name for name, (_, ci, _) in entries.items() if ci[0] > 0.5]
    return []


def _holm_note(names: list[str], adjusted: dict[str, float]) -> str:
    """Whether the tests of the comparisons an answer names survive Holm's correction."""
    tested = [name for name in names if name in adjusted]
    weak = [f"{n} (adjusted p {format_p(adjusted[n])})" for n in tested if adjusted[n] > HOLM_ALPHA]
    if len(weak) == 1:
        return f"; the test against {weak[0]} does not survive Holm's correction"
    if weak:
        return "; the tests against " + " and ".join(weak) + " do not survive Holm's correction"
    if not tested:
        return ""
    subject = "the test survives" if len(tested) == 1 else "the tests survive"
    return f"; {subject} Holm's correction"


def categories_section(
    suite: Suite,
    envs: list[str],
    poi: dict[str, dict[str, dict[str, Entry]]],
    min_runs: int = MIN_RUNS_FOR_CI,
    holm: Comparisons | None = None,
) -> tuple[list[str], dict[str, dict[str, str]]]:
    """The report's markdown section and its decisions ``{env: {"auc": ..., "final": ...}}``;
    ``poi`` is the report's ``{variant: {score: {env: entry}}}``; cells with fewer than
    ``min_runs`` runs on a side show no CI. ``holm`` (the report's Mann–Whitney tests) adds to
    an answer that names an ablation whether that comparison's test survives Holm's
    correction. No ablations: nothing."""
    names = ablation_names(suite)
    if not names:
        return [], {}
    cbd = suite.cbd
    lines = [
        "## Do categories matter?",
        "",
        f"The ablations run {cbd}'s tuned configuration with one change each, which removes the "
        f"state information from P_k: {', '.join(names)}. The rule was fixed before the runs "
        "(`benchmarks/PROTOCOL.md`, question 2): categories matter on an environment when "
        f"{cbd}'s P(improvement) over each ablation has a 95% CI above 0.5 on the AUC; they are "
        f"shown not to matter where an ablation is better than {cbd}; where every CI contains "
        "0.5 no difference is shown at this budget, which is not evidence of no effect. The "
        "final score's answer by the same rule stands beside it.",
        "",
        "| Env | Score | " + " | ".join(names) + " | Answer |",
        "|---|---" + "|---" * len(names) + "|---|",
    ]
    decisions: dict[str, dict[str, str]] = {}
    for env in envs:
        for key, label in (("auc", "AUC (decides)"), ("final", "final")):
            entries = {
                name: poi[name][key][env] for name in names if env in poi.get(name, {}).get(key, {})
            }
            complete = entries if len(entries) == len(names) else {}
            decision = categories_decision(complete, min_runs)
            decisions.setdefault(env, {})[key] = decision
            cells = []
            for name in names:
                if name not in entries:
                    cells.append("–")
                    continue
                p, (low, high), (nx, ny) = entries[name]
                if min(nx, ny) < min_runs:
                    cells.append(f"{p:.2f} (n={nx} vs {ny}; no CI)")
                else:
                    cells.append(f"{p:.2f} [{low:.2f}, {high:.2f}] (n={nx} vs {ny})")
            answer = _answer(cbd, decision, complete, min_runs)
            if holm is not None:
                adjusted = {
                    name: holm[name][key][env].adjusted
                    for name in names
                    if env in holm.get(name, {}).get(key, {})
                }
                answer += _holm_note(claimed(decision, complete), adjusted)
            lines.append(f"| {env} | {label} | " + " | ".join(cells) + f" | {answer} |")
    lines += ["", f"Cells: P({cbd} > ablation) [95% CI] (n runs of each).", ""]
    if holm is not None:
        lines[-1:-1] = [
            "",
            "An answer that names an ablation as beaten or as better says whether that "
            "comparison's Mann–Whitney test survives Holm's correction within its family (the "
            "ablations on that score; see the tests above).",
        ]
    return lines, decisions
