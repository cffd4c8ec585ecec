"""A one-row forward of cbd_dqn's default Q-network (4-256-256-2, acting on CartPole), timed
between CartPole steps: on torch's default threads ("plain") and inside
``cleanrl_cbd.utils.perf.OneThread`` ("one thread"). A 64-row forward on all threads every 4th
step stands for the training work in between. Then the cost of entering and leaving
``OneThread``, and whether one thread gives the same numbers as two. See acting-one-thread.md.

usage: python benchmarks/results/speed-checks/acting_forward_bench.py [ROUNDS]
"""

from __future__ import annotations

import sys
import time

import gymnasium as gym
import torch
import torch.nn as nn

from cleanrl_cbd.utils.perf import OneThread


def timed_forwards(net: nn.Module, env: gym.Env, one_thread: bool, n: int = 4_000) -> float:
    """Mean µs of one acting forward, an env step before each."""
    batch = torch.randn(64, 4)
    total = 0.0
    obs, _ = env.reset(seed=0)
    for i in range(n):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
        x = torch.as_tensor(obs[None])
        start = time.perf_counter()
        with torch.no_grad(), OneThread(enabled=one_thread):
            net(x).argmax(1).numpy()
        total += time.perf_counter() - start
        if i % 4 == 0:
            with torch.no_grad():
                net(batch)
    return total / n * 1e6


def main(rounds: int) -> None:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(4, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU())
    net.append(nn.Linear(256, 2))
    env = gym.make("CartPole-v1")
    print(f"torch threads: {torch.get_num_threads()}")
    timed_forwards(net, env, False, 500)  # warm-up
    for r in range(1, rounds + 1):
        plain, one = timed_forwards(net, env, False), timed_forwards(net, env, True)
        print(f"round {r}: plain {plain:.1f} us, one thread {one:.1f} us per forward")
    start = time.perf_counter()
    for _ in range(10_000):
        with OneThread():
            pass
    print(f"entering and leaving OneThread: {(time.perf_counter() - start) / 10_000 * 1e6:.2f} us")
    rows = torch.randn(2_000, 4)
    with torch.no_grad():
        two = torch.cat([net(rows[i : i + 1]) for i in range(len(rows))])
        with OneThread():
            one = torch.cat([net(rows[i : i + 1]) for i in range(len(rows))])
    same = torch.equal(one, two)
    print(f"one thread gives the same numbers as {torch.get_num_threads()}: {same}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
