"""Does PPO at Table 4's settings fail on Acrobot-v1 because of the settings or of our runner?

SB3's PPO built here directly (no code of this repository), with Table 4's PPO column as
`benchmarks/sb3_train.py` applies it (10 envs, horizon 128, 4 epochs of 4 minibatches, lr 2.5e-4,
clip 0.2, GAE 0.95, value coefficient 0.25, entropy 0, gradient clip 0.5, VecNormalize clipped at
5, separate 256-256 actor and critic), once with Table 4's leaky ReLU and once with SB3's default
tanh. It also counts how often a uniformly random policy reaches Acrobot's goal in 500 steps.
A tuning seed only (PROTOCOL.md): this is a check, not a reported result.

Example:
    python benchmarks/results/paper-classic/acrobot_ppo_check.py --steps 200000 --seed 100
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

ACTIVATIONS = {"leaky_relu": torch.nn.LeakyReLU, "tanh": torch.nn.Tanh}


def random_successes(episodes: int, seed: int) -> int:
    """Episodes of a uniformly random policy that reach the goal before the 500-step limit."""
    env = gym.make("Acrobot-v1")
    rng = np.random.default_rng(seed)
    successes = 0
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        while True:
            _, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
            if terminated or truncated:
                successes += int(terminated)
                break
    return successes


def train(activation: str, steps: int, seed: int) -> tuple[float, float, float]:
    """Mean and best of the last 100 training episodes' returns, and the seconds taken."""
    env = VecNormalize(
        make_vec_env("Acrobot-v1", n_envs=10, seed=seed), clip_obs=5.0, clip_reward=5.0
    )
    model = PPO(
        "MlpPolicy",
        env,
        learning_rate=2.5e-4,
        n_steps=128,
        batch_size=320,
        n_epochs=4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        vf_coef=0.25,
        max_grad_norm=0.5,
        policy_kwargs={
            "net_arch": {"pi": [256, 256], "vf": [256, 256]},
            "activation_fn": ACTIVATIONS[activation],
        },
        seed=seed,
        device="cpu",
    )
    start = time.time()
    model.learn(steps)
    returns = [info["r"] for info in model.ep_info_buffer]
    return float(np.mean(returns)), float(np.max(returns)), time.time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--random-episodes", type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(1)
    found = random_successes(args.random_episodes, args.seed)
    print(f"random policy: {found} of {args.random_episodes} episodes reach the goal")
    for activation in ACTIVATIONS:
        mean, best, seconds = train(activation, args.steps, args.seed)
        print(
            f"PPO, Table 4, {activation}, seed {args.seed}, {args.steps} steps: last 100 training "
            f"episodes mean {mean:.1f}, best {best:.1f} ({seconds:.0f} s)"
        )


if __name__ == "__main__":
    main()
