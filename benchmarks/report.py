"""Report a benchmark suite: final and area-under-curve eval returns, IQM with stratified-bootstrap
CIs, probability of improvement with Holm-adjusted Mann–Whitney tests, learning curves, belief
heatmaps, SPS; from the run folders, or from the data published beside the report.

It reads ``<runs-dir>/<suite>/<env>/<variant>/seed<k>/`` and writes into ``--out``: ``REPORT.md``,
``runs.csv``, the figures, and ``curves.csv.gz`` and ``manifest.json`` with what it read. Where the
suite's run folders are absent (a fresh clone), or with ``--from-data``, it rebuilds the same
report from those two files alone. What the report holds and how its statistics are computed:
:mod:`benchmarks.reporting.builder`.

Example:
    python -m benchmarks.report --suite classic --out benchmarks/results/classic
    python -m benchmarks.report --suite fair-mujoco --from-data \
        --notes benchmarks/results/fair-mujoco/notes.md
    python -m benchmarks.report --claims            # benchmarks/results/paper/CLAIMS.md
    python -m benchmarks.report --claims --from-data

``--claims`` writes ``benchmarks/results/paper/CLAIMS.md`` (:mod:`benchmarks.reporting.claims`)
from the runs of ``paper-classic`` and ``paper-mujoco``, publishing them as each suite's report
does. ``--suite fair-classic-plus`` writes that suite's report
(:mod:`benchmarks.reporting.plus`), with the fair trial's baselines beside it.
"""

from __future__ import annotations

import argparse
import os
import sys

from benchmarks.core.stats import DEFAULT_REPS
from benchmarks.reporting import results_data
from benchmarks.reporting.builder import build_report
from benchmarks.reporting.claims import CLAIMS_PATH, build_claims
from benchmarks.reporting.plus import PLUS_SUITE, build_plus_report
from benchmarks.suites import get_suite


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", help="the suite to report (or --claims)")
    parser.add_argument(
        "--claims",
        action="store_true",
        help="write the replication's claim table (paper-classic and paper-mujoco)",
    )
    parser.add_argument(
        "--runs-dir",
        default=None,
        help="root of the run dirs (default: the suite's runs_dir); the runs found there are "
        "published into --out as curves.csv.gz and manifest.json",
    )
    parser.add_argument("--out", default=None, help="output dir (default: the suite's)")
    parser.add_argument(
        "--reps", type=int, default=DEFAULT_REPS, help="bootstrap resamples (>= 10,000 to report)"
    )
    parser.add_argument(
        "--command",
        action="append",
        default=[],
        help="a command to quote in the report (repeatable)",
    )
    parser.add_argument("--notes", default="", help="a markdown file appended to the report")
    parser.add_argument(
        "--from-data",
        action="store_true",
        help="rebuild from the published curves.csv.gz and manifest.json even where run "
        "folders exist (without run folders the report is rebuilt from them anyway)",
    )
    parser.add_argument(
        "--data",
        default=None,
        help="the folder with the published curves.csv.gz and manifest.json (default: --out)",
    )
    args = parser.parse_args(argv)
    if args.claims:
        if args.suite:
            parser.error("--claims reports paper-classic and paper-mujoco: leave --suite out")
        out = args.out or CLAIMS_PATH
        try:
            summary = build_claims(out, args.runs_dir, None, args.from_data, args.reps)
        except results_data.PublishedDataError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        for key, verdict in summary["claims"].items():
            print(f"{key}: {verdict}")
        print(f"{summary['n_runs']} runs -> {out}")
        return 0
    if not args.suite:
        parser.error("--suite is needed (or --claims)")
    suite = get_suite(args.suite)
    runs_dir = args.runs_dir or suite.runs_dir
    out = args.out or suite.results_dir or os.path.join("benchmarks/results", suite.name)
    notes = ""
    if args.notes:
        with open(args.notes, encoding="utf-8") as fh:
            notes = fh.read()
    if suite.name == PLUS_SUITE:
        try:
            summary = build_plus_report(
                runs_dir, out, args.reps, tuple(args.command), notes, from_data=args.from_data
            )
        except results_data.PublishedDataError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        print(f"{summary['n_runs']} runs -> {os.path.join(out, 'REPORT.md')}")
        return 0
    try:
        summary = build_report(
            suite,
            runs_dir,
            out,
            args.reps,
            tuple(args.command),
            notes,
            from_data=args.from_data,
            data_dir=args.data,
        )
    except results_data.PublishedDataError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    data = args.data or out
    if summary["source"] == "data":
        source = f"from the data in {data} ({results_data.CURVES}, {results_data.MANIFEST})"
    else:
        source = f"from the run folders under {runs_dir}, published into {out}"
    print(f"{summary['n_runs']} runs {source} -> {os.path.join(out, 'REPORT.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
