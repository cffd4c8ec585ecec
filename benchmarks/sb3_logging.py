"""Stable-Baselines3 runs that log like the scripts: the env, the metrics callback and the model
files that ``benchmarks/sb3_train.py`` and ``benchmarks/sb3_sac_reference.py`` share.

A run folder gets ``metrics.jsonl`` and TensorBoard's scalars through the scripts' own writer
(:class:`cleanrl_cbd.utils.runlog.MetricLogger`), with the scripts' keys
(``charts/episodic_return``, ``charts/episodic_length``, ``charts/SPS``,
``eval/episodic_return``; the last evaluation has ``"final": true``), and, with
``--save-model``, ``model.zip``, ``model.pt`` and (CBDDQN) ``beliefs.npz``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, sync_envs_normalization

from cbd_wrappers.sb3 import CBDDQN
from cleanrl_cbd.utils.runlog import EVAL_KEY, FINAL_KEY, SPS_KEY, TRAIN_KEY, MetricLogger


class EvalSettings(Protocol):
    """What the callback reads of a program's arguments."""

    eval_every: int
    eval_episodes: int


def make_env(env_id: str, seed: int, n_envs: int, video_dir: str | None = None) -> VecEnv:
    """Monitor-wrapped vector env (SB3's `make_vec_env`), seeded."""
    if video_dir is None:
        return make_vec_env(env_id, n_envs=n_envs, seed=seed)
    return make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        env_kwargs={"render_mode": "rgb_array"},
        wrapper_class=gym.wrappers.RecordVideo,
        wrapper_kwargs={"video_folder": video_dir, "episode_trigger": lambda _: True},
    )


class MetricsCallback(BaseCallback):
    """Writes metrics.jsonl + TensorBoard: every finished episode, SPS and periodic evals."""

    def __init__(
        self,
        args: EvalSettings,
        run_dir: str,
        eval_env: VecEnv,
        hyperparameters: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.args, self.eval_env = args, eval_env
        self.run_log = MetricLogger(run_dir, hyperparameters)
        self.next_eval = args.eval_every if args.eval_every > 0 else None
        self.next_sps = 1_000
        self.eval_seconds = 0.0
        self.last_return = float("nan")

    def log(self, key: str, value: float, **extra: Any) -> None:
        self.run_log.log(int(self.num_timesteps), {key: float(value), **extra})

    def sps(self) -> float:
        # Evaluation time is not training time.
        elapsed = time.perf_counter() - self.start - self.eval_seconds
        return self.num_timesteps / max(elapsed, 1e-9)

    def evaluate(self, final: bool = False) -> float:
        t0 = time.perf_counter()
        # The eval env normalises observations with the training statistics (a no-op without
        # VecNormalize); its Monitor sits below and records the raw returns.
        sync_envs_normalization(self.model.get_env(), self.eval_env)
        returns, _ = evaluate_policy(
            self.model,
            self.eval_env,
            n_eval_episodes=self.args.eval_episodes,
            deterministic=True,
            return_episode_rewards=True,
        )
        self.eval_seconds += time.perf_counter() - t0
        value = float(np.mean(returns))
        self.log(EVAL_KEY, value, **({FINAL_KEY: True} if final else {}))
        return value

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        # Monitor puts `episode` in the info of every env whose episode ended this step.
        for info in self.locals["infos"]:
            episode = info.get("episode")
            if episode is not None:
                self.last_return = float(episode["r"])
                self.log(TRAIN_KEY, episode["r"])
                self.log("charts/episodic_length", episode["l"])
        if self.num_timesteps >= self.next_sps:
            self.next_sps += 1_000
            self.log(SPS_KEY, self.sps())
        if self.next_eval is not None and self.num_timesteps >= self.next_eval:
            self.next_eval += self.args.eval_every
            self.evaluate()
        return True

    def close(self) -> None:
        self.log(SPS_KEY, self.sps())
        self.run_log.close()


def save_model_files(model: BaseAlgorithm, run_dir: str) -> None:
    """SB3's ``model.zip``, the policy's state_dict as ``model.pt``, and a CBD model's beliefs."""
    model.save(os.path.join(run_dir, "model.zip"))
    torch.save(model.policy.state_dict(), os.path.join(run_dir, "model.pt"))
    if isinstance(model, CBDDQN):
        model.belief_store.save(os.path.join(run_dir, "beliefs.npz"))
    env = model.get_env()
    if isinstance(env, VecNormalize):  # its own save() pickles; the statistics as npz instead
        rms = env.obs_rms
        np.savez(
            os.path.join(run_dir, "vecnormalize.npz"), mean=rms.mean, var=rms.var, count=rms.count
        )
