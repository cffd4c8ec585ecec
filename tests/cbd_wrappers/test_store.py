"""BeliefStore: bad input leaves state unchanged, persistence, determinism, torch lookups."""

from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from cbd_wrappers import BeliefStore
from tests.helpers import state_equal

OBS = spaces.Box(-np.inf, np.inf, (3,), np.float32)


def fitted_store(action_space, seed=0, n=200, **kw) -> BeliefStore:
    store = BeliefStore(
        OBS, action_space, n_categories=4, warmup=64, refit_every=50, seed=seed, **kw
    )
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    if isinstance(action_space, spaces.Discrete):
        acts = rng.integers(action_space.start, action_space.start + action_space.n, size=n)
    else:
        acts = rng.uniform(action_space.low, action_space.high, size=(n, *action_space.shape))
    for i in range(0, n, 25):
        store.observe(obs[i : i + 25], acts[i : i + 25])
    return store


# ---------------------------------------------------------------- bad input
BAD_DISCRETE = [
    (np.full((2, 3), np.nan, np.float32), np.array([0, 1]), "NaN"),
    (np.full((2, 3), np.inf, np.float32), np.array([0, 1]), "NaN or inf"),
    (np.zeros((2, 4), np.float32), np.array([0, 1]), "shape"),
    (np.zeros(3, np.float32), np.array([0]), "single observation"),
    (np.zeros((2, 3), np.float32), np.array([0, 5]), "out of range"),
    (np.zeros((2, 3), np.float32), np.array([0, -1]), "out of range"),
    (np.zeros((2, 3), np.float32), np.array([0.5, 1.0]), "integers"),
    (np.zeros((2, 3), np.float32), np.array([0, 1, 1]), "shape"),
]


@pytest.mark.parametrize(("obs", "actions", "message"), BAD_DISCRETE)
def test_bad_discrete_input_raises_and_leaves_state_unchanged(obs, actions, message):
    store = fitted_store(spaces.Discrete(3))
    before = store.state_dict()
    with pytest.raises(ValueError, match=message):
        store.observe(obs, actions)
    assert state_equal(before, store.state_dict())


BAD_BOX = [
    (np.array([[0.0, np.nan]]), "NaN"),
    (np.array([[0.0, np.inf]]), "NaN"),
    (np.array([[0.0, 3.0]]), "outside the bounds"),
    (np.array([0.0, 0.0]), "shape"),
]


@pytest.mark.parametrize(("actions", "message"), BAD_BOX)
def test_bad_box_actions_raise_and_leave_state_unchanged(actions, message):
    store = fitted_store(spaces.Box(-2, 2, (2,)))
    before = store.state_dict()
    with pytest.raises(ValueError, match=message):
        store.observe(np.zeros((1, 3), np.float32), actions)
    assert state_equal(before, store.state_dict())


def test_bad_input_during_warmup_leaves_state_unchanged():
    store = BeliefStore(OBS, spaces.Discrete(2), n_categories=2, warmup=100)
    store.observe(np.zeros((10, 3), np.float32), np.zeros(10, np.int64))
    before = store.state_dict()
    with pytest.raises(ValueError):
        store.observe(np.full((5, 3), np.nan, np.float32), np.zeros(5, np.int64))
    with pytest.raises(ValueError):
        store.observe(np.zeros((5, 3), np.float32), np.full(5, 7))
    assert state_equal(before, store.state_dict())


def test_bad_categories_raise():
    store = fitted_store(spaces.Discrete(3))
    for bad in (np.array([4]), np.array([-1]), np.array([[0]]), np.array([0.5])):
        with pytest.raises(ValueError, match="categories"):
            store.prior(bad)


@pytest.mark.parametrize(
    "space",
    [
        spaces.Text(5),
        spaces.Graph(spaces.Box(-1, 1, (2,)), None),
        spaces.Sequence(spaces.Discrete(3)),
        spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "b": spaces.Text(3)}),
        spaces.Tuple((spaces.Discrete(2), spaces.Sequence(spaces.Discrete(3)))),
    ],
)
def test_unsupported_observation_space_names_the_supported_ones_and_the_escape_hatch(space):
    with pytest.raises(TypeError) as err:
        BeliefStore(space, spaces.Discrete(2))
    message = str(err.value)
    assert "Box" in message and "Discrete" in message and "featurizer=" in message


