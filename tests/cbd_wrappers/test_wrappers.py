"""CBDBeliefWrapper and CBDBeliefVectorWrapper on real Gymnasium envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper, LinearSchedule
from tests.helpers import state_equal


def trained_store(env_id: str, **kw) -> BeliefStore:
    env = CBDBeliefWrapper(gym.make(env_id), n_categories=4, warmup=50, **kw)
    env.reset(seed=0)
    for _ in range(200):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return env.store


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
@pytest.mark.parametrize("blend", [False, True])
def test_check_env_passes_with_a_frozen_store(env_id, blend):
    store = trained_store(env_id)
    store.freeze()
    env = CBDBeliefWrapper(
        gym.make(env_id),
        store=store,
        beta=0.5,
        blend_actions=blend,
        seed=0,
        reads_executed_action=True,
    )
    check_env(env, skip_render_check=True)


def test_single_env_counts_every_executed_action_and_reports_it():
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=2, warmup=10)
    obs, info = env.reset(seed=1)
    assert info["cbd"]["prior"].shape == (2,)
    steps = 0
    for _ in range(120):
        action = env.action_space.sample()
        obs, _, term, trunc, info = env.step(action)
        steps += 1
        assert info["cbd"]["action"] == action and not info["cbd"]["blended"]
        if term or trunc:
            obs, info = env.reset()
    assert env.num_steps == steps
    assert env.store.n_observed == 0  # credited in batches of flush_every (256)
    env.flush()
    assert env.store.n_observed == steps


def push_right_store() -> BeliefStore:
    """A frozen one-category CartPole belief that (almost) always says "push right"."""
    env = gym.make("CartPole-v1")
    store = BeliefStore(
        env.observation_space, env.action_space, n_categories=1, warmup=1, alpha0=1e-6
    )
    store.observe(np.zeros((50, 4), np.float32), np.ones(50, np.int64))
    store.freeze()
    return store


def test_blend_actions_draws_from_the_prior_at_rate_beta():
    store = push_right_store()
    env = CBDBeliefWrapper(
        gym.make("CartPole-v1"),
        store=store,
        beta=0.3,
        blend_actions=True,
        seed=3,
        reads_executed_action=True,
    )
    env.reset(seed=3)
    blended, executed_right = [], []
    for _ in range(3_000):
        _, _, term, trunc, info = env.step(0)  # the agent always says "push left"
        blended.append(info["cbd"]["blended"])
        executed_right.append(info["cbd"]["action"] == 1)
        assert info["cbd"]["action"] == (1 if info["cbd"]["blended"] else 0)
        if term or trunc:
            env.reset()
    assert np.mean(blended) == pytest.approx(0.3, abs=0.03)
    assert np.mean(executed_right) == pytest.approx(0.3, abs=0.03)  # b = 0.7·π + 0.3·P


def test_beta_follows_its_schedule_and_out_of_range_actions_are_refused():
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), beta=LinearSchedule(0.0, 1.0, duration=10))
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = env.step(0)
    assert info["cbd"]["beta"] == pytest.approx(0.5)
    env.flush()
    before = env.store.state_dict()
    with pytest.raises(ValueError, match="out of range"):
        env.step(7)
    env.flush()
    assert env.num_steps == env.store.n_observed == 5
    assert state_equal(before, env.store.state_dict())


def make_vec(kind: str, mode: AutoresetMode, n: int = 4):
    fns = [lambda: gym.make("CartPole-v1") for _ in range(n)]
    cls = SyncVectorEnv if kind == "sync" else AsyncVectorEnv
    return cls(fns, autoreset_mode=mode)


@pytest.mark.parametrize("kind", ["sync", "async"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_wrapper_counts_executed_actions_only(kind, mode):
    envs = CBDBeliefVectorWrapper(make_vec(kind, mode), n_categories=4, warmup=32, flush_every=1)
    recorder = CBDBeliefVectorWrapper(make_vec("sync", mode), n_categories=4, warmup=32)
    obs, _ = envs.reset(seed=0)
    recorder.reset(seed=0)
    rng = np.random.default_rng(0)
    resetting = np.zeros(4, dtype=bool)
    executed_pairs = []
    for _ in range(150):
        actions = rng.integers(0, 2, size=4)
        next_obs, _, term, trunc, info = envs.step(actions)
        recorder.step(actions)
        expected = ~resetting if mode == AutoresetMode.NEXT_STEP else np.ones(4, bool)
        np.testing.assert_array_equal(info["cbd"]["credited"], expected)
        executed_pairs.append((obs[expected].copy(), actions[expected]))
        assert info["_cbd"].all() and info["cbd"]["_category"].all()
        resetting = term | trunc
        obs = next_obs
    assert envs.store.n_observed == sum(len(a) for _, a in executed_pairs)
    recorder.flush()
    # the credited pairs are exactly the (observation, action) pairs that the envs executed
    replay = BeliefStore(
        envs.single_observation_space, envs.single_action_space, n_categories=4, warmup=32
    )
    for batch_obs, batch_actions in executed_pairs:
        replay.observe(batch_obs, batch_actions)
    np.testing.assert_array_equal(replay.belief.counts, envs.store.belief.counts)
    # Sync and Async produce the same counts for the same seed (batched crediting included)
    np.testing.assert_array_equal(recorder.store.ccf.counts.sum(), envs.store.ccf.counts.sum())
    assert recorder.store.belief.counts.sum() == envs.store.belief.counts.sum()
    envs.close()
    recorder.close()


def test_vector_wrapper_blends_and_reports_executed_actions():
    store = push_right_store()
    envs = CBDBeliefVectorWrapper(
        make_vec("sync", AutoresetMode.NEXT_STEP, n=8),
        store=store,
        beta=0.25,
        blend_actions=True,
        reads_executed_action=True,
    )
    envs.reset(seed=0)
    rates = []
    for _ in range(400):
        _, _, _, _, info = envs.step(np.zeros(8, np.int64))
        np.testing.assert_array_equal(info["cbd"]["action"], info["cbd"]["blended"].astype(int))
        rates.append(info["cbd"]["blended"].mean())
    assert np.mean(rates) == pytest.approx(0.25, abs=0.03)


def test_vector_wrapper_on_continuous_actions_reports_gaussian_priors():
    envs = CBDBeliefVectorWrapper(
        gym.make_vec("Pendulum-v1", num_envs=3), warmup=16, n_categories=2
    )
    envs.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = envs.step(envs.action_space.sample())
    mean, var = info["cbd"]["prior_mean"], info["cbd"]["prior_var"]
    assert mean.shape == var.shape == (3, 1) and (var > 0).all()
    assert info["cbd"]["_prior_mean"].all() and info["cbd"]["_prior_var"].all()
    envs.close()
    assert envs.store.n_observed == 60
