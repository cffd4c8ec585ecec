"""Public ``state_dict()`` / ``load_state_dict()`` of the store, the pending pairs and both
wrappers: plain values and arrays, a bit-identical resume, refusals that change nothing."""

from __future__ import annotations

import copy
import json
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper
from cbd_wrappers.pair_rows import PendingPairs

OBS = spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)
ABLATIONS = ("none", "uniform_prior", "shuffled_categories")
STORE = {"n_categories": 4, "warmup": 60, "refit_every": 150}


def data(n: int, seed: int, action_space: spaces.Space) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = (3 * rng.normal(size=(n, 3))).astype(np.float32)
    if isinstance(action_space, spaces.Discrete):
        return obs, rng.integers(0, int(action_space.n), n)
    return obs, rng.uniform(-1, 1, (n, *action_space.shape)).astype(np.float32)


def plain(tree: Any, path: str = "state") -> None:
    """Only numpy arrays (no objects) and JSON values, all the way down."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            assert isinstance(key, str), path
            plain(value, f"{path}.{key}")
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            plain(value, f"{path}[{i}]")
    elif isinstance(tree, np.ndarray):
        assert tree.dtype != object, path
    else:
        assert tree is None or type(tree) in (bool, int, float, str), (path, type(tree))
        json.dumps(tree)


def equal(a: Any, b: Any) -> None:
    assert type(a) is type(b) or (isinstance(a, np.ndarray) and isinstance(b, np.ndarray))
    if isinstance(a, dict):
        assert sorted(a) == sorted(b)
        for key in a:
            equal(a[key], b[key])
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


@pytest.mark.parametrize("ablation", ABLATIONS)
@pytest.mark.parametrize("action_space", [spaces.Discrete(3), spaces.Box(-1, 1, (2,))])
@pytest.mark.parametrize("first", [30, 400])  # during warm-up; after the first fit and a refit
def test_store_resumes_bit_for_bit(ablation: str, action_space: spaces.Space, first: int) -> None:
    a = BeliefStore(OBS, action_space, **STORE, seed=2, ablation=ablation)
    a.observe(*data(first, 0, action_space))
    state = a.state_dict()
    plain(state)
    b = BeliefStore(OBS, action_space, **STORE, seed=2, ablation=ablation)
    b.load_state_dict(state)
    equal(b.state_dict(), state)
    for s in (a, b):
        obs, actions = data(300, 1, action_space)
        s.observe(obs, actions)
        z, k = s.encode(obs[:50])
        s.credit(z, actions[:50], k)
    equal(a.state_dict(), b.state_dict())
    probe = data(20, 2, action_space)[0]
    np.testing.assert_array_equal(a.categorize(probe), b.categorize(probe))
    k = a.categorize(probe)
    for x, y in zip(np.broadcast_arrays(a.prior(k)), np.broadcast_arrays(b.prior(k)), strict=True):
        np.testing.assert_array_equal(x, y)


def test_state_dict_is_a_copy() -> None:
    store = BeliefStore(OBS, spaces.Discrete(3), **STORE)
    store.observe(*data(200, 0, spaces.Discrete(3)))
    state = store.state_dict()
    state["ccf.counts"][:] = 0
    state["belief.counts"][:] = 0
    assert store.ccf.counts.sum() == 200 and store.belief.counts.sum() > 0


def snapshot(store: BeliefStore) -> dict[str, Any]:
    return copy.deepcopy(store.state_dict())


@pytest.mark.parametrize(
    "spoil, message",
    [
        (lambda s: s["config"].update(n_categories=5), "n_categories=5"),
        (lambda s: s["config"].update(ablation="uniform_prior"), "ablation"),
        (lambda s: s.update(featurizer="pixels"), "featurizer"),
        (lambda s: s.pop("frozen"), "lacks"),
        (lambda s: s.update({"ccf.counts": -s["ccf.counts"]}), "counts"),
        (lambda s: s.update({"ccf.ring": s["ccf.ring"][:5]}), "ring"),
        (lambda s: s.update({"ccf.ring_pos": np.array(10**6)}), "ring position"),
        # The categoriser's part fits; the belief's does not: the categoriser is rolled back.
        (lambda s: s.pop("belief.counts"), "counts"),
        (lambda s: s.update({"belief.counts": np.full((4, 3), np.nan)}), "belief counts"),
        (lambda s: s.update({"belief.counts": np.ones((4, 2))}), "belief counts"),
    ],
)
def test_bad_store_state_changes_nothing(spoil: Any, message: str) -> None:
    store = BeliefStore(OBS, spaces.Discrete(3), **STORE)
    store.observe(*data(400, 0, spaces.Discrete(3)))
    other = BeliefStore(OBS, spaces.Discrete(3), **STORE)
    other.observe(*data(300, 5, spaces.Discrete(3)))
    state = other.state_dict()
    spoil(state)
    before = snapshot(store)
    with pytest.raises(ValueError, match=message):
        store.load_state_dict(state)
    equal(store.state_dict(), before)
    with pytest.raises(ValueError, match="mapping"):
        store.load_state_dict([1, 2])  # type: ignore[arg-type]


def test_bad_shuffle_generator_changes_nothing() -> None:
    store = BeliefStore(OBS, spaces.Discrete(3), **STORE, ablation="shuffled_categories")
    state = store.state_dict()
    state["shuffle_rng"] = {"bit_generator": "nope"}
    before = snapshot(store)
    with pytest.raises(ValueError, match="shuffle_rng"):
        store.load_state_dict(state)
    equal(store.state_dict(), before)


def test_load_state_dict_keeps_the_live_thread_limit() -> None:
    store = BeliefStore(OBS, spaces.Discrete(3), **STORE, threads=2)
    limit = store._threads
    source = BeliefStore(OBS, spaces.Discrete(3), **STORE, threads=1)
    source.observe(*data(400, 0, spaces.Discrete(3)))
    store.load_state_dict(source.state_dict())
    assert store.threads == 2
    assert store.ccf.threads is limit and store.ccf.kmeans.threads is limit
    store.threads = 1  # a later change still reaches the categoriser
    assert store.ccf.threads.n_threads == 1 and store.ccf.kmeans.threads.n_threads == 1


# ---------------------------------------------------------------- pending pairs


def test_pending_pairs_round_trip_and_refusals() -> None:
    store = BeliefStore(OBS, spaces.Discrete(3), **STORE)
    rows = PendingPairs(store, flush_every=8)
    obs, actions = data(5, 0, spaces.Discrete(3))
    for x, a in zip(obs, actions, strict=True):
        rows.observe_one(*store.encode_one(x))
        rows.act_one(a)
    rows.observe_one(*store.encode_one(obs[0]))
    state = rows.state_dict()
    plain(state)
    again = PendingPairs(store, flush_every=8)
    assert again.state_dict() == {"flush_every": 8, "width": 1, "raw": False, "n": 0}
    again.load_state_dict(state)
    equal(again.state_dict(), state)
    for spoil, message in (
        (lambda s: s.update(flush_every=9), "flush_every"),
        (lambda s: s.update(n=9), "n must be"),
        (lambda s: s.update(actions=s["actions"][:2]), "actions"),
        (lambda s: s.update(actions=np.full(5, 7)), "out of range"),
        (lambda s: s.update(k=np.full(6, 99)), "categories"),
        (lambda s: s.update(z=np.full((6, 3), np.nan, np.float32)), "NaN"),
    ):
        bad = copy.deepcopy(state)
        spoil(bad)
        fresh = PendingPairs(store, flush_every=8)
        with pytest.raises(ValueError, match=message):
            fresh.load_state_dict(bad)
        assert fresh.state_dict() == {"flush_every": 8, "width": 1, "raw": False, "n": 0}


# ---------------------------------------------------------------- wrappers


def _step_both(a: Any, b: Any, actions: list[Any]) -> None:
    for action in actions:
        out_a, out_b = a.step(action), b.step(action)
        equal(_plain_step(out_a), _plain_step(out_b))
        if not isinstance(out_a[2], np.ndarray) and (out_a[2] or out_a[3]):
            equal(_plain_step(a.reset()), _plain_step(b.reset()))


def _plain_step(out: tuple[Any, ...]) -> Any:
    """A step's or a reset's numbers, as comparable arrays."""
    flat: dict[str, Any] = {}

    def walk(value: Any, key: str) -> None:
        if isinstance(value, dict):
            for k in value:
                walk(value[k], f"{key}.{k}")
        elif isinstance(value, tuple):
            for i, v in enumerate(value):
                walk(v, f"{key}.{i}")
        elif value is not None:
            flat[key] = np.asarray(value)

    walk(out, "out")
    return flat


@pytest.mark.parametrize("ablation", ABLATIONS)
@pytest.mark.parametrize(
    "options",
    [
        {"flush_every": 37},
        {"flush_every": 37, "cbd_info": False},
        {"blend_actions": True, "beta": 0.5, "reads_executed_action": True, "seed": 3},
    ],
)
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_wrapper_resumes_bit_for_bit(ablation: str, options: dict[str, Any], env_id: str) -> None:
    a = CBDBeliefWrapper(gym.make(env_id), **options, **STORE, ablation=ablation)
    a.action_space.seed(0)
    a.reset(seed=0)
    actions = [a.action_space.sample() for _ in range(1_000)]
    for action in actions[:400]:
        if any(a.step(action)[2:4]):
            a.reset()
    state, store_state = a.state_dict(), a.store.state_dict()
    plain(state)
    plain(store_state)
    options = {k: v for k, v in options.items() if k != "seed"}
    b = CBDBeliefWrapper(copy.deepcopy(a.env), **options, **STORE, ablation=ablation, seed=99)
    b.store.load_state_dict(store_state)
    b.load_state_dict(state)
    equal(b.state_dict(), state)
    _step_both(a, b, actions[400:])
    a.flush()
    b.flush()
    equal(a.store.state_dict(), b.store.state_dict())


@pytest.mark.parametrize("ablation", ["none", "shuffled_categories"])
@pytest.mark.parametrize("num_envs", [1, 3])
@pytest.mark.parametrize("report", [True, False])
def test_vector_wrapper_resumes_bit_for_bit(ablation: str, num_envs: int, report: bool) -> None:
    base = gym.make_vec(
        "CartPole-v1", num_envs, "sync", vector_kwargs={"autoreset_mode": AutoresetMode.NEXT_STEP}
    )
    blend = {"blend_actions": True, "beta": 0.3, "reads_executed_action": True} if report else {}
    a = CBDBeliefVectorWrapper(
        base, **blend, cbd_info=report, flush_every=23, seed=4, **STORE, ablation=ablation
    )
    a.action_space.seed(1)
    a.reset(seed=0)
    actions = [a.action_space.sample() for _ in range(600)]
    for action in actions[:250]:
        a.step(action)
    state = a.state_dict()
    plain(state)
    b = CBDBeliefVectorWrapper(
        copy.deepcopy(a.env), **blend, cbd_info=report, flush_every=23, **STORE, ablation=ablation
    )
    b.store.load_state_dict(a.store.state_dict())
    b.load_state_dict(state)
    _step_both(a, b, actions[250:])
    a.flush()
    b.flush()
    equal(a.store.state_dict(), b.store.state_dict())


def test_bad_wrapper_state_changes_nothing() -> None:
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), flush_every=8, **STORE, seed=0)
    env.reset(seed=0)
    for _ in range(5):
        env.step(0)
    good = env.state_dict()
    for spoil, message in (
        (lambda s: s.update(num_steps=-1), "num_steps"),
        (lambda s: s.update(category=4), "category"),
        (lambda s: s.update(rng={"bit_generator": "PCG64"}), "generator"),
        (lambda s: s["pending"].update(n=99), "n must be"),
        (lambda s: s.pop("pending"), "lacks"),
    ):
        bad = copy.deepcopy(good)
        spoil(bad)
        with pytest.raises(ValueError, match=message):
            env.load_state_dict(bad)
        equal(env.state_dict(), good)
    envs = CBDBeliefVectorWrapper(gym.make_vec("CartPole-v1", 2), **STORE)
    envs.reset(seed=0)
    vgood = envs.state_dict()
    for spoil, message in (
        (lambda s: s.update(categories=np.zeros(3, np.int64)), "categories"),
        (lambda s: s.update(categories=np.full(2, 7)), "out of range"),
        (lambda s: s.update(resetting=np.zeros(2, np.int64)), "resetting"),
    ):
        bad = copy.deepcopy(vgood)
        spoil(bad)
        with pytest.raises(ValueError, match=message):
            envs.load_state_dict(bad)
        equal(envs.state_dict(), vgood)
