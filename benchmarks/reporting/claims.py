"""``benchmarks/results/paper/CLAIMS.md``: the paper's claims C1–C5 tested at the paper's settings
(benchmarks/PROTOCOL.md, amendment "Replication at the paper's settings"), made from the runs of
the suites ``paper-classic`` and ``paper-mujoco``.

Each claim is data (:data:`CLAIMS`): the paper's words, where it says them, and its *cells*, one
per (env, baseline, score). A cell's figures: the paper's number where it gives one (Table 1,
:data:`TABLE_1`), the IQM [95% CI] with n of both sides, the probability of improvement of the
CBD variant over the baseline with its CI, and the exact two-sided Mann–Whitney p-value,
Holm-adjusted within the claim's family on that score (the amendment's families: C1 AUC 12, C1
final 12, C2 8, C3 8, C4 4, C5 7 per score). A cell's verdict:

- *reproduced*: the P(improvement) CI lies wholly above 0.5;
- *not reproduced*: it lies wholly below 0.5 (the reverse of the paper's ordering);
- *not shown at this budget*: otherwise;
- *not run yet (n = 0)* where a side has no run, and *incomplete* where a side has fewer runs
  than the suite's seeds.

A claim is *reproduced* only when every one of its verdict cells is ("consistently", "all"); it
is *incomplete* while any cell is. Otherwise it is *not reproduced* when some cell shows the
reverse ordering, and *not shown at this budget* when none does.

The runs come from the run folders (which publishes them beside each suite's report, as
:func:`benchmarks.reporting.builder.gather` does) or, without folders or with ``from_data``,
from the published ``curves.csv.gz`` and ``manifest.json`` alone: both give the same file.

Example:
    >>> [c.key for c in CLAIMS], [len(c.cells) for c in CLAIMS]
    (['C1', 'C2', 'C3', 'C4', 'C5'], [24, 8, 8, 8, 14])
    >>> family_size("C1", "auc"), family_size("C2", "early_auc"), family_size("C5", "final")
    (12, 8, 7)
    >>> cell_verdict((0.55, 0.9)), cell_verdict((0.1, 0.45)), cell_verdict((0.3, 0.7))
    ('reproduced', 'not reproduced', 'not shown at this budget')
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from math import comb
from typing import Any

import numpy as np

from benchmarks.core.stats import (
    DEFAULT_BOOTSTRAP_SEED,
    DEFAULT_REPS,
    HOLM_ALPHA,
    MIN_RUNS_FOR_CI,
    format_p,
    holm_adjust,
    holm_words,
    iqm,
    mann_whitney_p,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from benchmarks.reporting.builder import gather, machine_line
from benchmarks.reporting.windows import reward_threshold, run_score, threshold_count
from benchmarks.run_folders import RunResult
from benchmarks.suites import Suite, get_suite

CLAIMS_PATH = "benchmarks/results/paper/CLAIMS.md"
CLAIM_SUITES = ("paper-classic", "paper-mujoco")
SCORE_WORDS = {
    "auc": "AUC",
    "final": "final",
    "early_auc": "early AUC (first 20%)",
    "late_auc": "late AUC (last 80%)",
}
CLASSIC = ("CartPole-v1", "Acrobot-v1", "LunarLander-v3")
MUJOCO = ("InvertedPendulum-v5", "InvertedDoublePendulum-v5", "Reacher-v5", "Pusher-v5")
Q_BASELINES = ("DQN", "Double DQN", "Dueling DQN", "PPO")

# The paper's Table 1 ("Reward results for different algorithms on continuous action
# environments"), its CBDSAC and SAC columns for the four rows tested here: (mean, ±) each, as
# printed. The paper states neither the budget nor the SAC implementation's settings.
TABLE_1: dict[str, dict[str, tuple[float, float]]] = {
    "InvertedPendulum-v5": {"CBDSAC": (998.13, 1.87), "SAC": (860.78, 590.78)},
    "InvertedDoublePendulum-v5": {"CBDSAC": (9247.71, 103.30), "SAC": (8703.18, 644.18)},
    "Reacher-v5": {"CBDSAC": (-3.96, 0.71), "SAC": (-4.65, 1.77)},
    "Pusher-v5": {"CBDSAC": (-25.44, 6.16), "SAC": (-31.76, 4.15)},
}


@dataclass(frozen=True)
class Cell:
    """One comparison of a claim: the CBD variant against ``other`` on ``env`` and ``score``.
    ``verdict`` False: reported beside the claim (C4's AUC), not part of its verdict."""

    suite: str
    env: str
    cbd: str
    other: str
    score: str
    verdict: bool = True


@dataclass(frozen=True)
class Claim:
    """A claim of the paper (or ours, C5): where, its words, how it is tested, its cells."""

    key: str
    where: str
    words: str
    tested_as: str
    cells: tuple[Cell, ...]
    thresholds: tuple[str, ...] = ()  # envs whose threshold counts the claim reports


def _cells(suite: str, envs, cbd: str, others, scores, verdict: bool = True) -> tuple[Cell, ...]:
    return tuple(
        Cell(suite, env, cbd, other, score, verdict)
        for score in scores
        for env in envs
        for other in others
    )


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "C1",
        "§6.1, Fig. 2",
        "“CBDDQN consistently demonstrates superior sample efficiency and final performance” "
        "(against DQN, DDQN, Dueling DQN and PPO)",
        "CBDQ better than each of the four baselines on each of CartPole-v1, Acrobot-v1 and "
        "LunarLander-v3, on the AUC score (sample efficiency) and on the final score",
        _cells("paper-classic", CLASSIC, "CBDQ", Q_BASELINES, ("auc", "final")),
    ),
    Claim(
        "C2",
        "§6.1",
        "on CartPole and Acrobot CBDDQN “attains convergence within the first 20% of training "
        "iterations”",
        "CBDQ better than each baseline on the early AUC (the first 20% of the budget), with "
        "the count of runs that reach the env's `reward_threshold` by 20% of the budget",
        _cells("paper-classic", CLASSIC[:2], "CBDQ", Q_BASELINES, ("early_auc",)),
        thresholds=CLASSIC[:2],
    ),
    Claim(
        "C3",
        "§6.1",
        "“while maintaining the highest observed reward levels throughout learning”",
        "CBDQ better than each baseline on the late AUC (the last 80% of the budget)",
        _cells("paper-classic", CLASSIC[:2], "CBDQ", Q_BASELINES, ("late_auc",)),
    ),
    Claim(
        "C4",
        "§6.2, Table 1",
        "CBDSAC above SAC on every continuous-control row",
        "CBDSAC better than SAC on the final score on each of the four envs; the AUC beside it",
        _cells("paper-mujoco", MUJOCO, "CBDSAC", ("SAC",), ("final",))
        + _cells("paper-mujoco", MUJOCO, "CBDSAC", ("SAC",), ("auc",), verdict=False),
    ),
    Claim(
        "C5",
        "(ours)",
        "(the paper makes no claim: whether any gain needs the categories)",
        "CBDQ better than CBDQ with one category (classic envs) and CBDSAC better than CBDSAC "
        "with one category (MuJoCo envs), on the AUC and the final score",
        tuple(
            cell
            for score in ("auc", "final")
            for cell in _cells("paper-classic", CLASSIC, "CBDQ", ("CBDQ one category",), (score,))
            + _cells("paper-mujoco", MUJOCO, "CBDSAC", ("CBDSAC one category",), (score,))
        ),
    ),
)

