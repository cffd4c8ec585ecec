"""Short learn() runs of CBDDQN, CBDSAC and CBDPPO that cross learning_starts and update weights."""

from __future__ import annotations

import sys
from collections import defaultdict
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger

from cbd_wrappers.sb3 import CBDDQN, CBDPPO, CBDSAC

STORE = {"warmup": 64, "refit_every": 256}
CBD = {"n_categories": 4, "beta_final": 0.5, "beta_fraction": 0.5, "store_kwargs": STORE}


class SpyLogger(Logger):
    """SB3 logger without outputs that remembers every recorded key."""

    def __init__(self) -> None:
        super().__init__(folder=None, output_formats=[])
        self.seen: dict[str, list[Any]] = defaultdict(list)

    def record(self, key: str, value: Any, exclude: Any = None) -> None:
        self.seen[key].append(value)
        super().record(key, value, exclude)


class ActionRecorder(gym.Wrapper):
    """Remembers the actions the env actually received."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.received: list[np.ndarray] = []

    def step(self, action: Any) -> Any:
        self.received.append(np.array(action, dtype=np.float64).reshape(-1))
        return super().step(action)


def params(model: Any) -> dict[str, th.Tensor]:
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def spy_observe(model: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    calls: list[tuple[np.ndarray, np.ndarray]] = []
    original = model.belief_store.observe

    def observe(obs: Any, actions: Any) -> None:
        calls.append((np.array(obs), np.array(actions)))
        original(obs, actions)

    model.belief_store.observe = observe
    return calls


def check_run(model: Any, steps: int, n_envs: int) -> SpyLogger:
    logger = SpyLogger()
    model.set_logger(logger)
    before = params(model)
    model.learn(steps)
    after = params(model)
    changed = [k for k in before if not th.equal(before[k], after[k])]
    assert changed, "no parameter changed: no gradient step happened"
    store = model.belief_store
    assert store.n_observed == model.num_timesteps
    assert model.num_timesteps >= steps and model.num_timesteps % n_envs == 0
    assert store.fitted and store.categories_used >= 1
    for key in ("cbd/beta", "cbd/categories_used", "cbd/prior_entropy"):
        assert logger.seen[key], f"{key} was never logged"
    assert np.isfinite(logger.seen["cbd/prior_entropy"]).all()
    assert 0.0 < logger.seen["cbd/beta"][-1] <= 0.5
    return logger


@pytest.mark.parametrize("n_envs", [1, 4])
def test_cbddqn_learns_on_cartpole(n_envs: int) -> None:
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0)
    model = CBDDQN(
        "MlpPolicy",
        env,
        learning_starts=100,
        batch_size=32,
        buffer_size=2_000,
        target_update_interval=100,
        policy_kwargs={"net_arch": [32]},
        seed=0,
        **CBD,
    )
    logger = check_run(model, 400, n_envs)
    assert logger.seen["train/loss"]


@pytest.mark.parametrize(
    ("smoothing", "prior_state"),
    [("bayesian", "next"), ("clipped_max", "current"), ("clipped_softmax", "next")],
)
def test_cbddqn_smoothings_and_prior_state(smoothing: str, prior_state: str) -> None:
    model = CBDDQN(
        "MlpPolicy",
        "CartPole-v1",
        learning_starts=100,
        batch_size=32,
        policy_kwargs={"net_arch": [16]},
        smoothing=smoothing,
        temperature=0.5,
        prior_state=prior_state,
        seed=1,
        **CBD,
    )
    check_run(model, 250, 1)


@pytest.mark.parametrize("n_envs", [1, 4])
def test_cbdsac_learns_on_pendulum(n_envs: int) -> None:
    env = make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)
    model = CBDSAC(
        "MlpPolicy",
        env,
        learning_starts=100,
        batch_size=32,
        buffer_size=2_000,
        policy_kwargs={"net_arch": [32]},
        seed=0,
        **CBD,
    )
    check_run(model, 240, n_envs)


@pytest.mark.parametrize("n_envs", [1, 4])
def test_cbdppo_learns_on_cartpole(n_envs: int) -> None:
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0)
    model = CBDPPO(
        "MlpPolicy",
        env,
        n_steps=256 // n_envs,
        batch_size=64,
        n_epochs=2,
        policy_kwargs={"net_arch": [32]},
        seed=0,
        **CBD,
    )
    check_run(model, 768, n_envs)


def test_cbdsac_feeds_the_actions_the_env_executed() -> None:
    # SAC's buffer holds actions rescaled to [-1, 1]; the store must get Pendulum's [-2, 2] ones.
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=3, wrapper_class=ActionRecorder)
    model = CBDSAC(
        "MlpPolicy",
        env,
        learning_starts=50,
        batch_size=16,
        policy_kwargs={"net_arch": [8]},
        seed=3,
        **CBD,
    )
    calls = spy_observe(model)
    model.learn(120)
    fed_obs = np.concatenate([o for o, _ in calls])
    fed = np.concatenate([a for _, a in calls]).reshape(-1)
    received = np.stack(
        [np.concatenate(e.get_wrapper_attr("received")) for e in env.envs], axis=1
    ).reshape(-1)
    np.testing.assert_allclose(fed, received, rtol=0, atol=1e-6)
    assert np.abs(fed).max() > 1.0, "actions look rescaled to [-1, 1]"
    assert fed_obs.shape == (120, 3)


def test_cbddqn_feeds_the_actions_the_env_executed() -> None:
    env = make_vec_env("CartPole-v1", n_envs=3, seed=4, wrapper_class=ActionRecorder)
    model = CBDDQN("MlpPolicy", env, learning_starts=30, policy_kwargs={"net_arch": [8]}, seed=4)
    calls = spy_observe(model)
    model.learn(90)
    fed = np.concatenate([a for _, a in calls]).reshape(-1)
    received = np.stack(
        [np.concatenate(e.get_wrapper_attr("received")) for e in env.envs], axis=1
    ).reshape(-1)
    np.testing.assert_array_equal(fed, received)


def test_cbdppo_rejects_box_actions() -> None:
    with pytest.raises(TypeError, match="Discrete action spaces only"):
        CBDPPO("MlpPolicy", "Pendulum-v1", n_steps=32, batch_size=32)


def test_cbdppo_rejects_a_buffer_without_priors() -> None:
    from stable_baselines3.common.buffers import DictRolloutBuffer

    with pytest.raises(TypeError, match="CBDRolloutBuffer"):
        CBDPPO(
            "MlpPolicy",
            "CartPole-v1",
            n_steps=32,
            batch_size=32,
            rollout_buffer_class=DictRolloutBuffer,
        )


def test_cbdsac_rejects_gsde() -> None:
    with pytest.raises(ValueError, match="gSDE"):
        CBDSAC("MlpPolicy", "Pendulum-v1", use_sde=True)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"beta_final": 1.5}, "beta_final"),
        ({"beta_start": -0.1}, "beta_start"),
        ({"beta_fraction": 0.0}, "beta_fraction"),
        ({"n_categories": 0}, "n_categories"),
        ({"belief_forgetting": 0.0}, "belief_forgetting"),
        ({"beta_schedule": "step"}, "beta_schedule"),
        ({"smoothing": "median"}, "smoothing"),
        ({"temperature": 0.0}, "temperature"),
        ({"prior_state": "previous"}, "prior_state"),
        ({"store_kwargs": {"n_categories": 3}}, "store_kwargs"),
    ],
)
def test_bad_knobs_raise(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CBDDQN("MlpPolicy", "CartPole-v1", **kwargs)


@pytest.mark.parametrize("cbd", [True, False])
def test_sb3_train_script_writes_what_the_harness_reads(cbd: bool, tmp_path: Any) -> None:
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "sb3_train.py"
    spec = importlib.util.spec_from_file_location("sb3_train", path)
    assert spec is not None and spec.loader is not None
    script = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = script  # dataclasses look their module up there
    spec.loader.exec_module(script)
    args = script.Args(
        total_timesteps=1_200,
        learning_starts=400,
        train_freq=64,
        gradient_steps=8,
        net_arch=(16,),
        eval_every=600,
        eval_episodes=2,
        cbd_warmup=200,
        cbd=cbd,
        output_dir=str(tmp_path),
        run_name="r",
        save_model=True,
        seed=3,
    )
    out = script.main(args)
    run = tmp_path / "r"
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    keys = {k for r in records for k in r}
    assert {"step", "charts/episodic_return", "charts/SPS", "eval/episodic_return"} <= keys
    assert [r for r in records if r.get("final")][-1]["eval/episodic_return"] == out["final_eval"]
    assert len([r for r in records if "eval/episodic_return" in r]) == 3  # 600, 1200, final
    assert json.loads((run / "config.json").read_text())["variant"] == ("cbddqn" if cbd else "dqn")
    assert (run / "DONE").exists() and (run / "model.zip").exists()
    state = th.load(run / "model.pt", weights_only=True)
    assert state
    if cbd:
        loaded = CBDDQN.load(run / "model.zip")
        assert loaded.belief_store.n_observed == loaded.num_timesteps >= 1_200
        assert (run / "beliefs.npz").exists()
