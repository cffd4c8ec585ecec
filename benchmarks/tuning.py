"""Equal tuning for the fair trial: one Optuna study per (env, variant), as benchmarks/PROTOCOL.md
fixes it.

Each study lives in an Optuna storage (SQLite by default), so a study resumes where it stopped:
``trials`` is the study's total, and a second call with a larger total continues at the next
trial. A trial runs the variant's script (a subprocess, :func:`benchmarks.execute.run_job`) on
tuning seeds only (100-109; any other seed is refused) and scores the mean over its seeds of the
AUC of the eval curve (:meth:`benchmarks.run_folders.RunResult.auc`). The search spaces are
:mod:`benchmarks.spaces`. :func:`export` writes each study's best configuration to
``benchmarks/tuned/<env>/<variant>.json``, which the ``fair-*`` suites read.

One trial is one call of :func:`run_trial` (a config in, a score out), and one seed of it one
call of a *runner* (:func:`~benchmarks.execute.run_job` by default), so another backend can be
swapped in.

Example:
    >>> check_seeds((100, 101))
    >>> study_name("CartPole-v1", "DQN")
    'fair/CartPole-v1/DQN'
    >>> PLANS["fair-mujoco"].trials, PLANS["fair-mujoco"].seeds
    (8, (100, 101))
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Any

from benchmarks.core.provenance import code_version
from benchmarks.execute import Job, run_job
from benchmarks.run_folders import load_run
from benchmarks.spaces import SPACES, Config, suggest
from benchmarks.suites import (
    TUNED_DIR,
    EnvSpec,
    Run,
    Suite,
    Variant,
    config_flags,
    get_suite,
    tuned_path,
)

TUNING_SEEDS = tuple(range(100, 110))
SAMPLER_SEED = 20240
DEFAULT_STORAGE = f"sqlite:///{TUNED_DIR}/studies.db"
DEFAULT_RUNS_DIR = "benchmarks/runs/tune"
Runner = Callable[[Job], dict[str, Any]]


@dataclass(frozen=True)
class TuningPlan:
    """What PROTOCOL.md fixes for the studies of one fair suite.

    ``total_timesteps`` / ``eval_every`` of 0 keep the suite's env budget and eval interval.
    """

    suite: str
    trials: int
    seeds: tuple[int, ...]
    startup_trials: int
    total_timesteps: int = 0
    eval_every: int = 0
    eval_episodes: int = 10


PLANS: dict[str, TuningPlan] = {
    "fair-classic": TuningPlan("fair-classic", 16, (100, 101, 102), 5, eval_episodes=10),
    "fair-mujoco": TuningPlan("fair-mujoco", 8, (100, 101), 4, 50_000, 10_000, eval_episodes=5),
    # PROTOCOL.md, "Beyond the paper": the plus studies follow the fair trial's plans exactly.
    "fair-classic-plus": TuningPlan("fair-classic-plus", 16, (100, 101, 102), 5, eval_episodes=10),
    "fair-mujoco-plus": TuningPlan(
        "fair-mujoco-plus", 8, (100, 101), 4, 50_000, 10_000, eval_episodes=5
    ),
}


# ---------------------------------------------------------------------------- one trial
@dataclass(frozen=True)
class TrialConfig:
    """Everything one trial runs: a variant with flags on an env, at a budget, on seeds.

    Example:
        >>> from benchmarks.suites import SUITES
        >>> cfg = TrialConfig(SUITES["fair-classic"].variant("DQN"), "CartPole-v1", (100,),
        ...                   1_000, 200, 1, {"learning-rate": 0.001}, "/tmp/t", 0)
        >>> cfg.jobs()[0].command[-5:]
        ('--eval-episodes', '1', '--learning-rate', '0.001', '--no-cbd')
    """

    variant: Variant
    env_id: str
    seeds: tuple[int, ...]
    total_timesteps: int
    eval_every: int
    eval_episodes: int
    flags: Config
    runs_dir: str
    number: int
    python: str = sys.executable

    def __post_init__(self) -> None:
        check_seeds(self.seeds)

    def jobs(self) -> list[Job]:
        """One job per tuning seed, in ``<runs_dir>/trial<number>/seed<k>``."""
        env = EnvSpec(
            self.env_id,
            self.total_timesteps,
            # One torch thread: a trial runs several seeds at once, and every trial of a study
            # must run as its first trials did.
            ("--threads", "1", "--eval-every", str(self.eval_every))
            + ("--eval-episodes", str(self.eval_episodes)),
        )
        parent = os.path.abspath(os.path.join(self.runs_dir, f"trial{self.number}"))
        jobs = []
        for seed in self.seeds:
            run = Run("tune", self.variant, env, seed, tuned_args=config_flags(self.flags))
            command = tuple(run.command(self.python, parent))
            jobs.append(Job(run, os.path.join(parent, f"seed{seed}"), command))
        return jobs


@dataclass
class TrialResult:
    """A trial's score (NaN when a seed failed or logged no evaluation) and its per-seed AUCs."""

    value: float
    auc: dict[int, float] = field(default_factory=dict)
    seconds: dict[int, float] = field(default_factory=dict)
    failed: list[int] = field(default_factory=list)