NOT_TESTED = (
    (
        "Atari (§6.1, Fig. 3): CBDPPO's higher initial returns and lower late variance over 10M "
        "steps",
        "needs a GPU, or about 25 days of these two cores per run",
    ),
    (
        "MetaDrive (§6.1, and Appendix E's traffic-density and accident-probability sweeps) at "
        "2M steps",
        "not run at the paper's settings (see the amendment)",
    ),
    (
        "CarRacing at 2M steps from pixels",
        "one 30k-step run took about 12 minutes here, so 2M steps would take about 13 hours per "
        "run",
    ),
    (
        "Table 1's BipedalWalker, Ant, Humanoid, HumanoidStandup, HalfCheetah, Hopper and "
        "Walker2d rows",
        "the paper states neither their budget nor their SAC settings; at the 1M steps usual "
        "for these envs one run takes 3–4 hours here. The fair trial's `fair-mujoco` has four "
        "of these envs at 100k steps, tuned; it does not test the paper's settings",
    ),
)

DEPARTURES = (
    "PPO is Stable-Baselines3's PPO through `benchmarks/sb3_train.py` (our PPO script is for "
    "Atari), with Table 4's PPO column.",
    "PPO's networks are separate 256-256 leaky-ReLU actor and critic MLPs: Table 4's shared "
    "512-unit representation layer is left out.",
    "Table 4's target KL of 0.001 is not used: every PPO update runs its 4 epochs, with the "
    "clip as the only constraint (as in CleanRL's and SB3's default PPO). How often a target "
    "KL of 0.001 would stop the epochs early was not measured.",
    "The paper gives no β for CBDQ: it runs the script's default schedule (β linear from 0 to "
    "0.5 over the first half of training) with K = 16 categories and the store's defaults, "
    "chosen because the paper gives none. CBDSAC runs its default β schedule likewise.",
    "The paper gives no SAC settings: every SAC variant runs the script's defaults (CleanRL's "
    "SAC). Table 1's SAC column comes from another implementation at an unstated budget, so it "
    "is not a like-for-like anchor: it is shown beside our numbers, not compared with them.",
    "Classic budgets are 500k env steps, a quarter of the paper's 2M (the 20% window is then "
    "the first 100k steps), with a greedy evaluation every 25k steps (20 of 10 episodes) in "
    "place of Table 4's 5 episodes every 50k; MuJoCo runs 100k steps, an evaluation every 10k.",
)


