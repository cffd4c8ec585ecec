"""Sweeps on a Ray cluster: every run, or every tuning trial, is a Ray Tune trial whose run
folders travel through Ray Tune's storage (``tune.RunConfig(storage_path=...)``).

``python -m benchmarks.run --backend ray`` makes each run of the suite one trial of a function
trainable (:func:`run_trainable`); ``python -m benchmarks.tune --backend ray`` runs the study on
Ray Tune with Optuna as the search algorithm (:class:`ray.tune.search.optuna.OptunaSearch`, the
same search space, sampler, seeds and SQLite study as the local tuner; :func:`tune_trainable`).

A trial runs the script as a subprocess in the trial's own folder on whichever node Ray picked,
in a process group that ends with the trial, even when Ray kills the worker
(:mod:`benchmarks.backends.process_group`).
While it runs, every new script checkpoint (``--checkpoint-every``, ``<run>/checkpoint.json``)
is uploaded as a Tune checkpoint; at the end the whole run folder is uploaded with the final
metrics, and the node's copy is deleted. The driver copies each trial's latest checkpoint from
the storage into the runs root, in the local backend's layout (``<suite>/<env>/<variant>/seed<k>``
for a suite, ``<env>/<variant>/trial<n>/seed<k>`` for a study), as soon as the trial ends.

* A failed trial is retried (``--max-failures``) from its latest checkpoint: finished seeds are
  kept, a run with a script checkpoint is continued with ``--resume``
  (:func:`benchmarks.execute.run_job`), any other unfinished run starts again.
* A killed sweep continues with ``--resume-sweep`` (``Tuner.restore``): finished trials are not
  run again. Without it, a sweep whose name is taken gets the next free name (``<name>-2``, ...).
* The code travels with the job (Ray's ``runtime_env`` ``working_dir``, the repository without
  its git-ignored files), so the nodes need the Python environment but not the checkout.

Storage: a local ``--storage-path`` is right for one machine. On a cluster of several machines
Ray Tune needs a storage every node can write (``s3://...``, ``gs://...``, any ``pyarrow`` /
``fsspec`` URI, or an NFS mount); it no longer syncs trial folders to the head node.

Example:
    ray start --head --port 6379                        # on the head node
    ray start --address <head ip>:6379                  # on each other node
    python -m benchmarks.run --suite classic --backend ray --ray-address auto \\
        --storage-path s3://bucket/cbd-sweeps
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any, TypeVar

from benchmarks import tuning
from benchmarks.backends.process_group import run_in_group
from benchmarks.core.paths import REPO_ROOT
from benchmarks.execute import Job, run_job
from benchmarks.run_folders import CHECKPOINT_MANIFEST as MANIFEST
from benchmarks.run_folders import load_run
from benchmarks.spaces import suggest
from benchmarks.suites import get_suite
from benchmarks.tuning import StudySettings, run_trial
from cleanrl_cbd.utils.runlog import is_done

T = TypeVar("T")
RAY_MISSING = "--backend ray needs Ray Tune: pip install 'cbd-rl[ray]' (or use the local backend)"
DEFAULT_STORAGE = os.path.join("benchmarks", "ray_results")
# Only code goes to the nodes (beside what .gitignore leaves out): not git's objects, run
# folders, Tune's storage, the committed results (reports and their data) or Optuna's studies.
CODE_EXCLUDES = [
    ".git",
    "benchmarks/runs",
    "benchmarks/ray_results",
    "benchmarks/results",
    "*.db",
    "*.db-journal",
    "runs",
    "videos",
    "wandb",
]


@dataclass(frozen=True)
class SweepOptions:
    """How a sweep uses the cluster and its storage.

    ``address`` is ``ray.init``'s (``None``: a local Ray started for the sweep, ``"auto"``: the
    cluster started on this node with ``ray start``); ``storage_path`` a folder or URI;
    ``name`` the experiment's name under it; ``resume`` restores the latest experiment of that
    name; ``poll_s`` is how often a trial looks for new script checkpoints to upload; ``jobs``
    is how many seeds of a tuning trial run at once (the trial's CPUs; a suite's run takes one).
    """

    address: str | None = None
    storage_path: str = DEFAULT_STORAGE
    name: str = ""
    resume: bool = False
    max_failures: int = 2
    concurrency: int = 0
    poll_s: float = 5.0
    ship_code: bool = True
    num_cpus: int | None = None
    jobs: int = 1

    @property
    def storage(self) -> str:
        """The storage as Ray wants it: an absolute path or a URI."""
        if "://" in self.storage_path:
            return self.storage_path
        return os.path.abspath(os.path.expanduser(self.storage_path))


def require_ray() -> Any:
    """Import Ray Tune, or exit with the install command."""
    try:
        import ray
        from ray import tune  # noqa: F401
    except ImportError as exc:
        raise SystemExit(RAY_MISSING) from exc
    return ray


def code_root() -> str:
    """The repository root as this process imported it (on a node: Ray's copy of the code)."""
    return REPO_ROOT


def localize(job: Job, parent: str, python: str = sys.executable) -> Job:
    """The job with its run folder in ``parent`` and this node's Python interpreter."""
    command = list(job.command)
    command[0] = python
    command[command.index("--output-dir") + 1] = parent
    run_dir = os.path.join(parent, os.path.basename(job.run_dir))
    return replace(job, run_dir=run_dir, command=tuple(command))


def add_arguments(parser: Any) -> None:
    """The ``--backend ray`` options that ``benchmarks.run`` and ``benchmarks.tune`` share."""
    group = parser.add_argument_group("Ray backend (--backend ray)")
    group.add_argument(
        "--ray-address",
        default=None,
        help="ray.init(address=...): 'auto' for the cluster of `ray start` (default: a local Ray)",
    )
    group.add_argument(
        "--storage-path",
        default=DEFAULT_STORAGE,
        help="Ray Tune's storage: a folder, or a URI every node can write (s3://..., gs://...)",
    )
    group.add_argument("--sweep-name", default="", help="the Tune experiment's name")
    group.add_argument(
        "--resume-sweep", action="store_true", help="continue the latest sweep of that name"
    )
    group.add_argument(
        "--max-failures", type=int, default=2, help="retries of a failed trial, from its checkpoint"
    )
    group.add_argument(
        "--ray-concurrency", type=int, default=0, help="trials at once (tune: default 1)"
    )
    group.add_argument("--ray-num-cpus", type=int, default=None, help="CPUs of a local Ray")
    group.add_argument(
        "--ray-poll-s",
        type=float,
        default=5.0,
        help="seconds between a trial's looks for new script checkpoints to upload",
    )
    group.add_argument(
        "--no-ship-code",
        action="store_true",
        help="do not send the code with the job (every node has this checkout at this path)",
    )


def options_from(args: Any) -> SweepOptions:
    """The :class:`SweepOptions` of parsed :func:`add_arguments` options."""
    return SweepOptions(
        address=args.ray_address,
        storage_path=args.storage_path,
        name=args.sweep_name,
        resume=args.resume_sweep,
        max_failures=args.max_failures,
        concurrency=args.ray_concurrency,
        ship_code=not args.no_ship_code,
        num_cpus=args.ray_num_cpus,
        poll_s=args.ray_poll_s,
        jobs=args.jobs,
    )


# ---------------------------------------------------------------------------- trial side
def _use_code(root: str) -> None:
    """Put ``root`` first on the scripts' ``PYTHONPATH``, so they import this copy's packages."""
    paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]
    os.environ["PYTHONPATH"] = os.pathsep.join([root, *paths])


