"""Policy shaping beside off-the-shelf learners: the blending warning and evaluation_mode."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import SyncVectorEnv

from cbd_wrappers import (
    BeliefStore,
    CBDBeliefVectorWrapper,
    CBDBeliefWrapper,
    LinearSchedule,
    evaluation_mode,
    find_cbd_wrappers,
)

STORE: dict[str, Any] = {"n_categories": 2, "warmup": 8, "refit_every": 50}
EXECUTED = r"info\[.cbd.\]\[.action.\]"


class RecordActions(gym.Wrapper):
    """Records the actions that reach the env (what ran), under the CBD wrapper."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.actions: list[Any] = []

    def step(self, action: Any) -> Any:
        self.actions.append(np.array(action, copy=True))
        return self.env.step(action)


def cbd_warnings(record: list[warnings.WarningMessage]) -> list[warnings.WarningMessage]:
    return [w for w in record if "blend_actions=True" in str(w.message)]


# ---------------------------------------------------------------- the warning
def test_blending_wrapper_handed_to_sb3_ppo_warns() -> None:
    from stable_baselines3 import PPO

    with pytest.warns(UserWarning, match=EXECUTED) as record:
        env = CBDBeliefWrapper(gym.make("CartPole-v1"), blend_actions=True, beta=0.5, **STORE)
        PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0)
    message = str(cbd_warnings(list(record))[0].message)
    for part in (
        "reads_executed_action=True",
        "cbd_wrappers.sb3.CBDDQN / CBDSAC / CBDPPO",
        "blend_actions=False",
        "evaluation_mode",
    ):
        assert part in message


def test_blending_vector_wrapper_warns() -> None:
    envs = SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
    with pytest.warns(UserWarning, match=EXECUTED):
        CBDBeliefVectorWrapper(envs, blend_actions=True, beta=0.5, **STORE)


@pytest.mark.parametrize("vector", [False, True])
@pytest.mark.parametrize(
    "options",
    [
        {"blend_actions": True, "beta": 0.5, "reads_executed_action": True},
        {"blend_actions": False, "beta": 0.5},
        {},
    ],
)
def test_no_warning_without_blending_or_with_a_learner_that_reads_the_action(
    vector: bool, options: dict[str, Any]
) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if vector:
            envs = SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
            CBDBeliefVectorWrapper(envs, **options, **STORE)
        else:
            CBDBeliefWrapper(gym.make("CartPole-v1"), **options, **STORE)


def test_the_warning_comes_once_per_wrapper_at_construction() -> None:
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        env = CBDBeliefWrapper(gym.make("CartPole-v1"), blend_actions=True, beta=0.5, **STORE)
        assert len(cbd_warnings(record)) == 1
        env.reset(seed=0)
        for _ in range(20):
            env.step(env.action_space.sample())
        assert len(cbd_warnings(record)) == 1  # stepping adds none
        CBDBeliefWrapper(gym.make("CartPole-v1"), blend_actions=True, beta=0.5, **STORE)
    assert len(cbd_warnings(record)) == 2
    assert all(w.category is UserWarning for w in cbd_warnings(record))


def test_sb3_ppo_without_blending_stores_the_actions_that_ran() -> None:
    from stable_baselines3 import PPO

    recorder = RecordActions(gym.make("CartPole-v1"))
    env = CBDBeliefWrapper(recorder, beta=0.5, **STORE)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    stored = model.rollout_buffer.actions.reshape(-1)
    np.testing.assert_array_equal(stored, np.array(recorder.actions).reshape(-1))
    env.flush()
    assert env.store.n_observed == 64


def test_sb3_dqn_without_blending_stores_the_actions_that_ran() -> None:
    from stable_baselines3 import DQN

    recorder = RecordActions(gym.make("CartPole-v1"))
    env = CBDBeliefWrapper(recorder, beta=0.5, **STORE)
    model = DQN("MlpPolicy", env, learning_starts=50, buffer_size=1_000, seed=0)
    model.learn(150)
    n = model.replay_buffer.pos
    assert n == len(recorder.actions) >= 150 and model._n_updates > 0
    stored = model.replay_buffer.actions[:n].reshape(-1)
    np.testing.assert_array_equal(stored, np.array(recorder.actions).reshape(-1))


def test_what_the_warning_is_about_sb3_ppo_stores_its_own_actions() -> None:
    # With blending (and the warning ignored), PPO's buffer holds actions that did not run.
    from stable_baselines3 import PPO

    recorder = RecordActions(gym.make("CartPole-v1"))
    with pytest.warns(UserWarning, match=EXECUTED):
        env = CBDBeliefWrapper(recorder, beta=0.5, blend_actions=True, seed=0, **STORE)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0)
    model.learn(128)
    stored = model.rollout_buffer.actions.reshape(-1)
    assert (stored != np.array(recorder.actions).reshape(-1)).any()


