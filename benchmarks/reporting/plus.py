"""The report of ``fair-classic-plus`` (benchmarks/PROTOCOL.md, amendment "Beyond the paper —
CBDQ+ and Munchausen DQN"): CBDQ+ against the fair trial's variants and M-DQN, its two
ablations, and M-DQN against DQN.

Per env, on the AUC score (primary) and the final score: P(CBDQ+ > X) for X in DQN, Double DQN,
Expected SARSA, M-DQN and CBDQ; P(CBDQ+ > CBDQ+ one category) and P(CBDQ+ > CBDQ+ shuffled
categories); P(M-DQN > DQN); each with its 95% CI and the exact two-sided Mann–Whitney p-value,
Holm-adjusted within its family per score (:data:`FAMILIES`: 15, 6 and 3 comparisons; a
comparison without data counts as p = 1, so a partial family is adjusted as the complete one).

The fair trial's DQN, Double DQN, Expected SARSA and CBDQ scores come from
``benchmarks/results/fair-classic/runs.csv`` (per-seed final and AUC; no curves) only when the
reproduction check's record (:mod:`benchmarks.reporting.reproduction`) says they reproduce.
When it says they differ, they come from the suite ``fair-classic-plus-baselines`` (the same
variants re-run on the plus commit); without a record they are not used yet. The report names
the source of every variant's scores.

Example:
    >>> {name: len(pairs) for name, pairs in FAMILIES.items()}
    {'CBDQ+ against the others': 15, 'the ablation question': 6, 'M-DQN against DQN': 3}
"""

from __future__ import annotations

import csv
import math
import os
from typing import Any

import numpy as np

