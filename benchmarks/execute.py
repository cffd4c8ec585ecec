"""Jobs and the local runner: a suite's runs resolved to run folders and command lines, each run
as a subprocess of its script.

A job's run lands in ``<runs-dir>/<suite>/<env>/<variant>/seed<k>/`` (metrics.jsonl,
config.json, TensorBoard events, stdout.log, command.json, provenance.json). A run with a
``DONE`` marker is skipped, so an interrupted suite resumes where it stopped; a half-finished run
continues from its checkpoint (``--extra=--checkpoint-every=N``) or, without one, is started
again from scratch.

Example:
    >>> jobs = plan("classic", "/tmp/runs", envs=("CartPole-v1",), seeds=(0,))
    >>> [job.run.variant.name for job in jobs]
    ['CBDQ', 'DQN', 'Double DQN', 'Dueling DQN']
    >>> jobs[0].run_dir
    '/tmp/runs/classic/CartPole-v1/cbdq/seed0'
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from typing import IO, Any

from benchmarks.core.paths import REPO_ROOT
from benchmarks.core.provenance import provenance
from benchmarks.run_folders import CHECKPOINT_MANIFEST, COMMAND_FILE, LOG_FILE
from benchmarks.suites import TUNED_DIR, Run, get_suite, resolve_tuned
from cleanrl_cbd.utils.runlog import PROVENANCE_FILE, is_done


@dataclass(frozen=True)
class Job:
    """A run resolved to a directory and a command line."""

    run: Run
    run_dir: str
    command: tuple[str, ...]


def plan(
    suite_name: str,
    runs_dir: str,
    python: str = sys.executable,
    extra: tuple[str, ...] = (),
    envs: tuple[str, ...] = (),
    variants: tuple[str, ...] = (),
    seeds: tuple[int, ...] = (),
    tuned_dir: str = TUNED_DIR,
    allow_off_protocol: bool = False,
) -> list[Job]:
    """The suite's jobs, optionally filtered by env id, variant name or seed.

    For a suite with ``tuned=True`` every selected run gets its tuned flags; a missing tuned
    configuration raises :class:`~benchmarks.suites.TunedConfigError`.
    """
    suite = get_suite(suite_name)
    jobs = []
    for run in suite.runs():
        if envs and run.env.env_id not in envs:
            continue
        if variants and run.variant.name not in variants:
            continue
        if seeds and run.seed not in seeds:
            continue
        if suite.tuned:
            run = resolve_tuned(run, tuned_dir, allow_off_protocol)
        # Absolute, because the scripts run with the repository root as working directory.
        run_dir = os.path.abspath(os.path.join(runs_dir, run.rel_dir))
        command = (*run.command(python, os.path.dirname(run_dir)), *extra)
        jobs.append(Job(run, run_dir, command))
    return jobs


def run_command(
    command: Sequence[str], cwd: str, stdout: IO[Any], env: Mapping[str, str] | None
) -> int:
    """A job's script as this process's child (the local runner's way); its exit status."""
    return subprocess.run(
        command, cwd=cwd, stdout=stdout, stderr=subprocess.STDOUT, env=env
    ).returncode


Launcher = Callable[[Sequence[str], str, IO[Any], Mapping[str, str] | None], int]
"""How a job's command is started and waited for: (command, cwd, stdout, env) -> exit status."""


def run_job(job: Job, cwd: str = REPO_ROOT, launch: Launcher = run_command) -> dict[str, Any]:
    """Run one job to completion; return its status. A partial run with a checkpoint (its
    command had ``--checkpoint-every``) continues from it with ``--resume``; one without is
    started again from scratch. ``launch`` starts the script (the Ray backend's runs it in a
    process group that ends with the trial)."""
    if is_done(job.run_dir):
        return {"run": job.run.rel_dir, "status": "skipped", "seconds": 0.0}
    resume = os.path.exists(os.path.join(job.run_dir, CHECKPOINT_MANIFEST))
    if os.path.exists(job.run_dir) and not resume:
        shutil.rmtree(job.run_dir)  # a partial run: its metrics would be appended to
    os.makedirs(job.run_dir, exist_ok=True)
    command = [*job.command, "--resume", job.run_dir] if resume else list(job.command)
    with open(os.path.join(job.run_dir, COMMAND_FILE), "w", encoding="utf-8") as fh:
        json.dump({"command": command, "cwd": cwd}, fh)
    # A resumed run keeps the provenance of its start beside that of each continuation.
    name = PROVENANCE_FILE if not resume else f"provenance-resume-{int(time.time())}.json"
    with open(os.path.join(job.run_dir, name), "w", encoding="utf-8") as fh:
        json.dump(provenance(command, cwd), fh, indent=2)
        fh.write("\n")
    # The script imports the checkout whose commit provenance.json records (``cwd``), not the
    # copy an editable install points at: a worktree of a fixed commit beside the main one
    # would otherwise run the main one's code under the worktree's commit.
    python_path = os.pathsep.join(p for p in (cwd, os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=python_path)
    start = time.time()
    mode = "a" if resume else "w"
    with open(os.path.join(job.run_dir, LOG_FILE), mode, encoding="utf-8") as log:
        returncode = launch(command, cwd, log, env)
    seconds = time.time() - start
    status = "ok" if returncode == 0 and is_done(job.run_dir) else f"failed ({returncode})"
    return {"run": job.run.rel_dir, "status": status, "seconds": round(seconds, 1)}


def run_local(jobs: list[Job], n_jobs: int) -> list[dict[str, Any]]:
    """A pool of ``n_jobs`` worker threads, each waiting on one subprocess at a time."""
    results = []
    with ThreadPoolExecutor(max_workers=n_jobs) as pool:
        futures = [pool.submit(run_job, job) for job in jobs]
        for i, future in enumerate(as_completed(futures), 1):
            result = future.result()
            results.append(result)
            print(
                f"[{i}/{len(jobs)}] {result['status']:>10} {result['seconds']:>7.1f}s "
                f"{result['run']}",
                flush=True,
            )
    return results
