"""One featuriser contract (the space's batched layout) and Dict / Tuple observations."""

from __future__ import annotations

import io
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import SyncVectorEnv
from gymnasium.vector.utils import concatenate, create_empty_array

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper, FlattenFeaturizer
from cbd_wrappers.features import batch_one, take_rows

K = 3
STORE: dict[str, Any] = {"n_categories": K, "warmup": 12, "refit_every": 20, "seed": 0}

DICT = spaces.Dict(
    {
        "pos": spaces.Box(-1.0, 1.0, (2,), np.float32),
        "mode": spaces.Discrete(3, start=1),
        "flags": spaces.MultiBinary(2),
    }
)
TUPLE = spaces.Tuple((spaces.Box(-1.0, 1.0, (2,), np.float32), spaces.Discrete(3)))
NESTED = spaces.Tuple(
    (
        spaces.Box(-1.0, 1.0, (2, 2), np.float64),
        spaces.Dict({"m": spaces.MultiDiscrete([2, 3], start=[0, -1]), "d": spaces.Discrete(2)}),
    )
)


class StructuredEnv(gym.Env):
    """Random observations of any space, a short episode, two actions."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, space: spaces.Space[Any], length: int = 15) -> None:
        self.observation_space = space
        self.action_space = spaces.Discrete(2)
        self.length = length
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(1 << 30)))
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        return self.observation_space.sample(), 1.0, self.t >= self.length, False, {}


def batch_of(space: spaces.Space[Any], items: list[Any]) -> Any:
    return concatenate(space, items, create_empty_array(space, len(items)))


def samples(space: spaces.Space[Any], n: int, seed: int = 0) -> list[Any]:
    space.seed(seed)
    return [space.sample() for _ in range(n)]


def flat_features(obs: Any) -> np.ndarray:
    """A custom featuriser for DICT / TUPLE batches (either layout)."""
    if isinstance(obs, dict):
        return np.concatenate([obs["pos"], obs["mode"][:, None], obs["flags"]], axis=1)
    return np.concatenate([obs[0], obs[1][:, None]], axis=1)


class Recording:
    """A custom featuriser that records the layout of every batch it receives."""

    def __init__(self) -> None:
        self.layouts: list[Any] = []

    def __call__(self, obs: Any) -> np.ndarray:
        if isinstance(obs, dict):
            self.layouts.append({key: np.shape(value) for key, value in obs.items()})
        elif isinstance(obs, tuple):
            self.layouts.append(tuple(np.shape(value) for value in obs))
        else:
            self.layouts.append(type(obs))
        return flat_features(obs)


# ---------------------------------------------------------------- the flatten
@pytest.mark.parametrize("space", [DICT, TUPLE, NESTED], ids=["dict", "tuple", "nested"])
def test_flatten_featurizer_is_gymnasium_flatten_row_by_row(space: spaces.Space[Any]) -> None:
    items = samples(space, 9)
    rows = FlattenFeaturizer(space).pre(batch_of(space, items))
    expected = np.stack([spaces.flatten(space, item) for item in items])
    assert rows.shape == (9, spaces.flatdim(space))
    np.testing.assert_array_equal(rows, expected)


def test_flatten_keeps_float64_leaves_and_otherwise_gives_float32() -> None:
    assert FlattenFeaturizer(NESTED).pre(batch_of(NESTED, samples(NESTED, 2))).dtype == np.float64
    assert FlattenFeaturizer(DICT).pre(batch_of(DICT, samples(DICT, 2))).dtype == np.float32


# ---------------------------------------------------------------- automatic flatten: wrappers
@pytest.mark.parametrize("space", [DICT, TUPLE, NESTED], ids=["dict", "tuple", "nested"])
def test_single_env_wrapper_categorises_structured_observations(space: spaces.Space[Any]) -> None:
    env = CBDBeliefWrapper(StructuredEnv(space), flush_every=4, **STORE)
    _, info = env.reset(seed=0)
    categories = [info["cbd"]["category"]]
    for _ in range(60):
        *_, terminated, truncated, info = env.step(env.action_space.sample())
        categories.append(info["cbd"]["category"])
        if terminated or truncated:
            env.reset()
    env.flush()
    assert env.store.fitted and env.store.n_observed == 60
    assert all(isinstance(k, int) and 0 <= k < K for k in categories)
    k = env.store.categorize(batch_of(space, samples(space, 7, seed=1)))
    assert k.shape == (7,) and k.dtype == np.int64 and ((0 <= k) & (k < K)).all()


@pytest.mark.parametrize("space", [DICT, TUPLE, NESTED], ids=["dict", "tuple", "nested"])
def test_vector_wrapper_categorises_structured_observations(space: spaces.Space[Any]) -> None:
    envs = SyncVectorEnv([lambda: StructuredEnv(space) for _ in range(3)])
    env = CBDBeliefVectorWrapper(envs, flush_every=4, **STORE)
    env.reset(seed=0)
    for _ in range(20):
        *_, info = env.step(env.action_space.sample())
    env.flush()
    k = info["cbd"]["category"]
    assert env.store.fitted and k.shape == (3,) and k.dtype == np.int64
    assert ((0 <= k) & (k < K)).all()


def test_one_row_and_batched_paths_agree_for_dict_observations() -> None:
    store = BeliefStore(DICT, spaces.Discrete(2), **STORE)
    items = samples(DICT, 30)
    store.observe(batch_of(DICT, items), np.zeros(30, np.int64))
    batched = store.categorize(batch_of(DICT, items))
    one_by_one = [store.categorize_one(item) for item in items]
    assert store.fitted
    np.testing.assert_array_equal(batched, one_by_one)


def test_vector_wrapper_partial_reset_of_dict_observations() -> None:
    envs = SyncVectorEnv([lambda: StructuredEnv(DICT) for _ in range(3)])
    env = CBDBeliefVectorWrapper(envs, flush_every=1, **STORE)
    env.reset(seed=0)
    for _ in range(12):
        env.step(env.action_space.sample())
    obs, info = env.reset(options={"reset_mask": np.array([True, False, True])})
    expected = env.store.categorize(obs)
    np.testing.assert_array_equal(info["cbd"]["category"], expected)


# ---------------------------------------------------------------- the custom featuriser contract
@pytest.mark.parametrize(
    ("space", "one", "three"),
    [
        (
            DICT,
            {"pos": (1, 2), "mode": (1,), "flags": (1, 2)},
            {"pos": (3, 2), "mode": (3,), "flags": (3, 2)},
        ),
        (TUPLE, ((1, 2), (1,)), ((3, 2), (3,))),
    ],
    ids=["dict", "tuple"],
)
def test_a_custom_featurizer_gets_the_batched_layout_in_both_wrappers(
    space: spaces.Space[Any], one: Any, three: Any
) -> None:
    single = Recording()
    env = CBDBeliefWrapper(StructuredEnv(space), featurizer=single, flush_every=4, **STORE)
    env.reset(seed=0)
    for _ in range(20):
        *_, info = env.step(env.action_space.sample())
    env.flush()
    assert env.store.fitted and 0 <= info["cbd"]["category"] < K
    assert single.layouts and all(x == one for x in single.layouts)  # a batch of one, each step

    vector = Recording()
    envs = SyncVectorEnv([lambda: StructuredEnv(space) for _ in range(3)])
    venv = CBDBeliefVectorWrapper(envs, featurizer=vector, flush_every=4, **STORE)
    venv.reset(seed=0)
    for _ in range(10):
        *_, info = venv.step(venv.action_space.sample())
    venv.flush()
    assert venv.store.fitted and info["cbd"]["category"].dtype == np.int64
    assert vector.layouts and all(x == three for x in vector.layouts)  # as SyncVectorEnv does

    store = BeliefStore(space, spaces.Discrete(2), featurizer=Recording(), **STORE)
    store.observe(batch_of(space, samples(space, 12)), np.zeros(12, np.int64))
    store.categorize(batch_of(space, samples(space, 3)))
    store.categorize_one(samples(space, 1)[0])
    assert store.ccf.featurizer.fn.layouts[1:] == [three, one]


def test_a_custom_featurizer_of_another_space_gets_a_tuple_of_observations() -> None:
    space = spaces.Text(4, charset="ab")
    seen: list[Any] = []

    def featurize(obs: Any) -> np.ndarray:
        seen.append(obs)
        return np.array([[len(text), text.count("a")] for text in obs], np.float32)

    store = BeliefStore(space, spaces.Discrete(2), featurizer=featurize, n_categories=1, warmup=1)
    assert store.categorize_one("ab") == 0
    assert seen == [("ab",)]
    store.observe(("a", "bb"), np.array([0, 1]))
    assert seen[-1] == ("a", "bb") and store.n_observed == 2


def test_batch_helpers_follow_gymnasium_layouts() -> None:
    item = samples(NESTED, 1)[0]
    one = batch_one(NESTED, item)
    reference = batch_of(NESTED, [item])
    np.testing.assert_array_equal(one[0], reference[0])
    np.testing.assert_array_equal(one[1]["m"], reference[1]["m"])
    batch = batch_of(NESTED, samples(NESTED, 4))
    part = take_rows(NESTED, batch, np.array([False, True, False, True]))
    np.testing.assert_array_equal(part[1]["d"], batch[1]["d"][[1, 3]])


# ---------------------------------------------------------------- validation
def good_dict_batch(n: int = 4) -> dict[str, np.ndarray]:
    return batch_of(DICT, samples(DICT, n))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda b: b.__setitem__("pos", np.full((4, 2), np.nan, np.float32)), r"\['pos'\].*NaN"),
        (lambda b: b.pop("flags"), r"missing \['flags'\]"),
        (lambda b: b.__setitem__("extra", np.zeros(4)), r"unexpected \['extra'\]"),
        (lambda b: b.__setitem__("pos", np.zeros((4, 3), np.float32)), r"\['pos'\].*shape"),
        (lambda b: b.__setitem__("mode", np.zeros(4, np.int64)), r"\['mode'\].*out of range"),
        (lambda b: b.__setitem__("mode", np.full(4, 1.5)), r"\['mode'\].*integers"),
        (lambda b: b.__setitem__("flags", np.full((4, 2), 2)), r"\['flags'\].*0 or 1"),
        (lambda b: b.__setitem__("mode", np.ones(3, np.int64)), r"one batch length"),
    ],
    ids=["nan", "missing", "extra", "shape", "range", "integers", "binary", "lengths"],
)
def test_bad_dict_observations_raise_and_leave_the_store_unchanged(change, message) -> None:
    store = BeliefStore(DICT, spaces.Discrete(2), **STORE)
    store.observe(good_dict_batch(6), np.zeros(6, np.int64))
    before = io.BytesIO()
    store.save(before)
    bad = good_dict_batch()
    change(bad)
    for call in (
        lambda: store.observe(bad, np.zeros(4, np.int64)),
        lambda: store.categorize(bad),
    ):
        with pytest.raises(ValueError, match=message):
            call()
    after = io.BytesIO()
    store.save(after)
    assert before.getvalue() == after.getvalue()


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ((np.zeros((4, 2), np.float32),), r"tuple of 2 parts.*length 1"),
        ([np.zeros((4, 2), np.float32), np.zeros(4, np.int64), None], r"length 3"),
        (np.zeros((4, 3)), r"tuple of 2 parts.*ndarray"),
        ((np.zeros((4, 2), np.float32), np.full(4, 3)), r"\[1\].*out of range"),
    ],
)
def test_bad_tuple_observations_raise(bad: Any, message: str) -> None:
    store = BeliefStore(TUPLE, spaces.Discrete(2), **STORE)
    with pytest.raises(ValueError, match=message):
        store.observe(bad, np.zeros(4, np.int64))
    assert store.n_observed == 0


def test_a_bad_observation_from_the_env_is_refused_at_its_step() -> None:
    class Broken(StructuredEnv):
        def step(self, action: Any) -> Any:
            obs, *rest = super().step(action)
            obs["pos"] = np.array([np.nan, 0.0], np.float32)
            return (obs, *rest)

    env = CBDBeliefWrapper(Broken(DICT), **STORE)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\['pos'\] contains NaN"):
        env.step(0)
    with pytest.raises(ValueError, match="missing"):
        env.store.categorize_one({"pos": np.zeros(2, np.float32)})


def test_report_false_needs_array_observations() -> None:
    with pytest.raises(ValueError, match="Dict or Tuple"):
        CBDBeliefWrapper(StructuredEnv(DICT), cbd_info=False, **STORE)


@pytest.mark.parametrize("space", [DICT, TUPLE, NESTED], ids=["dict", "tuple", "nested"])
def test_a_structured_store_saves_and_loads_with_its_space(space: spaces.Space[Any]) -> None:
    store = BeliefStore(space, spaces.Discrete(2), **STORE)
    batch = batch_of(space, samples(space, 20))
    store.observe(batch, np.arange(20) % 2)
    buffer = io.BytesIO()
    store.save(buffer)
    buffer.seek(0)
    loaded = BeliefStore.load(buffer)  # the space is rebuilt from the file
    assert loaded.observation_space == space
    np.testing.assert_array_equal(loaded.categorize(batch), store.categorize(batch))
    np.testing.assert_array_equal(
        loaded.prior(loaded.categorize(batch)), store.prior(store.categorize(batch))
    )
    buffer.seek(0)
    other = spaces.Dict({"pos": spaces.Box(-1.0, 1.0, (2,), np.float32)})
    with pytest.raises(ValueError, match="observation space"):
        BeliefStore.load(buffer, observation_space=other)