def family_size(claim: str, score: str) -> int:
    """The number of comparisons in a claim's family on one score (the amendment's count)."""
    found = next(c for c in CLAIMS if c.key == claim)
    return sum(1 for cell in found.cells if cell.score == score)


def cell_verdict(ci: tuple[float, float]) -> str:
    """A complete cell's verdict from its P(improvement) CI."""
    lo, hi = ci
    if lo > 0.5:
        return "reproduced"
    if hi < 0.5:
        return "not reproduced"
    return "not shown at this budget"


# ---------------------------------------------------------------------------- numbers


def _scores(
    results: list[RunResult], suite: Suite, env: str, variant: str, score: str
) -> np.ndarray:
    budget = next(e.total_timesteps for e in suite.envs if e.env_id == env)
    rows = sorted((r for r in results if r.env_id == env and r.variant == variant), key=_seed)
    values = [run_score(r, score, budget, suite.early_fraction) for r in rows]
    array = np.asarray(values, dtype=np.float64)
    return array[np.isfinite(array)]


def _seed(run: RunResult) -> int:
    return run.seed


def _fmt(x: float, digits: int = 1) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}"


class _Numbers:
    """The IQM cells and P(improvement) of the claims, each bootstrap computed once."""

    def __init__(self, results: dict[str, list[RunResult]], reps: int) -> None:
        self.results = results
        self.reps = reps
        self._iqm: dict[tuple[str, str, str, str], str] = {}

    def scores(self, suite: str, env: str, variant: str, score: str) -> np.ndarray:
        return _scores(self.results[suite], get_suite(suite), env, variant, score)

    def iqm_cell(self, suite: str, env: str, variant: str, score: str) -> str:
        key = (suite, env, variant, score)
        if key not in self._iqm:
            values = self.scores(*key)
            if not len(values):
                text = "n = 0"
            elif len(values) < MIN_RUNS_FOR_CI:
                text = (
                    f"{_fmt(iqm(values[:, None]))} (n = {len(values)}; range "
                    f"{_fmt(values.min())}–{_fmt(values.max())}, no CI: n < {MIN_RUNS_FOR_CI})"
                )
            else:
                lo, hi = stratified_bootstrap_ci(iqm, values[:, None], reps=self.reps)
                text = f"{_fmt(iqm(values[:, None]))} [{_fmt(lo)}, {_fmt(hi)}] (n = {len(values)})"
            self._iqm[key] = text
        return self._iqm[key]


