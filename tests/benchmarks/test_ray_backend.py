"""``--backend ray`` (benchmarks/backends/ray.py): suite runs and tuning trials as Ray Tune
trials whose run folders come back through Tune's storage.

The default set runs a two-run sweep on a local single-node Ray. The slow ones start a real
two-node cluster with ``ray start`` (loopback only), and kill a sweep with SIGINT and continue it
with ``--resume-sweep``. Every Ray process a test starts is ended by its pid.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("ray.tune", reason="Ray Tune is not installed (pip install 'cbd-rl[ray]')")
pytest.importorskip("optuna", reason="optuna is not installed (pip install 'cbd-rl[tune]')")

from benchmarks import run, suites  # noqa: E402
from benchmarks.backends.ray import RAY_MISSING, SweepOptions, experiment_name  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
IP = "127.0.0.2"  # loopback; Ray replaces 127.0.0.1 with the machine's outward address
TINY = (
    "--learning-starts=100",
    "--train-frequency=50",
    "--gradient-steps=5",
    "--batch-size=16",
    "--buffer-size=500",
    "--hidden-sizes",
    "16",
    "16",
    "--n-categories=3",
    "--cbd-warmup=50",
    "--eval-every=100",
    "--eval-episodes=1",
    "--no-progress",
)
DRIVER = """
import sys
sys.path.insert(0, {repo!r})
from benchmarks import run, suites
suites.SUITES["tiny"] = suites.Suite(
    name="tiny",
    envs=(suites.EnvSpec("CartPole-v1", {steps}),),
    variants=(
        suites.Variant("CBDQ", suites.DQN_SCRIPT, ("--cbd",)),
        suites.Variant("DQN", suites.DQN_SCRIPT, ("--no-cbd",)),
    ),
    seeds={seeds!r},
    cbd="CBDQ",
    common_args={args!r},
)
sys.exit(run.main(sys.argv[1:]))
"""


def tiny_suite(seeds: tuple[int, ...], steps: int = 300, args: tuple = TINY) -> suites.Suite:
    return suites.Suite(
        name="tiny",
        envs=(suites.EnvSpec("CartPole-v1", steps),),
        variants=(
            suites.Variant("CBDQ", suites.DQN_SCRIPT, ("--cbd",)),
            suites.Variant("DQN", suites.DQN_SCRIPT, ("--no-cbd",)),
        ),
        seeds=seeds,
        cbd="CBDQ",
        common_args=args,
    )


def write_driver(path: Path, seeds: tuple[int, ...], steps: int = 300, args: tuple = TINY) -> Path:
    """A script that registers the tiny suite and runs ``benchmarks.run``'s CLI."""
    path.write_text(DRIVER.format(repo=str(REPO), steps=steps, seeds=seeds, args=args))
    return path


