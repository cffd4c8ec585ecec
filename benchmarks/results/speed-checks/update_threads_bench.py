"""One DQN update of cbd_dqn's default Q-network (4-256-256-2, batch 64, flat parameters, fused
Adam, clip at 10), split into its parts, on the given number of torch threads: µs per update.
See clip-skip.md.

usage: python benchmarks/results/speed-checks/update_threads_bench.py THREADS
"""

from __future__ import annotations

import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

from cleanrl_cbd.flat_params import FlatParameters

PARTS = ("zero", "fwd", "bwd", "clip", "adam")


def main(threads: int, n: int = 3_000) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(4, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU())
    net.append(nn.Linear(256, 2))
    flat = FlatParameters(net)
    opt = torch.optim.Adam([flat.param], lr=1e-4, fused=True)
    x, a, y = torch.randn(64, 4), torch.randint(0, 2, (64, 1)), torch.randn(64)
    totals = dict.fromkeys(PARTS, 0.0)

    def update(record: bool) -> None:
        t0 = time.perf_counter()
        flat.zero_grad()
        t1 = time.perf_counter()
        loss = F.smooth_l1_loss(net(x).gather(1, a).squeeze(1), y)
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
        flat.clip_grad_norm_(10.0)
        t4 = time.perf_counter()
        opt.step()
        t5 = time.perf_counter()
        if record:
            for part, d in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                totals[part] += d

    for _ in range(300):
        update(False)
    for _ in range(n):
        update(True)
    parts = ", ".join(f"{k} {v / n * 1e6:.0f}" for k, v in totals.items())
    print(f"threads {threads}: {parts}; total {sum(totals.values()) / n * 1e6:.0f} us")


if __name__ == "__main__":
    main(int(sys.argv[1]))
