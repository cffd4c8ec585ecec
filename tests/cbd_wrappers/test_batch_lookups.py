"""The store's batch lookups on the scripts' replay batches: ``prior_torch`` hands out exactly
``table[idx]`` (values, dtype, shape, contiguity), and ``categorize`` the clipped categories."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from gymnasium import spaces

from cbd_wrappers import BeliefStore

OBS = spaces.Box(-np.inf, np.inf, (7,), np.float32)


def _store(action_space: spaces.Space[Any], n: int, **kw: Any) -> BeliefStore:
    store = BeliefStore(OBS, action_space, n_categories=5, warmup=64, refit_every=50, **kw)
    if n:
        rng = np.random.default_rng(0)
        action_space.seed(0)
        actions = np.array([action_space.sample() for _ in range(n)])
        store.observe(rng.normal(size=(n, 7)).astype(np.float32), actions)
    return store


def _reference(store: BeliefStore, k: np.ndarray) -> Any:
    """``prior_torch`` as it was written: the general indexing of the device table."""
    host = store._table()
    if isinstance(host, tuple):
        idx = torch.as_tensor(np.asarray(k))
        return tuple(torch.as_tensor(t)[idx] for t in host)
    return torch.as_tensor(host)[torch.as_tensor(np.asarray(k))]


ACTIONS = [spaces.Discrete(4), spaces.Box(-0.4, 0.4, (3,), np.float32)]


@pytest.mark.parametrize("action_space", ACTIONS, ids=str)
@pytest.mark.parametrize("ablation", ["none", "uniform_prior", "shuffled_categories"])
@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.uint8, np.uint64])
def test_prior_torch_is_the_table_gather(
    action_space: spaces.Space[Any], ablation: str, dtype: Any
) -> None:
    store = _store(action_space, 300, ablation=ablation)
    for k in (np.arange(5).repeat(3)[::-1], np.zeros(0), np.array([4])):
        k = k.astype(dtype)
        try:
            want = _reference(store, k)
        except (IndexError, RuntimeError, TypeError) as exc:  # torch's take on unsigned indices
            with pytest.raises(type(exc)) as raised:
                store.prior_torch(k, "cpu")
            assert str(raised.value) == str(exc)
            continue
        got = store.prior_torch(k, "cpu")
        pairs = zip(got, want, strict=True) if isinstance(want, tuple) else [(got, want)]
        for a, b in pairs:
            assert a.dtype == b.dtype and a.shape == b.shape and a.is_contiguous()
            assert torch.equal(a, b)


@pytest.mark.parametrize("bad", [np.array([5]), np.array([-1]), np.array([[0]]), np.array([0.0])])
def test_prior_torch_rejects_what_prior_rejects(bad: np.ndarray) -> None:
    store = _store(spaces.Discrete(4), 300)
    with pytest.raises(ValueError) as torch_exc:
        store.prior_torch(bad, "cpu")
    with pytest.raises(ValueError) as numpy_exc:
        store.prior(bad)
    assert str(torch_exc.value) == str(numpy_exc.value)


def test_prior_torch_of_a_tensor_keeps_general_indexing() -> None:
    store = _store(spaces.Discrete(4), 300)
    table = torch.as_tensor(store._table())
    k = torch.tensor([[0, 1], [4, -1]])  # 2-D and negative: what table[k] does
    assert torch.equal(store.prior_torch(k, "cpu"), table[k])


@pytest.mark.parametrize("n", [0, 10, 300])  # empty, before and after the first fit
@pytest.mark.parametrize("ablation", ["none", "shuffled_categories"])
def test_categorize_is_the_clipped_encoding(n: int, ablation: str) -> None:
    store = _store(spaces.Discrete(4), n, ablation=ablation)
    batch = np.random.default_rng(1).normal(size=(33, 7)).astype(np.float32)
    if ablation == "shuffled_categories":  # the draws advance: compare on a twin store
        twin = _store(spaces.Discrete(4), n, ablation=ablation)
        k, (_, raw) = store.categorize(batch), twin.encode(batch)
    else:
        k, (_, raw) = store.categorize(batch), store.encode(batch)
    assert k.dtype == np.int64 and k.shape == (33,)
    np.testing.assert_array_equal(k, np.maximum(raw, 0))
    assert (k >= 0).all() and (k < 5).all()
    assert store.fitted == (n >= 64)
