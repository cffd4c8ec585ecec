"""The store's numpy/BLAS work never uses more threads than configured (default 1)."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
from gymnasium import spaces
from threadpoolctl import threadpool_info, threadpool_limits

import cbd_wrappers.threads as threads
from cbd_wrappers import BeliefStore
from cbd_wrappers.threads import ThreadLimit

HUMANOID = spaces.Box(-np.inf, np.inf, (348,), np.float64)
ACTIONS = spaces.Box(-0.4, 0.4, (17,), np.float32)


def blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


@pytest.mark.parametrize("threads", [1, 2])
def test_store_calls_on_humanoid_observations_respect_the_thread_limit(monkeypatch, threads):
    if not blas_threads():
        pytest.skip("no BLAS library visible to threadpoolctl")
    rng = np.random.default_rng(0)
    store = BeliefStore(HUMANOID, ACTIONS, n_categories=16, warmup=512, threads=threads)
    obs = rng.normal(size=(512, 348))
    acts = rng.uniform(-0.4, 0.4, size=(512, 17)).astype(np.float32)
    seen: list[int] = []
    original = np.dot

    def dot(a, b, *args):
        seen.extend(blas_threads())
        return original(a, b, *args)

    import cbd_wrappers.categories as categories

    monkeypatch.setattr(categories.np, "dot", dot)
    with threadpool_limits(limits=4, user_api="blas"):  # the user's (oversubscribing) setting
        outside = max(blas_threads())
        store.observe(obs, acts)  # first fit + credit
        store.observe(obs, acts)  # a refit-sized credit
        store.categorize(obs)  # a learner's batched lookup
        after = max(blas_threads())
    assert seen, "the store made no matrix product"
    assert max(seen) <= threads
    assert outside == after  # the limit is scoped to the store's calls


def test_small_calls_pay_nothing_and_none_means_no_limit():
    limit = ThreadLimit(1)
    assert limit.scope(10).__class__.__name__ == "_NoScope"
    assert ThreadLimit(None).scope(10**9).__class__.__name__ == "_NoScope"
    with pytest.raises(ValueError, match="threads"):
        ThreadLimit(0)


def test_thread_limit_is_configurable_on_the_store():
    store = BeliefStore(HUMANOID, ACTIONS, n_categories=2, warmup=2)
    assert store.threads == 1
    store.threads = None
    assert store.threads is None
    store.threads = 2
    assert store.threads == 2


def test_one_thread_acts_on_one_thread_and_restores_the_count() -> None:
    import torch

    from cleanrl_cbd.utils.perf import OneThread

    saved = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with OneThread():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError), OneThread():
            raise RuntimeError("inside")
        assert torch.get_num_threads() == 2  # restored on the way out of an error too
        with OneThread(enabled=False):
            assert torch.get_num_threads() == 2
        with OneThread(), OneThread():  # nested uses restore what they found
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(saved)


def test_a_one_row_forward_gives_the_same_numbers_on_one_thread_as_on_two() -> None:
    import torch
    import torch.nn as nn

    from cleanrl_cbd.utils.perf import OneThread

    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(4, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU())
    net.append(nn.Linear(256, 2))
    rows = torch.randn(300, 4)
    saved = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with torch.no_grad():
            two = torch.cat([net(rows[i : i + 1]) for i in range(len(rows))])
            with OneThread():
                one = torch.cat([net(rows[i : i + 1]) for i in range(len(rows))])
    finally:
        torch.set_num_threads(saved)
    assert torch.equal(one, two)


def test_a_library_loaded_after_the_first_search_is_found(monkeypatch):
    if not blas_threads():
        pytest.skip("no BLAS library visible to threadpoolctl")
    # A search made before the BLAS was loaded (here: one that found nothing), then an import.
    monkeypatch.setattr(threads, "_controllers", {"blas": (len(sys.modules), [])})
    assert threads._libraries("blas") == []  # no import since: the search is not repeated
    monkeypatch.setitem(sys.modules, "cbd_test_new_module", types.ModuleType("cbd_test_new"))
    found = threads._libraries("blas")
    assert found, "the search was not repeated after the import"
    with threadpool_limits(limits=2, user_api="blas"), ThreadLimit(1).limit():
        assert max(blas_threads()) == 1