def check_seeds(seeds: tuple[int, ...] | list[int]) -> None:
    """Refuse any seed outside the tuning seeds (PROTOCOL.md: tuning never sees a report seed)."""
    bad = [s for s in seeds if s not in TUNING_SEEDS]
    if bad or not seeds:
        raise ValueError(
            f"tuning runs only on the tuning seeds {TUNING_SEEDS[0]}-{TUNING_SEEDS[-1]} "
            f"(benchmarks/PROTOCOL.md); refused: {bad or 'no seeds'}"
        )


def run_trial(config: TrialConfig, n_jobs: int = 1, runner: Runner = run_job) -> TrialResult:
    """Run a trial's seeds (``n_jobs`` at a time) with ``runner`` and score it: the mean AUC."""
    jobs = config.jobs()
    with ThreadPoolExecutor(max_workers=max(1, n_jobs)) as pool:
        statuses = list(pool.map(runner, jobs))
    result = TrialResult(value=float("nan"))
    for job, status in zip(jobs, statuses, strict=True):
        seed = job.run.seed
        result.seconds[seed] = float(status.get("seconds", 0.0))
        run = load_run(job.run_dir, config.env_id, config.variant.name, seed)
        if status["status"] not in ("ok", "skipped") or run is None or not len(run.eval_returns):
            result.failed.append(seed)
            continue
        result.auc[seed] = run.auc()
    if not result.failed:
        result.value = sum(result.auc.values()) / len(result.auc)
    return result


# ---------------------------------------------------------------------------- studies
def study_name(env_id: str, variant: str) -> str:
    """``fair/<env id>/<variant>``."""
    return f"fair/{env_id}/{variant}"


def find_suite(env_id: str, variant: str, suite_name: str = "") -> Suite:
    """The fair suite that tunes ``variant`` on ``env_id`` (``suite_name``: only that one)."""
    for name in PLANS:
        if suite_name and name != suite_name:
            continue
        suite = get_suite(name)
        if any(e.env_id == env_id for e in suite.envs) and variant in SPACES:
            names = [v.name for v in suite.variants if v.tuned_from == v.name]
            if variant in names:
                return suite
    plans = [p for p in PLANS if not suite_name or p == suite_name]
    tuned = "; ".join(
        f"{p}: {[v.name for v in get_suite(p).variants if v.tuned_from == v.name]}" for p in plans
    )
    where = f" of suite {suite_name!r}" if suite_name else ""
    raise SystemExit(f"{variant!r} on {env_id!r} is not tuned by a fair suite{where} ({tuned})")