def _checkpoint_steps(folder: str) -> dict[str, int]:
    """The step of every script checkpoint under ``folder`` (by manifest path)."""
    steps = {}
    for dirpath, _, files in os.walk(folder):
        if MANIFEST in files:
            try:
                with open(os.path.join(dirpath, MANIFEST), encoding="utf-8") as fh:
                    steps[dirpath] = int(json.load(fh).get("step", -1))
            except (OSError, ValueError, TypeError):
                continue  # being replaced right now: the next poll sees it
    return steps


def _upload(folder: str, metrics: dict[str, Any]) -> None:
    """``tune.report`` the metrics with a copy of ``folder`` as the trial's checkpoint."""
    from ray import tune

    with tempfile.TemporaryDirectory(prefix="cbd-upload-") as staging:
        snapshot = os.path.join(staging, "run")
        shutil.copytree(folder, snapshot)
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(snapshot))


def _watch(work: Callable[[], T], folder: str, poll_s: float, metrics: dict[str, Any]) -> T:
    """Run ``work`` in a thread; meanwhile upload ``folder`` whenever a script checkpoint in it
    is newer than the last one uploaded."""
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = work()
        except BaseException as exc:  # re-raised in the trial's thread
            box["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    uploaded = _checkpoint_steps(folder)
    while thread.is_alive():
        thread.join(poll_s)
        steps = _checkpoint_steps(folder)
        if thread.is_alive() and steps and steps != uploaded:
            try:
                _upload(folder, {**metrics, "final": False, "step": max(steps.values())})
                uploaded = steps
            except (OSError, shutil.Error):
                pass  # a checkpoint was being replaced while copied: try at the next poll
    if "error" in box:
        raise box["error"]
    return box["value"]


def _work_dir() -> str:
    """A fresh folder on this node for the trial's runs: ``$CBD_RAY_WORK_DIR`` (default: the
    temp dir) ``/cbd-ray-trials/<experiment>/<trial id>-<pid>``, outside the trial folder that Tune
    syncs, deleted once the storage has the runs."""
    from ray import tune

    context = tune.get_context()
    base = os.environ.get("CBD_RAY_WORK_DIR") or tempfile.gettempdir()
    attempt = f"{context.get_trial_id()}-{os.getpid()}"  # an orphan of a killed attempt
    work = os.path.join(base, "cbd-ray-trials", context.get_experiment_name(), attempt)
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    return work


def _node_id() -> str:
    """The Ray node this trial runs on."""
    import ray

    return ray.get_runtime_context().get_node_id()


def _restore(into: str) -> bool:
    """Put the trial's latest checkpoint (if any) into ``into``; True when there was one."""
    from ray import tune

    checkpoint = tune.get_checkpoint()
    if checkpoint is None:
        return False
    shutil.rmtree(into, ignore_errors=True)
    checkpoint.to_directory(into)
    return True


def _final_metrics(job: Job) -> dict[str, float]:
    run = load_run(job.run_dir, job.run.env.env_id, job.run.variant.name, job.run.seed)
    if run is None or not len(run.eval_returns):
        return {}
    return {"final_return": run.final, "auc": run.auc()}


def run_trainable(config: dict[str, Any]) -> None:
    """One run of a suite as a Tune trial (``config["job"]``: a :class:`~benchmarks.execute.Job`
    planned on the driver). Raises when the script fails, so Tune retries it."""

    root = code_root()
    _use_code(root)
    work = _work_dir()
    job = localize(config["job"], work)
    restored = _restore(job.run_dir)
    poll_s = float(config.get("poll_s", 5.0))
    base = {"run": job.run.rel_dir, "auc": float("nan")}
    if is_done(job.run_dir):
        status: dict[str, Any] = {"status": "ok", "seconds": 0.0}
    else:
        resumed = os.path.exists(os.path.join(job.run_dir, MANIFEST))  # run_job resumes it
        os.makedirs(job.run_dir, exist_ok=True)
        status = _watch(lambda: run_job(job, root, run_in_group), job.run_dir, poll_s, base)
        status["resumed"] = resumed
    ok = status["status"] in ("ok", "skipped")
    metrics = {
        **base,
        **_final_metrics(job),
        "final": True,
        "status": status["status"],
        "seconds": status["seconds"],
        "restored": restored,
        "resumed": bool(status.get("resumed")),
        "node": _node_id(),
        "finished_at": time.time(),
    }
    _upload(job.run_dir, metrics)
    shutil.rmtree(work, ignore_errors=True)  # the storage has it now
    if not ok:
        raise RuntimeError(f"{job.run.rel_dir}: {status['status']} (stdout.log in the checkpoint)")


def _define_by_run(trial: Any, variant: str) -> dict[str, Any]:
    """OptunaSearch's space: :func:`benchmarks.spaces.suggest` for ``variant``; the
    Optuna trial number travels as a constant of the config."""
    suggest(trial, variant)
    return {"number": getattr(trial, "ot_trial", trial).number}


def tune_trainable(config: dict[str, Any], settings: dict[str, Any], n_jobs: int = 1) -> None:
    """One tuning trial as a Tune trial: the configuration of ``config``'s Optuna parameters
    (rebuilt with tune.py's search space), run on the study's tuning seeds by
    :func:`benchmarks.tuning.run_trial` and scored by its mean AUC (``auc``; NaN when a seed
    failed, which fails the trial as in the local tuner)."""
    import optuna

    study = StudySettings(**{**settings, "seeds": tuple(settings["seeds"])})
    params = {k: v for k, v in config.items() if k not in ("number", "poll_s")}
    number = int(config["number"])
    flags = suggest(optuna.trial.FixedTrial(params, number), study.variant)
    work = _work_dir()
    trial = study.trial(flags, work, number)
    folder = os.path.join(work, f"trial{number}")
    restored = _restore(folder)
    os.makedirs(folder, exist_ok=True)
    root = code_root()
    _use_code(root)
    start = time.time()
    result = _watch(
        lambda: run_trial(trial, n_jobs, functools.partial(run_job, cwd=root, launch=run_in_group)),
        folder,
        float(config.get("poll_s", 5.0)),
        {"auc": float("nan"), "number": number},
    )
    metrics = {
        "final": True,
        "number": number,
        "auc": result.value,
        "flags_json": json.dumps(flags),
        "auc_json": json.dumps({str(k): v for k, v in result.auc.items()}),
        "seconds_json": json.dumps({str(k): v for k, v in result.seconds.items()}),
        "failed_seeds_json": json.dumps(result.failed),
        "wall_seconds": round(time.time() - start, 1),
        "restored": restored,
        "node": _node_id(),
        "finished_at": time.time(),
    }
    _upload(folder, metrics)
    shutil.rmtree(work, ignore_errors=True)


# ---------------------------------------------------------------------------- driver side
def runtime_env(options: SweepOptions, excludes: tuple[str, ...] = ()) -> dict[str, Any]:
    """The job's ``runtime_env``: the repository's code as its ``working_dir``, without
    :data:`CODE_EXCLUDES` and ``excludes``; or, without ``ship_code``, this checkout on the
    nodes' ``PYTHONPATH``.

    Example:
        >>> env = runtime_env(SweepOptions())
        >>> env["working_dir"] == REPO_ROOT, "benchmarks/results" in env["excludes"]
        (True, True)
    """
    if options.ship_code:
        return {"working_dir": REPO_ROOT, "excludes": [*CODE_EXCLUDES, *excludes]}
    return {"env_vars": {"PYTHONPATH": REPO_ROOT}}


def connect(options: SweepOptions, excludes: tuple[str, ...] = ()) -> Any:
    """``ray.init`` with the code in the job's ``runtime_env`` (unless ``ship_code`` is off)."""
    ray = require_ray()
    if ray.is_initialized():
        return ray
    # One checkpoint kept per trial forces an experiment snapshot per upload; that is wanted.
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    kwargs: dict[str, Any] = {"runtime_env": runtime_env(options, excludes), "log_to_driver": False}
    if options.address is None and options.num_cpus:
        kwargs["num_cpus"] = options.num_cpus
    ray.init(address=options.address, **kwargs)
    return ray


def _excludes(*paths: str) -> tuple[str, ...]:
    """The repository-relative forms of those of ``paths`` that lie inside the repository."""
    out = []
    for path in paths:
        if "://" in path:
            continue
        rel = os.path.relpath(os.path.abspath(path), REPO_ROOT)
        if not rel.startswith(".."):
            out.append(rel)
    return tuple(out)


def experiment_name(storage: str, base: str, resume: bool) -> str:
    """``base``, or ``base-2``, ``base-3``, ...: with ``resume`` the latest that exists in
    ``storage``, without it the first free one."""
    from ray import tune

    names = [base, *(f"{base}-{i}" for i in range(2, 1000))]
    taken = []
    for name in names:
        if not tune.Tuner.can_restore(_join(storage, name)):
            break
        taken.append(name)
    if resume:
        if not taken:
            raise SystemExit(f"--resume-sweep: no sweep {base!r} in {storage} to continue")
        return taken[-1]
    if taken:
        print(
            f"sweep {taken[-1]!r} exists in {storage}; starting {names[len(taken)]!r} "
            "(--resume-sweep continues the existing one)",
            flush=True,
        )
    return names[len(taken)]


def _join(storage: str, name: str) -> str:
    return f"{storage.rstrip('/')}/{name}"


def _copy_checkpoint(checkpoint: Any, dest: str) -> None:
    """Download a trial's checkpoint from the storage into ``dest`` (replacing it)."""
    parent = os.path.dirname(os.path.abspath(dest))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".gather-", dir=parent)
    try:
        checkpoint.to_directory(os.path.join(tmp, "run"))
        if os.path.exists(dest):
            shutil.rmtree(dest)
        os.replace(os.path.join(tmp, "run"), dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _gatherer(dest_of: Callable[[dict[str, Any]], str]) -> Any:
    """A Tune callback (on the driver) that copies each ending trial's checkpoint to
    ``dest_of(trial.config)``; ``gathered`` holds the trial ids copied."""
    from ray import tune

    class Gather(tune.Callback):
        def __init__(self) -> None:
            self.gathered: set[str] = set()

        def gather(self, trial_id: str, config: dict[str, Any], checkpoint: Any) -> None:
            if checkpoint is None or trial_id in self.gathered:
                return
            dest = dest_of(config)
            _copy_checkpoint(checkpoint, dest)
            self.gathered.add(trial_id)
            print(f"gathered {trial_id} -> {dest}", flush=True)

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any):
            self.gather(trial.trial_id, trial.config, trial.checkpoint)

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any):
            self.gather(trial.trial_id, trial.config, trial.checkpoint)

    return Gather()


