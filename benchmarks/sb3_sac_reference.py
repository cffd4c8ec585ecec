"""Stable-Baselines3's own SAC, logged like the scripts: an independent reference for the SAC
baseline of ``cleanrl_cbd/cbd_sac_continuous.py`` at the same step budget.

It uses the settings both implementations share with CleanRL's SAC: a [256, 256] MLP, buffer
1M, batch 256, τ 0.005, γ 0.99, 5k random steps, one update per step and α tuned to an entropy of
−|A|. SB3 has one learning rate (3e-4 here) where CleanRL has 3e-4 for the actor and 1e-3 for the
critics, and it updates the actor every step instead of twice every second step. The run writes
``metrics.jsonl`` (the same keys as the scripts), ``config.json`` and a ``DONE`` marker, so the
benchmark harness can run it.

Example:
    python benchmarks/sb3_sac_reference.py --env-id Hopper-v5 --total-timesteps 50000 --seed 0
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any

import torch
import tyro
from stable_baselines3 import SAC

if __package__ in (None, ""):
    # The harness runs this file by path, and `benchmarks` is not an installed package.
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.sb3_logging import MetricsCallback, make_env, save_model_files  # noqa: E402
from cleanrl_cbd.utils.runlog import write_config, write_done  # noqa: E402


@dataclass
class Args:
    env_id: str = "Hopper-v5"
    """the id of the environment (any bounded Box action space)"""
    total_timesteps: int = 50_000
    """total timesteps of the experiment"""
    seed: int = 1
    """seed of the experiment"""
    output_dir: str = "runs"
    """the folder the run directory goes in"""
    run_name: str | None = None
    """the run directory's name (default: env__sb3_sac__seed__time)"""
    eval_every: int = 10_000
    """evaluate deterministically every this many steps (0: only at the end)"""
    eval_episodes: int = 10
    """episodes per evaluation"""
    save_model: bool = False
    """if toggled, write `model.zip` (SB3's archive) and `model.pt` (the policy's state_dict)"""
    learning_rate: float = 3e-4
    """the one learning rate of actor, critics and α"""
    learning_starts: int = 5_000
    """random steps before learning starts"""
    threads: int = 1
    """torch threads"""


def main(args: Args) -> dict[str, Any]:
    run_name = args.run_name or f"{args.env_id}__sb3_sac__{args.seed}__{int(time.time())}"
    run_dir = os.path.join(args.output_dir, run_name)
    os.makedirs(run_dir, exist_ok=True)
    write_config(run_dir, {**asdict(args), "run_name": run_name})
    torch.set_num_threads(args.threads)
    env = make_env(args.env_id, args.seed, 1)
    eval_env = make_env(args.env_id, args.seed + 10_000, 1)
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=args.learning_rate,
        buffer_size=1_000_000,
        learning_starts=args.learning_starts,
        batch_size=256,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        ent_coef="auto",
        policy_kwargs={"net_arch": [256, 256]},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    callback = MetricsCallback(args, run_dir, eval_env)
    model.learn(args.total_timesteps, callback=callback, progress_bar=sys.stdout.isatty())
    final = callback.evaluate(final=True)
    sps = callback.sps()
    callback.close()
    if args.save_model:
        save_model_files(model, run_dir)
    env.close()
    eval_env.close()
    write_done(run_dir, int(model.num_timesteps), final, sps)  # the scripts' DONE schema
    print(f"{run_name}: final eval return {final:.1f}, {sps:.0f} steps/s")
    return {"run_dir": run_dir, "final_eval": final, "sps": sps}


if __name__ == "__main__":
    main(tyro.cli(Args))
