"""CCF: stable identities across refits, corner cases, warm-up crediting, bounded memory."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from cbd_wrappers import BeliefStore, ConceptualCategories, PixelFeaturizer, RunningNormalizer

CENTRES = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])


def blobs(rng: np.random.Generator, n: int, shift: float = 0.0) -> np.ndarray:
    which = rng.integers(0, len(CENTRES), size=n)
    return (CENTRES[which] + shift + rng.normal(scale=0.5, size=(n, 2))).astype(np.float32)


def test_identities_stay_stable_across_refits(rng):
    cc = ConceptualCategories(4, RunningNormalizer((2,)), warmup=400, refit_every=300, seed=0)
    cc.update(blobs(rng, 400))
    probe = CENTRES.astype(np.float32)
    before = cc.categorize(probe)
    assert len(set(before.tolist())) == 4
    # the data drifts slowly; every refit moves the centroids but never relabels them
    for step in range(30):
        cc.update(blobs(rng, 300, shift=0.05 * step))
        assert cc.kmeans.n_fits == step + 2
        np.testing.assert_array_equal(cc.categorize(probe + 0.05 * step), before)


def test_fewer_distinct_observations_than_categories():
    store = BeliefStore(
        spaces.Box(-1, 1, (2,)), spaces.Discrete(2), n_categories=8, warmup=20, refit_every=10
    )
    obs = np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 0.5]] * 10, dtype=np.float32)
    acts = np.array([0, 1, 1] * 10)
    store.observe(obs, acts)
    k = store.categorize(obs[:3])
    assert len(set(k.tolist())) == 3  # each distinct point is its own category
    assert store.categories_used == 3
    store.observe(obs, acts)  # a refit with duplicate centroids must not fail
    np.testing.assert_array_equal(store.categorize(obs[:3]), k)
    # [0, 0] was seen 20 times with action 0: (20 + 1) / (20 + 2)
    np.testing.assert_allclose(store.prior(k[:1])[0], [21 / 22, 1 / 22], rtol=1e-6)


def test_before_the_first_fit_everything_is_category_zero_and_uninformative():
    store = BeliefStore(spaces.Box(-1, 1, (3,)), spaces.Discrete(4), n_categories=4, warmup=100)
    obs = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    store.observe(obs, np.zeros(50, dtype=np.int64))
    assert not store.fitted
    np.testing.assert_array_equal(store.categorize(obs), 0)
    np.testing.assert_allclose(store.prior(np.array([0])), 0.25)
    assert store.summary()[0]["count"] == 50


def test_warmup_pairs_are_credited_to_their_real_categories(rng):
    store = BeliefStore(
        spaces.Box(-20, 20, (2,)), spaces.Discrete(4), n_categories=4, warmup=200, seed=1
    )
    # the action is the blob index, so a perfect credit gives a one-hot belief per category
    which = rng.integers(0, 4, size=400)
    obs = (CENTRES[which] + rng.normal(scale=0.3, size=(400, 2))).astype(np.float32)
    for start in range(0, 400, 50):
        store.observe(obs[start : start + 50], which[start : start + 50])
    rows = store.summary()
    assert sum(r["count"] for r in rows) == 400
    k = store.categorize(CENTRES.astype(np.float32))
    counts = store.belief.counts[k]
    # every credited action of a category is its own blob index: the warm-up was not lumped in 0
    np.testing.assert_array_equal(counts.argmax(axis=1), [0, 1, 2, 3])
    assert (counts.sum(axis=1) == counts.max(axis=1)).all()


def test_count_total_equals_pairs_observed_with_decay_one(rng):
    store = BeliefStore(spaces.Box(-20, 20, (2,)), spaces.Discrete(3), n_categories=5, warmup=64)
    total = 0
    for n in (1, 7, 30, 100, 3, 250):
        store.observe(blobs(rng, n), rng.integers(0, 3, size=n))
        total += n
        assert sum(r["count"] for r in store.summary()) == total == store.n_observed


def test_summary_fields():
    store = BeliefStore(spaces.Box(-20, 20, (2,)), spaces.Discrete(3), n_categories=4, warmup=40)
    store.observe(blobs(np.random.default_rng(0), 80), np.ones(80, dtype=np.int64))
    row = store.summary()[0]
    for key in ("category", "count", "radius_max", "radius_mean", "preferred_action"):
        assert key in row
    assert all(r["radius_mean"] <= r["radius_max"] + 1e-9 for r in store.summary())
    cont = BeliefStore(spaces.Box(-20, 20, (2,)), spaces.Box(-1, 1, (2,)), n_categories=2, warmup=4)
    cont.observe(np.zeros((4, 2), np.float32), np.zeros((4, 2), np.float32))
    assert "mean" in cont.summary()[0] and len(cont.summary()[0]["mean"]) == 2


def test_buffers_are_bounded():
    cc = ConceptualCategories(4, RunningNormalizer((2,)), warmup=50, refit_every=100)
    rng = np.random.default_rng(0)
    for _ in range(50):
        cc.update(blobs(rng, 64))
    assert cc._ring is not None and cc._ring.shape == (100, 2)
    assert cc.n_pending == 0


def test_pixel_featurizer_handles_layouts():
    f = PixelFeaturizer((84, 84, 3), grid=(4, 4), n_components=8, seed=0)
    x = np.zeros((2, 84, 84, 3), dtype=np.uint8)
    x[1, :42] = 255  # top half white
    z = f(x)
    assert z.shape == (2, 8) and not np.allclose(z[0], z[1])
    pooled = f.pool(x)
    assert pooled.shape == (2, 4 * 4 * 3)
    np.testing.assert_allclose(pooled[1].reshape(3, 4, 4)[:, :2], 1.0)
    np.testing.assert_allclose(pooled[1].reshape(3, 4, 4)[:, 2:], 0.0)
    stacked = PixelFeaturizer((4, 84, 84), seed=0)
    assert stacked(np.zeros((3, 4, 84, 84), np.uint8)).shape == (3, 32)


def test_warmup_must_cover_the_categories():
    with pytest.raises(ValueError, match="warmup"):
        BeliefStore(spaces.Box(-1, 1, (2,)), spaces.Discrete(2), n_categories=16, warmup=8)


def test_refit_step_equals_scikit_learn_weighted_partial_fit(rng):
    from sklearn.cluster import MiniBatchKMeans

    from cbd_wrappers import OnlineKMeans

    km = OnlineKMeans(4, seed=0, memory=300.0)
    km.fit(blobs(rng, 500))
    before, anchor = km.centroids.copy(), np.minimum(km.weights, km.memory)
    recent = blobs(rng, 400, shift=0.3)
    km.refit(recent)
    reference = MiniBatchKMeans(
        n_clusters=4, init=before, n_init=1, batch_size=404, reassignment_ratio=0.0
    )
    weights = np.concatenate([anchor, np.ones(len(recent))]).astype(np.float32)
    reference.partial_fit(np.concatenate([before, recent]), sample_weight=weights)
    np.testing.assert_allclose(km.centroids, reference.cluster_centers_, atol=1e-5)