def _run_config(options: SweepOptions, name: str, callbacks: list) -> Any:
    from ray import tune

    return tune.RunConfig(
        name=name,
        storage_path=options.storage,
        failure_config=tune.FailureConfig(max_failures=options.max_failures),
        checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
        callbacks=callbacks,
        verbose=0,
    )


def _fit(
    trainable: Any,
    options: SweepOptions,
    name: str,
    gather: Any,
    make: Callable[[], Any],
) -> Any:
    """Start (``make()``) or restore the experiment, fit it, gather what the callback missed."""
    from ray import tune

    path = _join(options.storage, name)
    if options.resume:
        print(f"continuing sweep {path}", flush=True)
        tuner = tune.Tuner.restore(
            path, trainable=trainable, resume_unfinished=True, resume_errored=True
        )
    else:
        tuner = make()
    results = tuner.fit()
    for result in results:
        trial_id = str(result.metrics.get("trial_id", result.path))
        gather.gather(trial_id, result.config, result.checkpoint)
    return results


def suite_sweep_name(jobs: list[Job]) -> str:
    """``run-<suite>``: the default name of a suite's sweep."""
    return f"run-{jobs[0].run.suite}"


def run_suite(jobs: list[Job], runs_root: str, options: SweepOptions) -> list[dict[str, Any]]:
    """Run the jobs as Tune trials (one CPU each); copy each run folder from the storage to
    ``<runs_root>/<job.run.rel_dir>``; return a status per run as ``run_local`` does."""
    if not jobs:
        return []
    ray = connect(options, _excludes(runs_root, options.storage))
    from ray import tune

    try:
        name = experiment_name(
            options.storage, options.name or suite_sweep_name(jobs), options.resume
        )
        gather = _gatherer(lambda config: os.path.join(runs_root, config["job"].run.rel_dir))
        trainable = tune.with_resources(run_trainable, {"cpu": 1})

        def make() -> Any:
            space = {"job": tune.grid_search(jobs), "poll_s": options.poll_s}
            return tune.Tuner(
                trainable,
                param_space=space,
                tune_config=tune.TuneConfig(
                    max_concurrent_trials=options.concurrency or None,
                    trial_dirname_creator=_trial_dirname,
                ),
                run_config=_run_config(options, name, [gather]),
            )

        results = _fit(trainable, options, name, gather, make)
    finally:
        ray.shutdown()
    statuses = []
    for result in results:
        metrics = result.metrics or {}
        run = result.config["job"].run.rel_dir
        status = metrics.get("status", "failed (no result)")
        if result.error is not None and status in ("ok", "skipped"):
            status = f"failed ({type(result.error).__name__})"
        statuses.append(
            {"run": run, "status": status, "seconds": float(metrics.get("seconds", 0.0))}
        )
    for i, r in enumerate(sorted(statuses, key=lambda r: r["run"]), 1):
        print(f"[{i}/{len(statuses)}] {r['status']:>10} {r['seconds']:>7.1f}s {r['run']}")
    return statuses


