"""Equal tuning for the fair trial: one Optuna study per (env, variant), as benchmarks/PROTOCOL.md
fixes it.

Each study lives in SQLite (``--storage``), so a study resumes where it stopped: ``--trials N``
is the study's total, and a second call with a larger N continues at the next trial. Trials run
on the tuning seeds only (100-109). ``--export`` writes each study's best configuration to
``benchmarks/tuned/<env>/<variant>.json``, which the ``fair-*`` suites read. The studies
themselves are :mod:`benchmarks.tuning`, the search spaces :mod:`benchmarks.spaces`.

Example:
    python -m benchmarks.tune --env CartPole-v1 --variant CBDQ              # 16 trials
    python -m benchmarks.tune --env Hopper-v5 --variant SAC --jobs 2        # seeds in parallel
    python -m benchmarks.tune --export                                      # every study
    python -m benchmarks.tune --suite fair-classic-plus --env CartPole-v1 --variant CBDQ+ --dry-run
    python -m benchmarks.tune --env CartPole-v1 --variant CBDQ --backend ray --ray-address auto
"""

from __future__ import annotations

import argparse
import sys

from benchmarks import backends
from benchmarks.spaces import SPACES
from benchmarks.suites import TUNED_DIR
from benchmarks.tuning import (
    DEFAULT_RUNS_DIR,
    DEFAULT_STORAGE,
    PLANS,
    counted,
    dry_run,
    export,
    settings_for,
    study_name,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--suite", default="", choices=["", *PLANS], help="the fair suite that tunes the variant"
    )
    parser.add_argument("--env", help="env id of the study, e.g. CartPole-v1")
    parser.add_argument("--variant", help=f"tuned variant: one of {sorted(SPACES)}")
    parser.add_argument("--trials", type=int, default=0, help="the study's total (default: plan)")
    parser.add_argument("--storage", default=DEFAULT_STORAGE, help="Optuna storage URL")
    parser.add_argument("--runs-dir", default=DEFAULT_RUNS_DIR, help="root of the trial runs")
    parser.add_argument("--jobs", type=int, default=1, help="seeds of a trial run in parallel")
    parser.add_argument(
        "--seed", action="append", type=int, default=[], help="a tuning seed (100-109)"
    )
    parser.add_argument("--total-timesteps", type=int, default=0, help="override the budget")
    parser.add_argument("--eval-every", type=int, default=0, help="override the eval interval")
    parser.add_argument("--eval-episodes", type=int, default=0, help="override eval episodes")
    parser.add_argument("--export", action="store_true", help="write the best configurations")
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="print the study, its settings and its next trial's command; run nothing",
    )
    parser.add_argument("--out-dir", default=TUNED_DIR, help="where --export writes")
    backends.add_arguments(
        parser,
        help="ray: the study on Ray Tune, Optuna as its search algorithm (benchmarks.backends.ray)",
    )
    args = parser.parse_args(argv)
    if args.export:
        names = (study_name(args.env, args.variant),) if args.env and args.variant else ()
        export(args.storage, args.out_dir, names)
        return 0
    if not args.env or not args.variant:
        parser.error("--env and --variant are needed (or --export)")
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    try:
        settings = settings_for(args)
    except ValueError as exc:
        parser.error(str(exc))
    if settings.total_timesteps < 5 * settings.eval_every:
        parser.error("an AUC needs at least 5 evaluations: --eval-every <= budget / 5")
    trials = args.trials or PLANS[settings.suite].trials
    if args.dry_run:
        print("\n".join(dry_run(settings, trials, args.storage, args.runs_dir)))
        return 0
    backend = backends.get_backend(args.backend)
    study = backend.tune_study(
        settings, trials, args.storage, args.runs_dir, backend.options_from(args)
    )
    print(
        f"{study.study_name}: {len(counted(study.trials))} trials, best {study.best_value:.2f} "
        f"(trial {study.best_trial.number})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