def evaluate_claims(
    results: dict[str, list[RunResult]], reps: int = DEFAULT_REPS
) -> list[dict[str, Any]]:
    """Every claim with its cells' figures and verdicts, and the claim's verdict."""
    numbers = _Numbers(results, reps)
    out = []
    for claim in CLAIMS:
        rows = []
        for cell in claim.cells:
            x = numbers.scores(cell.suite, cell.env, cell.cbd, cell.score)
            y = numbers.scores(cell.suite, cell.env, cell.other, cell.score)
            expected = len(get_suite(cell.suite).seeds)
            row: dict[str, Any] = {"cell": cell, "n": (len(x), len(y)), "expected": expected}
            if len(x) and len(y):
                row["poi"] = probability_of_improvement(x[:, None], y[:, None])
                row["p"] = mann_whitney_p(x, y)
                if min(len(x), len(y)) >= MIN_RUNS_FOR_CI:
                    row["ci"] = stratified_bootstrap_ci(
                        probability_of_improvement, x[:, None], y[:, None], reps=reps
                    )
            if not len(x) or not len(y):
                row["status"] = "not run yet (n = 0)"
            elif min(len(x), len(y)) < expected:
                row["status"] = f"incomplete (n = {len(x)} vs {len(y)} of {expected})"
            else:
                row["status"] = cell_verdict(row["ci"])
            row["cbd_iqm"] = numbers.iqm_cell(cell.suite, cell.env, cell.cbd, cell.score)
            row["other_iqm"] = numbers.iqm_cell(cell.suite, cell.env, cell.other, cell.score)
            rows.append(row)
        _holm(claim, rows)
        thresholds = {}
        for env in claim.thresholds:
            suite = get_suite("paper-classic")
            budget = next(e.total_timesteps for e in suite.envs if e.env_id == env)
            thresholds[env] = {
                v: threshold_count(results["paper-classic"], env, v, budget, suite.early_fraction)
                for v in ("CBDQ", *Q_BASELINES)
            }
        out.append(
            {"claim": claim, "rows": rows, "verdict": claim_verdict(rows), "thresholds": thresholds}
        )
    return out


def _holm(claim: Claim, rows: list[dict[str, Any]]) -> None:
    """Holm's adjustment within each of the claim's families (one per score), over the
    family's declared size: comparisons without data count as p = 1, so a partial family is
    adjusted as the complete one will be at least."""
    for score in dict.fromkeys(r["cell"].score for r in rows):
        members = [r for r in rows if r["cell"].score == score]
        tested = [r for r in members if math.isfinite(r.get("p", math.nan))]
        padded = [r["p"] for r in tested] + [1.0] * (len(members) - len(tested))
        adjusted = holm_adjust(padded) if padded else []
        for r, adj in zip(tested, adjusted, strict=False):
            r["holm"] = (adj, len(members), len(tested))


def claim_verdict(rows: list[dict[str, Any]]) -> str:
    """A claim's verdict from its verdict cells' (see the module's docstring).

    Example:
        >>> claim_verdict([{"cell": Cell("s", "E", "A", "B", "auc"), "status": "reproduced"}])
        'reproduced (1 of 1 cells)'
    """
    cells = [r for r in rows if r["cell"].verdict]
    statuses = [r["status"] for r in cells]
    total = len(statuses)
    done = [
        s for s in statuses if s in ("reproduced", "not reproduced", "not shown at this budget")
    ]
    if len(done) < total:
        return f"incomplete ({len(done)} of {total} cells complete)"
    won = statuses.count("reproduced")
    lost = statuses.count("not reproduced")
    if won == total:
        return f"reproduced ({won} of {total} cells)"
    if lost:
        return (
            f"not reproduced ({lost} of {total} cells show the reverse ordering; {won} reproduced)"
        )
    return f"not shown at this budget ({won} of {total} cells reproduced)"


# ---------------------------------------------------------------------------- markdown


def _paper_number(cell: Cell) -> str:
    numbers = TABLE_1.get(cell.env) if cell.score == "final" else None
    if not numbers or cell.cbd not in numbers or cell.other not in numbers:
        return "—"
    (a, da), (b, db) = numbers[cell.cbd], numbers[cell.other]
    return f"Table 1: {cell.cbd} {a:g} ± {da:g}, {cell.other} {b:g} ± {db:g}"


def _poi_cell(row: dict[str, Any]) -> str:
    if "poi" not in row:
        return "—"
    nx, ny = row["n"]
    if "ci" not in row:
        return f"{row['poi']:.2f} (n = {nx} vs {ny}; no CI: n < {MIN_RUNS_FOR_CI})"
    lo, hi = row["ci"]
    return f"{row['poi']:.2f} [{lo:.2f}, {hi:.2f}] (n = {nx} vs {ny})"


def _holm_cell(row: dict[str, Any]) -> str:
    if "holm" not in row:
        return "—"
    adjusted, size, tested = row["holm"]
    claim = row["status"] in ("reproduced", "not reproduced")
    words = holm_words(adjusted, size, claim=claim)
    if tested < size:
        words += f" ({tested} of {size} tested so far; untested ones count as p = 1)"
    return f"raw p {format_p(row['p'])}; " + words