def _trial_dirname(trial: Any) -> str:
    return f"trial_{trial.trial_id}"


# ---------------------------------------------------------------------------- tuning
def _study_search(**kwargs: Any) -> Any:
    """An OptunaSearch that writes into the local tuner's SQLite study what its objective
    records (flags, per-seed AUCs and seconds), fails a trial whose seeds failed, and marks a
    trial that Tune gave up on as interrupted (not counted, re-queued), as tune.py does."""
    import optuna
    from ray.tune.search.optuna import OptunaSearch

    class StudySearch(OptunaSearch):
        def on_trial_result(self, trial_id: str, result: dict) -> None:
            return None  # intermediate results are checkpoint uploads, not scores

        def on_trial_complete(
            self, trial_id: str, result: dict | None = None, error: bool = False
        ) -> None:
            if trial_id in self._completed_trials or trial_id not in self._ot_trials:
                return
            ot_trial = self._ot_trials[trial_id]
            info = result or {}
            for key in ("flags", "auc", "seconds", "failed_seeds"):
                if f"{key}_json" in info:
                    value = json.loads(info[f"{key}_json"])
                    if key != "failed_seeds" or value:
                        ot_trial.set_user_attr(key, value)
            if "wall_seconds" in info:
                ot_trial.set_user_attr("wall_seconds", info["wall_seconds"])
            ot_trial.set_user_attr("ray_trial_id", trial_id)
            value = info.get("auc")
            final = bool(info.get("final")) and not error
            if not final:
                ot_trial.set_user_attr("interrupted", True)
                self._ot_study.tell(ot_trial, state=optuna.trial.TrialState.FAIL)
                self._ot_study.enqueue_trial(
                    ot_trial.params, user_attrs={"rerun_of": ot_trial.number}
                )
            elif value is None or not math.isfinite(value):
                self._ot_study.tell(ot_trial, state=optuna.trial.TrialState.FAIL)
            else:
                self._ot_study.tell(ot_trial, value)
            self._completed_trials.add(trial_id)

    return StudySearch(**kwargs)


