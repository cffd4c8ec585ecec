"""Both wrappers validate ``beta`` as the command lines do: a number in [0, 1] or a schedule."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from cbd_wrappers import CBDBeliefVectorWrapper, CBDBeliefWrapper, LinearSchedule

STORE: dict[str, Any] = {"n_categories": 2, "warmup": 8}


def build(vector: bool, beta: Any, **kw: Any) -> Any:
    if vector:
        envs = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
        return CBDBeliefVectorWrapper(envs, beta=beta, **kw, **STORE)
    return CBDBeliefWrapper(gym.make("CartPole-v1"), beta=beta, **kw, **STORE)


@pytest.mark.parametrize("vector", [False, True])
@pytest.mark.parametrize(
    ("beta", "message"),
    [
        (-0.1, r"beta must be a number in \[0, 1\], got -0\.1"),
        (1.5, r"beta must be a number in \[0, 1\], got 1\.5"),
        (math.nan, r"beta must be a number in \[0, 1\], got nan"),
        (math.inf, r"beta must be a number in \[0, 1\], got inf"),
        (np.float32(2.0), r"beta must be a number in \[0, 1\]"),
        ("0.5", r"beta must be a number in \[0, 1\] or a schedule .*got '0\.5'"),
        (None, r"beta must be a number in \[0, 1\] or a schedule .*got None"),
        (True, r"beta must be a number in \[0, 1\] or a schedule"),
        (LinearSchedule(0.0, 2.0, 10), r"beta must stay in \[0, 1\]: the schedule goes from 0"),
        (lambda step: 3.0, r"beta must be a schedule .*beta\(0\) is 3\.0"),
    ],
    ids=["neg", "big", "nan", "inf", "np-big", "str", "none", "bool", "schedule", "callable"],
)
def test_bad_beta_is_refused_before_anything_is_built(vector: bool, beta: Any, message: str):
    with pytest.raises(ValueError, match=message):
        build(vector, beta)


@pytest.mark.parametrize("vector", [False, True])
@pytest.mark.parametrize(
    "beta", [0, 1, 0.5, np.float32(0.25), LinearSchedule(1.0, 0.0, 100), lambda step: 0.1]
)
def test_good_beta_is_accepted_and_reported(vector: bool, beta: Any) -> None:
    env = build(vector, beta, blend_actions=True, reads_executed_action=True)
    _, info = env.reset(seed=0)
    expected = beta(0) if callable(beta) else float(beta)
    reported = info["cbd"]["beta"]
    assert np.all(np.asarray(reported) == pytest.approx(expected))
    env.step(env.action_space.sample())  # a blending step with this β runs