def test_custom_featurizer_escape_hatch_for_dict_observations():
    space = spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "b": spaces.Box(-1, 1, (1,))})
    featurize = lambda obs: np.concatenate([obs["a"], obs["b"]], axis=1)
    store = BeliefStore(space, spaces.Discrete(2), n_categories=2, warmup=4, featurizer=featurize)
    batch = {"a": np.zeros((4, 2), np.float32), "b": np.ones((4, 1), np.float32)}
    store.observe(batch, np.array([0, 1, 1, 1]))
    assert store.fitted and store.categorize(batch).shape == (4,)


@pytest.mark.parametrize("space", [spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(3)])
def test_unsupported_action_spaces(space):
    with pytest.raises(TypeError, match="Discrete .* and Box"):
        BeliefStore(OBS, space)


# ---------------------------------------------------------------- priors
def test_discrete_prior_shape_dtype_and_normalisation():
    store = fitted_store(spaces.Discrete(5))
    p = store.prior(store.categorize(np.zeros((7, 3), np.float32)))
    assert p.shape == (7, 5) and p.dtype == np.float32
    np.testing.assert_allclose(p.sum(axis=1), 1.0, rtol=1e-6)


def test_continuous_prior_is_presquash_with_a_floor():
    space = spaces.Box(np.array([-1.0, 0.0]), np.array([1.0, 10.0]), dtype=np.float32)
    store = fitted_store(space, var_floor=0.05)
    mean, var = store.prior(np.arange(4))
    assert mean.shape == var.shape == (4, 2) and (var >= 0.05).all()
    # the store converts env-space actions to pre-tanh space and back
    a = np.array([[0.5, 7.5]], np.float32)
    u = store.to_presquash(a)
    np.testing.assert_allclose(u, [[np.arctanh(0.5), np.arctanh(0.5)]], rtol=1e-6)
    np.testing.assert_allclose(store.from_presquash(u), a, rtol=1e-6)


def test_prior_torch_matches_numpy():
    for space in (spaces.Discrete(3), spaces.Box(-1, 1, (2,))):
        store = fitted_store(space)
        k = np.array([0, 3, 1, 1])
        numpy_prior, torch_prior = store.prior(k), store.prior_torch(torch.as_tensor(k))
        if isinstance(numpy_prior, tuple):
            for a, b in zip(numpy_prior, torch_prior, strict=True):
                np.testing.assert_array_equal(a, b.numpy())
        else:
            np.testing.assert_array_equal(numpy_prior, torch_prior.numpy())


def test_sample_follows_the_prior():
    store = BeliefStore(OBS, spaces.Discrete(3), n_categories=1, warmup=1, alpha0=1e-3)
    store.observe(np.zeros((10, 3), np.float32), np.full(10, 2))
    draws = store.sample(np.zeros(2_000, np.int64), np.random.default_rng(0))
    assert (draws == 2).mean() > 0.99


def test_freeze_stops_learning():
    store = fitted_store(spaces.Discrete(3))
    before = store.state_dict()
    store.freeze()
    store.observe(np.zeros((5, 3), np.float32), np.zeros(5, np.int64))
    assert state_equal({**before, "frozen": True}, store.state_dict())
    store.unfreeze()
    store.observe(np.zeros((5, 3), np.float32), np.zeros(5, np.int64))
    assert store.n_observed == 205


# ---------------------------------------------------------------- determinism
@pytest.mark.parametrize("space", [spaces.Discrete(3), spaces.Box(-1, 1, (2,))])
def test_same_seed_same_categories_and_priors(space):
    a, b = fitted_store(space, seed=7, n=400), fitted_store(space, seed=7, n=400)
    probe = np.random.default_rng(1).normal(size=(100, 3)).astype(np.float32)
    np.testing.assert_array_equal(a.categorize(probe), b.categorize(probe))
    assert state_equal(a.state_dict(), b.state_dict())


# ---------------------------------------------------------------- persistence
@pytest.mark.parametrize("space", [spaces.Discrete(3), spaces.Box(-1, 1, (2,))])
@pytest.mark.parametrize("n", [30, 300])  # during warm-up and after several refits
def test_save_load_round_trips_exactly(tmp_path, space, n):
    store = fitted_store(space, n=n)
    path = tmp_path / "beliefs.npz"
    store.save(path)
    loaded = BeliefStore.load(path, OBS, space)
    assert state_equal(store.state_dict(), loaded.state_dict())
    assert loaded.summary() == store.summary()
    # and both continue identically
    rng = np.random.default_rng(5)
    obs = rng.normal(size=(120, 3)).astype(np.float32)
    acts = np.array([space.sample() for _ in range(120)])
    for s in (store, loaded):
        s.observe(obs, acts)
    assert state_equal(store.state_dict(), loaded.state_dict())