def tune_study(
    settings: Any,
    trials: int,
    storage: str,
    runs_dir: str,
    options: SweepOptions,
) -> Any:
    """Run the study ``settings`` (a :class:`benchmarks.tuning.StudySettings`) on Ray Tune until
    ``trials`` trials count, one trial at a time unless ``options.concurrency`` says otherwise
    (one at a time draws the same configurations as the local tuner); return the study."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    tuning.ensure_sqlite_dir(storage)
    sampler = tuning.sampler_for(settings, storage)  # seeded as the local tuner seeds it
    study = tuning.open_study(settings, storage, requeue=not options.resume)
    todo = trials - len(tuning.counted(study.get_trials(deepcopy=False)))
    if todo <= 0 and not options.resume:
        return study
    variant = get_suite(settings.suite).variant(settings.variant)
    root = os.path.join(runs_dir, settings.env_id.replace("/", "-"), variant.slug)
    ray = connect(options, _excludes(runs_dir, options.storage))
    from ray import tune

    n_jobs = options.jobs
    try:
        base = options.name or f"tune-{settings.env_id.replace('/', '-')}-{variant.slug}"
        name = experiment_name(options.storage, base, options.resume)
        gather = _gatherer(lambda config: os.path.join(root, f"trial{config['number']}"))
        trainable = tune.with_resources(
            tune.with_parameters(tune_trainable, settings=asdict(settings), n_jobs=n_jobs),
            {"cpu": n_jobs},
        )

        def make() -> Any:
            search = _study_search(
                space=functools.partial(_define_by_run, variant=settings.variant),
                metric="auc",
                mode="max",
                sampler=sampler,
                study_name=study.study_name,
                storage=optuna.storages.get_storage(storage),
            )
            return tune.Tuner(
                trainable,
                param_space={"poll_s": options.poll_s},
                tune_config=tune.TuneConfig(
                    search_alg=search,
                    num_samples=todo,
                    max_concurrent_trials=options.concurrency or 1,
                    trial_dirname_creator=_trial_dirname,
                ),
                run_config=_run_config(options, name, [gather]),
            )

        results = _fit(trainable, options, name, gather, make)
    finally:
        ray.shutdown()
    for result in results:
        metrics = result.metrics or {}
        print(
            f"trial {metrics.get('number', '?')}: AUC {metrics.get('auc', float('nan')):.2f} "
            f"({metrics.get('wall_seconds', 0):.0f}s) {metrics.get('flags_json', '')}",
            flush=True,
        )
    return optuna.load_study(study_name=study.study_name, storage=storage)
