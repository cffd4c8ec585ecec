"""Checkpoints and --resume: a run killed with SIGKILL and resumed with ``--resume RUN_DIR`` alone
(the flags come from the checkpoint) ends bit-identical to one that was never interrupted
(classic control, MuJoCo), or continues with no step lost or doubled (Atari, whose episodes
restart); the files are atomic, checksummed and versioned."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from cleanrl_cbd.utils import checkpoint
from cleanrl_cbd.utils.checkpoint import Checkpointer, CheckpointError, read_manifest

ROOT = Path(__file__).resolve().parents[2]
TIME_KEYS = ("SPS", "perf/", "time")


def run_script(script: str, flags: list[str], kill_after_checkpoint: bool = False) -> int:
    """Run ``cleanrl_cbd/<script>.py``; with ``kill_after_checkpoint``, SIGKILL it a random
    moment after its first checkpoint. Returns the exit status (-9 when killed)."""
    env = {**os.environ, "PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "cleanrl_cbd" / f"{script}.py"), *flags]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if kill_after_checkpoint:
        out = Path(flags[flags.index("--output-dir") + 1]) / flags[flags.index("--run-name") + 1]
        deadline = time.time() + 300
        while not (out / checkpoint.MANIFEST).exists() and proc.poll() is None:
            assert time.time() < deadline
            time.sleep(0.02)
        time.sleep(random.Random(os.getpid()).uniform(0.0, 2.0))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode in (0, -signal.SIGKILL), stderr.decode()[-3000:]
    return proc.returncode


def records(run_dir: Path) -> list[dict[str, Any]]:
    """metrics.jsonl without the wall-clock values (SPS, timings)."""
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if not any(t in k for t in TIME_KEYS)} for r in rows]


def model_tensors(path: Path) -> dict[str, torch.Tensor]:
    state = torch.load(path, map_location="cpu", weights_only=True)
    flat: dict[str, torch.Tensor] = {}
    for name, value in state.items():
        if isinstance(value, dict):
            flat.update({f"{name}.{k}": v for k, v in value.items() if isinstance(v, torch.Tensor)})
    return flat


def assert_bit_identical(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys() and a
    for key in a:
        assert torch.equal(a[key], b[key]), key


def kill_resume_compare(tmp_path: Path, script: str, flags: list[str]) -> tuple[Path, Path]:
    """An uninterrupted run and a run killed after a checkpoint, then resumed with
    ``--resume`` alone (its non-default flags come from the checkpoint); both finish."""
    common = [*flags, "--output-dir", str(tmp_path), "--save-model"]
    run_script(script, [*common, "--run-name", "straight"])
    killed = [*common, "--run-name", "killed"]
    status = run_script(script, killed, kill_after_checkpoint=True)
    resumed = tmp_path / "killed"
    if status != 0:  # the usual case; a run that won the race resumes nothing
        assert not (resumed / "DONE").exists()
        run_script(script, ["--resume", str(resumed)])
    assert (resumed / "DONE").exists()
    return tmp_path / "straight", resumed


DQN = ["--total-timesteps", "4000", "--learning-starts", "500", "--checkpoint-every", "500"]
DQN += ["--cbd-warmup", "400", "--cbd-refit-every", "700", "--eval-every", "1000"]
DQN += ["--eval-episodes", "2", "--explore", "belief", "--beta-start", "0.3", "--no-progress"]


def test_cbd_dqn_cartpole_killed_and_resumed_is_bit_identical(tmp_path: Path) -> None:
    straight, resumed = kill_resume_compare(tmp_path, "cbd_dqn", DQN)
    assert_bit_identical(model_tensors(straight / "model.pt"), model_tensors(resumed / "model.pt"))
    assert records(straight) == records(resumed)
    a = np.load(straight / "beliefs.npz", allow_pickle=False)
    b = np.load(resumed / "beliefs.npz", allow_pickle=False)
    assert a.files == b.files and all(
        np.array_equal(a[k], b[k]) for k in a.files if k != "__meta__"
    )


SAC = ["--env-id", "Hopper-v5", "--total-timesteps", "1200", "--learning-starts", "300"]
SAC += ["--checkpoint-every", "300", "--cbd-warmup", "200", "--cbd-refit-every", "400"]
SAC += ["--batch-size", "32", "--eval-episodes", "1", "--beta-start", "0.2", "--num-envs", "2"]


def test_cbd_sac_hopper_killed_and_resumed_is_bit_identical(tmp_path: Path) -> None:
    straight, resumed = kill_resume_compare(tmp_path, "cbd_sac_continuous", SAC)
    assert_bit_identical(model_tensors(straight / "model.pt"), model_tensors(resumed / "model.pt"))
    assert records(straight) == records(resumed)


PPO = ["--env-id", "ALE/Breakout-v5", "--num-envs", "2", "--num-steps", "32"]
PPO += ["--total-timesteps", "384", "--checkpoint-every", "64", "--no-anneal-lr"]
PPO += ["--cbd-warmup", "64", "--cbd-refit-every", "128", "--eval-episodes", "0"]
PPO += ["--num-minibatches", "2"]
PPO += ["--beta-start", "0.2", "--beta-final", "0.2"]  # nothing depends on the total budget


def test_cbd_ppo_breakout_resumes_with_no_step_lost_or_doubled(tmp_path: Path) -> None:
    flags = [*PPO, "--output-dir", str(tmp_path), "--save-model"]
    killed = tmp_path / "killed"
    status = run_script("cbd_ppo_atari", [*flags, "--run-name", "killed"], True)
    if status == 0:
        pytest.skip("the run finished before it could be killed")
    manifest = read_manifest(str(killed), "cbd_ppo_atari")
    step = manifest["step"]
    folder = killed / checkpoint.FOLDER / manifest["folder"]
    saved = torch.load(folder / "tensors.pt", weights_only=True)["s.agent"]
    # The weights up to the kill are those of a run that stops at the checkpoint's step.
    short = [*flags, "--run-name", "short"]
    short[short.index("--total-timesteps") + 1] = str(step)
    run_script("cbd_ppo_atari", short)
    short_model = model_tensors(tmp_path / "short" / "model.pt")
    agent = {k[len("agent.") :]: v for k, v in short_model.items() if k.startswith("agent.")}
    assert_bit_identical(saved, agent)
    run_script("cbd_ppo_atari", ["--resume", str(killed)])
    rows = records(killed)
    steps = [r["step"] for r in rows if "losses/value_loss" in r]
    assert steps == list(range(64, 385, 64))  # one update record per iteration, none twice
    assert any(r.get("checkpoint/restarted_episodes") == 2 for r in rows)


# ---------------------------------------------------------------- the format


def small_checkpoint(run_dir: Path, step: int = 10, value: float = 1.0) -> Checkpointer:
    net = torch.nn.Linear(3, 2)
    torch.nn.init.constant_(net.weight, value)
    ckpt = Checkpointer(str(run_dir), {"seed": 1}, "demo", every=10)
    ckpt.save(step, {"net": net, "n": step, "rng": np.random.default_rng(0)})
    return ckpt


def test_round_trip_of_modules_values_and_generators(tmp_path: Path) -> None:
    small_checkpoint(tmp_path, value=2.0)
    net, rng = torch.nn.Linear(3, 2), np.random.default_rng(5)
    values = Checkpointer(str(tmp_path), {"seed": 1}, "demo").resume({"net": net, "rng": rng})
    assert values["n"] == 10 and bool((net.weight == 2.0).all())
    assert rng.integers(1 << 30) == np.random.default_rng(0).integers(1 << 30)


def test_a_crash_while_writing_keeps_the_previous_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    small_checkpoint(tmp_path, step=10, value=1.0)
    real_replace = os.replace

    def crash(src: str, dst: str) -> None:
        if str(dst).endswith(checkpoint.MANIFEST):
            raise OSError("simulated crash before the manifest is replaced")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="simulated"):
        small_checkpoint(tmp_path, step=20, value=9.0)
    monkeypatch.setattr(os, "replace", real_replace)
    assert read_manifest(str(tmp_path), "demo")["step"] == 10
    net = torch.nn.Linear(3, 2)
    Checkpointer(str(tmp_path), {"seed": 1}, "demo").resume({"net": net})
    assert bool((net.weight == 1.0).all())
    assert not [p for p in os.listdir(tmp_path) if ".tmp-" in p]


def test_truncated_file_is_a_checksum_error(tmp_path: Path) -> None:
    small_checkpoint(tmp_path)
    folder = tmp_path / checkpoint.FOLDER / read_manifest(str(tmp_path), "demo")["folder"]
    data = (folder / "tensors.pt").read_bytes()
    (folder / "tensors.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"tensors.pt is corrupt or truncated \(SHA-256"):
        read_manifest(str(tmp_path), "demo")


def test_flipped_byte_is_a_checksum_error(tmp_path: Path) -> None:
    small_checkpoint(tmp_path)
    folder = tmp_path / checkpoint.FOLDER / read_manifest(str(tmp_path), "demo")["folder"]
    data = bytearray((folder / "arrays.npz").read_bytes())
    data[-1] ^= 0xFF
    (folder / "arrays.npz").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="arrays.npz is corrupt"):
        Checkpointer(str(tmp_path), {"seed": 1}, "demo").resume({})


def test_corrupt_manifest_version_script_and_config(tmp_path: Path) -> None:
    small_checkpoint(tmp_path)
    manifest_path = tmp_path / checkpoint.MANIFEST
    manifest = json.loads(manifest_path.read_text())
    with pytest.raises(CheckpointError, match="is a checkpoint of demo, not of cbd_dqn"):
        read_manifest(str(tmp_path), "cbd_dqn")
    with pytest.raises(CheckpointError, match="--seed differ from the checkpoint's flags"):
        read_manifest(str(tmp_path), "demo", {"seed": 2})
    read_manifest(str(tmp_path), "demo", {"seed": 1, "progress": False})  # harmless flag
    manifest_path.write_text(json.dumps({**manifest, "version": 99}))
    with pytest.raises(CheckpointError, match="version 99 is not supported"):
        read_manifest(str(tmp_path), "demo")
    manifest_path.write_text(json.dumps(manifest)[:40])
    with pytest.raises(CheckpointError, match="corrupt checkpoint.json"):
        read_manifest(str(tmp_path), "demo")
    shutil.rmtree(tmp_path / checkpoint.FOLDER)
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="is missing"):
        read_manifest(str(tmp_path), "demo")
    with pytest.raises(CheckpointError, match="no such folder"):
        read_manifest(str(tmp_path / "nope"), "demo")


def test_nothing_is_pickled(tmp_path: Path) -> None:
    small_checkpoint(tmp_path)
    folder = tmp_path / checkpoint.FOLDER / read_manifest(str(tmp_path), "demo")["folder"]
    torch.load(folder / "tensors.pt", weights_only=True)
    with np.load(folder / "arrays.npz", allow_pickle=False) as data:
        list(data.items())
    json.loads((folder / "state.json").read_text())
    with pytest.raises(TypeError, match="object array"):
        small_checkpoint(tmp_path).save(30, {"bad": np.array([object()])})


def test_cartpole_env_state_restores_exactly() -> None:
    import gymnasium as gym

    from cleanrl_cbd.cbd_dqn import make_vector_env

    def make() -> Any:
        envs = make_vector_env("CartPole-v1", 2, 0, {}, frame_stack=4)
        return gym.wrappers.vector.RecordEpisodeStatistics(envs)

    a, b = make(), make()
    a.reset(seed=3)
    b.reset(seed=4)
    for _ in range(30):
        a.step(a.action_space.sample())
    packer = checkpoint._Packer()
    state = json.loads(json.dumps(checkpoint.capture_envs(a, packer)))
    assert checkpoint.restore_envs(b, state, packer.arrays)
    for _ in range(40):
        actions = a.action_space.sample()
        assert np.array_equal(actions, b.action_space.sample())
        out_a, out_b = a.step(actions), b.step(actions)
        for x, y in zip(out_a[:4], out_b[:4], strict=True):
            assert np.array_equal(x, y)


def test_benchmark_runner_resumes_a_partial_run_from_its_checkpoint(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from benchmarks.run import Job, run_job

    finish = "import sys, pathlib; pathlib.Path(sys.argv[-1], 'DONE').write_text(str(sys.argv))"
    command = (sys.executable, "-c", finish, "--checkpoint-every", "10", "--resume-target")
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / checkpoint.MANIFEST).write_text("{}")
    (partial / "metrics.jsonl").write_text('{"step": 10}\n')
    job = Job(SimpleNamespace(rel_dir="partial"), str(partial), command)  # type: ignore[arg-type]
    assert run_job(job)["status"] == "ok"
    assert f"'--resume', '{partial}'" in (partial / "DONE").read_text()
    assert (partial / "metrics.jsonl").exists()  # kept: the resumed run truncates it itself
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "metrics.jsonl").write_text('{"step": 10}\n')
    job = Job(SimpleNamespace(rel_dir="fresh"), str(fresh), (*command, str(fresh)))  # type: ignore[arg-type]
    assert run_job(job)["status"] == "ok"
    assert "--resume'" not in (fresh / "DONE").read_text()
    assert not (fresh / "metrics.jsonl").exists()  # no checkpoint: started again from scratch


def test_a_resumed_store_keeps_its_thread_limit(tmp_path: Path) -> None:
    """The store is loaded in place through its public state_dict: after a resume, setting
    ``store.threads`` still reaches its categoriser and k-means (one ThreadLimit, not two)."""
    import gymnasium as gym

    from cbd_wrappers import BeliefStore

    env = gym.make("CartPole-v1")

    def store() -> BeliefStore:
        return BeliefStore(env.observation_space, env.action_space, n_categories=2, warmup=8)

    trained = store()
    trained.observe(np.random.default_rng(0).normal(size=(16, 4)), np.zeros(16, np.int64))
    Checkpointer(str(tmp_path), {"seed": 1}, "demo", every=10).save(10, {"n": 1}, store=trained)
    resumed = store()
    Checkpointer(str(tmp_path), {"seed": 1}, "demo").resume({}, store=resumed)
    assert resumed.n_observed == 16 and resumed.fitted
    assert resumed.prior_of(1).tolist() == trained.prior_of(1).tolist()
    for n in (1, None):
        resumed.threads = n
        assert resumed.ccf.threads.n_threads == n
        assert resumed.ccf.kmeans.threads.n_threads == n
