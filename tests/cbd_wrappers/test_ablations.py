"""The fair trial's ablations in the library (benchmarks/PROTOCOL.md): one category, a uniform
P_k and shuffled categories, by hand and by behaviour."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch
from gymnasium import spaces

from cbd_wrappers import BeliefStore, ShuffledCategoriesStore, UniformPriorStore

OBS = spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
DISCRETE = spaces.Discrete(3)
BOX = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def state_dependent_data(n: int = 4_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two well-separated clusters of states; action 0 in the left one, 2 in the right one."""
    rng = np.random.default_rng(seed)
    side = rng.integers(0, 2, size=n)
    obs = np.stack([np.where(side == 0, -5.0, 5.0), np.zeros(n)], axis=1)
    obs = (obs + rng.normal(scale=0.1, size=obs.shape)).astype(np.float32)
    return obs, np.where(side == 0, 0, 2).astype(np.int64)


def make(ablation: str = "none", action_space: spaces.Space = DISCRETE, **kw) -> BeliefStore:
    kw.setdefault("n_categories", 2)
    return BeliefStore(
        OBS, action_space, warmup=100, refit_every=1_000, seed=3, **kw, ablation=ablation
    )


def test_default_is_unchanged_and_bad_names_are_refused() -> None:
    obs, actions = state_dependent_data()
    plain, none = BeliefStore(OBS, DISCRETE, 2, 100, 1_000, seed=3), make("none")
    plain.observe(obs, actions)
    none.observe(obs, actions)
    k = plain.categorize(obs[:50])
    np.testing.assert_array_equal(k, none.categorize(obs[:50]))
    np.testing.assert_array_equal(plain.prior(k), none.prior(k))
    with pytest.raises(ValueError, match="ablation must be one of"):
        make("shuffle")


def test_categories_carry_state_information_without_ablation() -> None:
    obs, actions = state_dependent_data()
    store = make()
    store.observe(obs, actions)
    left = store.prior_of(int(store.categorize(obs[actions == 0][:1])[0]))
    right = store.prior_of(int(store.categorize(obs[actions == 2][:1])[0]))
    assert left[0] > 0.99 and right[2] > 0.99


@pytest.mark.parametrize("spelling", ["uniform_prior", "uniform-prior"])
def test_uniform_prior_discrete_by_hand(spelling: str) -> None:
    obs, actions = state_dependent_data()
    store = make(spelling)
    store.observe(obs, actions)
    k = store.categorize(obs[:10])
    np.testing.assert_array_equal(store.prior(k), np.full((10, 3), 1 / 3, np.float32))
    np.testing.assert_array_equal(store.prior_of(1), np.full(3, 1 / 3, np.float32))
    torch.testing.assert_close(store.prior_torch(k), torch.full((10, 3), 1 / 3))
    np.testing.assert_allclose(store.prior_entropy(k), np.log(3.0), rtol=1e-6)
    assert np.allclose([row["probs"] for row in store.summary()], 1 / 3)
    # The beliefs underneath are still learnt; only what is handed out is uniform.
    assert store.belief.table()[k].max() > 0.99
    draws = store.sample(np.zeros(6_000, np.int64), np.random.default_rng(0))
    assert np.allclose(np.bincount(draws, minlength=3) / 6_000, 1 / 3, atol=0.03)


def test_uniform_prior_box_is_the_base_prior() -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(500, 2)).astype(np.float32)
    actions = np.full((500, 2), 0.9, np.float32)
    store = make("uniform-prior", BOX, prior_var=0.5, var_floor=0.01)
    store.observe(obs, actions)
    mean, var = store.prior(store.categorize(obs[:4]))
    np.testing.assert_array_equal(mean, np.zeros((4, 2), np.float32))
    np.testing.assert_array_equal(var, np.full((4, 2), 0.5, np.float32))
    learnt_mean, _ = store.belief.table()
    assert learnt_mean.min() > 1.0  # atanh(0.9) ≈ 1.47 was learnt underneath
    floor = make("uniform_prior", BOX, prior_var=1e-4, var_floor=0.01)
    np.testing.assert_array_equal(floor.prior(np.array([1]))[1], np.full((1, 2), 0.01, np.float32))


def test_shuffled_categories_carry_no_state_information() -> None:
    obs, actions = state_dependent_data(8_000)
    store = make("shuffled_categories", n_categories=4)
    store.observe(obs, actions)
    # One state, categorised many times, lands in every category about equally often.
    same = np.repeat(obs[:1], 4_000, axis=0)
    counts = np.bincount(store.categorize(same), minlength=4)
    assert counts.min() > 850 and counts.max() < 1_150
    # Every category's belief is the global action frequency (half 0, half 2), not the state's.
    table = store.belief.table()
    assert np.all(np.abs(table[:, 0] - 0.5) < 0.05) and np.all(np.abs(table[:, 2] - 0.5) < 0.05)
    assert store.categories_used == 4
    # k-means still learns the two real clusters.
    assert store.ccf.counts[store.ccf.counts > 0].size >= 2