def power_lines(n: int = 5) -> list[str]:
    """The power statement of the amendment, computed for ``n`` runs against ``n``."""
    smallest = 2 / comb(2 * n, n)
    crossed = 4 / comb(2 * n, n)
    sizes = sorted({family_size(c.key, s) for c in CLAIMS for s in {x.score for x in c.cells}})
    lines = [
        "## Power",
        "",
        f"With {n} runs against {n}, the exact two-sided Mann–Whitney test's smallest p-value is "
        f"2/C({2 * n}, {n}) = {format_p(smallest)}, reached only by complete separation; one "
        f"crossed pair (U = 1) gives {format_p(crossed)}. Under Holm with m comparisons the "
        f"smallest p-value must be at most {HOLM_ALPHA:g}/m:",
        "",
    ]
    for m in sizes:
        threshold = HOLM_ALPHA / m
        if smallest <= threshold:
            more = " and so does one crossed pair" if crossed <= threshold else ""
            verdict = f"complete separation survives{more}, for the best-ranked cell only"
        else:
            verdict = (
                "not even complete separation survives: these cells can be *reproduced* on the "
                "bootstrap CI, but never after the correction"
            )
        lines.append(f"- m = {m} ({HOLM_ALPHA:g}/m = {format_p(threshold)}): {verdict}.")
    lines += [
        "",
        f"n = {n} is fixed by the amendment for cost. A *not shown* verdict is not evidence of "
        "no effect.",
        "",
    ]
    return lines


