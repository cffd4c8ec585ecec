"""The vector wrapper's one-env path gives what its batched path gives, bit for bit.

``CBDBeliefVectorWrapper`` over a vector env of one (the CleanRL scripts' ``SyncVectorEnv``)
steps through the single-env wrapper's one-row machinery (``BeliefStore.encode_one``,
``check_action(..., batch_of_one=True)``, ``PendingPairs.act_one``). These tests run it beside the
same wrapper forced onto the general batched path and hold the two to the same observations,
``info`` contents (values, dtypes, shapes and separate mask arrays), beliefs, step counts and
errors.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from cbd_wrappers import CBDBeliefVectorWrapper, LinearSchedule
from tests.helpers import state_equal


class _TableEnv(gym.Env):
    """Float32 observations from a seeded table, episodes of 13 steps; ``poison`` makes the next
    observation NaN."""

    observation_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)

    def __init__(self, action_space: spaces.Space[Any]) -> None:
        self.action_space = action_space
        self._table = np.random.default_rng(1).normal(size=(97, 3)).astype(np.float32)
        self._i = 0
        self._t = 0
        self.poison = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._t += 1
        return self._obs(), 1.0, self._t % 13 == 0, False, {}

    def _obs(self) -> np.ndarray:
        self._i = (self._i + 1) % len(self._table)
        obs = self._table[self._i].copy()
        if self.poison:
            obs[1] = np.nan
        return obs


def _pair(
    action_space: spaces.Space[Any], mode: AutoresetMode, **kw: Any
) -> tuple[CBDBeliefVectorWrapper, CBDBeliefVectorWrapper]:
    """(one-env path, general path) wrappers over identical vector envs of one."""
    envs = []
    for general in (False, True):
        vec = gym.vector.SyncVectorEnv([lambda: _TableEnv(action_space)], autoreset_mode=mode)
        env = CBDBeliefVectorWrapper(vec, n_categories=4, warmup=32, refit_every=50, seed=3, **kw)
        if general:  # the batched path the one-env path stands for
            env._one = False
        envs.append(env)
    return envs[0], envs[1]


def _assert_same_info(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    assert list(a["cbd"]) == list(b["cbd"])
    for key, value in a["cbd"].items():
        other = b["cbd"][key]
        assert type(value) is type(other), key
        assert value.dtype == other.dtype and value.shape == other.shape, key
        np.testing.assert_array_equal(value, other, err_msg=key)
    np.testing.assert_array_equal(a["_cbd"], b["_cbd"])
    masks = [v for k, v in a["cbd"].items() if k.startswith("_")] + [a["_cbd"]]
    assert len({id(m) for m in masks}) == len(masks)
    arrays = [v for v in a["cbd"].values()] + [a["_cbd"]]
    assert len({id(m) for m in arrays}) == len(arrays)


ACTION_SPACES = [
    spaces.Discrete(3),
    spaces.Discrete(3, start=-1),
    spaces.Box(-1.0, 1.0, (2,), np.float32),
    spaces.Box(-np.inf, np.inf, (2,), np.float32),
]


@pytest.mark.parametrize("action_space", ACTION_SPACES, ids=str)
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "options",
    [
        {},
        {"flush_every": 1},
        {"flush_every": 7, "beta": 0.5, "blend_actions": True, "reads_executed_action": True},
        {
            "beta": LinearSchedule(1.0, 0.0, 150),
            "blend_actions": True,
            "reads_executed_action": True,
        },
        {"ablation": "shuffled_categories"},
        {"ablation": "uniform_prior", "flush_every": 3},
    ],
)
def test_one_env_path_matches_the_batched_path(
    action_space: spaces.Space[Any], mode: AutoresetMode, options: dict[str, Any]
) -> None:
    fast, general = _pair(action_space, mode, **options)
    assert fast._one and not general._one
    action_space.seed(0)
    actions = [np.array([action_space.sample()]) for _ in range(300)]
    obs_a, info_a = fast.reset(seed=5)
    obs_b, info_b = general.reset(seed=5)
    np.testing.assert_array_equal(obs_a, obs_b)
    _assert_same_info(info_a, info_b)
    for t, action in enumerate(actions):
        if t == 200:  # frozen: nothing credited, lookups go on
            fast.store.freeze()
            general.store.freeze()
        out_a, out_b = fast.step(action), general.step(action)
        for x, y in zip(out_a[:4], out_b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        _assert_same_info(out_a[4], out_b[4])
        assert fast.num_steps == general.num_steps
        assert fast.beta == general.beta
    assert fast.store.fitted
    fast.flush()
    general.flush()
    assert state_equal(fast.store.state_dict(), general.store.state_dict())


def _raised(env: CBDBeliefVectorWrapper, action: Any) -> str:
    with pytest.raises(ValueError) as exc:
        env.step(action)
    return str(exc.value)


@pytest.mark.parametrize(
    ("action_space", "bad"),
    [
        (spaces.Discrete(3), np.array([3])),
        (spaces.Discrete(3), np.array([-1])),
        (spaces.Discrete(3), np.array([0.5])),
        (spaces.Discrete(3), np.array([np.nan])),
        (spaces.Discrete(3), np.array([0, 1])),
        (spaces.Discrete(3), np.array(1)),
        (spaces.Discrete(3), np.array([1], dtype=object)),  # its element is a valid int
        (spaces.Discrete(3), np.array([True])),
        (spaces.Discrete(3, start=-1), np.array([2])),
        (spaces.Box(-1.0, 1.0, (2,), np.float32), np.array([[2.0, 0.0]], np.float32)),
        (spaces.Box(-1.0, 1.0, (2,), np.float32), np.array([[np.nan, 0.0]], np.float32)),
        (spaces.Box(-1.0, 1.0, (2,), np.float32), np.array([0.0, 0.0], np.float32)),
    ],
)
def test_one_env_path_raises_what_the_batched_path_raises(
    action_space: spaces.Space[Any], bad: np.ndarray
) -> None:
    fast, general = _pair(action_space, AutoresetMode.NEXT_STEP, flush_every=1)
    action_space.seed(0)
    for env in (fast, general):
        env.reset(seed=0)
    for _ in range(40):  # past the first fit
        action = np.array([action_space.sample()])
        fast.step(action)
        general.step(action)
    assert fast.store.fitted
    before = fast.store.state_dict(), fast.num_steps
    assert _raised(fast, bad) == _raised(general, bad)
    assert state_equal(before[0], fast.store.state_dict()) and before[1] == fast.num_steps
    action = np.array([action_space.sample()])
    _assert_same_info(fast.step(action)[4], general.step(action)[4])


@pytest.mark.parametrize("fitted", [False, True])
def test_one_env_path_rejects_nan_observations_as_the_batched_path_does(fitted: bool) -> None:
    fast, general = _pair(spaces.Discrete(3), AutoresetMode.NEXT_STEP, flush_every=1)
    for env in (fast, general):
        env.reset(seed=0)
        for _ in range(40 if fitted else 5):
            env.step(np.array([1]))
    messages = []
    for env in (fast, general):
        env.env.envs[0].unwrapped.poison = True  # type: ignore[attr-defined]
        messages.append(_raised(env, np.array([1])))
    assert messages[0] == messages[1]
    assert fast.store.fitted == fitted


def test_cartpole_one_env_path_matches_the_batched_path() -> None:
    envs = []
    for general in (False, True):
        env = CBDBeliefVectorWrapper(
            gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")]),
            n_categories=8,
            warmup=64,
            refit_every=100,
            seed=0,
        )
        if general:
            env._one = False
        envs.append(env)
    fast, slow = envs
    rng = np.random.default_rng(0)
    obs_a, _ = fast.reset(seed=0)
    obs_b, _ = slow.reset(seed=0)
    for _ in range(500):
        action = rng.integers(0, 2, size=1)
        out_a, out_b = fast.step(action), slow.step(action)
        np.testing.assert_array_equal(out_a[0], out_b[0])
        _assert_same_info(out_a[4], out_b[4])
    fast.flush()
    slow.flush()
    assert state_equal(fast.store.state_dict(), slow.store.state_dict())


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_box_actions_at_the_bounds_pass_as_the_batched_path_passes_them(dtype: Any) -> None:
    box = spaces.Box(np.array([-1.0, -0.4], np.float32), np.array([1.0, 0.4], np.float32))
    fast, general = _pair(box, AutoresetMode.NEXT_STEP, flush_every=1)
    for env in (fast, general):
        env.reset(seed=0)
    edge = np.nextafter(np.float32(0.4), np.float32(1.0))  # beyond the bound, within tolerance
    cases = [
        [1.0, 0.4],
        [-1.0, -0.4],
        [1.0 + 1e-6, edge],
        [-1.0 - 1e-6, -edge],
        [1.0 + 1e-3, 0.0],  # beyond the tolerance
        [0.0, -np.inf],
    ]
    for values in cases:
        action = np.array([values], dtype)
        outcomes = []
        for env in (fast, general):
            try:
                outcomes.append(env.step(action)[4])
            except ValueError as exc:
                outcomes.append(str(exc))
        if isinstance(outcomes[0], str):
            assert outcomes[0] == outcomes[1]
        else:
            _assert_same_info(outcomes[0], outcomes[1])
    assert fast.num_steps == general.num_steps == 4
    assert state_equal(fast.store.state_dict(), general.store.state_dict())
