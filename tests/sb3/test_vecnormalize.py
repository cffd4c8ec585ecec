"""Under VecNormalize, CBDPPO scores every rollout step with the P_k that step acted with.

VecNormalize updates its statistics at every env step, so a stored (normalised) observation,
un-normalised again at train time, is not the observation the policy acted in and may fall in
another category. b_θold(a|s) would then use another P_k row than the stored log b_old, and
PPO's ratio would not be 1 before the first gradient step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

from cbd_wrappers.sb3 import CBDPPO

N_ENVS = 4


def test_ppo_ratio_is_exactly_one_before_any_update_under_vecnormalize() -> None:
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=N_ENVS, seed=0), norm_reward=False)
    # A zero learning rate keeps θ = θ_old for the whole training phase, so every minibatch of
    # every epoch must reproduce its stored log b_old; a minibatch as large as the acting batch
    # keeps the network's float arithmetic the same as when acting.
    model = CBDPPO(
        "MlpPolicy",
        env,
        n_steps=64,
        batch_size=N_ENVS,
        n_epochs=1,
        learning_rate=0.0,
        seed=0,
        n_categories=8,
        beta_start=0.9,
        beta_final=0.9,
        policy_kwargs={"net_arch": [16]},
        store_kwargs={"warmup": 64, "alpha0": 0.05},
    )
    buffer, policy = model.rollout_buffer, model.policy
    samples: list[Any] = []
    log_ratios: list[th.Tensor] = []
    stats_moved: list[bool] = []

    get_samples, evaluate, train = buffer._get_samples, policy.evaluate_actions, model.train

    def spy_get_samples(batch_inds: np.ndarray, env: Any = None) -> Any:
        samples.append(get_samples(batch_inds, env))
        return samples[-1]

    def spy_evaluate(obs: Any, actions: th.Tensor) -> Any:
        values, log_prob, entropy = evaluate(obs, actions)
        assert obs is samples[-1].observations
        log_ratios.append(log_prob - samples[-1].old_log_prob)
        return values, log_prob, entropy

    mean_at_start = [env.obs_rms.mean.copy()]

    def spy_train() -> None:
        stats_moved.append(not np.allclose(mean_at_start[-1], env.obs_rms.mean))
        train()
        mean_at_start.append(env.obs_rms.mean.copy())

    buffer._get_samples, policy.evaluate_actions, model.train = (
        spy_get_samples,
        spy_evaluate,
        spy_train,
    )
    model.learn(6 * 64 * N_ENVS)

    assert model.belief_store.fitted and all(stats_moved) and len(stats_moved) == 6
    ratios = th.cat(log_ratios)
    assert len(ratios) == 6 * 64 * N_ENVS
    worst = ratios.abs().max().item()
    assert th.equal(ratios, th.zeros_like(ratios)), f"log ratio up to {worst:.3g} before any update"


class ObsRecorder(VecEnvWrapper):
    """Remembers every (raw) batch of observations the vectorised env hands out."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self.handed_out: list[np.ndarray] = []

    def reset(self) -> np.ndarray:
        self.handed_out.append(np.array(self.venv.reset()))
        return self.handed_out[-1]

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.handed_out.append(np.array(obs))
        return obs, rewards, dones, infos


def test_ppo_feeds_the_store_the_observations_it_acted_in_under_vecnormalize() -> None:
    recorder = ObsRecorder(make_vec_env("CartPole-v1", n_envs=N_ENVS, seed=1))
    env = VecNormalize(recorder, norm_reward=False)
    model = CBDPPO(
        "MlpPolicy",
        env,
        n_steps=32,
        batch_size=64,
        n_epochs=1,
        seed=1,
        policy_kwargs={"net_arch": [16]},
        store_kwargs={"warmup": 64},
    )
    fed: list[np.ndarray] = []
    observe = model.belief_store.observe

    def spy_observe(obs: Any, actions: Any) -> None:
        fed.append(np.array(obs))
        observe(obs, actions)

    model.belief_store.observe = spy_observe  # type: ignore[method-assign]
    model.learn(3 * 32 * N_ENVS)
    # Each acting step's observation is the last batch the env handed out before it.
    acted_in = np.concatenate(recorder.handed_out[: model.num_timesteps // N_ENVS])
    np.testing.assert_allclose(np.concatenate(fed), acted_in, rtol=1e-5, atol=1e-5)