def final_results(storage: Path) -> list[dict]:
    """Every result line of every trial in the storage (the trials' own reports)."""
    lines = []
    for path in storage.glob("*/trial_*/result.json"):
        lines += [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return lines


def ray_pids(*marks: str) -> list[int]:
    """Processes whose command line names one of ``marks`` (our temp folders)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as fh:
                cmdline = fh.read().decode(errors="replace")
        except OSError:
            continue
        if any(mark in cmdline for mark in marks) or _holds(entry, marks):
            pids.append(int(entry))
    return pids


def _holds(pid: str, marks: tuple[str, ...]) -> bool:
    """Whether the process has a file open under one of ``marks`` (Ray renames its agents'
    command lines, but they keep their logs in the node's temp dir open)."""
    try:
        targets = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
    except OSError:
        return False
    return any(mark in target for target in targets for mark in marks)


def end_processes(*marks: str) -> None:
    """SIGTERM, then SIGKILL, every process of ours that names one of ``marks``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in ray_pids(*marks):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.time() + 10
        while ray_pids(*marks) and time.time() < deadline:
            time.sleep(0.2)
    assert not ray_pids(*marks), "Ray processes left behind"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((IP, 0))
        return s.getsockname()[1]


@pytest.fixture
def node_work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Where the trials keep their runs on a node (inherited by the Ray started here)."""
    work = tmp_path / "node-work"
    monkeypatch.setenv("CBD_RAY_WORK_DIR", str(work))
    return work


def leftover_runs(work: Path) -> list[Path]:
    return list(work.rglob("metrics.jsonl")) if work.exists() else []


def test_experiment_names_and_missing_ray_message(tmp_path: Path) -> None:
    assert experiment_name(str(tmp_path), "run-x", resume=False) == "run-x"
    with pytest.raises(SystemExit, match="no sweep"):
        experiment_name(str(tmp_path), "run-x", resume=True)
    assert "pip install 'cbd-rl[ray]'" in RAY_MISSING
    assert SweepOptions(storage_path="rel").storage == os.path.abspath("rel")
    assert SweepOptions(storage_path="s3://b/p").storage == "s3://b/p"


def test_single_node_sweep_gathers_runs_from_storage(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, node_work: Path
) -> None:
    """Two runs on a local one-node Ray: the run folders land in the runs root, in the local
    backend's layout, from the storage; the node keeps no copy."""
    monkeypatch.setitem(suites.SUITES, "tiny", tiny_suite((0,)))
    runs_dir, storage = tmp_path / "runs", tmp_path / "storage"
    argv = ["--suite", "tiny", "--runs-dir", str(runs_dir), "--backend", "ray"]
    argv += ["--storage-path", str(storage), "--ray-num-cpus", "2"]
    assert run.main(argv) == 0
    dirs = [runs_dir / r.rel_dir for r in suites.SUITES["tiny"].runs()]
    assert len(dirs) == 2
    for d in dirs:
        assert (d / "DONE").exists() and (d / "config.json").exists(), d
        assert [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    finals = [r for r in final_results(storage) if r.get("final")]
    assert sorted(r["run"] for r in finals) == sorted(
        r.rel_dir for r in suites.SUITES["tiny"].runs()
    )
    assert all(r["status"] == "ok" and r["final_return"] > 0 for r in finals)
    assert list(storage.glob("run-tiny/trial_*/checkpoint_*/DONE"))  # what the driver read
    assert not leftover_runs(node_work)
    # A second sweep of the same suite does not overwrite the first experiment.
    assert experiment_name(str(storage), "run-tiny", resume=False) == "run-tiny-2"


@pytest.mark.slow
def test_two_node_cluster_sweep(tmp_path: Path, node_work: Path) -> None:
    """A head and a worker node started with ``ray start`` (separate temp dirs, loopback), a
    sweep of four runs through ``--ray-address``: both nodes run trials, every run folder is
    gathered on the driver from the storage, and no node keeps a copy."""
    head = Path(tempfile.mkdtemp(prefix="cbdh", dir="/tmp"))  # Ray's sockets need short paths
    worker = Path(tempfile.mkdtemp(prefix="cbdw", dir="/tmp"))
    port = free_port()
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    ray = [sys.executable, "-m", "ray.scripts.scripts", "start", "--num-cpus=1"]
    try:
        subprocess.run(
            [*ray, "--head", f"--port={port}", f"--temp-dir={head}", f"--node-ip-address={IP}"]
            + ["--include-dashboard=false"],
            check=True,
            env=env,
            capture_output=True,
            timeout=120,
        )
        subprocess.run(
            [*ray, f"--address={IP}:{port}", f"--temp-dir={worker}", f"--node-ip-address={IP}"],
            check=True,
            env=env,
            capture_output=True,
            timeout=120,
        )
        driver = write_driver(tmp_path / "driver.py", (0, 1))
        runs_dir, storage = tmp_path / "runs", tmp_path / "storage"
        proc = subprocess.run(
            [sys.executable, str(driver), "--suite", "tiny", "--runs-dir", str(runs_dir)]
            + ["--backend", "ray", "--ray-address", f"{IP}:{port}"]
            + ["--storage-path", str(storage)],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=400,
        )
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        finals = [r for r in final_results(storage) if r.get("final")]
        assert len(finals) == 4 and all(r["status"] == "ok" for r in finals)
        assert len({r["node"] for r in finals}) == 2  # both nodes ran trials
        for r in finals:
            assert (runs_dir / r["run"] / "DONE").exists()
            assert (runs_dir / r["run"] / "metrics.jsonl").exists()
        assert not leftover_runs(node_work)
        assert not [p for p in (head, worker) for p in p.rglob("metrics.jsonl")]
        # Only code was shipped: no committed report or result data in the nodes' copies.
        assert not [p for p in (head, worker) for p in p.rglob("REPORT.md")]
        assert not [p for p in (head, worker) for p in p.rglob("curves.csv.gz")]
    finally:
        end_processes(str(head), str(worker))


@pytest.mark.slow
def test_killed_sweep_resumes(tmp_path: Path, node_work: Path) -> None:
    """A sweep of three runs on one CPU, interrupted (SIGINT) after the first run is gathered
    and while the second has uploaded a script checkpoint, continues with ``--resume-sweep``:
    every run finishes, the finished one is not run again, the interrupted one continues from
    its uploaded checkpoint with ``--resume``."""
    args = tuple(a for a in TINY if a != "--eval-every=100") + (
        "--eval-every=1000",
        "--checkpoint-every=500",
    )
    driver = write_driver(tmp_path / "driver.py", (0, 1), steps=3000, args=args)
    runs_dir, storage = tmp_path / "runs", tmp_path / "storage"
    argv = [sys.executable, str(driver), "--suite", "tiny", "--runs-dir", str(runs_dir)]
    argv += ["--backend", "ray", "--storage-path", str(storage), "--ray-num-cpus", "1"]
    argv += ["--ray-poll-s", "0.5", "--seed", "0", "--env", "CartPole-v1"]
    ray_tmp = Path(tempfile.mkdtemp(prefix="cbdr", dir="/tmp"))
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_TMPDIR=str(ray_tmp))
    env["CBD_RAY_WORK_DIR"] = str(node_work)
    try:
        proc = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE, text=True)
        deadline = time.time() + 300
        first = None
        while time.time() < deadline and proc.poll() is None:
            done = list(runs_dir.glob("tiny/*/*/seed0/DONE"))
            partial = [
                r
                for r in final_results(storage)
                if r.get("final") is False and done and r["run"] not in str(done[0])
            ]
            if done and partial:
                first = done[0].parent
                break
            time.sleep(0.3)
        assert first is not None, "no run finished and no checkpoint uploaded in time"
        killed_at = time.time()
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=120)
        end_processes(str(ray_tmp), str(node_work))  # the Ray and any orphaned script
        shutil.rmtree(node_work)  # the node's copies are gone: the resume reads the storage

        resumed = subprocess.run(
            [*argv, "--resume-sweep"], cwd=tmp_path, env=env, capture_output=True, text=True
        )
        assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
        finals = [r for r in final_results(storage) if r.get("final")]
        assert sorted(r["run"] for r in finals) == [
            "tiny/CartPole-v1/cbdq/seed0",
            "tiny/CartPole-v1/dqn/seed0",
        ]  # one final result per run: none ran twice
        before = [r for r in finals if r["finished_at"] < killed_at]
        after = [r for r in finals if r["finished_at"] > killed_at]
        assert len(before) == 1 and before[0]["run"] in str(first)
        assert len(after) == 1 and after[0]["restored"] and after[0]["resumed"]
        for r in finals:
            assert (runs_dir / r["run"] / "DONE").exists()
        assert not leftover_runs(node_work)
    finally:
        end_processes(str(ray_tmp))