def test_shuffled_reported_category_is_the_credited_one() -> None:
    obs, actions = state_dependent_data(400)
    store = make("shuffled_categories", n_categories=4)
    store.observe(obs, actions)  # fitted now
    z, k = store.encode(obs[:8])
    before = store.belief.counts.copy()
    store.credit(z, np.full(8, 1, np.int64), k)
    gained = store.belief.counts - before
    np.testing.assert_array_equal(gained[:, 1], np.bincount(k, minlength=4))
    assert gained[:, [0, 2]].sum() == 0


def test_shuffled_is_seeded_and_survives_save_load() -> None:
    obs, actions = state_dependent_data(600)
    a, b = make("shuffled_categories", n_categories=4), make("shuffled_categories", n_categories=4)
    for store in (a, b):
        store.observe(obs, actions)
    np.testing.assert_array_equal(a.categorize(obs[:64]), b.categorize(obs[:64]))
    buffer = io.BytesIO()
    a.save(buffer)
    buffer.seek(0)
    loaded = BeliefStore.load(buffer)
    assert loaded.ablation == "shuffled_categories"
    np.testing.assert_array_equal(loaded.categorize(obs[:64]), a.categorize(obs[:64]))
    np.testing.assert_array_equal(loaded.belief.counts, a.belief.counts)


def test_uniform_prior_survives_save_load_and_default_files_keep_their_config() -> None:
    buffer = io.BytesIO()
    make("uniform_prior").save(buffer)
    buffer.seek(0)
    assert BeliefStore.load(buffer).ablation == "uniform_prior"
    assert "ablation" not in make()._config


def test_one_category_is_the_global_action_frequency() -> None:
    obs, actions = state_dependent_data()
    store = make(n_categories=1)
    store.observe(obs, actions)
    assert set(store.categorize(obs[:100]).tolist()) == {0}
    counts = np.bincount(actions, minlength=3)
    expected = (counts + 1.0) / (counts.sum() + 3.0)  # alpha0 = 1
    np.testing.assert_allclose(store.prior_of(0), expected, rtol=1e-6)


def test_each_ablation_is_a_store_class_chosen_by_the_setting() -> None:
    assert type(make()) is BeliefStore
    assert type(make("uniform-prior")) is UniformPriorStore
    assert type(make("shuffled_categories")) is ShuffledCategoriesStore
    direct = UniformPriorStore(OBS, DISCRETE, n_categories=2, warmup=100)
    assert direct.ablation == "uniform_prior" and direct._config["ablation"] == "uniform_prior"
    with pytest.raises(ValueError, match="is ablation 'uniform_prior'"):
        UniformPriorStore(OBS, DISCRETE, n_categories=2, warmup=100, ablation="none")
    with pytest.raises(ValueError, match="ablation must be one of"):
        BeliefStore(OBS, DISCRETE, ablation=3)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "ablation, cls",
    [("none", BeliefStore), ("uniform_prior", UniformPriorStore)]
    + [("shuffled_categories", ShuffledCategoriesStore)],
)
def test_a_saved_ablation_loads_back_as_its_class(ablation: str, cls: type) -> None:
    obs, actions = state_dependent_data(600)
    store = make(ablation, n_categories=4)
    store.observe(obs, actions)
    buffer = io.BytesIO()
    store.save(buffer)
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as data:
        meta = json.loads(str(data["__meta__"]))
    # The file records the ablation in its settings, as files always did (none: no entry).
    assert meta["config"].get("ablation", "none") == ablation
    assert ("shuffle_rng" in meta) == (ablation == "shuffled_categories")
    buffer.seek(0)
    loaded = BeliefStore.load(buffer)
    assert type(loaded) is cls
    np.testing.assert_array_equal(loaded.categorize(obs[:64]), store.categorize(obs[:64]))
    k = store.categorize(obs[:8])
    np.testing.assert_array_equal(np.asarray(loaded.prior(k)), np.asarray(store.prior(k)))
    if cls is not BeliefStore:
        buffer.seek(0)
        with pytest.raises(ValueError, match="is ablation"):
            UniformPriorStore.load(buffer) if cls is ShuffledCategoriesStore else (
                ShuffledCategoriesStore.load(buffer)
            )


def test_every_ablation_name_has_its_store_class() -> None:
    from cbd_wrappers.ablations import store_class
    from cbd_wrappers.store import ABLATIONS

    assert {name: store_class(name) for name in ABLATIONS} == {
        "none": BeliefStore,
        "uniform_prior": UniformPriorStore,
        "shuffled_categories": ShuffledCategoriesStore,
    }
    with pytest.raises(ValueError, match="ablation must be one of"):
        store_class("no-such-ablation")
