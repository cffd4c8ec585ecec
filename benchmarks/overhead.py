"""Overhead of the CBD wrappers and of the batched store, as ratios measured in one run.

    python benchmarks/overhead.py                    # prints a Markdown report
    python benchmarks/overhead.py --soak             # also a 10^6-observation memory soak
    python benchmarks/overhead.py --against 8272989  # same-process A/B of the single-env wrapper

Each throughput figure is the median over ``--repeats`` alternating raw/wrapped trials, so both
sides see the same machine noise. Random actions are drawn up front so that only env stepping and
the wrapper are timed.

``--against REV`` times the single-env ``CBDBeliefWrapper`` of this tree against the one of git
revision ``REV`` in the same process: ``REV``'s ``cbd_wrappers`` is extracted with ``git archive``
into a temporary folder as a renamed package, both are imported, and chunks of steps of the raw
env, this wrapper and ``REV``'s alternate, on an instant dummy env and on HalfCheetah-v5. On a
shared, noisy machine only such interleaved figures can show a difference of a few percent.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper

if __package__ in (None, ""):
    # Run by path (python benchmarks/overhead.py), and `benchmarks` is not an installed package.
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.core.provenance import machine_description  # noqa: E402


def _steps_per_second(env, actions: np.ndarray, vector: bool) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if not vector and (term or trunc):
            env.reset()
    elapsed = time.perf_counter() - start
    return len(actions) * (env.num_envs if vector else 1) / elapsed


def throughput(env_id: str, num_envs: int, steps: int, repeats: int) -> tuple[float, float, float]:
    """Median steps/s of the raw env, the wrapper, and the wrapper with ``report=False``."""
    vector = num_envs > 1
    make = (
        (lambda: gym.make_vec(env_id, num_envs, vectorization_mode="sync"))
        if vector
        else (lambda: gym.make(env_id))
    )
    raw = make()
    wrapper = CBDBeliefVectorWrapper if vector else CBDBeliefWrapper
    options = dict(n_categories=16, warmup=1_000, refit_every=10_000, seed=0)
    wrapped = wrapper(make(), **options)
    unreported = wrapper(make(), report=False, **options)
    space = raw.action_space
    space.seed(0)
    actions = np.array([space.sample() for _ in range(steps)])
    for env in (wrapped, unreported):  # past warm-up: fitted stores
        _steps_per_second(env, actions[: min(steps, 2_000)], vector)
    sps: list[list[float]] = [[], [], []]
    for _ in range(repeats):
        for times, env in zip(sps, (raw, wrapped, unreported), strict=True):
            times.append(_steps_per_second(env, actions, vector))
    raw_sps, wrapped_sps, unreported_sps = (float(np.median(t)) for t in sps)
    return raw_sps, wrapped_sps, unreported_sps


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


_REPO = Path(__file__).resolve().parent.parent


class InstantEnv(gym.Env):
    """An env that costs next to nothing a step, so that a wrapper's own cost stands out:
    HalfCheetah-sized 17-dim float32 observations from a fixed table, 6-dim Box actions in
    [-1, 1]; episodes never end."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (17,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)

    def __init__(self) -> None:
        self._table = np.random.default_rng(0).normal(size=(256, 17)).astype(np.float32)
        self._i = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._i = 0
        return self._table[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._i = (self._i + 1) % len(self._table)
        return self._table[self._i], 0.0, False, False, {}


@contextmanager
def package_at(rev: str) -> Iterator[ModuleType]:
    """``cbd_wrappers`` as it was at git revision ``rev``, imported under another name.

    The package is extracted with ``git archive`` into a temporary folder, renamed, and its own
    ``cbd_wrappers`` imports are rewritten to the new name, so both versions live side by side.
    """
    name = "cbd_wrappers_at_" + re.sub(r"\W", "_", rev)
    archive = subprocess.run(
        ["git", "archive", "--format=tar", rev, "cbd_wrappers"],
        cwd=_REPO,
        capture_output=True,
        check=True,
    ).stdout
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            # The "data" filter refuses odd members; Pythons older than 3.10.12 lack it.
            tar.extractall(tmp, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
        root = Path(tmp) / name
        (Path(tmp) / "cbd_wrappers").rename(root)
        for source in root.rglob("*.py"):
            text = source.read_text(encoding="utf-8")
            source.write_text(re.sub(r"\bcbd_wrappers\b", name, text), encoding="utf-8")
        sys.path.insert(0, tmp)
        try:
            yield importlib.import_module(name)
        finally:
            sys.path.remove(tmp)
            for module in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
                del sys.modules[module]


def _run_steps(env: gym.Env | gym.vector.VectorEnv, actions: list[Any]) -> float:
    """Seconds to step ``env`` through ``actions``, resetting where an episode ends (a vector
    env resets its envs itself)."""
    start = time.perf_counter()
    if isinstance(env, gym.vector.VectorEnv):
        for a in actions:
            env.step(a)
        return time.perf_counter() - start
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return time.perf_counter() - start


def store_ab(old: ModuleType, chunks: int, calls: int = 200) -> dict[str, dict[str, float]]:
    """Median µs a call of ``categorize`` on a (256, 348) float32 batch (Humanoid-sized) and of
    ``prior_torch`` on its categories, for this tree's store and ``old``'s, in alternating
    chunks of ``calls`` calls (who goes first rotates). Both stores see the same data and must
    give the same answers."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2_000, 348)).astype(np.float32)
    acts = rng.uniform(-0.4, 0.4, size=(2_000, 17)).astype(np.float32)
    batch = rng.normal(size=(256, 348)).astype(np.float32)
    stores = {}
    for label, cls in (("this", BeliefStore), ("old", old.BeliefStore)):
        store = cls(
            gym.spaces.Box(-np.inf, np.inf, (348,)),
            gym.spaces.Box(-0.4, 0.4, (17,)),
            n_categories=16,
            warmup=1_000,
            refit_every=10_000,
            seed=0,
        )
        store.observe(obs, acts)
        stores[label] = store
    k = stores["this"].categorize(batch)
    np.testing.assert_array_equal(k, stores["old"].categorize(batch))
    for a, b in zip(stores["this"].prior_torch(k), stores["old"].prior_torch(k), strict=True):
        assert bool((a == b).all())
    times: dict[str, dict[str, list[float]]] = {
        what: {label: [] for label in stores} for what in ("categorize", "prior_torch")
    }
    order = list(stores)
    for i in range(chunks):
        for label in order[i % 2 :] + order[: i % 2]:
            store = stores[label]
            start = time.perf_counter()
            for _ in range(calls):
                store.categorize(batch)
            mid = time.perf_counter()
            for _ in range(calls):
                store.prior_torch(k, "cpu")
            end = time.perf_counter()
            times["categorize"][label].append((mid - start) / calls)
            times["prior_torch"][label].append((end - mid) / calls)
    return {
        what: {label: float(np.median(t)) * 1e6 for label, t in by_label.items()}
        for what, by_label in times.items()
    }


def wrapper_ab(
    make_env: Callable[[], gym.Env],
    wrappers: dict[str, Callable[..., gym.Env]],
    chunks: int = 30,
    steps: int = 2_000,
    warmup_steps: int = 2_000,
) -> tuple[tuple[float, float], dict[str, tuple[float, float]]]:
    """The raw env's seconds a step and each wrapper's own cost a step (wrapped - raw), each as
    ``(fastest chunk, median chunk)``, from ``chunks`` rounds of ``steps`` steps that alternate
    the raw env and the wrappers (who goes first rotates), so all see the same machine noise.

    Every wrapper gets its own env and a store of 16 categories, warm-up 1,000 and refit every
    10,000, fitted by ``warmup_steps`` untimed steps first.
    """
    envs: dict[str, gym.Env] = {"raw": make_env()}
    for label, wrapper in wrappers.items():
        envs[label] = wrapper(make_env(), n_categories=16, warmup=1_000, refit_every=10_000, seed=0)
    space = envs["raw"].action_space
    space.seed(0)
    actions = [space.sample() for _ in range(max(steps, warmup_steps))]
    for env in envs.values():
        env.reset(seed=0)
        _run_steps(env, actions[:warmup_steps])
    times: dict[str, list[float]] = {label: [] for label in envs}
    order = list(envs)
    for i in range(chunks):
        shift = i % len(order)
        for label in order[shift:] + order[:shift]:
            times[label].append(_run_steps(envs[label], actions[:steps]) / steps)
    for env in envs.values():
        env.close()
    raw = np.asarray(times.pop("raw"))
    raw_fast, raw_median = float(raw.min()), float(np.median(raw))
    costs = {
        label: (min(t) - raw_fast, float(np.median(t)) - raw_median) for label, t in times.items()
    }
    return (raw_fast, raw_median), costs


def against(rev: str, chunks: int, steps: int, envs: tuple[str, ...]) -> None:
    """Print the same-process A/B of the single-env wrapper of this tree against ``rev``'s."""
    makers: dict[str, Callable[[], gym.Env]] = {
        "instant": InstantEnv,
        "HalfCheetah-v5": lambda: gym.make("HalfCheetah-v5"),
    }
    vector_makers: dict[str, Callable[[], gym.vector.VectorEnv]] = {
        "CartPole-v1-vec1": lambda: gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")]),
    }
    with package_at(rev) as old:
        if "store" in envs:
            print(f"## Same-process A/B: `BeliefStore` batch lookups, this tree against {rev}\n")
            print(f"{chunks} interleaved chunks of 200 calls each; median µs a call.\n")
            print(f"| call | this tree µs | {rev} µs | this ÷ {rev} |")
            print("|---|---:|---:|---:|")
            for what, by_label in store_ab(old, chunks).items():
                new_us, old_us = by_label["this"], by_label["old"]
                print(f"| {what} | {new_us:.1f} | {old_us:.1f} | {new_us / old_us:.2f} |")
            print()
        for env_id in [e for e in envs if e in vector_makers]:
            print(f"## Same-process A/B: `CBDBeliefVectorWrapper`, one env, against {rev}\n")
            versions = {"this": CBDBeliefVectorWrapper, rev: old.CBDBeliefVectorWrapper}
            raw, costs = wrapper_ab(vector_makers[env_id], versions, chunks, steps)
            (new_fast, new_median), (old_fast, old_median) = costs["this"], costs[rev]
            print(f"| env | raw µs/step | this tree µs/step | {rev} µs/step | this ÷ {rev} |")
            print("|---|---:|---:|---:|---:|")
            print(
                f"| {env_id} | {raw[0] * 1e6:.2f} / {raw[1] * 1e6:.2f} "
                f"| {new_fast * 1e6:.2f} / {new_median * 1e6:.2f} "
                f"| {old_fast * 1e6:.2f} / {old_median * 1e6:.2f} "
                f"| {new_fast / old_fast:.2f} / {new_median / old_median:.2f} |"
            )
            print("\n(fastest chunk / median chunk)\n")
        envs = tuple(e for e in envs if e in makers)
        if not envs:
            return
        print(f"## Same-process A/B: single-env `CBDBeliefWrapper`, this tree against {rev}\n")
        print(
            f"{chunks} interleaved chunks of {steps:,} steps each of the raw env and the two "
            "wrappers; store of 16 categories, warm-up 1,000, refit every 10,000, fitted first. "
            "Wrapper cost = wrapped - raw, a step: from the fastest chunks and the medians.\n"
        )
        print(f"| env | raw µs/step | this tree µs/step | {rev} µs/step | this ÷ {rev} |")
        print("|---|---:|---:|---:|---:|")
        for env_id in envs:
            versions = {"this": CBDBeliefWrapper, rev: old.CBDBeliefWrapper}
            raw, costs = wrapper_ab(makers[env_id], versions, chunks, steps)
            (new_fast, new_median), (old_fast, old_median) = costs["this"], costs[rev]
            print(
                f"| {env_id} | {raw[0] * 1e6:.2f} / {raw[1] * 1e6:.2f} "
                f"| {new_fast * 1e6:.2f} / {new_median * 1e6:.2f} "
                f"| {old_fast * 1e6:.2f} / {old_median * 1e6:.2f} "
                f"| {new_fast / old_fast:.2f} / {new_median / old_median:.2f} |"
            )
        print("\n(fastest chunk / median chunk)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--soak", action="store_true", help="also run the 10^6-observation soak")
    parser.add_argument(
        "--against",
        metavar="REV",
        help="only time the single-env wrapper against git revision REV's, in one process",
    )
    parser.add_argument("--chunks", type=int, default=30, help="--against: interleaved chunks")
    parser.add_argument("--chunk-steps", type=int, default=2_000, help="--against: steps a chunk")
    parser.add_argument(
        "--envs",
        nargs="+",
        default=["instant", "HalfCheetah-v5"],
        choices=["instant", "HalfCheetah-v5", "CartPole-v1-vec1", "store"],
        help="--against: the envs to time on (CartPole-v1-vec1: the vector wrapper over a "
        "SyncVectorEnv of one; store: batch categorize and prior_torch)",
    )
    args = parser.parse_args(argv)
    if args.against:
        print(f"Machine: {machine_description()}.\n")
        against(args.against, args.chunks, args.chunk_steps, tuple(args.envs))
        return

    print("# Overhead of cbd_wrappers\n")
    print(
        f"Machine: {machine_description()}. Command: `python benchmarks/overhead.py"
        f"{' --soak' if args.soak else ''} --repeats {args.repeats}`.\n"
    )
    print("Store: 16 categories, warm-up 1,000, refit every 10,000 (fitted before timing).\n")
    print(
        "| env | envs | raw steps/s | wrapped steps/s | wrapped ÷ raw "
        "| `report=False` steps/s | `report=False` ÷ raw |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for env_id, num_envs, steps in (
        ("CartPole-v1", 1, 20_000),
        ("CartPole-v1", 16, 2_000),
        ("HalfCheetah-v5", 1, 5_000),
        ("HalfCheetah-v5", 16, 500),
    ):
        raw, wrapped, lean = throughput(env_id, num_envs, steps, args.repeats)
        print(
            f"| {env_id} | {num_envs} | {raw:,.0f} | {wrapped:,.0f} | {wrapped / raw:.2f} "
            f"| {lean:,.0f} | {lean / raw:.2f} |"
        )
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