@pytest.mark.slow
def test_ray_tuner_draws_what_the_local_tuner_draws(tmp_path: Path, node_work: Path) -> None:
    """``benchmarks.tune --backend ray`` (OptunaSearch, one trial at a time) fills the same
    SQLite study as the local tuner, with the same configurations and scores, and gathers the
    trial runs into the local layout; --export reads it."""
    from benchmarks import tune, tuning

    common = ["--env", "CartPole-v1", "--variant", "DQN", "--trials", "2", "--seed", "100"]
    common += ["--total-timesteps", "300", "--eval-every", "60", "--eval-episodes", "1"]
    local_db, ray_db = f"sqlite:///{tmp_path}/local.db", f"sqlite:///{tmp_path}/ray.db"
    assert tune.main([*common, "--storage", local_db, "--runs-dir", str(tmp_path / "l")]) == 0
    argv = [*common, "--storage", ray_db, "--runs-dir", str(tmp_path / "r"), "--backend", "ray"]
    argv += ["--storage-path", str(tmp_path / "storage"), "--ray-num-cpus", "1"]
    assert tune.main(argv) == 0
    import optuna

    name = tuning.study_name("CartPole-v1", "DQN")
    local = optuna.load_study(study_name=name, storage=local_db).trials
    remote = optuna.load_study(study_name=name, storage=ray_db).trials
    assert [t.params for t in remote] == [t.params for t in local]
    assert [t.value for t in remote] == [t.value for t in local]
    assert [t.user_attrs["flags"] for t in remote] == [t.user_attrs["flags"] for t in local]
    for t in remote:
        assert (
            tmp_path / "r" / "CartPole-v1" / "dqn" / f"trial{t.number}" / "seed100" / "DONE"
        ).exists()
    assert tuning.export(ray_db, str(tmp_path / "tuned"))
    assert not leftover_runs(node_work)
