"""The single-env wrapper's one-row path gives what the batched path gives, bit for bit.

``BeliefStore.encode_one`` categorises one vector observation as a vector (the one-row case of
``ConceptualCategories.assign_pre``); these tests hold it, and the wrapper built on it, to the
batched ``encode(obs[None])`` it stands for: the same rows, categories, priors, beliefs and errors.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from cbd_wrappers import BeliefStore, CBDBeliefWrapper
from tests.helpers import state_equal

BOX_OBS = spaces.Box(-np.inf, np.inf, (5,), np.float32)
ACTION_SPACES = [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,), np.float32)]


def _batched_encode_one(store: BeliefStore, obs: Any) -> tuple[np.ndarray, int]:
    """What encode_one stands for, through the batched path only."""
    z, k = store.encode(np.asarray(obs)[None])
    return z[0], int(k[0])


def _observed_store(action_space: spaces.Space[Any], n: int, **kw: Any) -> BeliefStore:
    store = BeliefStore(BOX_OBS, action_space, n_categories=6, warmup=64, refit_every=40, **kw)
    rng = np.random.default_rng(0)
    action_space.seed(0)
    obs = rng.normal(size=(n, 5)).astype(np.float32)
    store.observe(obs, np.array([action_space.sample() for _ in range(n)]))
    return store


@pytest.mark.parametrize("action_space", ACTION_SPACES)
@pytest.mark.parametrize("n_observed", [10, 300])  # before and after the first fit
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_encode_one_equals_the_batched_encode(action_space, n_observed, dtype):
    store = _observed_store(action_space, n_observed)
    probe = np.random.default_rng(1).normal(scale=4.0, size=(2_000, 5)).astype(dtype)
    ks = []
    for x in probe:
        z, k = store.encode_one(x)
        z_ref, k_ref = _batched_encode_one(store, x)
        assert k == k_ref and type(k) is int
        np.testing.assert_array_equal(z, z_ref)
        assert z.dtype == z_ref.dtype
        ks.append(k)
    batch = store.encode(probe)[1]
    np.testing.assert_array_equal(ks, batch)
    assert (batch >= 0).all() == store.fitted


def test_one_row_scores_are_the_batch_of_one_scores():
    store = _observed_store(ACTION_SPACES[1], 300)
    ccf = store.ccf
    ccf.assign_pre(np.zeros(5, np.float32))  # the fused scores are built on first use
    w, c_row, c_vec = ccf._scores
    for x in np.random.default_rng(2).normal(scale=3.0, size=(500, 5)).astype(np.float32):
        one = np.dot(x, w)
        one += c_vec
        batch = np.dot(x[None], w)
        batch += c_row
        np.testing.assert_array_equal(one, batch[0])  # bit for bit, not merely close
        assert ccf.assign_pre(x) == int(ccf.assign_pre(x[None])[0])


@pytest.mark.parametrize("n_observed", [10, 300])
def test_encode_one_refuses_what_the_batched_encode_refuses(n_observed):
    store = _observed_store(ACTION_SPACES[0], n_observed)
    for bad in (np.nan, np.inf, -np.inf):
        x = np.zeros(5, np.float32)
        x[2] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            store.encode_one(x)
    if store.fitted:
        with np.errstate(over="ignore"), pytest.raises(ValueError, match="too large"):
            store.encode_one(np.full(5, 1e308))
    with pytest.raises(ValueError, match="shape"):
        store.encode_one(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="numeric"):
        store.encode_one(np.array(["a"] * 5))
    # integers and lists are valid observations of a float Box; they take the general way
    assert store.encode_one([0, 1, 2, 3, 4])[1] == _batched_encode_one(store, [0, 1, 2, 3, 4])[1]
    assert store.encode_one(np.arange(5))[1] == _batched_encode_one(store, np.arange(5))[1]


def test_encode_one_of_other_spaces_takes_the_batched_way():
    shuffled = _observed_store(ACTION_SPACES[0], 300, ablation="shuffled_categories")
    other = _observed_store(ACTION_SPACES[0], 300, ablation="shuffled_categories")
    for x in np.random.default_rng(3).normal(size=(50, 5)).astype(np.float32):
        assert shuffled.encode_one(x)[1] == _batched_encode_one(other, x)[1]
    image = spaces.Box(0, 255, (3, 3), np.float32)  # not a vector: flattened by the batch path
    store = BeliefStore(image, spaces.Discrete(2), n_categories=2, warmup=8)
    store.observe(np.random.default_rng(4).uniform(0, 255, (20, 3, 3)), np.zeros(20, np.int64))
    x = np.random.default_rng(5).uniform(0, 255, (3, 3)).astype(np.float32)
    z, k = store.encode_one(x)
    z_ref, k_ref = _batched_encode_one(store, x)
    assert k == k_ref and z.shape == (9,)
    np.testing.assert_array_equal(z, z_ref)


class _Walk(gym.Env):
    """A deterministic random walk with a 5-dim Box observation; episodes of 97 steps."""

    observation_space = BOX_OBS

    def __init__(self, action_space: spaces.Space[Any], dtype: type = np.float32) -> None:
        self.action_space = action_space
        self._dtype = dtype
        self._t = 0
        self._x = np.zeros(5)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._t = 0
        self._x = self.np_random.normal(size=5)
        return self._x.astype(self._dtype), {}

    def step(self, action: Any):
        self._t += 1
        self._x = self._x + self.np_random.normal(size=5)
        return self._x.astype(self._dtype), 0.0, False, self._t >= 97, {}


def _run(env: CBDBeliefWrapper, steps: int) -> list[dict[str, Any]]:
    env.action_space.seed(0)
    _, info = env.reset(seed=0)
    infos = [info["cbd"]]
    for _ in range(steps):
        _, _, term, trunc, info = env.step(env.action_space.sample())
        infos.append(info["cbd"])
        if term or trunc:
            _, info = env.reset()
            infos.append(info["cbd"])
    env.flush()
    return infos


@pytest.mark.parametrize("action_space", ACTION_SPACES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_wrapper_reports_and_learns_what_the_batched_path_gives(action_space, dtype):
    """Through warm-up, the first fit and several refits, with pairs credited in batches."""
    kw = {"n_categories": 6, "warmup": 64, "refit_every": 100, "flush_every": 7, "seed": 0}
    fast = CBDBeliefWrapper(_Walk(action_space, dtype), **kw)
    batched = CBDBeliefWrapper(_Walk(action_space, dtype), **kw)
    assert fast.store._row_is_obs  # the one-row shortcut is what is being compared
    batched.store.encode_one = lambda obs: _batched_encode_one(batched.store, obs)
    a, b = _run(fast, 600), _run(batched, 600)
    assert [i["category"] for i in a] == [i["category"] for i in b]
    assert len({i["category"] for i in a}) > 1
    for x, y in zip(a, b, strict=True):
        for px, py in zip(np.atleast_1d(x["prior"]), np.atleast_1d(y["prior"]), strict=True):
            np.testing.assert_array_equal(px, py)
    assert state_equal(fast.store.state_dict(), batched.store.state_dict())
    assert fast.store.ccf.kmeans.n_fits > 2


def _parts(prior: Any) -> tuple[np.ndarray, ...]:
    """A prior as a tuple of arrays: ``(probs,)`` or ``(mean, var)``."""
    return prior if isinstance(prior, tuple) else (prior,)


def test_prior_rows_are_fresh_copies_that_follow_the_beliefs():
    for action_space in ACTION_SPACES:
        store = _observed_store(action_space, 300)
        first, again = _parts(store.prior_of(1)), _parts(store.prior_of(1))
        for x, y in zip(first, again, strict=True):
            assert not np.shares_memory(x, y)
            x[...] = -5.0  # a consumer may scribble on its copy
        for row, ref in zip(again, _parts(store.prior(np.array([1]))), strict=True):
            np.testing.assert_array_equal(row, ref[0])
        store.observe(np.zeros((40, 5), np.float32), np.array([action_space.sample()] * 40))
        k = int(store.categorize(np.zeros((1, 5), np.float32))[0])
        after = _parts(store.prior(np.array([k])))
        for row, ref in zip(_parts(store.prior_of(k)), after, strict=True):
            np.testing.assert_array_equal(row, ref[0])