@dataclass(frozen=True)
class StudySettings:
    """What a study was started with; a resumed study must be started with the same."""

    env_id: str
    variant: str
    suite: str
    seeds: tuple[int, ...]
    total_timesteps: int
    eval_every: int
    eval_episodes: int
    startup_trials: int

    def runs_root(self, runs_dir: str) -> str:
        """Where this study's trials run: ``<runs_dir>/<env>/<variant slug>``."""
        variant = get_suite(self.suite).variant(self.variant)
        return os.path.join(runs_dir, self.env_id.replace("/", "-"), variant.slug)

    def trial(self, flags: Config, runs_dir: str, number: int) -> TrialConfig:
        """Trial ``number`` of this study: its variant with ``flags``, on its env, budget and
        seeds, in ``runs_dir``."""
        return TrialConfig(
            get_suite(self.suite).variant(self.variant),
            self.env_id,
            self.seeds,
            self.total_timesteps,
            self.eval_every,
            self.eval_episodes,
            flags,
            runs_dir,
            number,
        )

    def protocol_issues(self, trials: int) -> list[str]:
        """How a study with these settings and ``trials`` counted trials departs from
        PROTOCOL.md (empty when it follows it)."""
        plan = PLANS[self.suite]
        env = next(e for e in get_suite(self.suite).envs if e.env_id == self.env_id)
        wanted = {
            "seeds": plan.seeds,
            "total_timesteps": plan.total_timesteps or env.total_timesteps,
            "eval_every": plan.eval_every or _suite_eval_every(env),
            "eval_episodes": plan.eval_episodes,
            "startup_trials": plan.startup_trials,
        }
        issues = [
            f"{key} {getattr(self, key)} instead of {value}"
            for key, value in wanted.items()
            if tuple_or(getattr(self, key)) != tuple_or(value)
        ]
        if trials < plan.trials:
            issues.append(f"{trials} trials instead of {plan.trials}")
        return issues


def tuple_or(value: Any) -> Any:
    return tuple(value) if isinstance(value, list | tuple) else value


def _suite_eval_every(env: EnvSpec) -> int:
    return int(env.args[env.args.index("--eval-every") + 1])


def settings_for(args: argparse.Namespace) -> StudySettings:
    """The study's settings: the plan of its fair suite, with the command line's overrides."""
    suite = find_suite(args.env, args.variant, getattr(args, "suite", "") or "")
    plan = PLANS[suite.name]
    env = next(e for e in suite.envs if e.env_id == args.env)
    seeds = tuple(args.seed) if args.seed else plan.seeds
    check_seeds(seeds)
    return StudySettings(
        env_id=args.env,
        variant=args.variant,
        suite=suite.name,
        seeds=seeds,
        total_timesteps=args.total_timesteps or plan.total_timesteps or env.total_timesteps,
        eval_every=args.eval_every or plan.eval_every or _suite_eval_every(env),
        eval_episodes=args.eval_episodes or plan.eval_episodes,
        startup_trials=plan.startup_trials,
    )


def counted(trials: list[Any]) -> list[Any]:
    """The trials that count (PROTOCOL.md): finished ones, failures included, but not those
    cut off by an interrupted session."""
    import optuna

    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
    return [t for t in trials if t.state in done and not t.user_attrs.get("interrupted")]


def sampler_for(settings: StudySettings, storage: str) -> Any:
    """The study's TPE sampler, seeded with SAMPLER_SEED + the number of trials it has."""
    import optuna

    existing = len(_trials_of(storage, study_name(settings.env_id, settings.variant)))
    return optuna.samplers.TPESampler(
        seed=SAMPLER_SEED + existing, n_startup_trials=settings.startup_trials
    )


