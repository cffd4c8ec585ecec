"""``BeliefStore.save(..., include_features=False)``: a file to publish holds no observation's
features, and what a store loaded from it does."""

from __future__ import annotations

import io

import numpy as np
from gymnasium import spaces

from cbd_wrappers import BeliefStore

OBS = spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)
ACT = spaces.Discrete(3)
SETTINGS = {"n_categories": 4, "warmup": 100, "refit_every": 200, "seed": 1}


def data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (3 * rng.normal(size=(n, 3))).astype(np.float32), rng.integers(0, 3, n)


def saved(store: BeliefStore, include_features: bool) -> tuple[BeliefStore, list[str]]:
    buffer = io.BytesIO()
    store.save(buffer, include_features=include_features)
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as archive:
        members = list(archive.files)
    buffer.seek(0)
    return BeliefStore.load(buffer), members


def test_a_published_file_holds_no_features_and_answers_as_the_store_did() -> None:
    store = BeliefStore(OBS, ACT, **SETTINGS)
    store.observe(*data(550, 0))
    full, full_members = saved(store, True)
    public, members = saved(store, False)
    assert {"ccf.ring", "ccf.ring_k"} <= set(full_members)
    assert not {"ccf.ring", "ccf.ring_k", "ccf.pending", "pending_actions"} & set(members)
    probe = data(64, 1)[0]
    k = store.categorize(probe)
    np.testing.assert_array_equal(public.categorize(probe), k)
    np.testing.assert_array_equal(public.prior(k), store.prior(k))
    np.testing.assert_array_equal(public.ccf.counts, store.ccf.counts)
    assert public.n_observed == store.n_observed == 550
    rows = public.summary()
    assert [r["count"] for r in rows] == [r["count"] for r in store.summary()]
    assert all(r["radius_max"] == r["feature_spread"] == 0.0 for r in rows)  # no recent data
    # The next refit waits for refit_every new observations and steps on those alone.
    fits = public.ccf.kmeans.n_fits
    more = data(199, 2)
    public.observe(*more)
    assert public.ccf.kmeans.n_fits == fits and public.summary()[0]["radius_max"] >= 0.0
    public.observe(*data(1, 3))
    assert public.ccf.kmeans.n_fits == fits + 1
    assert public.ccf._ring_full and any(r["radius_max"] > 0 for r in public.summary())
    # The full file resumes where the store was instead.
    np.testing.assert_array_equal(full.ccf._ring, store.ccf._ring)


def test_a_published_file_of_a_store_in_its_warm_up_starts_the_warm_up_again() -> None:
    store = BeliefStore(OBS, ACT, **SETTINGS)
    store.observe(*data(60, 0))
    public, members = saved(store, False)
    assert "ccf.pending" not in members and "pending_actions" not in members
    assert public.n_observed == 0 and not public.fitted and public.ccf.n_pending == 0
    public.observe(*data(99, 1))
    assert not public.fitted
    public.observe(*data(1, 2))
    assert public.fitted and public.n_observed == 100
    # The saved store itself is untouched by saving without its features.
    assert store.n_observed == 60 and store.ccf.n_pending == 60
