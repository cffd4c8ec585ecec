"""CBDDQN, CBDSAC and CBDPPO with Dict observations ("MultiInputPolicy")."""

from __future__ import annotations

import io
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from cbd_wrappers.sb3 import CBDDQN, CBDPPO, CBDSAC, CBDDictRolloutBuffer

STORE: dict[str, Any] = {"warmup": 32, "refit_every": 64}


class DictObservation(gym.ObservationWrapper):
    """A vector observation as a Dict: its two halves, and a Discrete key (the sign of obs[0])."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        box = env.observation_space
        assert isinstance(box, spaces.Box)
        half = box.shape[0] // 2
        self.half = half
        self.observation_space = spaces.Dict(
            {
                "head": spaces.Box(box.low[:half], box.high[:half], dtype=np.float32),
                "tail": spaces.Box(box.low[half:], box.high[half:], dtype=np.float32),
                "side": spaces.Discrete(2),
            }
        )

    def observation(self, observation: np.ndarray) -> dict[str, Any]:
        return {
            "head": observation[: self.half].astype(np.float32),
            "tail": observation[self.half :].astype(np.float32),
            "side": int(observation[0] > 0),
        }


def cartpole() -> gym.Env:
    return DictObservation(gym.make("CartPole-v1"))


def pendulum() -> gym.Env:
    return DictObservation(gym.make("Pendulum-v1"))


def test_cbddqn_learns_from_dict_observations() -> None:
    model = CBDDQN(
        "MultiInputPolicy",
        cartpole(),
        n_categories=4,
        learning_starts=64,
        train_freq=4,
        batch_size=32,
        beta_start=0.5,
        seed=0,
        policy_kwargs={"net_arch": [16]},
        store_kwargs=STORE,
    )
    model.learn(200)
    assert model._n_updates > 0 and model.belief_store.fitted
    assert model.belief_store.n_observed == 200
    categories = model._cbd_priors.last_categories  # the target's lookup on a dict batch
    assert categories is not None and categories.shape == (32,) and categories.dtype == np.int64
    assert ((0 <= categories) & (categories < 4)).all()


def test_cbdsac_learns_from_dict_observations() -> None:
    model = CBDSAC(
        "MultiInputPolicy",
        pendulum(),
        n_categories=4,
        learning_starts=64,
        batch_size=32,
        beta_start=0.5,
        seed=0,
        policy_kwargs={"net_arch": [16]},
        store_kwargs=STORE,
    )
    model.learn(120)
    assert model._n_updates > 0 and model.belief_store.fitted
    categories = model._cbd_priors.last_categories
    assert categories is not None and categories.shape == (32,)
    assert ((0 <= categories) & (categories < 4)).all()


def test_cbdppo_learns_from_dict_observations() -> None:
    model = CBDPPO(
        "MultiInputPolicy",
        cartpole(),
        n_categories=4,
        n_steps=64,
        batch_size=32,
        n_epochs=2,
        beta_start=0.5,
        seed=0,
        policy_kwargs={"net_arch": [16]},
        store_kwargs=STORE,
    )
    model.learn(192)
    assert isinstance(model.rollout_buffer, CBDDictRolloutBuffer)
    assert model._n_updates > 0 and model.belief_store.fitted
    assert model.belief_store.n_observed == 192
    # The rollout's stored priors are the store's, not the uniform pre-fit ones only.
    assert not np.allclose(model.rollout_buffer.priors, 0.5)


class RecordObservations(gym.Wrapper):
    """Keeps every raw observation an action may be taken in (not the final one of an episode:
    the vector env resets then), before VecNormalize."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.seen: list[Any] = []

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        self.seen.append(obs)
        return obs, info

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if not (terminated or truncated):
            self.seen.append(obs)
        return obs, reward, terminated, truncated, info


def test_dict_observations_under_vec_normalize_reach_the_store_unnormalised() -> None:
    recorder = RecordObservations(cartpole())
    venv = VecNormalize(DummyVecEnv([lambda: recorder]), norm_obs_keys=["head", "tail"])
    model = CBDDQN(
        "MultiInputPolicy",
        venv,
        n_categories=2,
        learning_starts=40,
        seed=0,
        policy_kwargs={"net_arch": [8]},
        store_kwargs={"warmup": 80, "refit_every": 64},
    )
    model.learn(80)  # all 80 pairs reach the store in one batch: the normaliser's statistics
    assert model.belief_store.fitted
    raw = np.stack([np.concatenate([o["head"], o["tail"]]) for o in recorder.seen[:80]])
    normaliser = model.belief_store.ccf.featurizer
    # Flattened in the space's (sorted) key order: head (2), side (one-hot, 2), tail (2).
    np.testing.assert_allclose(
        normaliser.mean[[0, 1, 4, 5]], raw.mean(axis=0), rtol=1e-4, atol=1e-6
    )


@pytest.mark.parametrize("algo", ["dqn", "ppo"])
def test_dict_models_save_and_load(algo: str) -> None:
    if algo == "dqn":
        model: Any = CBDDQN(
            "MultiInputPolicy", cartpole(), learning_starts=40, seed=0, store_kwargs=STORE
        )
    else:
        model = CBDPPO(
            "MultiInputPolicy", cartpole(), n_steps=32, batch_size=32, seed=0, store_kwargs=STORE
        )
    model.learn(64)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    loaded = type(model).load(buffer, env=cartpole())
    batch = {
        "head": np.zeros((3, 2), np.float32),
        "tail": np.ones((3, 2), np.float32),
        "side": np.array([0, 1, 1]),
    }
    np.testing.assert_array_equal(
        loaded.belief_store.categorize(batch), model.belief_store.categorize(batch)
    )
    assert loaded.threads == 1