def claims_markdown(
    evaluated: list[dict[str, Any]],
    results: dict[str, list[RunResult]],
    sources: dict[str, str],
    reps: int,
    machine: str,
) -> list[str]:
    """CLAIMS.md's lines."""
    suites = {name: get_suite(name) for name in CLAIM_SUITES}
    runs = sum(len(r) for r in results.values())
    declared = sum(len(s.runs()) for s in suites.values())
    lines = [
        "# The paper's claims at the paper's settings",
        "",
        "Made by `python -m benchmarks.report --claims` (`benchmarks/reporting/claims.py`) from "
        "the runs of the suites `paper-classic` and `paper-mujoco`, under "
        "`benchmarks/PROTOCOL.md`'s amendment “Replication at the paper's settings”, which "
        "fixed the claims, settings, seeds, budgets and statistics before any of their runs. "
        "Nothing is tuned: every variant runs the paper's Table 4 settings or, where the paper "
        "gives none, the script's defaults.",
        "",
        f"- Runs: {runs} finished of {declared} declared.",
    ]
    for name, suite in suites.items():
        budgets = ", ".join(f"{e.env_id} {e.total_timesteps:,}" for e in suite.envs)
        seeds = sorted({r.seed for r in results[name]})
        lines.append(
            f"- `{name}`: {len(results[name])} of {len(suite.runs())} runs "
            f"({', '.join(v.name for v in suite.variants)}); seeds "
            f"{', '.join(map(str, seeds)) or 'none yet'} (declared "
            f"{suite.seeds[0]}–{suite.seeds[-1]}); budgets {budgets} env steps; "
            f"data: {sources[name]}."
        )
    lines += [
        f"- Machine: {machine}.",
        "- Commands: `python -m benchmarks.run --suite paper-classic --jobs 2`, then `--suite "
        "paper-mujoco`; `python -m benchmarks.report --suite paper-classic` (and "
        "`paper-mujoco`); `python -m benchmarks.report --claims`.",
        f"- Statistics (rliable): IQM over seeds with 95% stratified-bootstrap CIs ({reps:,} "
        f"resamples, numpy's global generator seeded with {DEFAULT_BOOTSTRAP_SEED}); "
        "P(improvement) of the CBD variant over the baseline (ties count one half) with its CI; "
        "beside it the exact two-sided Mann–Whitney p-value, Holm-adjusted within the claim's "
        f"family on that score (α = {HOLM_ALPHA:g}). With n < {MIN_RUNS_FOR_CI} no CI is shown, "
        "only the range of the runs.",
        "- Scores: *final* is the last greedy evaluation (at the budget); *AUC* the area under "
        "the eval curve divided by the budget; *early AUC* the same trapezoid over the first "
        "20% of the budget divided by that window's length, *late AUC* over the last 80% (the "
        "curve held flat from step 0 to the first evaluation; a window boundary between "
        "evaluations takes the interpolated value).",
        "- Cell verdicts: *reproduced* where the P(improvement) CI lies wholly above 0.5, *not "
        "reproduced* where it lies wholly below (the reverse of the paper's ordering), *not "
        "shown at this budget* otherwise; *not run yet (n = 0)* and *incomplete* while runs "
        "are missing. A claim is *reproduced* only when every verdict cell is; *incomplete* "
        "while any cell is; otherwise *not reproduced* when a cell shows the reverse ordering, "
        "else *not shown at this budget*.",
        "",
        "## Verdicts",
        "",
        "| # | Paper | Claim (paper's words) | Tested as | Verdict |",
        "|---|---|---|---|---|",
    ]
    for item in evaluated:
        c = item["claim"]
        lines.append(f"| {c.key} | {c.where} | {c.words} | {c.tested_as} | {item['verdict']} |")
    lines.append("")
    for item in evaluated:
        c = item["claim"]
        lines += [f"## {c.key}: {c.where}", "", f"{c.words}. Tested as: {c.tested_as}.", ""]
        families = dict.fromkeys(cell.score for cell in c.cells)
        lines.append(
            "Holm families: "
            + "; ".join(f"{SCORE_WORDS[s]} {family_size(c.key, s)} comparisons" for s in families)
            + "."
        )
        lines += [
            "",
            "| Env | Baseline | Score | Paper's number | CBD IQM [95% CI] | Baseline IQM [95% CI] "
            "| P(improvement) [95% CI] | Mann–Whitney, Holm-adjusted | Verdict |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in item["rows"]:
            cell = row["cell"]
            score = SCORE_WORDS[cell.score] + ("" if cell.verdict else " (beside; no verdict)")
            status = row["status"] if cell.verdict else f"({row['status']})"
            lines.append(
                f"| {cell.env} | {cell.other} | {score} | {_paper_number(cell)} | "
                f"{cell.cbd}: {row['cbd_iqm']} | {row['other_iqm']} | {_poi_cell(row)} | "
                f"{_holm_cell(row)} | {status} |"
            )
        lines.append("")
        for env, counts in item["thresholds"].items():
            threshold = reward_threshold(env)
            parts = [
                f"{v} {k} of {n}" if n else f"{v} not run yet (n = 0)"
                for v, (k, n) in counts.items()
            ]
            lines.append(
                f"- {env}: runs that reach the `reward_threshold` {threshold:g} at some "
                "evaluation at or before 20% of the budget: " + "; ".join(parts) + "."
            )
        if item["thresholds"]:
            lines.append("")
    lines += ["## Not tested, and why", ""]
    lines += [f"- {what}: {why}." for what, why in NOT_TESTED]
    lines += ["", "## Departures from the paper", ""]
    lines += [f"- {text}" for text in DEPARTURES]
    lines += [""]
    lines += power_lines(len(get_suite("paper-classic").seeds))
    lines += [
        "Every figure here comes from the runs listed in each suite's `manifest.json` "
        "(`benchmarks/results/paper-classic/`, `benchmarks/results/paper-mujoco/`), with each "
        "run's command, seed, budget, commit and machine.",
    ]
    return lines


def build_claims(
    out_path: str = CLAIMS_PATH,
    runs_dir: str | None = None,
    data_dirs: dict[str, str] | None = None,
    from_data: bool = False,
    reps: int = DEFAULT_REPS,
) -> dict[str, Any]:
    """Write CLAIMS.md from the paper suites' runs; return the claims' verdicts and sources.

    ``runs_dir``: the run folders' root (default: each suite's ``runs_dir``); ``data_dirs``:
    each suite's published data (default: its ``results_dir``), where the folders' runs are
    published too. Without folders, or with ``from_data``, the published data alone."""
    results: dict[str, list[RunResult]] = {}
    sources: dict[str, str] = {}
    machines: list[str] = []
    for name in CLAIM_SUITES:
        suite = get_suite(name)
        data_dir = (data_dirs or {}).get(name, suite.results_dir)
        found, machine, _ = gather(suite, runs_dir or suite.runs_dir, data_dir, data_dir, from_data)
        results[name] = found
        # The same words from the folders as from the data alone: both give the same file.
        sources[name] = f"`{data_dir}` (curves.csv.gz, manifest.json)" if found else "no runs yet"
        if found:
            machines.append(machine_line(found, machine))
    evaluated = evaluate_claims(results, reps)
    machine = "; ".join(dict.fromkeys(machines)) or "no runs yet"
    lines = claims_markdown(evaluated, results, sources, reps, machine)
    os.makedirs(os.path.dirname(out_path) or ".", exist_ok=True)
    with open(out_path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return {
        "claims": {item["claim"].key: item["verdict"] for item in evaluated},
        "evaluated": evaluated,
        "sources": sources,
        "n_runs": sum(len(r) for r in results.values()),
    }
