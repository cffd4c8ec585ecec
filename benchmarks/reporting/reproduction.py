"""The reproduction check of benchmarks/PROTOCOL.md's amendment "Beyond the paper": before any
``fair-classic-plus`` report run, DQN and CBDQ run on CartPole-v1 seed 1000 with their exported
configurations, on the commit that will run the report runs, into a scratch folder outside the
suite. They *reproduce* when their final and AUC scores equal the row of
``benchmarks/results/fair-classic/runs.csv`` to the three decimals it prints.

:func:`check` runs the named runs of a suite (its tuned flags, as ``benchmarks.run`` would) into
the scratch folder and compares them; :func:`write_record` writes the outcome as JSON and
markdown (by default ``benchmarks/results/fair-classic-plus/reproduction.json`` and ``.md``),
which the plus report reads (:mod:`benchmarks.reporting.plus`). The check's runs are not report
runs. The CLI is ``python -m benchmarks.run --suite fair-classic --reproduce --into DIR``.

A *preliminary* check (``--preliminary``) is the same check run before the report runs' commit
exists, to plan the sessions ahead. Its record is marked and written apart
(``preliminary-reproduction.json``); the plus report lists it beside the check, which alone
decides where the baselines come from.

Example:
    >>> compare_row({"final": 500.0, "auc": 312.4567}, {"final": "500.000", "auc": "312.457"})
    ('reproduces', {'final': '500.000', 'auc': '312.457'})
    >>> compare_row({"final": 500.0, "auc": 312.4}, {"final": "500.000", "auc": "312.457"})[0]
    'differs'
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import sys
from collections.abc import Callable
from typing import Any

from benchmarks.core.provenance import code_version, machine_description
from benchmarks.execute import Job, Launcher, plan, run_command, run_job
from benchmarks.run_folders import load_run
from benchmarks.suites import TUNED_DIR, get_suite

RECORD_PATH = "benchmarks/results/fair-classic-plus/reproduction.json"
PRELIMINARY_PATH = "benchmarks/results/fair-classic-plus/preliminary-reproduction.json"
SCORES = ("final", "auc")
CSV_COLUMNS = {"final": "final_eval_return", "auc": "auc_eval_return"}


def published_rows(runs_csv: str) -> dict[tuple[str, str, int], dict[str, str]]:
    """(env, variant, seed) -> the final and AUC scores as ``runs.csv`` prints them."""
    with open(runs_csv, newline="", encoding="utf-8") as fh:
        return {
            (row["env"], row["variant"], int(row["seed"])): {
                score: row[column] for score, column in CSV_COLUMNS.items()
            }
            for row in csv.DictReader(fh)
        }


def compare_row(ours: dict[str, float], published: dict[str, str]) -> tuple[str, dict[str, str]]:
    """``reproduces`` when every score printed with three decimals equals ``runs.csv``'s."""
    printed = {score: f"{ours[score]:.3f}" for score in SCORES}
    same = all(printed[s] == published[s] for s in SCORES)
    return ("reproduces" if same else "differs"), printed


def check(
    suite_name: str,
    into: str,
    envs: tuple[str, ...] = ("CartPole-v1",),
    variants: tuple[str, ...] = ("DQN", "CBDQ"),
    seeds: tuple[int, ...] = (1000,),
    runs_csv: str | None = None,
    tuned_dir: str = TUNED_DIR,
    launch: Launcher = run_command,
    python: str = sys.executable,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the selected runs of ``suite_name`` into ``into`` and compare them with the suite's
    published ``runs.csv``; return the record (one row per run, and whether all reproduce)."""
    suite = get_suite(suite_name)
    runs_csv = runs_csv or os.path.join(suite.results_dir, "runs.csv")
    published = published_rows(runs_csv)
    jobs: list[Job] = plan(
        suite_name, into, python, envs=envs, variants=variants, seeds=seeds, tuned_dir=tuned_dir
    )
    rows = []
    for job in jobs:
        key = (job.run.env.env_id, job.run.variant.name, job.run.seed)
        status = run_job(job, launch=launch)
        run = load_run(job.run_dir, *key)
        row: dict[str, Any] = {
            "env": key[0],
            "variant": key[1],
            "seed": key[2],
            "command": shlex.join(job.command),
            "run_dir": job.run_dir,
            "status": status["status"],
            "seconds": status.get("seconds"),
            "published": published.get(key),
        }
        if key not in published:
            row["verdict"] = f"no row in {runs_csv}"
        elif status["status"] not in ("ok", "skipped") or run is None or not run.done:
            row["verdict"] = f"failed ({status['status']})"
        else:
            row["verdict"], row["ours"] = compare_row(
                {"final": run.final, "auc": run.auc()}, published[key]
            )
        echo(f"{key[0]} {key[1]} seed {key[2]}: {row['verdict']} {_scores_words(row)}")
        rows.append(row)
    return {
        "check": "reproduction of fair-classic's runs (benchmarks/PROTOCOL.md, "
        "amendment 'Beyond the paper')",
        "suite": suite_name,
        "runs_csv": runs_csv,
        "scratch": os.path.abspath(into),
        "commit": code_version(),
        "machine": machine_description(),
        "rows": rows,
        "reproduces": bool(rows) and all(r["verdict"] == "reproduces" for r in rows),
    }


def _scores_words(row: dict[str, Any]) -> str:
    ours, published = row.get("ours"), row.get("published")
    if not ours or not published:
        return ""
    return ", ".join(f"{s} {ours[s]} (runs.csv {published[s]})" for s in SCORES)


def record_markdown(record: dict[str, Any]) -> list[str]:
    """The record as markdown: what ran where, and one row per run."""
    outcome = "reproduce" if record["reproduces"] else "do not all reproduce"
    preliminary = record.get("preliminary", False)
    lines = ["## Preliminary reproduction check" if preliminary else "## Reproduction check", ""]
    if preliminary:
        lines += [
            "Run before the report runs' commit existed, to plan the sessions ahead. It is not "
            "the check the amendment requires, which runs on that commit and alone decides.",
            "",
        ]
    lines += [
        f"The runs below ran on commit `{record['commit']}` ({record['machine']}) into a "
        f"scratch folder outside the suite and were compared with `{record['runs_csv']}` to "
        f"the three decimals it prints: they **{outcome}**. They are not report runs.",
        "",
        "| Env | Variant | Seed | Final (ours / runs.csv) | AUC (ours / runs.csv) | Outcome |",
        "|---|---|---:|---|---|---|",
    ]
    for row in record["rows"]:
        ours, published = row.get("ours") or {}, row.get("published") or {}
        cells = [
            f"{ours.get(s, '—')} / {published.get(s, '—')}" if published else "—" for s in SCORES
        ]
        lines.append(
            f"| {row['env']} | {row['variant']} | {row['seed']} | {cells[0]} | {cells[1]} | "
            f"{row['verdict']} |"
        )
    lines += ["", "Commands:", "", "```", *(row["command"] for row in record["rows"]), "```", ""]
    return lines


def write_record(record: dict[str, Any], path: str = RECORD_PATH) -> tuple[str, str]:
    """Write the record as JSON at ``path`` and as markdown beside it (``.md``)."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(record, fh, indent=1)
        fh.write("\n")
    md = path.removesuffix(".json") + ".md"
    with open(md, "w", encoding="utf-8") as fh:
        fh.write("\n".join(record_markdown(record)) + "\n")
    return path, md


def read_record(path: str = RECORD_PATH) -> dict[str, Any] | None:
    """The check's record, or None where it has not been written."""
    if not os.path.exists(path):
        return None
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)