def open_study(settings: StudySettings, storage: str, requeue: bool = True) -> Any:
    """Create or resume the study; refuse to resume one started with other settings. Trials
    left running by an interrupted session are marked failed (not counted) and re-queued
    (unless ``requeue`` is false: a restored Ray Tune sweep finishes them itself)."""
    import optuna

    ensure_sqlite_dir(storage)
    name = study_name(settings.env_id, settings.variant)
    sampler = sampler_for(settings, storage)
    study = optuna.create_study(
        study_name=name,
        storage=storage,
        direction="maximize",
        sampler=sampler,
        load_if_exists=True,
    )
    wanted = json.loads(json.dumps(asdict(settings)))
    stored = study.user_attrs.get("settings")
    if stored is None:
        study.set_user_attr("settings", wanted)
        study.set_user_attr("protocol", "benchmarks/PROTOCOL.md")
    elif stored != wanted:
        raise SystemExit(
            f"study {name!r} in {storage} was started with {stored}, not {wanted}: a study "
            "keeps one budget and one set of seeds (use another --storage for other settings)"
        )
    for trial in study.get_trials(deepcopy=False) if requeue else ():
        if trial.state == optuna.trial.TrialState.RUNNING:
            study._storage.set_trial_user_attr(trial._trial_id, "interrupted", True)
            study._storage.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)
            study.enqueue_trial(trial.params, user_attrs={"rerun_of": trial.number})
    return study


def _trials_of(storage: str, name: str) -> list[Any]:
    import optuna

    try:
        return optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)
    except KeyError:
        return []


def ensure_sqlite_dir(storage: str) -> None:
    if storage.startswith("sqlite:///"):
        folder = os.path.dirname(storage[len("sqlite:///") :])
        if folder:
            os.makedirs(folder, exist_ok=True)


def tune(
    settings: StudySettings,
    trials: int,
    storage: str = DEFAULT_STORAGE,
    runs_dir: str = DEFAULT_RUNS_DIR,
    n_jobs: int = 1,
    runner: Runner = run_job,
) -> Any:
    """Run the study until ``trials`` trials count; return the study."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(settings, storage)
    root = settings.runs_root(runs_dir)

    def objective(trial: Any) -> float:
        flags = suggest(trial, settings.variant)
        config = settings.trial(flags, root, trial.number)
        start = time.time()
        result = run_trial(config, n_jobs, runner)
        trial.set_user_attr("flags", flags)
        trial.set_user_attr("code", code_version())
        trial.set_user_attr("auc", {str(k): v for k, v in result.auc.items()})
        trial.set_user_attr("seconds", {str(k): v for k, v in result.seconds.items()})
        trial.set_user_attr("wall_seconds", round(time.time() - start, 1))
        if result.failed:
            trial.set_user_attr("failed_seeds", result.failed)
            print(f"trial {trial.number}: FAILED seeds {result.failed}", flush=True)
            raise TrialFailed(f"seeds {result.failed} failed (see {root}/trial{trial.number})")
        print(
            f"trial {trial.number}: AUC {result.value:.2f} ({time.time() - start:.0f}s) {flags}",
            flush=True,
        )
        return result.value

    while len(counted(study.get_trials(deepcopy=False))) < trials:
        study.optimize(objective, n_trials=1, catch=(TrialFailed,))
    return study


class TrialFailed(RuntimeError):
    """A seed of the trial crashed or logged no evaluation: the trial fails (and counts)."""


def dry_run(settings: StudySettings, trials: int, storage: str, runs_dir: str) -> list[str]:
    """What :func:`tune` would do, as lines, without running or writing anything: the study,
    its settings, how many of its trials count already, and the command of its next trial's
    first seed, sampled from a copy of the study in memory (the stored study is only read)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    name = study_name(settings.env_id, settings.variant)
    stored = _stored_trials(storage, name)
    existing = len(counted(stored))
    sampler = optuna.samplers.TPESampler(
        seed=SAMPLER_SEED + len(stored), n_startup_trials=settings.startup_trials
    )
    copy = optuna.create_study(direction="maximize", sampler=sampler)
    for t in stored:
        if t.state == optuna.trial.TrialState.COMPLETE:
            copy.add_trial(t)
    trial = copy.ask()
    flags = suggest(trial, settings.variant)
    root = settings.runs_root(runs_dir)
    config = settings.trial(flags, root, len(stored))
    import shlex

    issues = settings.protocol_issues(trials)
    return [
        f"study {name} in {storage} (suite {settings.suite}; dry run: nothing runs or is written)",
        f"  {existing} of {trials} trials count already; seeds {list(settings.seeds)}, "
        f"{settings.total_timesteps:,} steps, an evaluation every {settings.eval_every:,} "
        f"({settings.eval_episodes} episodes); TPESampler(seed={SAMPLER_SEED}+{len(stored)}, "
        f"n_startup_trials={settings.startup_trials})",
        "  "
        + ("meets benchmarks/PROTOCOL.md" if not issues else "OFF PROTOCOL: " + "; ".join(issues)),
        f"  next trial ({len(stored)}), its first seed:",
        "  " + shlex.join(config.jobs()[0].command),
    ]


