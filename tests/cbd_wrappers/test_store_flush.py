"""BeliefStore.flush: the pairs waiting in attached wrappers' batches are credited on request."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper

OPTIONS: dict[str, Any] = {"n_categories": 2, "warmup": 8, "flush_every": 256}


def run(vector: bool, steps: int = 30) -> tuple[Any, int]:
    """A wrapper that has executed ``steps`` steps, none of them credited yet; and the number of
    executed pairs it holds."""
    executed = 0
    if vector:
        env: Any = CBDBeliefVectorWrapper(gym.make_vec("CartPole-v1", num_envs=2), **OPTIONS)
        env.reset(seed=0)
        for _ in range(steps):
            *_, info = env.step(env.action_space.sample())
            executed += int(info["cbd"]["credited"].sum())  # not an autoreset step's action
        return env, executed
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), **OPTIONS)
    env.reset(seed=0)
    for _ in range(steps):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        executed += 1
        if terminated or truncated:
            env.reset()
    return env, executed


@pytest.mark.parametrize("vector", [False, True])
def test_save_credits_every_executed_pair_first(tmp_path: Path, vector: bool) -> None:
    env, executed = run(vector)
    assert env.store.n_observed == 0 and executed >= 25  # all wait in the wrapper's batch
    # A checkpoint saves the batches itself: flush=False leaves them waiting.
    env.store.save(tmp_path / "as-is.npz", flush=False)
    assert env.store.n_observed == 0
    env.store.save(tmp_path / "b.npz")  # as freeze() does: credit the waiting pairs, then save
    assert env.store.n_observed == executed
    assert BeliefStore.load(tmp_path / "b.npz").n_observed == executed
    assert BeliefStore.load(tmp_path / "as-is.npz").n_observed == 0


@pytest.mark.parametrize("vector", [False, True])
def test_flush_credits_the_waiting_pairs(vector: bool) -> None:
    env, executed = run(vector)
    env.store.flush()
    assert env.store.n_observed == executed


def test_flush_reaches_every_attached_wrapper() -> None:
    first, one = run(False)
    second = CBDBeliefWrapper(gym.make("CartPole-v1"), store=first.store)
    second.reset(seed=1)
    for _ in range(5):
        second.step(0)
    first.store.flush()
    assert first.store.n_observed == one + 5
