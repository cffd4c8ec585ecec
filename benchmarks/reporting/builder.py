"""A suite's report: final and area-under-curve eval returns, IQM with stratified-bootstrap CIs,
probability of improvement with Holm-adjusted Mann–Whitney tests, learning curves, belief
heatmaps, SPS; from the run folders, or from the data published beside the report.

Two optional sections: early returns and late-stage spread of the training episodes (for suites
with ``Suite.stability_stats``), and where the time goes (when runs log ``perf/<section>_s``).

:func:`build_report` reads ``<runs-dir>/<suite>/<env>/<variant>/seed<k>/`` (``metrics.jsonl``
and the rest of the run folder) for whatever suite and scripts produced them, and writes into its
output folder: ``REPORT.md``, ``runs.csv`` (one row per run), ``curves_<env>.png`` and
``beliefs_<env>.png``, and publishes what it read as ``curves.csv.gz`` and ``manifest.json``
(:mod:`benchmarks.reporting.results_data`). Where the suite's run folders are absent (a fresh
clone), or with ``from_data``, it rebuilds the same report from those two files alone.

Beside each P(improvement), an exact Mann–Whitney U test of the per-seed scores, Holm-adjusted
within each verdict family (:mod:`benchmarks.reporting.significance`).

Statistics (rliable's definitions, benchmarks/PROTOCOL.md): ``rliable.metrics`` for the IQM and
the probability of improvement; the 95% CIs are percentile intervals of rliable's stratified
bootstrap (``rliable.library.get_interval_estimates``: runs resampled with replacement within each
environment; independently per algorithm for a pair), 10,000 resamples by default, with a stated
seed. With fewer than ``MIN_RUNS_FOR_CI`` runs a cell shows the range of the runs instead of a CI,
and the verdict says "better" or "worse" only where the P(improvement) CI excludes 0.5.

Example:
    >>> fmt(float("nan")), fmt(2.345, 2)
    ('n/a', '2.35')
"""

from __future__ import annotations

import csv
import math
import os
from fractions import Fraction
from typing import Any

import numpy as np

