"""save()/load() carry the belief store inside SB3's archive; loaded models predict identically."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.env_util import make_vec_env

from cbd_wrappers.sb3 import CBDDQN, CBDPPO, CBDSAC
from cbd_wrappers.sb3.common import BELIEFS_MEMBER

CBD = {"n_categories": 4, "beta_final": 0.5, "beta_fraction": 0.5, "store_kwargs": {"warmup": 64}}


def make(kind: str) -> tuple[Any, str]:
    if kind == "dqn":
        model = CBDDQN(
            "MlpPolicy",
            "CartPole-v1",
            learning_starts=64,
            policy_kwargs={"net_arch": [16]},
            smoothing="softmax",
            seed=0,
            **CBD,
        )
        return model.learn(200), "CartPole-v1"
    if kind == "sac":
        model = CBDSAC(
            "MlpPolicy",
            "Pendulum-v1",
            learning_starts=64,
            batch_size=32,
            policy_kwargs={"net_arch": [16]},
            seed=0,
            **CBD,
        )
        return model.learn(150), "Pendulum-v1"
    model = CBDPPO(
        "MlpPolicy",
        "CartPole-v1",
        n_steps=128,
        batch_size=64,
        n_epochs=1,
        policy_kwargs={"net_arch": [16]},
        seed=0,
        **CBD,
    )
    return model.learn(256), "CartPole-v1"


def obs_batch(env_id: str, n: int = 64) -> np.ndarray:
    space = make_vec_env(env_id, n_envs=1).observation_space
    space.seed(5)
    return np.stack([space.sample() for _ in range(n)])


def store_state_equal(a: Any, b: Any) -> bool:
    sa, sb = a.belief_store.state_dict(), b.belief_store.state_dict()
    return sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)


@pytest.fixture(scope="module", params=["dqn", "sac", "ppo"])
def trained(request: pytest.FixtureRequest) -> tuple[Any, str]:
    return make(request.param)


def test_round_trip_predicts_exactly(trained: tuple[Any, str], tmp_path: Path) -> None:
    model, env_id = trained
    obs = obs_batch(env_id)
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    archive = tmp_path / "model.zip"
    with zipfile.ZipFile(archive) as zf:
        assert BELIEFS_MEMBER in zf.namelist()
    loaded = type(model).load(archive)
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert store_state_equal(model, loaded)
    assert loaded.cbd_beta == model.cbd_beta > 0
    assert loaded.belief_store.fitted
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, loaded.policy.state_dict()[key])


def test_round_trip_through_a_file_object(trained: tuple[Any, str]) -> None:
    model, env_id = trained
    buffer = io.BytesIO()
    model.save(buffer)
    loaded = type(model).load(buffer)
    obs = obs_batch(env_id, 16)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )
    assert store_state_equal(model, loaded)


def test_loaded_model_keeps_learning(tmp_path: Path) -> None:
    model, env_id = make("ppo")
    model.save(tmp_path / "ppo.zip")
    loaded = CBDPPO.load(tmp_path / "ppo.zip", env=make_vec_env(env_id, n_envs=2, seed=1))
    seen = loaded.belief_store.n_observed
    loaded.learn(256, reset_num_timesteps=False)
    assert loaded.belief_store.n_observed == seen + 256


def test_plain_sb3_archive_loads_with_an_empty_store(tmp_path: Path) -> None:
    DQN("MlpPolicy", "CartPole-v1", policy_kwargs={"net_arch": [8]}).save(tmp_path / "dqn")
    with pytest.warns(UserWarning, match="empty belief store"):
        model = CBDDQN.load(tmp_path / "dqn.zip")
    assert model.belief_store.n_observed == 0


def test_corrupt_belief_member_raises(tmp_path: Path) -> None:
    model, _ = make("dqn")
    model.save(tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    members[BELIEFS_MEMBER] = b"not an npz"
    with zipfile.ZipFile(tmp_path / "bad.zip", "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    with pytest.raises(ValueError, match="'cbd_beliefs.npz' is not a cbd-rl belief store file"):
        CBDDQN.load(tmp_path / "bad.zip")
