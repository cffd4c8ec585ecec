"""The flat gradient clip of cbd_dqn's default Q-network (67,586 parameters) within its bound:
the clamped multiply it did before 3525acb against the skip it does now, µs per call, on torch's
default threads. See clip-skip.md.

usage: python benchmarks/results/speed-checks/clip_bench.py [ROUNDS]
"""

from __future__ import annotations

import sys
import time

import torch
import torch.nn as nn

from cleanrl_cbd.flat_params import FlatParameters


def clamped_multiply(grad: torch.Tensor, max_norm: float) -> None:
    norm = torch.linalg.vector_norm(grad)
    grad.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))


def per_call_us(fn, n: int = 5_000) -> float:
    for _ in range(200):
        fn()
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e6


def main(rounds: int) -> None:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(4, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU())
    flat = FlatParameters(net.append(nn.Linear(256, 2)))
    assert flat.grad is not None
    flat.grad.copy_(torch.randn_like(flat.grad) * 1e-3)  # norm about 0.26: within 10
    print(f"torch threads: {torch.get_num_threads()}, {flat.grad.numel():,} parameters")
    for r in range(1, rounds + 1):
        before = per_call_us(lambda: clamped_multiply(flat.grad, 10.0))
        now = per_call_us(lambda: flat.clip_grad_norm_(10.0))
        print(f"round {r}: clamped multiply {before:.1f} us, skip {now:.1f} us")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