from benchmarks.core.provenance import machine_description
from benchmarks.core.stats import (
    DEFAULT_BOOTSTRAP_SEED,
    DEFAULT_REPS,
    MIN_RUNS_FOR_CI,
    iqm,
    poi_words,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from benchmarks.reporting import results_data
from benchmarks.reporting.ablations import categories_section
from benchmarks.reporting.plots import plot_beliefs, plot_curves, plot_training_curves
from benchmarks.reporting.significance import Comparisons, family_tests, groups, holm_markdown
from benchmarks.reporting.tuned_section import tuned_section
from benchmarks.reporting.windows import WINDOW_COLUMNS, window_columns, windows_markdown
from benchmarks.run_folders import STAGE_FRACTION, TRAIN_KEY, RunResult, sample_std
from benchmarks.suites import TUNED_DIR, Suite
from cleanrl_cbd.utils.runlog import PROVENANCE_FILE

# Known timing sections in loop order; others go after them, and "eval" always last.
PERF_SECTIONS = ("categorize", "act", "env", "observe", "bootstrap", "update")
EVAL_SECTION = "eval"


# ---------------------------------------------------------------------------- statistics


def score_matrix(results: list[RunResult], variant: str, envs: list[str], key: str) -> np.ndarray:
    """(runs, tasks) matrix of a metric for one variant; runs are matched by seed order."""
    columns = []
    for env in envs:
        rows = sorted(
            (r for r in results if r.variant == variant and r.env_id == env), key=lambda r: r.seed
        )
        if key == "final":
            columns.append([r.final for r in rows])
        else:
            columns.append([r.auc() for r in rows])
    n = min((len(c) for c in columns), default=0)
    if n == 0:
        return np.zeros((0, len(envs)))
    return np.array([c[:n] for c in columns], dtype=np.float64).T


def _finite(values: list[float]) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    return array[np.isfinite(array)]


def _iqm_with_ci(values: np.ndarray, runs: int, reps: int) -> dict[str, Any]:
    """IQM over runs and its stratified-bootstrap CI; ``n`` of ``runs`` had a finite value."""
    if not len(values):
        return {"value": math.nan, "ci": (math.nan, math.nan), "n": 0, "runs": runs}
    scores = values[:, None]
    return {
        "value": iqm(scores),
        "ci": stratified_bootstrap_ci(iqm, scores, reps=reps),
        "n": len(values),
        "runs": runs,
    }


def _seed_std_with_ci(values: np.ndarray, runs: int, reps: int) -> dict[str, Any]:
    """Std (ddof=1) over seeds, with a bootstrap CI that resamples seeds with replacement."""
    if len(values) < 2:
        return {"value": math.nan, "ci": (math.nan, math.nan), "n": len(values), "runs": runs}
    return {
        "value": sample_std(values),
        "ci": stratified_bootstrap_ci(lambda s: sample_std(s[:, 0]), values[:, None], reps=reps),
        "n": len(values),
        "runs": runs,
    }


def stability_stats(
    results: list[RunResult], suite: Suite, envs: list[str], budgets: dict[str, int], reps: int
) -> dict[str, Any]:
    """Early AUC, late within-run std, late mean and its spread over seeds, per env and variant;
    and P(CBD early AUC > baseline early AUC) per baseline and env. NaNs are left out."""
    table: dict[str, dict[str, dict[str, Any]]] = {}
    early: dict[tuple[str, str], np.ndarray] = {}
    for env in envs:
        budget = budgets[env]
        table[env] = {}
        for variant in suite.variants:
            rows = [r for r in results if r.env_id == env and r.variant == variant.name]
            if not rows:
                continue
            rows.sort(key=lambda r: r.seed)
            early[env, variant.name] = _finite([r.early_auc(budget) for r in rows])
            late_std = _finite([r.late_std(budget) for r in rows])
            late_mean = _finite([r.late_mean(budget) for r in rows])
            table[env][variant.name] = {
                "early_auc": _iqm_with_ci(early[env, variant.name], len(rows), reps),
                "late_std": _iqm_with_ci(late_std, len(rows), reps),
                "late_mean": _iqm_with_ci(late_mean, len(rows), reps),
                "late_mean_seed_std": _seed_std_with_ci(late_mean, len(rows), reps),
            }
    poi: dict[str, dict[str, dict[str, Any]]] = {}
    for baseline in suite.baselines:
        for env in envs:
            x = early.get((env, suite.cbd), np.zeros(0))
            y = early.get((env, baseline), np.zeros(0))
            if len(x) and len(y):
                poi.setdefault(baseline, {})[env] = {
                    "value": probability_of_improvement(x[:, None], y[:, None]),
                    "ci": stratified_bootstrap_ci(
                        probability_of_improvement, x[:, None], y[:, None], reps=reps
                    ),
                    "n": (len(x), len(y)),
                }
    return {"fraction": STAGE_FRACTION, "table": table, "poi": poi}


def perf_sections(perfs: list[dict[str, float]]) -> list[str]:
    """The sections of the given timings: known ones in loop order, then the rest, eval last."""
    seen = {s for p in perfs for s in p}
    known = [s for s in PERF_SECTIONS if s in seen]
    other = sorted(seen - set(PERF_SECTIONS) - {EVAL_SECTION})
    return known + other + ([EVAL_SECTION] if EVAL_SECTION in seen else [])


def perf_table(
    results: list[RunResult], suite: Suite, envs: list[str]
) -> dict[str, dict[str, dict[str, Any]]]:
    """Per env and variant: the median seconds per section over the runs that logged timings,
    and each non-eval section's median as a percent of the sum of the non-eval medians."""
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for env in envs:
        for variant in suite.variants:
            perfs = [
                r.perf for r in results if r.env_id == env and r.variant == variant.name and r.perf
            ]
            if not perfs:
                continue
            median = {
                s: float(np.median([p[s] for p in perfs if s in p])) for s in perf_sections(perfs)
            }
            train_total = sum(v for s, v in median.items() if s != EVAL_SECTION)
            share = {
                s: 100.0 * v / train_total if train_total > 0 else math.nan
                for s, v in median.items()
                if s != EVAL_SECTION
            }
            table.setdefault(env, {})[variant.name] = {
                "n": len(perfs),
                "median": median,
                "share": share,
                "train_total": train_total,
            }
    return table


# ---------------------------------------------------------------------------- report
def machine_line(results: list[RunResult], fallback: str) -> str:
    """The machines the runs record (their ``provenance.json``), with how many runs ran on
    each; ``fallback`` (the machine that read the run folders) when any run records none.

    Example:
        >>> prov = {"nproc": 2, "cpu_model": "AMD EPYC 7B13", "torch": "2.5.1+cpu"}
        >>> run = RunResult("E", "V", 0, "", np.zeros(0), np.zeros(0), 1.0, True,
        ...                 record={"provenance": {"source": "provenance.json", **prov}})
        >>> machine_line([run, run], "unused")
        'as each run records it: 2 cores (AMD EPYC 7B13), torch 2.5.1+cpu (2 runs)'
    """
    machines: dict[str, int] = {}
    for r in results:
        prov = r.record.get("provenance") or {}
        if prov.get("source") != PROVENANCE_FILE:
            return fallback
        name = f"{prov.get('nproc', '?')} cores ({prov.get('cpu_model', 'unknown CPU')}), "
        name += f"torch {prov.get('torch', '?')}"
        machines[name] = machines.get(name, 0) + 1
    if not machines:
        return fallback
    listed = [f"{name} ({n} run{'s' if n > 1 else ''})" for name, n in machines.items()]
    return "as each run records it: " + "; ".join(listed)


def fmt(x: float, digits: int = 1) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


STABILITY_COLUMNS = [
    "early_auc_train_return",
    "late_mean_train_return",
    "late_std_train_return",
    "n_early_episodes",
    "n_late_episodes",
]


def write_csv(results: list[RunResult], suite: Suite, path: str) -> None:
    """One row per run; the training-episode columns only for suites with ``stability_stats``."""
    budgets = {e.env_id: e.total_timesteps for e in suite.envs}
    header = [
        "env",
        "variant",
        "seed",
        "budget",
        "final_eval_return",
        "auc_eval_return",
        "sps",
        "n_evals",
        "run_dir",
    ]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(
            header
            + (STABILITY_COLUMNS if suite.stability_stats else [])
            + (WINDOW_COLUMNS if suite.early_fraction else [])
        )
        for r in sorted(results, key=lambda r: (r.env_id, r.variant, r.seed)):
            budget = budgets[r.env_id]
            row = [
                r.env_id,
                r.variant,
                r.seed,
                budget,
                f"{r.final:.3f}",
                f"{r.auc():.3f}",
                f"{r.sps:.0f}",
                len(r.eval_returns),
                results_data.shown_dir(r.run_dir),
            ]
            if suite.stability_stats:
                row += [
                    f"{r.early_auc(budget):.3f}",
                    f"{r.late_mean(budget):.3f}",
                    f"{r.late_std(budget):.3f}",
                    len(r.early_returns(budget)),
                    len(r.late_returns(budget)),
                ]
            if suite.early_fraction:
                row += window_columns(r, budget, suite.early_fraction)
            writer.writerow(row)


def gather(
    suite: Suite, runs_dir: str, out_dir: str, data_dir: str, from_data: bool = False
) -> tuple[list[RunResult], str, str]:
    """The runs to report, in the suite's order; the machine line for runs that record none;
    and where the runs came from (``"runs"`` or ``"data"``).

    With ``from_data``, or when no run folder of the suite is under ``runs_dir``, the runs are
    the data published in ``data_dir``. Otherwise they are the folders' runs in place of the
    published ones of the same (env, variant, seed) and beside the others (a suite made on
    several machines adds its runs as they come), and that union is published into
    ``out_dir`` (:func:`benchmarks.reporting.results_data.publish`)."""
    manifest: dict[str, Any] | None = None
    published: list[RunResult] = []
    if results_data.has_published(data_dir):
        manifest, published = results_data.read_published(data_dir)
        if manifest["suite"] != suite.name:
            raise results_data.PublishedDataError(
                f"{data_dir} holds the data of suite {manifest['suite']!r}, not {suite.name!r}"
            )
    if from_data and manifest is None:
        raise results_data.PublishedDataError(
            f"--from-data: no {results_data.MANIFEST} in {data_dir}"
        )
    found = [] if from_data else results_data.collect(suite, runs_dir, describe=True)
    if manifest is not None and not found:
        return results_data.merge(published, [], suite), manifest["report_machine"], "data"
    results = results_data.merge(published, found, suite)
    machine = machine_description()
    if results:
        results_data.publish(results, suite.name, out_dir, machine)
    return results, machine, "runs"


def build_report(
    suite: Suite,
    runs_dir: str,
    out_dir: str,
    reps: int = DEFAULT_REPS,
    commands: tuple[str, ...] = (),
    notes: str = "",
    tuned_dir: str = TUNED_DIR,
    from_data: bool = False,
    data_dir: str | None = None,
) -> dict[str, Any]:
    """Write REPORT.md, runs.csv and the PNGs; return the numbers in a dict. A tuned suite's
    report lists the configurations in ``tuned_dir`` that its runs used.

    The runs come from their folders under ``runs_dir``, which also publishes them into
    ``out_dir`` (``curves.csv.gz``, ``manifest.json``), or, with ``from_data`` or without
    folders, from the data published in ``data_dir`` (default ``out_dir``); see
    :func:`gather`. Both give the same report for the same runs."""
    os.makedirs(out_dir, exist_ok=True)
    data_dir = data_dir or out_dir
    results, machine, source = gather(suite, runs_dir, out_dir, data_dir, from_data)
    budgets = {e.env_id: e.total_timesteps for e in suite.envs}
    envs = [e.env_id for e in suite.envs if any(r.env_id == e.env_id for r in results)]
    write_csv(results, suite, os.path.join(out_dir, "runs.csv"))

    table: dict[str, dict[str, dict[str, Any]]] = {}
    for env in envs:
        table[env] = {}
        for variant in suite.variants:
            rows = [r for r in results if r.env_id == env and r.variant == variant.name]
            if not rows:
                continue
            entry: dict[str, Any] = {"n": len(rows)}
            for key in ("final", "auc"):
                scores = score_matrix(results, variant.name, [env], key)
                entry[key] = iqm(scores)
                entry[f"{key}_ci"] = stratified_bootstrap_ci(iqm, scores, reps=reps)
                entry[f"{key}_range"] = (float(np.min(scores)), float(np.max(scores)))
            entry["sps"] = float(np.median([r.sps for r in rows]))
            table[env][variant.name] = entry

    poi: dict[str, dict[str, Any]] = {}
    for baseline in suite.baselines:
        for key in ("final", "auc"):
            per_env = {}
            for env in envs:
                x = score_matrix(results, suite.cbd, [env], key)
                y = score_matrix(results, baseline, [env], key)
                if len(x) and len(y):
                    per_env[env] = (
                        probability_of_improvement(x, y),
                        stratified_bootstrap_ci(probability_of_improvement, x, y, reps=reps),
                        (len(x), len(y)),
                    )
            poi.setdefault(baseline, {})[key] = per_env

    families = groups(suite)
    samples = {}
    for baseline in suite.baselines:
        for key in ("final", "auc"):
            for env in poi[baseline][key]:
                x = score_matrix(results, suite.cbd, [env], key)
                y = score_matrix(results, baseline, [env], key)
                samples[baseline, key, env] = (x[:, 0], y[:, 0])
    tests = family_tests(families, samples)

    # The baseline the CBD variant differs from only by its CBD flags is the first one. The
    # runner starts a seed's variants side by side, so the CBD and baseline runs of one seed
    # share the machine's load: the median of the per-seed ratios is the robust figure on a
    # shared machine; the ratio of the medians is reported beside it.
    sps_ratio: dict[str, float] = {}
    sps_ratio_of_medians: dict[str, float] = {}
    for env in envs:
        cbd = table[env].get(suite.cbd, {}).get("sps")
        base = [b for b in suite.baselines if b in table[env]]
        if cbd and base:
            sps_ratio_of_medians[env] = cbd / table[env][base[0]]["sps"]
            by_seed = {r.seed: r.sps for r in results if r.env_id == env and r.variant == base[0]}
            paired = [
                r.sps / by_seed[r.seed]
                for r in results
                if r.env_id == env and r.variant == suite.cbd and r.seed in by_seed
            ]
            sps_ratio[env] = float(np.median(paired))

    figures = {}
    for env in envs:
        slug = env.replace("/", "-")
        if plot_curves(results, suite, env, os.path.join(out_dir, f"curves_{slug}.png")):
            figures.setdefault(env, []).append(f"curves_{slug}.png")
        train_png = f"training_{slug}.png"
        if suite.stability_stats and plot_training_curves(
            results, suite, env, budgets[env], os.path.join(out_dir, train_png)
        ):
            figures.setdefault(env, []).append(train_png)
        cbd_runs = sorted(
            (r for r in results if r.env_id == env and r.variant == suite.cbd), key=lambda r: r.seed
        )
        # The store's summary comes with the run (its folder's beliefs.npz, or the published
        # manifest), so both sources draw the same heatmap.
        for r in cbd_runs:
            beliefs = r.record.get("beliefs")
            if beliefs is not None:
                title = f"{env}, {suite.cbd} seed {r.seed}\nP_k(a) per category, end of training"
                if plot_beliefs(beliefs, title, os.path.join(out_dir, f"beliefs_{slug}.png")):
                    figures.setdefault(env, []).append(f"beliefs_{slug}.png")
                break

    stability = None
    if suite.stability_stats:
        stability = stability_stats(results, suite, envs, budgets, reps)
    perf = perf_table(results, suite, envs)
    categories_lines, categories = categories_section(suite, envs, poi, holm=tests)
    tuned_lines = tuned_section(suite, envs, tuned_dir) if suite.tuned else []

    lines = _markdown(
        suite,
        results,
        envs,
        budgets,
        table,
        poi,
        (sps_ratio, sps_ratio_of_medians),
        figures,
        commands,
        notes,
        reps,
        stability=stability,
        perf=perf,
        categories_lines=categories_lines,
        tuned_lines=tuned_lines,
        machine=machine,
        tests_lines=holm_markdown(suite, envs, families, tests),
        tests=tests,
    )
    with open(os.path.join(out_dir, "REPORT.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return {
        "table": table,
        "poi": poi,
        "sps_ratio": sps_ratio,
        "sps_ratio_of_medians": sps_ratio_of_medians,
        "n_runs": len(results),
        "figures": figures,
        "stability": stability,
        "perf": perf,
        "categories": categories,
        "tests": tests,
        "source": source,
    }


def _markdown(
    suite,
    results,
    envs,
    budgets,
    table,
    poi,
    sps_ratio,
    figures,
    commands,
    notes,
    reps,
    stability: dict[str, Any] | None = None,
    perf: dict[str, dict[str, dict[str, Any]]] | None = None,
    categories_lines: list[str] | None = None,
    tuned_lines: list[str] | None = None,
    machine: str = "",
    tests_lines: list[str] | None = None,
    tests: Comparisons | None = None,
) -> list[str]:
    seeds = sorted({r.seed for r in results})
    expected = len(suite.runs())
    lines = [
        f"# Benchmark report: `{suite.name}` suite",
        "",
        suite.description,
        "",
        f"- Runs: {len(results)} finished of {expected} declared "
        f"({len(suite.variants)} variants × {len(suite.envs)} envs × {len(suite.seeds)} seeds).",
        f"- Seeds: {', '.join(map(str, seeds))}.",
        "- Budgets: "
        + ", ".join(f"{e.env_id} {e.total_timesteps:,} steps" for e in suite.envs)
        + ".",
        f"- Machine: {machine or machine_description()}.",
        "- Score: `eval/episodic_return`, the mean greedy return over the script's eval episodes "
        "on separate eval envs. *Final* is the last evaluation (at the budget); *AUC* is the "
        "area under the eval curve divided by the budget (the mean return over training).",
        f"- Statistics (rliable): IQM over seeds with 95% stratified-bootstrap CIs ({reps:,} "
        f"resamples, numpy's global generator seeded with {DEFAULT_BOOTSTRAP_SEED}); "
        "P(improvement) is the "
        f"probability that a random {suite.cbd} run beats a random run of the other variant "
        f"(ties count one half), with its bootstrap CI. n is the number of runs; with n < "
        f"{MIN_RUNS_FOR_CI} no CI is shown, only the range of the runs.",
        "",
    ]
    if commands:
        lines += ["## Commands", "", "```"] + list(commands) + ["```", ""]
    for key, title in (("final", "Final eval return"), ("auc", "Area under the eval curve")):
        lines += [f"## {title} (IQM [95% CI])", ""]
        header = "| Variant | " + " | ".join(envs) + " |"
        lines += [header, "|---" * (len(envs) + 1) + "|"]
        for variant in suite.variants:
            cells = []
            for env in envs:
                e = table[env].get(variant.name)
                cells.append("–" if e is None else _iqm_cell(e, key))
            lines.append(f"| {variant.name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        f"## Probability that {suite.cbd} improves on each baseline",
        "",
        "| Baseline | Score | " + " | ".join(envs) + " |",
        "|---|---" + "|---" * len(envs) + "|",
    ]
    for baseline, per_key in poi.items():
        for key, per_env in per_key.items():
            cells = []
            for env in envs:
                if env in per_env:
                    p, (lo, hi), (nx, ny) = per_env[env]
                    if min(nx, ny) < MIN_RUNS_FOR_CI:
                        cells.append(f"{p:.2f} (n={nx} vs {ny}; no CI: n < {MIN_RUNS_FOR_CI})")
                    else:
                        cells.append(f"{p:.2f} [{lo:.2f}, {hi:.2f}] (n={nx} vs {ny})")
                else:
                    cells.append("–")
            lines.append(f"| {baseline} | {key} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "P > 0.5 favours the CBD variant; a CI that contains 0.5 is no evidence either way.",
        "",
    ]
    lines += tests_lines or []
    if stability is not None:
        lines += _stability_markdown(suite, envs, budgets, stability, reps)
    if suite.early_fraction:
        lines += windows_markdown(suite, results, envs, reps)
    lines += [
        "## Throughput (median SPS over runs, eval time excluded)",
        "",
        "| Variant | " + " | ".join(envs) + " |",
        "|---" * (len(envs) + 1) + "|",
    ]
    for variant in suite.variants:
        cells = [fmt(table[env].get(variant.name, {}).get("sps", math.nan), 0) for env in envs]
        lines.append(f"| {variant.name} | " + " | ".join(cells) + " |")
    sps_ratio, sps_ratio_of_medians = sps_ratio
    if suite.tuned:  # each variant runs its own tuned settings: different workloads
        lines += [
            "",
            "Each variant runs its own tuned configuration (batch size, network, updates per "
            "step differ), so these SPS compare different workloads and say nothing about "
            "CBD's own cost; `benchmarks/results/speed.md` measures that on equal settings.",
        ]
    elif sps_ratio:
        base = suite.baselines[0]
        lines += [
            "",
            f"{suite.cbd}/{base} SPS ratio (same settings, same suite run; the median over seeds "
            "of the ratio between the two runs of one seed, which the runner starts together): "
            + ", ".join(f"{env} {ratio:.2f}" for env, ratio in sps_ratio.items())
            + ". Ratio of the median SPS: "
            + ", ".join(f"{env} {ratio:.2f}" for env, ratio in sps_ratio_of_medians.items())
            + ".",
        ]
    lines.append("")
    if perf:
        lines += _perf_markdown(suite, envs, perf)
    if figures:
        lines += ["## Figures", ""]
        for env, files in figures.items():
            for f in files:
                lines.append(f"![{env} {f}]({f})")
            lines.append("")
    lines += categories_lines or []
    verdict = _verdict(suite, envs, table, poi, tests or {})
    lines += ["## Verdict", ""] + verdict + [""]
    lines += tuned_lines or []
    if notes:
        lines += [notes, ""]
    lines += [
        "Raw per-run numbers: [runs.csv](runs.csv). Every evaluation and training-episode "
        "return: [curves.csv.gz](curves.csv.gz); each run's configuration, command, "
        "provenance and the SHA-256 of its files: [manifest.json](manifest.json)."
    ]
    return lines


def _n_note(stat: dict[str, Any]) -> str:
    """``n=3``, or ``n=2 of 3`` when some runs had no value (NaN) and were left out."""
    return f"n={stat['n']}" if stat["n"] == stat["runs"] else f"n={stat['n']} of {stat['runs']}"


def _stat_cell(stat: dict[str, Any] | None) -> str:
    if stat is None:
        return "–"
    if stat["n"] < MIN_RUNS_FOR_CI:
        return f"{fmt(stat['value'])} ({_n_note(stat)}; no CI: n < {MIN_RUNS_FOR_CI})"
    lo, hi = stat["ci"]
    return f"{fmt(stat['value'])} [{fmt(lo)}, {fmt(hi)}] ({_n_note(stat)})"


def _stability_markdown(
    suite: Suite, envs: list[str], budgets: dict[str, int], stability: dict[str, Any], reps: int
) -> list[str]:
    frac = stability["fraction"]
    table = stability["table"]
    share = str(Fraction(frac).limit_denominator(100))
    windows = "; ".join(
        f"{env}: early ≤ {frac * budgets[env]:,.0f}, late > {(1 - frac) * budgets[env]:,.0f} steps"
        for env in envs
    )
    lines = [
        "## Early returns and late-stage spread (training episodes)",
        "",
        f"From the training episodes (`{TRAIN_KEY}`, the undiscounted return of each episode, "
        "logged at the step it ends; for Atari the raw game score), because evaluations are "
        f"too sparse for this. The windows are the first and the last {share} of the budget "
        f"(`STAGE_FRACTION`), by the step at which an episode ends ({windows}).",
        "",
        "- *Early AUC*: a run's mean training-episode return over the episodes that end in the "
        "early window (an episode-weighted area under its training curve there); higher means "
        "faster initial learning.",
        "- *Late within-run std*: the standard deviation (ddof=1) of a run's training-episode "
        "returns in the late window.",
        "- *Late mean*: a run's mean training-episode return in the late window.",
        "- *Across-seed std of the late mean*: the standard deviation (ddof=1) over seeds of "
        f"the late mean, with a 95% bootstrap CI over seeds ({reps} resamples of the seeds "
        "with replacement; with few seeds the interval is wide and sits low, since a "
        "resample repeats seeds).",
        f"- {suite.stability_claim or 'The paper makes no claim about these statistics here.'} "
        "Read the spread next to the late mean: a policy that scores less can also vary less.",
        "- IQMs have 95% stratified-bootstrap CIs. n counts the runs with a value: a run "
        "without episodes in a window (or with fewer than two, for a std) is NaN and left out.",
        "",
    ]
    for key, title in (
        ("early_auc", "Early AUC (IQM [95% CI]; higher is faster initial learning)"),
        ("late_std", "Late within-run std (IQM [95% CI]; lower is steadier)"),
        ("late_mean", "Late mean (IQM [95% CI])"),
        (
            "late_mean_seed_std",
            "Across-seed std of the late mean (std [95% CI]; lower is steadier)",
        ),
    ):
        lines += [f"### {title}", "", "| Variant | " + " | ".join(envs) + " |"]
        lines.append("|---" * (len(envs) + 1) + "|")
        for variant in suite.variants:
            cells = [_stat_cell(table[env].get(variant.name, {}).get(key)) for env in envs]
            lines.append(f"| {variant.name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        f"### Probability that {suite.cbd}'s early AUC beats each baseline's",
        "",
        "| Baseline | " + " | ".join(envs) + " |",
        "|---" * (len(envs) + 1) + "|",
    ]
    for baseline in suite.baselines:
        cells = []
        for env in envs:
            entry = stability["poi"].get(baseline, {}).get(env)
            if entry is None:
                cells.append("–")
                continue
            lo, hi = entry["ci"]
            nx, ny = entry["n"]
            if min(nx, ny) < MIN_RUNS_FOR_CI:
                cells.append(f"{entry['value']:.2f} (n={nx} vs {ny}; no CI: n < {MIN_RUNS_FOR_CI})")
            else:
                cells.append(f"{entry['value']:.2f} [{lo:.2f}, {hi:.2f}] (n={nx} vs {ny})")
        lines.append(f"| {baseline} | " + " | ".join(cells) + " |")
    lines += ["", "P > 0.5 favours higher early returns for the CBD variant.", ""]
    return lines


def _perf_markdown(
    suite: Suite, envs: list[str], perf: dict[str, dict[str, dict[str, Any]]]
) -> list[str]:
    lines = [
        "## Where the time goes (median seconds per run)",
        "",
        "Seconds each section of the training loop took in a run (its last `perf/<section>_s` "
        "record), median over the runs of a variant. The percent is the section's median as a "
        "share of the sum of the non-eval medians (the *train* column); *eval* (the greedy "
        "evaluations) is left out of the shares, as it is of SPS.",
        "",
    ]
    for env in envs:
        rows = perf.get(env)
        if not rows:
            continue
        sections = perf_sections([entry["median"] for entry in rows.values()])
        train = [s for s in sections if s != EVAL_SECTION]
        header = ["Variant", "n", *train, "train"] + (
            [EVAL_SECTION] if EVAL_SECTION in sections else []
        )
        lines += [f"### {env}", "", "| " + " | ".join(header) + " |"]
        lines.append("|---" * len(header) + "|")
        for variant in suite.variants:
            entry = rows.get(variant.name)
            if entry is None:
                continue
            cells = [variant.name, str(entry["n"])]
            for s in train:
                if s in entry["median"]:
                    cells.append(f"{fmt(entry['median'][s])} ({fmt(entry['share'][s], 0)}%)")
                else:
                    cells.append("–")
            cells.append(fmt(entry["train_total"]))
            if EVAL_SECTION in sections:
                cells.append(fmt(entry["median"].get(EVAL_SECTION, math.nan)))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _iqm_cell(entry: dict[str, Any], key: str) -> str:
    """``IQM [CI] (n=…)``, or with fewer than ``MIN_RUNS_FOR_CI`` runs the range instead."""
    if entry["n"] < MIN_RUNS_FOR_CI:
        lo, hi = entry[f"{key}_range"]
        return (
            f"{fmt(entry[key])} (n={entry['n']}; range {fmt(lo)}–{fmt(hi)}, "
            f"no CI: n < {MIN_RUNS_FOR_CI})"
        )
    lo, hi = entry[f"{key}_ci"]
    return f"{fmt(entry[key])} [{fmt(lo)}, {fmt(hi)}] (n={entry['n']})"


def _verdict(suite: Suite, envs: list[str], table, poi, tests: Comparisons) -> list[str]:
    """One line per env and other variant, on the final score and the AUC, each with its
    Holm-adjusted test where there is one."""
    out = []
    for env in envs:
        cbd = table[env].get(suite.cbd)
        if cbd is None:
            continue
        for other in suite.baselines:
            if other not in table[env]:
                continue
            parts = []
            for key, name in (("final", "final"), ("auc", "AUC")):
                entry = poi.get(other, {}).get(key, {}).get(env)
                test = tests.get(other, {}).get(key, {}).get(env)
                holm = None if test is None else (test.adjusted, test.size)
                if entry is not None:
                    parts.append(f"{name}: {poi_words(*entry, holm=holm)}")
            out.append(
                f"- {env}: {suite.cbd} against {other}: " + "; ".join(parts) + f". Final IQM "
                f"{fmt(cbd['final'])} vs {fmt(table[env][other]['final'])}; AUC "
                f"{fmt(cbd['auc'])} vs {fmt(table[env][other]['auc'])}."
            )
    return out
