"""Cost of the CBD lookup on pixels against one CNN DQN update, measured in one run.

    python -m benchmarks.pixel_overhead                 # batch 32, 4×84×84 uint8 stacks
    python -m benchmarks.pixel_overhead --repeats 200 --threads 2

The lookup is what ``cleanrl_cbd/cbd_dqn.py`` adds to a DQN target on image observations:
``store.categorize`` of the batch's next observations (pooling, random projection, nearest
centroid) and ``store.prior_torch`` of the categories. The update is one Nature-CNN DQN step on
the same batch: the target network on ``next_obs``, the online network on ``obs``, the Huber loss,
``backward`` and an Adam step. Trials alternate between the two so both see the same machine
noise; each figure is the median. The bar: the lookup costs under 10% of an update.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from benchmarks.core.provenance import machine_description
from cbd_wrappers import BeliefStore
from cleanrl_cbd.cbd_dqn import QNetwork

BAR = 0.10


def frame_stacks(n: int, rng: np.random.Generator, n_scenes: int = 16) -> np.ndarray:
    """(n, 4, 84, 84) uint8 stacks: a few noisy scenes, so the categories mean something."""
    scenes = rng.integers(0, 256, (n_scenes, 1, 84, 84), dtype=np.uint8)
    which = rng.integers(0, n_scenes, n)
    noise = rng.integers(-20, 21, (n, 4, 84, 84))
    return np.clip(scenes[which].astype(np.int64) + noise, 0, 255).astype(np.uint8)


def timed(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def measure(
    batch: int = 32, repeats: int = 50, n_categories: int = 16, n_actions: int = 5, seed: int = 0
) -> tuple[float, float]:
    """Median seconds of (lookup, update) for one batch, after a warm-up of each."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    space = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    store = BeliefStore(
        space, gym.spaces.Discrete(n_actions), n_categories=n_categories, warmup=1_000, seed=seed
    )
    fit = frame_stacks(1_000, rng)
    store.observe(fit, rng.integers(0, n_actions, len(fit)))
    assert store.fitted
    obs_np, next_np = frame_stacks(batch, rng), frame_stacks(batch, rng)
    obs, next_obs = torch.as_tensor(obs_np), torch.as_tensor(next_np)
    actions = torch.as_tensor(rng.integers(0, n_actions, batch))[:, None]
    rewards = torch.as_tensor(rng.normal(size=batch).astype(np.float32))
    not_done = torch.ones(batch)

    q_network, target_network = QNetwork(space, n_actions), QNetwork(space, n_actions)
    target_network.load_state_dict(q_network.state_dict())
    optimizer = torch.optim.Adam(q_network.parameters(), lr=1e-4)

    def lookup() -> object:
        return store.prior_torch(store.categorize(next_np), "cpu")

    def update() -> object:
        with torch.no_grad():
            td_target = rewards + 0.99 * not_done * target_network(next_obs).max(dim=1).values
        old_val = q_network(obs).gather(1, actions).squeeze(1)
        loss = F.smooth_l1_loss(old_val, td_target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        return loss

    for _ in range(3):
        lookup(), update()
    lookups, updates = [], []
    for _ in range(repeats):
        lookups.append(timed(lookup))
        updates.append(timed(update))
    return float(np.median(lookups)), float(np.median(updates))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--categories", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (cbd_dqn uses 1)")
    args = parser.parse_args(argv)
    if min(args.batch, args.repeats, args.categories, args.threads) < 1:
        parser.error("--batch, --repeats, --categories and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    lookup, update = measure(args.batch, args.repeats, args.categories)
    ratio = lookup / update
    print(f"Machine: {machine_description()}; {args.threads} thread(s).")
    print(
        f"Batch {args.batch} of 4x84x84 uint8 stacks, {args.categories} categories, "
        f"median of {args.repeats}:"
    )
    print(f"  categorize + prior_torch: {lookup * 1e3:8.3f} ms")
    print(f"  CNN DQN update:           {update * 1e3:8.3f} ms")
    verdict = "under" if ratio < BAR else "OVER"
    print(f"  lookup / update:          {ratio:8.1%}  ({verdict} the {BAR:.0%} bar)")
    return 0 if ratio < BAR else 1


if __name__ == "__main__":
    raise SystemExit(main())