# ---------------------------------------------------------------- evaluation_mode
def blending_env(**kw: Any) -> CBDBeliefWrapper:
    return CBDBeliefWrapper(
        RecordActions(gym.make("CartPole-v1")),
        beta=1.0,
        blend_actions=True,
        reads_executed_action=True,
        seed=0,
        **kw,
        **STORE,
    )


def test_evaluation_mode_freezes_unblends_and_restores() -> None:
    cbd = blending_env()
    outer = gym.wrappers.RecordEpisodeStatistics(cbd)
    outer.reset(seed=0)
    for _ in range(30):
        *_, terminated, truncated, _ = outer.step(outer.action_space.sample())
        if terminated or truncated:
            outer.reset()
    observed = cbd.store.n_observed + len(cbd._rows)
    with evaluation_mode(outer) as found:
        assert found == [cbd]
        assert cbd.store.frozen and not cbd.blend_actions
        assert cbd.store.n_observed == observed  # the waiting pairs were credited first
        for _ in range(40):
            action = outer.action_space.sample()
            *_, terminated, truncated, info = outer.step(action)
            assert info["cbd"]["action"] == action and not info["cbd"]["blended"]
            if terminated or truncated:
                outer.reset()
    assert not cbd.store.frozen and cbd.blend_actions
    cbd.flush()
    assert cbd.store.n_observed == observed  # the evaluation taught the store nothing
    outer.reset()
    *_, info = outer.step(0)
    assert info["cbd"]["blended"]  # β = 1: blending is back


def test_evaluation_mode_restores_on_an_exception_and_keeps_a_frozen_store_frozen() -> None:
    cbd = blending_env()
    cbd.store.freeze()
    with pytest.raises(RuntimeError, match="boom"), evaluation_mode(cbd):
        raise RuntimeError("boom")
    assert cbd.store.frozen and cbd.blend_actions
    plain = CBDBeliefWrapper(gym.make("CartPole-v1"), **STORE)
    with pytest.raises(KeyError), evaluation_mode(plain):
        assert plain.store.frozen
        raise KeyError("x")
    assert not plain.store.frozen and not plain.blend_actions


def test_evaluation_mode_reaches_vector_wrappers_and_sub_envs() -> None:
    store = BeliefStore(
        gym.make("CartPole-v1").observation_space, gym.make("CartPole-v1").action_space, **STORE
    )
    inner = [
        CBDBeliefWrapper(
            gym.make("CartPole-v1"),
            store=store,
            beta=LinearSchedule(1.0, 0.0, 100),
            blend_actions=True,
            reads_executed_action=True,
        )
        for _ in range(2)
    ]
    vec = CBDBeliefVectorWrapper(
        SyncVectorEnv([lambda e=e: e for e in inner]),
        beta=0.5,
        blend_actions=True,
        reads_executed_action=True,
        **STORE,
    )
    outer = gym.wrappers.vector.RecordEpisodeStatistics(vec)
    assert find_cbd_wrappers(outer) == [vec, *inner]
    with evaluation_mode(outer):
        assert vec.store.frozen and store.frozen
        assert not any(w.blend_actions for w in [vec, *inner])
    assert not vec.store.frozen and not store.frozen
    assert all(w.blend_actions for w in [vec, *inner])


def test_evaluation_mode_needs_a_cbd_wrapper() -> None:
    with (
        pytest.raises(ValueError, match="no CBDBeliefWrapper"),
        evaluation_mode(gym.make("CartPole-v1")),
    ):
        pass


def test_sb3_evaluate_policy_through_a_blending_wrapper_scores_the_policy() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    cbd = blending_env()
    model = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=16, batch_size=16, seed=0)
    venv = DummyVecEnv([lambda: Monitor(cbd)])
    venv.seed(0)

    def steps() -> list[tuple[int, int, bool]]:
        seen: list[tuple[int, int, bool]] = []

        def record(local: dict[str, Any], _: dict[str, Any]) -> None:
            info = local["info"]["cbd"]
            seen.append((int(local["actions"][local["i"]]), int(info["action"]), info["blended"]))

        evaluate_policy(model, venv, n_eval_episodes=3, callback=record)
        return seen

    blended = steps()  # β = 1: every executed action is a draw from the prior
    assert all(was_blended for *_, was_blended in blended)
    cbd.flush()
    observed = cbd.store.n_observed
    with evaluation_mode(venv):
        evaluated = steps()
    assert [(chosen, ran) for chosen, ran, _ in evaluated] == [(a, a) for a, *_ in evaluated]
    assert not any(was_blended for *_, was_blended in evaluated)
    cbd.flush()
    assert cbd.store.n_observed == observed and cbd.blend_actions and not cbd.store.frozen
