"""Overhead of the CBD wrappers and of the batched store, as ratios measured in one run.

    python benchmarks/overhead.py            # prints a Markdown report
    python benchmarks/overhead.py --soak     # also a 10^6-observation memory soak

Each throughput figure is the median over ``--repeats`` alternating raw/wrapped trials, so both
sides see the same machine noise. Random actions are drawn up front so that only env stepping and
the wrapper are timed.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import time
import tracemalloc
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper


def _steps_per_second(env, actions: np.ndarray, vector: bool) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if not vector and (term or trunc):
            env.reset()
    elapsed = time.perf_counter() - start
    return len(actions) * (env.num_envs if vector else 1) / elapsed


def throughput(env_id: str, num_envs: int, steps: int, repeats: int) -> tuple[float, float]:
    vector = num_envs > 1
    make = (
        (lambda: gym.make_vec(env_id, num_envs, vectorization_mode="sync"))
        if vector
        else (lambda: gym.make(env_id))
    )
    raw = make()
    wrapped = (CBDBeliefVectorWrapper if vector else CBDBeliefWrapper)(
        make(), n_categories=16, warmup=1_000, refit_every=10_000, seed=0
    )
    space = raw.action_space
    space.seed(0)
    actions = np.array([space.sample() for _ in range(steps)])
    _steps_per_second(wrapped, actions[: min(steps, 2_000)], vector)  # past warm-up: fitted store
    raw_sps, wrapped_sps = [], []
    for _ in range(repeats):
        raw_sps.append(_steps_per_second(raw, actions, vector))
        wrapped_sps.append(_steps_per_second(wrapped, actions, vector))
    return float(np.median(raw_sps)), float(np.median(wrapped_sps))


def _median_seconds(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def lookup_latency(batch: int = 256, dim: int = 17, k: int = 16) -> tuple[float, float]:
    """Median seconds of categorize + prior, batched vs a per-sample Python loop."""
    obs_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
    store = BeliefStore(obs_space, gym.spaces.Discrete(6), n_categories=k, warmup=2_000, seed=0)
    rng = np.random.default_rng(0)
    store.observe(rng.normal(size=(4_000, dim)).astype(np.float32), rng.integers(0, 6, 4_000))
    obs = rng.normal(size=(batch, dim)).astype(np.float32)
    centroids = store.ccf.kmeans.centroids
    table = store.belief.table()
    featurize = store.ccf.featurizer

    def batched() -> object:
        return store.prior(store.categorize(obs))

    def per_sample() -> object:
        out = []
        for x in obs:  # the same work, one observation at a time
            f = featurize(x[None])[0]
            cat = int(((centroids - f) ** 2).sum(axis=1).argmin())
            out.append(table[cat])
        return np.stack(out)

    np.testing.assert_array_equal(batched(), per_sample())
    return _median_seconds(batched, 3_000), _median_seconds(per_sample, 300)


def soak(n_obs: int = 1_000_000, batch: int = 1_000) -> list[tuple[int, int, int]]:
    """Feed ``n_obs`` HalfCheetah-sized pairs; return (observed, state bytes, traced bytes)."""
    store = BeliefStore(
        gym.spaces.Box(-np.inf, np.inf, (17,), np.float32),
        gym.spaces.Box(-1, 1, (6,), np.float32),
        n_categories=16,
        warmup=1_000,
        refit_every=10_000,
    )
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(batch, 17)).astype(np.float32)
    acts = rng.uniform(-1, 1, size=(batch, 6)).astype(np.float32)
    tracemalloc.start()
    rows = []
    for i in range(n_obs // batch):
        store.observe(obs + np.float32(i % 7), acts)
        if (i + 1) % (n_obs // batch // 5) == 0:
            state = sum(np.asarray(v).nbytes for v in store.state_dict().values())
            rows.append((store.n_observed, state, tracemalloc.get_traced_memory()[0]))
    tracemalloc.stop()
    return rows


def machine() -> str:
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        model = next(
            (line.split(":", 1)[1].strip() for line in lscpu.splitlines() if "Model name" in line),
            platform.processor(),
        )
    except OSError:
        model = platform.processor()
    import os

    return f"{model}, {os.cpu_count()} CPU cores, Python {platform.python_version()}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--soak", action="store_true", help="also run the 10^6-observation soak")
    args = parser.parse_args()

    print("# Overhead of cbd_wrappers\n")
    print(
        f"Machine: {machine()}. Command: `python benchmarks/overhead.py"
        f"{' --soak' if args.soak else ''} --repeats {args.repeats}`.\n"
    )
    print("Store: 16 categories, warm-up 1,000, refit every 10,000 (fitted before timing).\n")
    print("| env | envs | raw steps/s | wrapped steps/s | wrapped ÷ raw |")
    print("|---|---:|---:|---:|---:|")
    for env_id, num_envs, steps in (
        ("CartPole-v1", 1, 20_000),
        ("CartPole-v1", 16, 2_000),
        ("HalfCheetah-v5", 1, 5_000),
        ("HalfCheetah-v5", 16, 500),
    ):
        raw, wrapped = throughput(env_id, num_envs, steps, args.repeats)
        print(f"| {env_id} | {num_envs} | {raw:,.0f} | {wrapped:,.0f} | {wrapped / raw:.2f} |")
    batched, loop = lookup_latency()
    print("\n`categorize` + `prior`, batch of 256 17-dim observations, 16 categories (median):\n")
    print("| batched | per-sample loop | speed-up |")
    print("|---:|---:|---:|")
    print(f"| {batched * 1e6:.1f} µs | {loop * 1e6:.0f} µs | {loop / batched:.0f}× |")
    if args.soak:
        print("\nMemory soak: 10^6 HalfCheetah-sized (obs, action) pairs in batches of 1,000.\n")
        print("| pairs observed | store state (bytes) | traced Python heap (bytes) |")
        print("|---:|---:|---:|")
        for n, state, traced in soak():
            print(f"| {n:,} | {state:,} | {traced:,} |")


if __name__ == "__main__":
    main()
