"""The SB3 classes' ``threads``: torch's intra-op threads while ``learn`` runs, then restored."""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback

from cbd_wrappers.sb3 import CBDDQN, CBDPPO, CBDSAC

STORE: dict[str, Any] = {"warmup": 16}


class ThreadsSeen(BaseCallback):
    """Records torch's intra-op thread count at every step of ``learn``."""

    def __init__(self, fail_at: int | None = None) -> None:
        super().__init__()
        self.seen: list[int] = []
        self.fail_at = fail_at

    def _on_step(self) -> bool:
        self.seen.append(torch.get_num_threads())
        if self.fail_at is not None and len(self.seen) >= self.fail_at:
            raise RuntimeError("stop here")
        return True


def make(algo: str, **kw: Any) -> Any:
    if algo == "dqn":
        return CBDDQN("MlpPolicy", "CartPole-v1", learning_starts=16, store_kwargs=STORE, **kw)
    if algo == "sac":
        return CBDSAC(
            "MlpPolicy",
            "Pendulum-v1",
            learning_starts=16,
            policy_kwargs={"net_arch": [8]},
            store_kwargs=STORE,
            **kw,
        )
    return CBDPPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, store_kwargs=STORE, **kw)


@pytest.fixture
def two_threads() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("algo", ["dqn", "sac", "ppo"])
def test_learn_runs_on_one_thread_and_restores_the_count(algo: str, two_threads: None) -> None:
    model = make(algo, seed=0)
    assert model.threads == 1
    seen = ThreadsSeen()
    model.learn(32, callback=seen)
    assert seen.seen and set(seen.seen) == {1}
    assert torch.get_num_threads() == 2


@pytest.mark.parametrize("algo", ["dqn", "ppo"])
def test_the_count_is_restored_when_learn_raises(algo: str, two_threads: None) -> None:
    model = make(algo, seed=0)
    with pytest.raises(RuntimeError, match="stop here"):
        model.learn(64, callback=ThreadsSeen(fail_at=5))
    assert torch.get_num_threads() == 2


def test_none_leaves_torch_alone(two_threads: None) -> None:
    model = make("dqn", seed=0, threads=None)
    seen = ThreadsSeen()
    model.learn(32, callback=seen)
    assert set(seen.seen) == {2} and torch.get_num_threads() == 2


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True])
def test_bad_threads_are_refused(bad: Any) -> None:
    with pytest.raises(ValueError, match="threads must be None or an integer >= 1"):
        make("dqn", threads=bad)


@pytest.mark.parametrize("algo", ["dqn", "sac", "ppo"])
def test_threads_survive_save_and_load(algo: str, two_threads: None) -> None:
    model = make(algo, seed=0, threads=None)
    model.learn(32)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    env_id = "Pendulum-v1" if algo == "sac" else "CartPole-v1"
    loaded = type(model).load(buffer, env=gym.make(env_id))
    assert loaded.threads is None
    seen = ThreadsSeen()
    loaded.learn(32, callback=seen, reset_num_timesteps=False)
    assert set(seen.seen) == {2}
