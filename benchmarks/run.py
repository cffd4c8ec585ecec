"""Run a benchmark suite: variants × envs × seeds, each a subprocess of its script.

Runs land in ``<runs-dir>/<suite>/<env>/<variant>/seed<k>/`` (metrics.jsonl, config.json,
TensorBoard events, stdout.log, command.json). The fair trial's suites (``Suite.tuned``) add each
variant's tuned flags from ``benchmarks/tuned/`` and refuse, with the command to tune it, a
variant whose tuned configuration is missing. A run with a ``DONE`` marker is skipped, so an
interrupted suite resumes where it stopped; a half-finished run continues from its checkpoint
(``--extra=--checkpoint-every=N``) or, without one, is started again from scratch.

Example:
    python -m benchmarks.run --suite classic --jobs 2            # local process pool
    python -m benchmarks.run --suite classic --dry-run           # print the commands only
    python -m benchmarks.run --suite fair-classic --reproduce --into /tmp/check \
        --env CartPole-v1 --variant DQN --variant CBDQ --seed 1000   # PROTOCOL.md's check
    python -m benchmarks.run --suite classic --backend ray       # pip install "cbd-rl[ray]"
    python -m benchmarks.run --suite classic --backend ray --ray-address auto \\
        --storage-path s3://bucket/sweeps                        # a cluster (backends/ray.py)
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time

from benchmarks import backends
from benchmarks.execute import Job as Job  # re-exported: callers found the runner here
from benchmarks.execute import is_done, plan
from benchmarks.execute import run_job as run_job  # re-exported, as Job
from benchmarks.reporting import reproduction
from benchmarks.reporting.results_data import published_runs
from benchmarks.suites import SUITES, TUNED_DIR, TunedConfigError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", required=True, choices=sorted(SUITES))
    parser.add_argument(
        "--runs-dir", default=None, help="root of the run dirs (default: the suite's runs_dir)"
    )
    parser.add_argument("--jobs", type=int, default=2, help="parallel runs (local backend)")
    parser.add_argument("--env", action="append", default=[], help="only this env id")
    parser.add_argument("--variant", action="append", default=[], help="only this variant")
    parser.add_argument("--seed", action="append", type=int, default=[], help="only this seed")
    parser.add_argument(
        "--extra",
        action="append",
        default=[],
        help="extra flag appended to every command, e.g. --extra=--eval-every=20000",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    parser.add_argument(
        "--tuned-dir", default=TUNED_DIR, help="tuned configurations (fair-trial suites)"
    )
    parser.add_argument(
        "--allow-off-protocol",
        action="store_true",
        help="accept tuned configurations from studies that did not follow PROTOCOL.md (smoke "
        "tests only; never for reported runs)",
    )
    parser.add_argument(
        "--reproduce",
        action="store_true",
        help="the reproduction check (PROTOCOL.md, 'Beyond the paper'): run the selected runs "
        "into --into and compare them with the suite's runs.csv (default: CartPole-v1, DQN "
        "and CBDQ, seed 1000)",
    )
    parser.add_argument("--into", default="", help="--reproduce: the scratch folder for its runs")
    parser.add_argument(
        "--preliminary",
        action="store_true",
        help="--reproduce: mark the check preliminary (run before the report runs' commit "
        f"exists, to plan; it decides nothing) and write it to {reproduction.PRELIMINARY_PATH}",
    )
    parser.add_argument(
        "--record",
        default=None,
        help="--reproduce: where its JSON record goes, markdown beside it (default: "
        f"{reproduction.RECORD_PATH})",
    )
    backends.add_arguments(parser)
    args = parser.parse_args(argv)
    if args.preliminary and not args.reproduce:
        parser.error("--preliminary is a flag of --reproduce")
    if args.reproduce:
        if not args.into:
            parser.error("--reproduce needs --into DIR, a scratch folder outside the suite")
        try:
            record = reproduction.check(
                args.suite,
                args.into,
                envs=tuple(args.env) or ("CartPole-v1",),
                variants=tuple(args.variant) or ("DQN", "CBDQ"),
                seeds=tuple(args.seed) or (1000,),
                tuned_dir=args.tuned_dir,
            )
        except TunedConfigError as exc:
            parser.exit(2, f"error: {exc}\n")
        default_path = reproduction.RECORD_PATH
        if args.preliminary:
            record["preliminary"] = True
            default_path = reproduction.PRELIMINARY_PATH
        paths = reproduction.write_record(record, args.record or default_path)
        outcome = "reproduces" if record["reproduces"] else "differs"
        print(f"{outcome}: record in {' and '.join(paths)}")
        return 0 if record["reproduces"] else 1
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    args.runs_dir = args.runs_dir or SUITES[args.suite].runs_dir

    try:
        jobs = plan(
            args.suite,
            args.runs_dir,
            extra=tuple(args.extra),
            envs=tuple(args.env),
            variants=tuple(args.variant),
            seeds=tuple(args.seed),
            tuned_dir=args.tuned_dir,
            allow_off_protocol=args.allow_off_protocol,
        )
    except TunedConfigError as exc:
        if args.dry_run:  # list what the suite declares, then refuse as a real run would
            suite = SUITES[args.suite]
            declared = [
                r
                for r in suite.runs()
                if (not args.env or r.env.env_id in args.env)
                and (not args.variant or r.variant.name in args.variant)
                and (not args.seed or r.seed in args.seed)
            ]
            print(f"suite {args.suite}: {len(declared)} runs declared (dry run)")
            if suite.conditional:
                print(f"  conditional: runs {suite.conditional}")
            for r in declared:
                print(f"  {r.rel_dir} ({r.variant.name}, tuned from {r.variant.tuned_from})")
        parser.exit(2, f"error: {exc}\n")
    if not jobs:
        parser.error("the filters select no runs")
    published = published_runs(args.suite)
    todo = []
    for job in jobs:
        key = (job.run.env.env_id, job.run.variant.name, job.run.seed)
        if not is_done(job.run_dir) and key not in published:
            todo.append(job)
    print(f"suite {args.suite}: {len(jobs)} runs, {len(jobs) - len(todo)} already done")
    if SUITES[args.suite].conditional:
        print(f"  conditional: runs {SUITES[args.suite].conditional}")
    if published:
        print(f"  ({len(published)} published in {SUITES[args.suite].results_dir}: not run again)")
    if args.dry_run:
        for job in todo:
            print(shlex.join(job.command))  # quoted, so JSON arguments can be pasted
        return 0
    start = time.time()
    backend = backends.get_backend(args.backend)
    options = backend.options_from(args)
    if getattr(options, "resume", False):
        todo = jobs  # a resumed sweep knows its runs; those it finished are not run again
    results = backend.run_suite(todo, args.runs_dir, options)
    failed = [r for r in results if r["status"] not in ("ok", "skipped")]
    print(f"finished in {time.time() - start:.0f}s; {len(failed)} failed")
    for r in failed:
        print(f"  FAILED {r['run']}: see {os.path.join(args.runs_dir, r['run'], 'stdout.log')}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