def _stored_trials(storage: str, name: str) -> list[Any]:
    """The stored study's trials, read only: none where its SQLite file does not exist."""
    if storage.startswith("sqlite:///") and not os.path.exists(storage[len("sqlite:///") :]):
        return []
    return _trials_of(storage, name)


# ---------------------------------------------------------------------------- export
def export(storage: str = DEFAULT_STORAGE, out_dir: str = TUNED_DIR, names: tuple = ()) -> list:
    """Write every study's best configuration (``<out_dir>/<env>/<variant>.json``) and its
    trials (``.trials.csv`` beside it); return the paths of the JSON files."""
    import optuna

    written = []
    for summary in optuna.get_all_study_summaries(storage=storage):
        if names and summary.study_name not in names:
            continue
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        stored = study.user_attrs.get("settings")
        if not stored:
            continue
        settings = StudySettings(**{**stored, "seeds": tuple(stored["seeds"])})
        trials = study.get_trials(deepcopy=False)
        complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
        if not complete:
            print(f"{summary.study_name}: no complete trial, nothing exported")
            continue
        best = max(complete, key=lambda t: t.value)
        n_counted = len(counted(trials))
        issues = settings.protocol_issues(n_counted)
        path = tuned_path(settings.env_id, settings.variant, out_dir)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        data = {
            "env_id": settings.env_id,
            "variant": settings.variant,
            "study_name": summary.study_name,
            "storage": storage,
            "suite": settings.suite,
            "trials": n_counted,
            "trials_protocol": PLANS[settings.suite].trials,
            "complete_trials": len(complete),
            "seeds": list(settings.seeds),
            "total_timesteps": settings.total_timesteps,
            "eval_every": settings.eval_every,
            "eval_episodes": settings.eval_episodes,
            "sampler": f"TPESampler(seed={SAMPLER_SEED}+n, "
            f"n_startup_trials={settings.startup_trials})",
            "objective": "mean over the tuning seeds of the AUC of the greedy eval curve / budget",
            "best_trial": best.number,
            "best_value": best.value,
            "best_auc_per_seed": best.user_attrs.get("auc", {}),
            "params": best.params,
            "flags": best.user_attrs["flags"],
            "meets_protocol": not issues,
            "protocol_issues": issues,
            "protocol": "benchmarks/PROTOCOL.md",
        }
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, sort_keys=False)
            fh.write("\n")
        _write_trials_csv(trials, path.removesuffix(".json") + ".trials.csv")
        written.append(path)
        state = "meets the protocol" if not issues else f"OFF PROTOCOL: {'; '.join(issues)}"
        print(
            f"{summary.study_name}: best trial {best.number} ({best.value:.2f}) -> {path}, {state}"
        )
    return written


def _write_trials_csv(trials: list[Any], path: str) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(["number", "state", "value", "interrupted", "wall_seconds", "flags"])
        for t in trials:
            writer.writerow(
                [
                    t.number,
                    t.state.name,
                    "" if t.value is None else f"{t.value:.4f}",
                    bool(t.user_attrs.get("interrupted")),
                    t.user_attrs.get("wall_seconds", ""),
                    json.dumps(t.user_attrs.get("flags", {}), sort_keys=True),
                ]
            )
