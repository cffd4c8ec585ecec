"""``cbd_info=False``: the wrappers learn the same beliefs without categorising at every step.

The observations wait in the wrapper's batch and are validated and categorised in one call
when their pairs are credited. Nothing in the store changes between credits, so the store must
end bit for bit where the reporting wrapper's does; a bad observation must raise at that credit
with a message that says so, and leave the store as it was.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import given, settings
from hypothesis import strategies as st

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper

STORE = dict(n_categories=4, warmup=40, refit_every=60, seed=0)


def _actions(space: gym.Space[Any], rng: np.random.Generator, n: int | None) -> Any:
    if isinstance(space, gym.spaces.Discrete):
        return rng.integers(0, space.n) if n is None else rng.integers(0, space.n, n)
    shape = space.shape if n is None else (n, *space.shape)
    return rng.uniform(space.low.min(), space.high.max(), shape).astype(space.dtype)


def _run_single(env_id: str, report: bool, steps: int, flush_every: int) -> CBDBeliefWrapper:
    env = CBDBeliefWrapper(gym.make(env_id), cbd_info=report, flush_every=flush_every, **STORE)
    env.reset(seed=1)
    rng = np.random.default_rng(2)
    for _ in range(steps):
        *_, terminated, truncated, _ = env.step(_actions(env.action_space, rng, None))
        if terminated or truncated:
            env.reset()
    env.flush()
    return env


def _run_vector(
    env_id: str, report: bool, steps: int, flush_every: int, n_envs: int, mode: AutoresetMode
) -> CBDBeliefVectorWrapper:
    base = gym.make_vec(
        env_id, num_envs=n_envs, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}
    )
    envs = CBDBeliefVectorWrapper(base, cbd_info=report, flush_every=flush_every, **STORE)
    envs.reset(seed=1)
    rng = np.random.default_rng(2)
    for _ in range(steps):
        envs.step(_actions(envs.single_action_space, rng, n_envs))
    envs.flush()
    return envs


def _assert_same_store(a: BeliefStore, b: BeliefStore) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        np.testing.assert_array_equal(sa[key], sb[key], err_msg=key)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_single_env_learns_the_same_store(env_id: str) -> None:
    reported = _run_single(env_id, True, 700, 32)
    unreported = _run_single(env_id, False, 700, 32)
    assert reported.num_steps == unreported.num_steps == 700
    assert unreported.store.fitted  # the comparison covers fits and refits
    _assert_same_store(reported.store, unreported.store)


@settings(max_examples=12, deadline=None)
@given(
    n_envs=st.integers(1, 3),
    flush_every=st.integers(1, 70),
    same_step=st.booleans(),
    env_id=st.sampled_from(["CartPole-v1", "Pendulum-v1"]),
)
def test_vector_env_learns_the_same_store(
    n_envs: int, flush_every: int, same_step: bool, env_id: str
) -> None:
    mode = AutoresetMode.SAME_STEP if same_step else AutoresetMode.NEXT_STEP
    reported = _run_vector(env_id, True, 260, flush_every, n_envs, mode)
    unreported = _run_vector(env_id, False, 260, flush_every, n_envs, mode)
    assert reported.num_steps == unreported.num_steps
    _assert_same_store(reported.store, unreported.store)


def test_no_info_and_one_encode_per_credit(monkeypatch: pytest.MonkeyPatch) -> None:
    envs = CBDBeliefVectorWrapper(
        gym.make_vec("CartPole-v1", num_envs=1), cbd_info=False, flush_every=50, **STORE
    )
    calls: list[int] = []
    encode = envs.store.encode
    monkeypatch.setattr(envs.store, "encode", lambda obs: calls.append(len(obs)) or encode(obs))
    _, info = envs.reset(seed=0)
    assert "cbd" not in info and "_cbd" not in info
    for _ in range(120):
        *_, info = envs.step(np.array([1]))
        assert "cbd" not in info
    assert calls == [50, 50]  # one batch per credit, none per step
    assert envs.store.n_observed == 100


def test_single_env_reset_and_step_add_no_info() -> None:
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), cbd_info=False, **STORE)
    _, info = env.reset(seed=0)
    assert "cbd" not in info
    *_, info = env.step(0)
    assert "cbd" not in info and env.cbd_info is False


class _NaNAt(gym.ObservationWrapper):
    """CartPole whose observation is NaN on step ``at``."""

    def __init__(self, env: gym.Env, at: int) -> None:
        super().__init__(env)
        self.at, self.t = at, 0

    def observation(self, observation: np.ndarray) -> np.ndarray:
        self.t += 1
        return np.full_like(observation, np.nan) if self.t == self.at + 1 else observation


def test_nan_observation_raises_at_the_credit_and_leaves_the_store() -> None:
    env = CBDBeliefWrapper(
        gym.make("CartPole-v1", disable_env_checker=True), cbd_info=False, flush_every=10, **STORE
    )
    env.env = _NaNAt(env.env, at=15)
    env.reset(seed=0)
    for t in range(10):
        env.step(t % 2)  # the first credit: 10 good pairs
    before = env.store.state_dict()
    with pytest.raises(ValueError, match=r"NaN or inf.*10 observations since the last credit"):
        for t in range(10):
            env.step(t % 2)
    after = env.store.state_dict()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    assert env.store.n_observed == 10 and len(env._rows) == 0


class _WrongShapeAt(gym.Wrapper):
    """Returns a 5-number observation (CartPole has 4) at step ``at``."""

    def __init__(self, env: gym.Env, at: int) -> None:
        super().__init__(env)
        self.at, self.t = at, 0

    def step(self, action):  # type: ignore[no-untyped-def]
        observation, *rest = self.env.step(action)
        self.t += 1
        return (np.zeros(5, np.float32) if self.t == self.at else observation), *rest


def test_wrong_shape_observation_raises_at_its_step() -> None:
    env = CBDBeliefWrapper(
        gym.make("CartPole-v1", disable_env_checker=True), cbd_info=False, flush_every=10, **STORE
    )
    env.env = _WrongShapeAt(env.env, at=3)
    env.reset(seed=0)
    env.step(0)
    env.step(1)
    with pytest.raises(ValueError, match="must have shape"):
        env.step(0)
    assert env.store.n_observed == 0
    envs = CBDBeliefVectorWrapper(gym.make_vec("CartPole-v1", num_envs=2), cbd_info=False, **STORE)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match="must have shape"):
        envs._rows.put_raw(np.zeros((2, 5), np.float32), batched=True)
    with pytest.raises(ValueError, match="expected 2 observations"):
        envs._rows.put_raw(np.zeros((3, 4), np.float32), batched=True)


def test_report_false_refuses_what_needs_per_step_categories() -> None:
    with pytest.raises(ValueError, match="blend_actions"):
        CBDBeliefWrapper(gym.make("CartPole-v1"), cbd_info=False, blend_actions=True, **STORE)
    with pytest.raises(ValueError, match="custom featurizer"):
        CBDBeliefWrapper(
            gym.make("CartPole-v1"), cbd_info=False, featurizer=lambda obs: np.asarray(obs)
        )


def test_batch_memory_is_fixed() -> None:
    env = _run_single("CartPole-v1", False, 500, 16)
    assert env._rows.z is not None and env._rows.z.shape == (17, 4)


def test_report_is_the_deprecated_name_of_cbd_info() -> None:
    with pytest.warns(DeprecationWarning, match="cbd_info"):
        env = CBDBeliefWrapper(gym.make("CartPole-v1"), report=False, **STORE)
    assert env.cbd_info is False and env._rows.raw
    with pytest.warns(DeprecationWarning, match="cbd_info"):
        assert env.report is False
    with pytest.warns(DeprecationWarning, match="cbd_info"):
        envs = CBDBeliefVectorWrapper(gym.make_vec("CartPole-v1", 2), report=False, **STORE)
    assert envs.cbd_info is False and "cbd" not in envs.reset(seed=0)[1]
    with pytest.warns(DeprecationWarning, match="cbd_info"):
        envs.report = True  # an old checkpoint restores the attribute by its old name
    assert envs.cbd_info is True


def test_pair_rows_is_the_deprecated_name_of_pending_pairs() -> None:
    import cbd_wrappers.pair_rows as pair_rows

    with pytest.warns(DeprecationWarning, match="PendingPairs"):
        assert pair_rows.PairRows is pair_rows.PendingPairs
    with pytest.raises(AttributeError):
        _ = pair_rows.NoSuchName