def test_save_load_keeps_pixel_and_frozen_state(tmp_path):
    obs_space = spaces.Box(0, 255, (4, 84, 84), np.uint8)
    store = BeliefStore(obs_space, spaces.Discrete(4), n_categories=3, warmup=6, seed=2)
    frames = np.random.default_rng(0).integers(0, 255, size=(8, 4, 84, 84), dtype=np.uint8)
    store.observe(frames, np.arange(8) % 4)
    store.freeze()
    store.save(tmp_path / "b.npz")
    loaded = BeliefStore.load(tmp_path / "b.npz")
    assert loaded.frozen
    np.testing.assert_array_equal(loaded.categorize(frames), store.categorize(frames))


def test_load_never_unpickles_and_rejects_corrupt_files(tmp_path):
    store = fitted_store(spaces.Discrete(3))
    good = tmp_path / "good.npz"
    store.save(good)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="not a cbd-rl belief store file"):
        BeliefStore.load(garbage)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ValueError, match="corrupt"):
        BeliefStore.load(truncated)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, __meta__=np.array([{"format": "x"}], dtype=object))
    with pytest.raises(ValueError, match="object arrays, which need pickle"):
        BeliefStore.load(pickled)


def test_load_rejects_tampered_arrays_and_headers(tmp_path):
    store = fitted_store(spaces.Discrete(3))
    path = tmp_path / "b.npz"
    store.save(path)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    bad_counts = dict(arrays, **{"belief.counts": np.zeros((2, 2))})
    np.savez(tmp_path / "shape.npz", **bad_counts)
    with pytest.raises(ValueError, match="corrupt"):
        BeliefStore.load(tmp_path / "shape.npz")
    meta = json.loads(str(arrays["__meta__"]))
    meta["format"] = "something-else"
    np.savez(tmp_path / "meta.npz", **dict(arrays, __meta__=np.array(json.dumps(meta))))
    with pytest.raises(ValueError, match="not a cbd-rl belief store file.*something-else"):
        BeliefStore.load(tmp_path / "meta.npz")
    with zipfile.ZipFile(path) as zf:
        assert all(name.endswith(".npy") for name in zf.namelist())


def test_load_rejects_a_mismatched_env(tmp_path):
    store = fitted_store(spaces.Discrete(3))
    store.save(tmp_path / "b.npz")
    with pytest.raises(ValueError, match="action space"):
        BeliefStore.load(tmp_path / "b.npz", action_space=spaces.Discrete(4))
    with pytest.raises(ValueError, match="observation space"):
        BeliefStore.load(
            tmp_path / "b.npz", observation_space=gym.make("CartPole-v1").observation_space
        )


@pytest.mark.parametrize("space", [spaces.Discrete(3), spaces.Box(-1, 1, (2,))])
def test_single_observation_fast_path_agrees_with_the_batch_path(space):
    store = fitted_store(space, n=400)
    probe = np.random.default_rng(3).normal(scale=3.0, size=(500, 3)).astype(np.float32)
    fast = [store.categorize_one(x) for x in probe]
    np.testing.assert_array_equal(fast, store.categorize(probe))
    for bad in (np.nan, np.inf, -np.inf):
        x = probe[0].copy()
        x[1] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            store.categorize_one(x)
    with pytest.raises(ValueError, match="shape"):
        store.categorize_one(np.zeros(4, np.float32))


def test_single_action_check():
    store = fitted_store(spaces.Box(np.array([-1.0, 0.0]), np.array([1.0, 5.0])))
    store.check_action(np.array([0.5, 4.9], np.float32))
    for bad, message in (
        (np.array([np.nan, 1.0]), "NaN"),
        (np.array([0.0, 5.5]), "outside the bounds"),
        (np.array([0.0, 1.0, 2.0]), "shape"),
    ):
        with pytest.raises(ValueError, match=message):
            store.check_action(bad)
    discrete = fitted_store(spaces.Discrete(3, start=1))
    discrete.check_action(3)
    for bad in (0, 4, np.int64(7), 1.5):
        with pytest.raises(ValueError):
            discrete.check_action(bad)


def test_save_load_through_file_objects():
    import io

    store = fitted_store(spaces.Discrete(3))
    buffer = io.BytesIO()
    store.save(buffer)
    buffer.seek(0)
    assert state_equal(BeliefStore.load(buffer).state_dict(), store.state_dict())
    with pytest.raises(ValueError, match="not a cbd-rl belief store file"):
        BeliefStore.load(io.BytesIO(b"garbage"))