from benchmarks.core.stats import (
    DEFAULT_BOOTSTRAP_SEED,
    DEFAULT_REPS,
    HOLM_ALPHA,
    MIN_RUNS_FOR_CI,
    format_p,
    holm_adjust,
    iqm_text,
    mann_whitney_p,
    poi_words,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from benchmarks.reporting import reproduction
from benchmarks.reporting.builder import gather, machine_line, write_csv
from benchmarks.reporting.plots import plot_curves
from benchmarks.reporting.tuned_section import tuned_section
from benchmarks.suites import TUNED_DIR, TunedConfigError, get_suite, load_tuned

PLUS_SUITE = "fair-classic-plus"
FAIR_SUITE = "fair-classic"
RERUN_SUITE = "fair-classic-plus-baselines"
FAIR_BASELINES = ("DQN", "Double DQN", "Expected SARSA", "CBDQ")
ENVS = ("CartPole-v1", "Acrobot-v1", "LunarLander-v3")
SCORES = (("auc", "AUC (primary)"), ("final", "final"))
OTHERS = ("DQN", "Double DQN", "Expected SARSA", "M-DQN", "CBDQ")
ABLATIONS = ("CBDQ+ one category", "CBDQ+ shuffled categories")
FAMILIES: dict[str, tuple[tuple[str, str, str], ...]] = {
    "CBDQ+ against the others": tuple(("CBDQ+", x, env) for env in ENVS for x in OTHERS),
    "the ablation question": tuple(("CBDQ+", a, env) for env in ENVS for a in ABLATIONS),
    "M-DQN against DQN": tuple(("M-DQN", "DQN", env) for env in ENVS),
}
# The CBDQ+ options its study chose, and M-DQN's knobs (flag names of the exported flags).
PLUS_OPTIONS = ("belief-credit", "credit-horizon", "credit-temperature", "fusion", "fusion-n0")
CBDQ_KNOBS = ("beta-final", "beta-fraction", "n-categories", "smoothing", "temperature-start")
MDQN_KNOBS = ("munchausen-alpha", "munchausen-tau")

Scores = dict[tuple[str, str, int], dict[str, float]]


def read_runs_csv(path: str, variants: tuple[str, ...]) -> Scores:
    """(env, variant, seed) -> final and AUC from a published ``runs.csv`` (its 3 decimals)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return {
            (row["env"], row["variant"], int(row["seed"])): {
                "final": float(row["final_eval_return"]),
                "auc": float(row["auc_eval_return"]),
            }
            for row in csv.DictReader(fh)
            if row["variant"] in variants
        }


def baseline_source(record: dict[str, Any] | None, runs_csv: str) -> tuple[str, str]:
    """(mode, words): ``fair-classic`` (the check reproduced), ``rerun`` (it differed) or
    ``none`` (no check yet)."""
    if record is None:
        return "none", (
            "not used yet: the reproduction check has not been run, and the fair trial's runs "
            "are compared only once it passes (PROTOCOL.md)"
        )
    if record.get("reproduces"):
        return "fair-classic", (
            f"`{runs_csv}` (per-seed final and AUC, no curves): the reproduction check on "
            f"commit `{record.get('commit')}` reproduced them"
        )
    return "rerun", (
        f"the suite `{RERUN_SUITE}`, re-run on the plus commit, because the reproduction check "
        f"on commit `{record.get('commit')}` did not reproduce `{runs_csv}`; the old runs are "
        "not used"
    )


def _scores_of(results: list[Any]) -> Scores:
    return {r.key: {"final": r.final, "auc": r.auc()} for r in results}


def _values(scores: Scores, env: str, variant: str, score: str) -> np.ndarray:
    rows = sorted((k[2], v[score]) for k, v in scores.items() if k[:2] == (env, variant))
    array = np.array([v for _, v in rows], dtype=np.float64)
    return array[np.isfinite(array)]


def comparisons(scores: Scores, reps: int) -> dict[tuple[str, str, str, str], dict[str, Any]]:
    """(family, x, y, env, score) -> P(x > y), its CI, n, p and Holm-adjusted p."""
    out: dict[Any, dict[str, Any]] = {}
    for family, pairs in FAMILIES.items():
        for score, _ in SCORES:
            rows = []
            for x_name, y_name, env in pairs:
                x = _values(scores, env, x_name, score)
                y = _values(scores, env, y_name, score)
                row: dict[str, Any] = {"n": (len(x), len(y)), "family": family, "size": len(pairs)}
                if len(x) and len(y):
                    row["poi"] = probability_of_improvement(x[:, None], y[:, None])
                    row["ci"] = (
                        stratified_bootstrap_ci(
                            probability_of_improvement, x[:, None], y[:, None], reps=reps
                        )
                        if min(len(x), len(y)) >= MIN_RUNS_FOR_CI
                        else (math.nan, math.nan)
                    )
                    row["p"] = mann_whitney_p(x, y)
                out[x_name, y_name, env, score] = row
                rows.append(row)
            tested = [r for r in rows if math.isfinite(r.get("p", math.nan))]
            padded = [r["p"] for r in tested] + [1.0] * (len(rows) - len(tested))
            for r, adj in zip(tested, holm_adjust(padded) if padded else [], strict=False):
                r["holm"] = adj
                r["tested"] = len(tested)
    return out


def _comparison_words(row: dict[str, Any]) -> str:
    if "poi" not in row:
        return f"not available (n = {row['n'][0]} vs {row['n'][1]})"
    words = poi_words(row["poi"], row["ci"], row["n"], holm=(row["holm"], row["size"]))
    if row["tested"] < row["size"]:
        words += f" [{row['tested']} of {row['size']} tested so far; untested count as p = 1]"
    return words


def chosen_options(env: str, tuned_dir: str) -> list[str]:
    """What the CBDQ+ and M-DQN studies' best trials chose on ``env``, as table cells."""
    cells = []
    for variant, knobs in (("CBDQ+", PLUS_OPTIONS + CBDQ_KNOBS), ("M-DQN", MDQN_KNOBS)):
        try:
            data = load_tuned(env, variant, tuned_dir)
        except TunedConfigError:
            cells.append("not tuned yet")
            continue
        flags = data["flags"]
        chosen = [
            f"{k} {flags[k]:.4g}" if isinstance(flags[k], float) else f"{k} {flags[k]}"
            for k in knobs
            if k in flags
        ]
        if variant == "CBDQ+":
            credit = flags.get("belief-credit", "frequency")
            fusion = flags.get("fusion", "fixed")
            neither = credit == "frequency" and fusion == "fixed"
            chosen.insert(0, "neither option (CBDQ's space)" if neither else "uses an option")
        cells.append(", ".join(chosen) + f" (trial {data.get('best_trial')})")
    return cells


def build_plus_report(
    runs_dir: str | None = None,
    out_dir: str | None = None,
    reps: int = DEFAULT_REPS,
    commands: tuple[str, ...] = (),
    notes: str = "",
    from_data: bool = False,
    data_dir: str | None = None,
    record_path: str = reproduction.RECORD_PATH,
    preliminary_path: str = reproduction.PRELIMINARY_PATH,
    runs_csv: str | None = None,
    tuned_dir: str = TUNED_DIR,
    rerun_dir: str | None = None,
) -> dict[str, Any]:
    """Write the plus report (REPORT.md, runs.csv, curves, the published data) into
    ``out_dir``; return its numbers."""
    suite = get_suite(PLUS_SUITE)
    out_dir = out_dir or suite.results_dir
    os.makedirs(out_dir, exist_ok=True)
    runs_dir = runs_dir or suite.runs_dir
    runs_csv = runs_csv or os.path.join(get_suite(FAIR_SUITE).results_dir, "runs.csv")
    results, machine, source = gather(suite, runs_dir, out_dir, data_dir or out_dir, from_data)
    write_csv(results, suite, os.path.join(out_dir, "runs.csv"))
    scores = _scores_of(results)
    own = "published data" if source == "data" else "run folders"
    sources = {v.name: f"`{PLUS_SUITE}`'s runs ({own})" for v in suite.variants}
    record = reproduction.read_record(record_path)
    mode, words = baseline_source(record, runs_csv)
    if mode == "fair-classic":
        scores.update(read_runs_csv(runs_csv, FAIR_BASELINES))
    elif mode == "rerun":
        rerun = get_suite(RERUN_SUITE)
        rerun_out = rerun_dir or rerun.results_dir
        found, _, _ = gather(rerun, runs_dir, rerun_out, rerun_out, from_data)
        scores.update(_scores_of([r for r in found if r.variant in FAIR_BASELINES]))
    for name in FAIR_BASELINES:
        sources[name] = words
    table = comparisons(scores, reps)

    envs = list(ENVS)
    budgets = {e.env_id: e.total_timesteps for e in suite.envs}
    variants = [*FAIR_BASELINES[:3], "M-DQN", "CBDQ", "CBDQ+", *ABLATIONS]
    lines = [
        f"# Benchmark report: `{PLUS_SUITE}` suite",
        "",
        suite.description,
        "",
        f"- Runs of this suite: {len(results)} finished of {len(suite.runs())} declared.",
        f"- Seeds: {', '.join(map(str, sorted({r.seed for r in results}))) or 'none yet'} "
        f"(declared {suite.seeds[0]}–{suite.seeds[-1]}).",
        "- Budgets: " + ", ".join(f"{env} {budgets[env]:,} steps" for env in envs) + "; 10 "
        "greedy evaluations of 10 episodes.",
        f"- Machine: {machine_line(results, machine) if results else 'no runs yet'}.",
        "- Tuning: CBDQ+ and M-DQN had their own studies with the fair trial's 16 trials on "
        "tuning seeds 100–102, as DQN, Double DQN, Expected SARSA and CBDQ did; both searched "
        "a larger space than DQN's with those same trials (CBDQ+: CBDQ's knobs plus crediting "
        "and fusion; M-DQN: α and τ). The ablations are not tuned.",
        f"- Statistics (rliable): IQM over seeds with 95% stratified-bootstrap CIs ({reps:,} "
        f"resamples, seed {DEFAULT_BOOTSTRAP_SEED}); P(X > Y) with its CI (ties count one "
        "half); exact two-sided Mann–Whitney p-values, Holm-adjusted within each family per "
        f"score at α = {HOLM_ALPHA:g}: "
        + "; ".join(f"{name}, {len(pairs)} comparisons" for name, pairs in FAMILIES.items())
        + f". With n < {MIN_RUNS_FOR_CI} no CI is shown. *Better*/*worse* only where the CI "
        "excludes 0.5; otherwise *no difference shown at this budget*.",
        "",
    ]
    if commands:
        lines += ["## Commands", "", "```", *commands, "```", ""]
    lines += ["## Where each variant's scores come from", ""]
    lines += [f"- {name}: {sources[name]}." for name in variants]
    lines.append("")
    for score, title in SCORES:
        lines += [f"## {title} score (IQM [95% CI])", "", "| Variant | " + " | ".join(envs) + " |"]
        lines.append("|---" * (len(envs) + 1) + "|")
        for name in variants:
            cells = [
                iqm_text(_values(scores, env, name, score), reps, empty="not run yet (n = 0)")
                for env in envs
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    for family, pairs in FAMILIES.items():
        lines += [f"## {family[0].upper() + family[1:]}", ""]
        for score, title in SCORES:
            for x_name, y_name, env in pairs:
                row = table[x_name, y_name, env, score]
                lines.append(f"- {env}, {title}: P({x_name} > {y_name}): {_comparison_words(row)}.")
        lines.append("")
    auc_wins = [
        env
        for env in envs
        if (row := table["CBDQ+", "DQN", env, "auc"]).get("ci", (math.nan,))[0] > 0.5
        and min(row["n"]) >= MIN_RUNS_FOR_CI
    ]
    complete = all(min(table["CBDQ+", "DQN", env, "auc"]["n"]) >= 10 for env in envs)
    if auc_wins:
        decision = (
            f"CBDQ+ is better than DQN on the AUC score on {', '.join(auc_wins)}: "
            "`fair-mujoco-plus` runs (PROTOCOL.md, Decision rule)."
        )
    elif complete:
        decision = (
            "CBDQ+ is better than DQN on the AUC score on no classic env: `fair-mujoco-plus` "
            "is not run (PROTOCOL.md, Decision rule)."
        )
    else:
        decision = "not decided yet: CBDQ+ and DQN do not have all their runs on every env."
    lines += ["## Decision rule", "", decision, ""]
    lines += [
        "## What the studies chose",
        "",
        "CBDQ+'s space contains CBDQ's (crediting by frequency, fixed fusion); its best trial "
        "may choose neither option.",
        "",
        "| Env | CBDQ+ (options, then CBDQ's knobs) | M-DQN |",
        "|---|---|---|",
    ]
    for env in envs:
        lines.append(f"| {env} | " + " | ".join(chosen_options(env, tuned_dir)) + " |")
    lines.append("")
    preliminary = reproduction.read_record(preliminary_path)
    if preliminary is not None:
        lines += reproduction.record_markdown(preliminary)
    if record is not None:
        lines += reproduction.record_markdown(record)
    else:
        lines += [
            "## Reproduction check",
            "",
            "Not run yet: `python -m benchmarks.run --suite fair-classic --reproduce --into "
            "<scratch>` (DQN and CBDQ, CartPole-v1, seed 1000).",
            "",
        ]
    figures = []
    for env in envs:
        name = f"curves_{env}.png"
        if plot_curves(results, suite, env, os.path.join(out_dir, name)):
            figures.append(f"![{env}]({name})")
    if figures:
        lines += ["## Learning curves (this suite's runs)", "", *figures, ""]
    lines += tuned_section(suite, envs, tuned_dir)
    if notes:
        lines += [notes, ""]
    lines += [
        "Raw per-run numbers of this suite: [runs.csv](runs.csv); its curves: "
        "[curves.csv.gz](curves.csv.gz); each run's command, provenance and file hashes: "
        "[manifest.json](manifest.json)."
    ]
    with open(os.path.join(out_dir, "REPORT.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return {
        "n_runs": len(results),
        "comparisons": table,
        "sources": sources,
        "baseline_mode": mode,
        "source": source,
        "p_format": format_p,
    }
