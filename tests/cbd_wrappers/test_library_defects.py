"""Regression tests for defects of the library (each failed before its fix)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import SyncVectorEnv
from hypothesis import given, settings
from hypothesis import strategies as st

from cbd_wrappers import (
    BeliefStore,
    CBDBeliefVectorWrapper,
    CBDBeliefWrapper,
    ConceptualCategories,
    GaussianBelief,
    OneHotFeaturizer,
    RunningNormalizer,
)
from cbd_wrappers.features import CallableFeaturizer


class DriftEnv(gym.Env):
    """2-D observations around a slowly drifting centre; any of ``n_actions`` actions."""

    def __init__(self, n_actions: int = 4, drift: float = 0.01, seed: int = 0) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = spaces.Discrete(n_actions)
        self._rng = np.random.default_rng(seed)
        self._t = 0
        self._drift = drift

    def _obs(self) -> np.ndarray:
        centre = np.array([np.cos(self._t * self._drift), np.sin(self._t * self._drift)])
        return (3.0 * centre + self._rng.normal(size=2)).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        return self._obs(), 0.0, False, False, {}


# ---------------------------------------------------------------- 1: constant dimensions
def test_dims_constant_in_warmup_get_a_neutral_scale_and_do_not_decide_categories(rng):
    # Humanoid-like: 20 moving dimensions, 25 (contact forces) exactly 0 during warm-up.
    d, live = 45, 20
    store = BeliefStore(
        spaces.Box(-np.inf, np.inf, (d,), np.float32),
        spaces.Discrete(3),
        n_categories=8,
        warmup=500,
        refit_every=500,
        seed=0,
    )
    warm = np.zeros((500, d), np.float32)
    warm[:, :live] = rng.normal(size=(500, live))
    store.observe(warm, rng.integers(0, 3, 500))
    for _ in range(4):  # later the constant dimensions wiggle by ±0.005; refits happen
        later = np.zeros((500, d), np.float32)
        later[:, :live] = rng.normal(size=(500, live))
        later[:, live:] = rng.uniform(-0.005, 0.005, size=(500, d - live))
        store.observe(later, rng.integers(0, 3, 500))
    probe = np.zeros((200, d), np.float32)
    probe[:, 0] = np.linspace(-2.0, 2.0, 200)
    probe[:, live:] = 0.004  # a fixed wiggle must not decide every category
    assert len(set(store.categorize(probe).tolist())) >= 3
    scale = np.diag(store.ccf.featurizer.linear()[0])
    assert np.all(scale[live:] < 10.0), "a constant dimension got a huge scale"


def test_normaliser_stays_affine_with_constant_dims():
    f = RunningNormalizer((3,))
    f.update(np.array([[0.0, 7.0, 1.0], [2.0, 7.0, 5.0], [4.0, 7.0, 3.0]]))
    a, b = f.linear()
    x = np.array([[1.0, 7.5, 2.0], [3.0, 6.0, 0.0]], np.float32)
    np.testing.assert_allclose(f(x), x @ a + b, rtol=1e-6)
    all_constant = RunningNormalizer((2,))
    all_constant.update(np.ones((5, 2)))
    np.testing.assert_allclose(np.diag(all_constant.linear()[0]), 1.0)


# ---------------------------------------------------------------- 2: Gaussian belief variance
def test_gaussian_within_variance_by_hand():
    b = GaussianBelief(2, 1, prior_var=1.0, var_floor=1e-3)  # prior_count 1
    b.update(np.array([0, 0, 1]), np.array([[1.0], [2.0], [1.0]]))
    mean, var = b.prior(np.array([0, 1]))
    # category 0: n=2, x̄=1.5, M2=0.5, s² = (1·1 + 0.5)/(1 + 2) = 0.5;
    # posterior var = 1/(1 + 2/0.5) = 0.2, mean = 0.2·(3/0.5) = 1.2; predictive 0.2 + 0.5
    # category 1: n=1, M2=0, s² = 1/2; posterior var 1/(1 + 2) = 1/3, mean = (1/3)·2 = 2/3
    np.testing.assert_allclose(mean[:, 0], [1.2, 2 / 3], rtol=1e-6)
    np.testing.assert_allclose(var[:, 0], [0.7, 1 / 3 + 0.5], rtol=1e-6)


def test_a_category_seen_once_is_wider_than_one_seen_often():
    b = GaussianBelief(2, 1, prior_var=1.0, var_floor=1e-2)
    b.update(np.zeros(1, np.int64), np.array([[0.3]]))
    b.update(np.ones(200, np.int64), np.random.default_rng(0).normal(0.3, 0.2, (200, 1)))
    _, var = b.prior(np.array([0, 1]))
    assert var[0, 0] > var[1, 0]


@settings(max_examples=60, deadline=None)
@given(
    spread=st.floats(0.0, 1.0),
    mean=st.floats(-3.0, 3.0),
    counts=st.lists(st.floats(1e-9, 1e4), min_size=2, max_size=8),
)
def test_predictive_variance_never_grows_with_evidence(spread, mean, counts):
    # Fixed data (mean, spread below the prior variance): more evidence never widens the belief.
    counts = sorted(counts)
    b = GaussianBelief(len(counts), 1, prior_var=1.0, var_floor=1e-6)
    n = np.asarray(counts)
    b.n = n.copy()
    b.sum = (n * mean)[:, None]
    b.sum_sq = (n * (spread + mean * mean))[:, None]
    _, var = b.table()
    assert np.all(np.diff(var[:, 0].astype(np.float64)) <= 1e-6 * var[:-1, 0])


def test_forgotten_evidence_returns_to_the_prior_without_blow_up():
    b = GaussianBelief(2, 1, prior_var=1.0, var_floor=1e-2, decay=0.9)
    b.update(np.zeros(1, np.int64), np.array([[3.0]]))
    for _ in range(30):  # category 0's evidence decays to ~1e-14 and below
        b.update(np.ones(10, np.int64), np.full((10, 1), 0.5))
    assert b.n[0] < 1e-12
    mean, var = b.prior(np.array([0]))
    assert np.isfinite(mean).all() and np.isfinite(var).all()
    assert abs(float(mean[0, 0])) < 1e-6  # back at the prior mean
    assert float(var[0, 0]) == pytest.approx(2.0, rel=1e-4)  # prior var + prior spread: widest


# ---------------------------------------------------------------- 3: Discrete start
def test_one_hot_respects_discrete_start():
    f = OneHotFeaturizer.from_space(spaces.Discrete(3, start=-1))
    np.testing.assert_array_equal(f(np.array([-1, 0, 1])), np.eye(3, dtype=np.float32))
    with pytest.raises(ValueError, match="out of range"):
        f(np.array([2]))
    with pytest.raises(ValueError, match="out of range"):
        OneHotFeaturizer([3], [5])(np.array([4]))  # below start: no silent wrap-around
    multi = OneHotFeaturizer.from_space(spaces.MultiDiscrete([2, 3], start=[10, -2]))
    np.testing.assert_array_equal(multi(np.array([[11, -2]])), [[0, 1, 1, 0, 0]])


def test_store_on_discrete_observations_with_a_start():
    space = spaces.Discrete(4, start=10)
    store = BeliefStore(space, spaces.Discrete(2), n_categories=4, warmup=8)
    obs = np.array([10, 11, 12, 13] * 2)
    store.observe(obs, np.array([0, 1, 0, 1] * 2))
    assert len(set(store.categorize(np.array([10, 11, 12, 13])).tolist())) == 4
    with pytest.raises(ValueError, match="out of range"):
        store.categorize(np.array([9]))


# ---------------------------------------------------------------- 4: vector info layout
def test_vector_info_box_priors_are_per_env_arrays_with_their_own_masks():
    envs = CBDBeliefVectorWrapper(gym.make_vec("Pendulum-v1", num_envs=3), warmup=16)
    envs.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = envs.step(envs.action_space.sample())
    cbd = info["cbd"]
    assert cbd["prior_mean"].shape == cbd["prior_var"].shape == (3, 1)
    for key in ("category", "prior_mean", "prior_var", "beta", "action", "blended", "credited"):
        assert len(cbd[key]) == 3 and cbd[f"_{key}"].shape == (3,) and cbd[f"_{key}"].all()
    masks = [v for k, v in cbd.items() if k.startswith("_")] + [info["_cbd"]]
    assert len({id(m) for m in masks}) == len(masks)
    cbd["_category"][:] = False  # a consumer's in-place edit touches nothing else
    assert cbd["_prior_mean"].all() and info["_cbd"].all()
    category = cbd["category"].copy()
    cbd["category"][:] = 99  # nor the wrapper's own state
    _, _, _, _, info = envs.step(envs.action_space.sample())
    assert (info["cbd"]["category"] < envs.store.n_categories).all()
    assert category.shape == (3,)
    envs.close()


# ---------------------------------------------------------------- 5: freeze and waiting pairs
def test_freeze_credits_the_pairs_waiting_in_a_wrapper_batch():
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=2, warmup=10, flush_every=256)
    env.reset(seed=0)
    for _ in range(40):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    env.store.freeze()
    assert env.store.n_observed == 40
    env.flush()
    assert env.store.n_observed == 40


# ---------------------------------------------------------------- 6: refit rate
def test_refit_moves_centroids_at_the_documented_rate():
    identity = CallableFeaturizer(lambda obs: np.asarray(obs, np.float32))
    cc = ConceptualCategories(1, identity, warmup=10_000, refit_every=10_000, buffer_size=10_000)
    cc.update(np.zeros((10_000, 1), np.float32))  # first fit: c = 0, weight 10,000
    cc.update(np.ones((10_000, 1), np.float32))  # one refit on 10,000 points at 1
    # c <- (min(w, memory)·c + Σx) / (min(w, memory) + n) = (10,000·0 + 10,000) / 20,000
    assert float(cc.kmeans.centroids[0, 0]) == pytest.approx(0.5, abs=1e-6)


# ---------------------------------------------------------------- 7: one way through
def counting_store(space: spaces.Space, **kw) -> tuple[BeliefStore, list[int]]:
    """A store whose featuriser counts the observations it categorises."""
    rows: list[int] = []

    def featurize(obs: np.ndarray) -> np.ndarray:
        rows.append(len(obs))
        return np.asarray(obs, np.float32)

    store = BeliefStore(space, spaces.Discrete(4), featurizer=featurize, **kw)
    return store, rows


def test_single_env_wrapper_categorises_each_observation_once():
    env = DriftEnv()
    store, rows = counting_store(env.observation_space, n_categories=4, warmup=40, refit_every=30)
    wrapped = CBDBeliefWrapper(env, store=store, flush_every=16)
    wrapped.reset(seed=0)
    for _ in range(300):
        wrapped.step(wrapped.action_space.sample())
    wrapped.flush()
    assert store.n_observed == 300
    assert sum(rows) == 301  # the reset observation and one per step, nothing twice


def test_vector_wrapper_categorises_each_observation_once():
    envs = SyncVectorEnv([lambda i=i: DriftEnv(seed=i) for i in range(3)])
    store, rows = counting_store(
        envs.single_observation_space, n_categories=4, warmup=40, refit_every=30
    )
    wrapped = CBDBeliefVectorWrapper(envs, store=store, flush_every=16)
    wrapped.reset(seed=0)
    for _ in range(100):
        wrapped.step(wrapped.action_space.sample())
    wrapped.flush()
    assert store.n_observed == 300
    assert sum(rows) == 303
    envs.close()


def test_the_credited_category_is_the_reported_one_across_refits(rng):
    # Two wrappers share one store: one's flush refits the centroids while the other's pairs
    # wait. The agent's action is the category it was shown, so every credited pair must land on
    # the diagonal of the (category, action) counts.
    space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    store = BeliefStore(space, spaces.Discrete(4), n_categories=4, warmup=64, refit_every=24)
    store.observe(rng.normal(scale=3.0, size=(64, 2)).astype(np.float32), rng.integers(0, 4, 64))
    assert store.fitted
    before = store.belief.counts.copy()
    envs = [
        CBDBeliefWrapper(DriftEnv(drift=0.05, seed=s), store=store, flush_every=40) for s in (1, 2)
    ]
    shown = [e.reset(seed=0)[1]["cbd"]["category"] for e in envs]
    fits = store.ccf.kmeans.n_fits
    for _ in range(400):
        for i, env in enumerate(envs):
            shown[i] = env.step(shown[i])[4]["cbd"]["category"]
    for env in envs:
        env.flush()
    assert store.ccf.kmeans.n_fits > fits + 10
    delta = store.belief.counts - before
    assert delta.sum() == 800
    np.testing.assert_array_equal(delta, np.diag(np.diag(delta)))


def test_actions_are_validated_once_per_step(monkeypatch):
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=2, warmup=10, flush_every=8)
    calls = {"single": 0, "batch": 0}
    store = env.store
    single, batch = store.check_action, store.check_actions
    monkeypatch.setattr(
        store,
        "check_action",
        lambda a: (calls.__setitem__("single", calls["single"] + 1), single(a))[1],
    )
    monkeypatch.setattr(
        store,
        "check_actions",
        lambda a, n: (calls.__setitem__("batch", calls["batch"] + 1), batch(a, n))[1],
    )
    env.reset(seed=0)
    for _ in range(64):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    env.flush()
    assert store.n_observed == 64
    assert calls == {"single": 64, "batch": 0}
