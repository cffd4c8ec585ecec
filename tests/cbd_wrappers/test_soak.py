"""Memory does not grow with the number of steps: a 10^6-observation soak."""

from __future__ import annotations

import tracemalloc

import numpy as np
from gymnasium import spaces

from cbd_wrappers import BeliefStore


def test_a_million_observations_keep_memory_flat():
    store = BeliefStore(
        spaces.Box(-np.inf, np.inf, (17,), np.float32),
        spaces.Box(-1, 1, (6,), np.float32),
        n_categories=16,
        warmup=1_000,
        refit_every=10_000,
    )
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(1_000, 17)).astype(np.float32)
    acts = rng.uniform(-1, 1, size=(1_000, 6)).astype(np.float32)
    store.observe(obs, acts)  # past warm-up, buffers allocated
    state_bytes = sum(np.asarray(v).nbytes for v in store.state_dict().values())
    tracemalloc.start()
    baseline = tracemalloc.get_traced_memory()[0]
    for i in range(999):
        store.observe(obs + np.float32(i % 5), acts)
    grown = tracemalloc.get_traced_memory()[0] - baseline
    tracemalloc.stop()
    assert store.n_observed == 1_000_000
    assert sum(np.asarray(v).nbytes for v in store.state_dict().values()) == state_bytes
    assert grown < 256 * 1024  # a few transient arrays at most; nothing per step
    assert state_bytes < 1_000_000  # O(K·A) beliefs + the bounded 10k-row fitting buffer


def test_outcome_crediting_keeps_memory_flat():
    """Pending pairs wait for their return in a fixed ring: 50k steps of 4 envs through the
    pending pairs, and memory stays where it was after the first few thousand."""
    from cbd_wrappers.pair_rows import PendingPairs

    store = BeliefStore(
        spaces.Box(-np.inf, np.inf, (4,), np.float32),
        spaces.Discrete(2),
        n_categories=8,
        warmup=256,
        refit_every=2_000,
        belief_credit="outcome",
        credit_horizon=50,
    )
    pairs = PendingPairs(store, flush_every=256, width=4)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(1_000, 4, 4)).astype(np.float32)
    acts = rng.integers(0, 2, size=(1_000, 4))
    ends = rng.random((1_000, 4)) < 0.01

    def run(steps: int) -> None:
        for t in range(steps):
            i = t % 1_000
            pairs.observe(*store.encode(obs[i]))
            pairs.act(acts[i], None, np.ones(4), ends[i], np.zeros(4, bool))

    run(5_000)
    tracemalloc.start()
    baseline = tracemalloc.get_traced_memory()[0]
    run(45_000)
    grown = tracemalloc.get_traced_memory()[0] - baseline
    tracemalloc.stop()
    assert pairs.returns is not None and pairs.returns.pending.max() < 50
    assert store.n_observed + len(pairs) + len(pairs.returns) == 200_000
    assert grown < 256 * 1024
