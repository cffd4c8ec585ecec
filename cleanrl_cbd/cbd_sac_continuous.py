"""CBDSAC: Soft Actor-Critic whose actor is blended with per-category Gaussian beliefs.

Paper Section 5.2 / Algorithm 3 (eqs. 14-19). The actor's pre-tanh Gaussian N(μ_π, σ²_π) is fused
with the belief N(μ_k, σ²_k) of the state's category: μ_b = (1-β)·μ_π + β·μ_k and σ²_b =
(1-β)·σ²_π + β·σ²_k (eq. 7, written once in ``cbd_wrappers.preference``). Actions are
u ~ N(μ_b, σ²_b), a = tanh(u)·scale + bias, and log b(a|s) carries the tanh correction. b is used
when acting, for the critic target's next action, in the actor loss E[α·log b - min Q] and for α
autotuning; the belief is a constant, so gradients reach μ_π and σ_π only. The beliefs come from
``cbd_wrappers.BeliefStore`` (posterior predictive of the actions executed in each category).

``--beta-final 0`` or ``--no-cbd`` is plain SAC (CleanRL's ``sac_continuous_action`` settings) on
the same code path: with β = 0 the blend returns μ_π and log σ_π bit for bit.

Run:  python cleanrl_cbd/cbd_sac_continuous.py --env-id Humanoid-v5
"""

from __future__ import annotations

import os
import random
import time
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from cbd_wrappers import BeliefStore, ConstantSchedule, LinearSchedule, reported_categories
from cbd_wrappers.preference import EVIDENCE_N0, fuse_beta, gaussian_preference, sample_squashed
from cleanrl_cbd.utils import cli, models, runlog
from cleanrl_cbd.utils.buffers import ContinuousReplayBuffer as ReplayBuffer
from cleanrl_cbd.utils.checkpoint import Checkpointer
from cleanrl_cbd.utils.checks import check_sac_flags as check_args  # noqa: F401 (tests use it)
from cleanrl_cbd.utils.checks import validate_sac as validate
from cleanrl_cbd.utils.cli import AblationArgs, BeliefArgs, RunArgs
from cleanrl_cbd.utils.episodes import EpisodeLog, first_episode_returns
from cleanrl_cbd.utils.perf import OneThread
from cleanrl_cbd.utils.progress import Progress


@dataclass
class Args(BeliefArgs, AblationArgs, RunArgs):
    """Train CBDSAC (Soft Actor-Critic whose actor is blended with Gaussian beliefs over the
    actions taken in each category of states) on a Gymnasium env with continuous actions, or,
    with --no-cbd, plain SAC on the same code. A run writes config.json, metrics.jsonl and
    TensorBoard logs into --output-dir/<run name>."""

    # Algorithm specific arguments
    env_id: str = "Humanoid-v5"
    """the id of the environment (bounded Box actions, vector observations)"""
    total_timesteps: int = 1_000_000
    """total environment steps (summed over the vector envs)"""
    num_envs: int = 1
    """the number of parallel training envs (one gradient step per vector step)"""
    buffer_size: int = 1_000_000
    """the replay memory buffer size"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient"""
    batch_size: int = 256
    """the batch size of samples from the replay memory"""
    learning_starts: int = 5_000
    """env steps of uniformly random actions before learning starts"""
    policy_lr: float = 3e-4
    """the learning rate of the policy network optimizer"""
    q_lr: float = 1e-3
    """the learning rate of the Q network optimizer (and of α)"""
    policy_frequency: int = 2
    """the frequency of training the policy (delayed, compensated by as many updates)"""
    target_network_frequency: int = 1
    """the frequency of updates for the target networks"""
    alpha: float = 0.2
    """entropy regularization coefficient (initial value is 1 when autotuned)"""
    autotune: bool = True
    """automatic tuning of the entropy coefficient, on log b"""
    eval_episodes: int = 10
    """episodes of each deterministic evaluation (blended mean action)"""
    eval_every: int = 0
    """evaluate every this many env steps as well as at the end (0: only at the end)"""

    # CBD (paper Section 5.2, Algorithm 3)
    cbd: bool = True
    """blend the actor with the category beliefs (--no-cbd: plain SAC, no store)"""
    n_categories: int = 16
    """number of conceptual categories (k-means clusters of observations)"""
    beta_start: float = 0.0
    """β at step 0 (weight of the category belief in the blend)"""
    beta_final: float = 0.2
    """β after the schedule (0 gives exactly SAC)"""
    beta_fraction: float = 0.5
    """fraction of the run over which β moves linearly from start to final"""
    cbd_warmup: int = 1_000
    """observations before the first category fit"""
    cbd_refit_every: int = 10_000
    """observations between category refits"""
    cbd_decay: float = 0.9999
    """forgetting factor of the beliefs per observed pair, in (0, 1] (1: no forgetting)"""
    cbd_prior_var: float = 1.0
    """prior variance of each belief over pre-tanh actions (Gaussian beliefs have no alpha0)"""
    cbd_var_floor: float = 1e-2
    """floor on the belief's predictive variance (pre-tanh space)"""
    cbd_flush_every: int = 256
    """executed pairs are credited to the store in batches of this many (1: every step)"""
    prior_state: Literal["next", "current"] = "next"
    """belief for the critic target's next action: category of s' (next) or of s (current)"""
    gaussian_blend: Literal["moment", "precision"] = "moment"
    """fusion of π and the belief: the moment blend of eqs. 15-16, or the precision-weighted
    product N(μ_π, σ²_π)^(1−β)·N(μ_k, σ²_k)^β (§7)"""


def make_env(args: Args, idx: int, video_dir: str) -> Any:
    """A thunk of env ``idx`` with ``--env-kwargs``; env 0 is recorded with ``--capture-video``."""
    kwargs = cli.parse_env_kwargs(args.env_kwargs)

    def thunk() -> gym.Env:
        if args.capture_video and idx == 0:
            env = gym.make(args.env_id, render_mode="rgb_array", **kwargs)
            return gym.wrappers.RecordVideo(env, video_dir)
        return gym.make(args.env_id, **kwargs)

    return thunk


# ALGO LOGIC: initialize agent here:
class SoftQNetwork(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + act_dim, 256)
        self.fc2 = nn.Linear(256, 256)
        self.fc3 = nn.Linear(256, 1)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        x = torch.cat([x, a], 1)
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x)


LOG_STD_MAX = 2.0
LOG_STD_MIN = -5.0

Prior = tuple[torch.Tensor, torch.Tensor]  # a belief (μ_k, σ²_k) per row, each (B, D), pre-tanh


class Actor(nn.Module):
    def __init__(self, obs_dim: int, action_space: gym.spaces.Box, blend: str = "moment") -> None:
        super().__init__()
        self.blend = blend  # how get_action fuses π with the belief (gaussian_preference's)
        act_dim = int(np.prod(action_space.shape))
        self.fc1 = nn.Linear(obs_dim, 256)
        self.fc2 = nn.Linear(256, 256)
        self.fc_mean = nn.Linear(256, act_dim)
        self.fc_logstd = nn.Linear(256, act_dim)
        high = torch.as_tensor(action_space.high, dtype=torch.float32).reshape(-1)
        low = torch.as_tensor(action_space.low, dtype=torch.float32).reshape(-1)
        self.register_buffer("action_scale", (high - low) / 2.0)
        self.register_buffer("action_bias", (high + low) / 2.0)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The policy's own pre-tanh Gaussian (μ_π, log σ_π), eq. 14."""
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        mean = self.fc_mean(x)
        log_std = torch.tanh(self.fc_logstd(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)  # SpinUp
        return mean, log_std

    def get_action(
        self, x: torch.Tensor, prior: Prior, beta: float | torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample from the blend b: (action, log b(action|s), deterministic blended-mean action).
        ``beta`` is β_t or one β_k per row (``--fusion evidence``)."""
        mean, log_std = gaussian_preference(*self(x), *prior, beta, self.blend)
        return sample_squashed(mean, log_std, self.action_scale, self.action_bias)


def categorize(store: BeliefStore | None, obs: np.ndarray) -> np.ndarray:
    """(B,) categories of a batch of observations; all 0 without a store."""
    return np.zeros(len(obs), np.int64) if store is None else store.categorize(obs)


def belief_prior(store: BeliefStore | None, k: np.ndarray, act_dim: int, device: Any) -> Prior:
    """The belief of each category ``k`` on ``device``; without a store (``--no-cbd``) a constant
    N(0, 1), which β = 0 ignores exactly, so that SAC and CBDSAC run the same code."""
    if store is None:
        mean = torch.zeros(len(k), act_dim, device=device)
        return mean, torch.ones_like(mean)
    return store.prior_torch(k, device)


def belief_beta(
    store: BeliefStore | None,
    k: np.ndarray,
    beta: float,
    fusion: str,
    n0: float,
    device: Any,
) -> float | torch.Tensor:
    """eq. 7's β for rows of categories ``k``: β_t (``--fusion fixed``, or no store), or each
    row's β_k = β_t·n_k/(n_k + n₀) (``--fusion evidence``, a (B,) tensor)."""
    if store is None or fusion == "fixed":
        return beta
    return fuse_beta(beta, store.evidence_torch(k, device), "evidence", n0)


def evaluate(
    actor: Actor,
    store: BeliefStore | None,
    envs: gym.vector.VectorEnv,
    seed: int,
    beta: float,
    fusion: str = "fixed",
    n0: float = EVIDENCE_N0,
) -> list[float]:
    """One episode per eval env with the blended mean action tanh(μ_b)·scale + bias.

    Env i starts from seed + i every time, so evaluations are comparable; no random numbers are
    drawn, so an evaluation in the middle of training changes nothing."""
    act_dim = actor.fc_mean.out_features
    device = actor.action_scale.device

    def policy(obs: np.ndarray) -> np.ndarray:
        k = categorize(store, obs)
        prior = belief_prior(store, k, act_dim, device)
        beta_k = belief_beta(store, k, beta, fusion, n0, device)
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device)
            mean, _ = gaussian_preference(*actor(obs_t), *prior, beta_k, actor.blend)
            action = torch.tanh(mean) * actor.action_scale + actor.action_bias
        return action.cpu().numpy().reshape(len(obs), *envs.single_action_space.shape)

    with OneThread():  # a few rows per forward: see OneThread
        return first_episode_returns(envs, policy, seed)


def make_eval_envs(env_id: str, n: int, kwargs: Any = None) -> gym.vector.VectorEnv:
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(env_id, **(kwargs or {}))] * n)
    return gym.wrappers.vector.RecordEpisodeStatistics(envs)


def eval_only(args: Args) -> runlog.RunResult:
    """Evaluate --load-model's actor with the beliefs and the final β saved beside it."""
    model, meta = models.read_for_eval(args, ["actor"], "cbd_sac_continuous")
    kwargs = cli.parse_env_kwargs(args.env_kwargs) or meta.get("env_kwargs", {})
    envs = make_eval_envs(args.env_id, args.eval_episodes, kwargs)
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    actor = Actor(obs_dim, envs.single_action_space, str(meta.get("gaussian_blend", "moment")))
    actor.load_state_dict(model["actor"])
    store = models.beliefs_beside(str(args.load_model), envs)
    beta = float(meta.get("beta", 0.0))
    fusion = str(meta.get("fusion", "fixed"))
    n0 = float(meta.get("fusion_n0", EVIDENCE_N0))
    returns = evaluate(actor, store, envs, args.seed + 100_000, beta, fusion, n0)
    envs.close()
    name = runlog.default_run_name(args.env_id, "eval", args.seed)
    return models.write_eval_only(args, name, returns)


def main(args: Args) -> runlog.RunResult:
    """Train (or, with ``eval_only``, evaluate) and return the run's result."""
    validate(args)
    if args.eval_only:
        return eval_only(args)
    env_kwargs = cli.parse_env_kwargs(args.env_kwargs)
    eval_envs = make_eval_envs(args.env_id, max(1, args.eval_episodes), env_kwargs)
    variant = "cbdsac" if args.cbd else "sac"
    default_name = runlog.default_run_name(args.env_id, variant, args.seed)
    run_dir, logger = runlog.start_run(args, default_name, {"variant": variant})
    episodes = EpisodeLog(logger)

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)  # noqa: NPY002 (libraries that still draw from the global RNG)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    # Adam's moments of dead ReLU units decay into the denormal range, where CPU arithmetic is
    # many times slower; flushing them to zero changes only values below 1.2e-38.
    torch.set_flush_denormal(True)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    # env setup: SAME_STEP autoreset gives the true last observation in info["final_obs"]
    video_dir = os.path.join(run_dir, "videos")
    thunks = [make_env(args, i, video_dir) for i in range(args.num_envs)]
    envs = gym.vector.SyncVectorEnv(thunks, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    # CBD: the store categorises each observation once and learns from the executed pairs
    store = None
    pairs = None
    if args.cbd:
        store, pairs = cli.make_store(args, envs)
    action_space = envs.single_action_space
    obs_shape = envs.single_observation_space.shape
    obs_dim = int(np.prod(obs_shape))
    act_dim = int(np.prod(action_space.shape))

    actor = Actor(obs_dim, action_space, args.gaussian_blend).to(device)
    qf1 = SoftQNetwork(obs_dim, act_dim).to(device)
    qf2 = SoftQNetwork(obs_dim, act_dim).to(device)
    qf1_target = SoftQNetwork(obs_dim, act_dim).to(device)
    qf2_target = SoftQNetwork(obs_dim, act_dim).to(device)
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    q_params = list(qf1.parameters()) + list(qf2.parameters())
    target_params = list(qf1_target.parameters()) + list(qf2_target.parameters())
    # Fused Adam: one kernel over all tensors; torch's CPU default loops over them in Python.
    q_optimizer = torch.optim.Adam(q_params, lr=args.q_lr, fused=True)
    actor_optimizer = torch.optim.Adam(list(actor.parameters()), lr=args.policy_lr, fused=True)

    # Automatic entropy tuning, on log b
    if args.autotune:
        target_entropy = -float(act_dim)
        log_alpha = torch.zeros(1, requires_grad=True, device=device)
        alpha = log_alpha.exp().item()
        a_optimizer = torch.optim.Adam([log_alpha], lr=args.q_lr, fused=True)
    else:
        alpha = args.alpha

    duration = args.beta_fraction * args.total_timesteps
    beta_schedule = LinearSchedule(args.beta_start, args.beta_final, duration=duration)
    if not args.cbd:  # --no-cbd is plain SAC whatever the β flags say
        beta_schedule = ConstantSchedule(0.0)
    rb_size = min(args.buffer_size, args.total_timesteps + args.num_envs)
    rb = ReplayBuffer(rb_size, obs_shape, act_dim, seed=args.seed, device=device)
    envs.single_action_space.seed(args.seed)
    envs.action_space.seed(args.seed)
    eval_seed = args.seed + 100_000
    live = dict(actor=actor, qf1=qf1, qf2=qf2, qf1_target=qf1_target, qf2_target=qf2_target, rb=rb)
    live |= dict(q_optimizer=q_optimizer, actor_optimizer=actor_optimizer)
    if args.autotune:
        live |= dict(log_alpha=log_alpha, a_optimizer=a_optimizer)
    if pairs is not None:
        live["pairs"] = pairs
    ckpt = Checkpointer(run_dir, args, "cbd_sac_continuous", logger)

    def run_eval(step: int, beta: float) -> list[float]:
        if not args.eval_episodes:
            return []
        returns = evaluate(actor, store, eval_envs, eval_seed, beta, args.fusion, args.fusion_n0)
        record = {runlog.EVAL_KEY: float(np.mean(returns))}
        record["eval/episodic_return_std"] = float(np.std(returns))
        logger.log(step, record)
        return returns

    # TRY NOT TO MODIFY: start the game
    start_time = time.time()
    obs, _ = envs.reset(seed=args.seed)
    num_iterations = args.total_timesteps // args.num_envs
    progress = Progress.of(args, num_iterations * args.num_envs, episodes)
    n_updates = 0
    global_step = 0
    last_eval = 0
    last_log = -100
    start = 0
    one_thread = OneThread()  # for acting: see OneThread
    if args.resume:  # everything above was built as at the start; now the checkpoint's state
        saved = ckpt.resume(live, envs, store)
        n_updates = saved["updates"]
        last_eval = saved["last_eval"]
        last_log = saved["last_log"]
        alpha = saved["alpha"]
        start = saved["iteration"]
        obs = saved["__reset__"][0] if "__reset__" in saved else saved["obs"]
    for iteration in range(start, num_iterations):
        global_step = iteration * args.num_envs  # env steps taken before this one
        beta = beta_schedule(global_step)
        if store is not None:  # CBD: s_t is categorised once, for its prior and for its credit
            z, categories = store.encode(obs)
            pairs.observe(z, categories)
            k = reported_categories(categories)
        else:
            k = categorize(None, obs)

        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:
            actions = envs.action_space.sample()
        else:
            with torch.no_grad(), one_thread:
                obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device)
                prior = belief_prior(store, k, act_dim, device)
                beta_k = belief_beta(store, k, beta, args.fusion, args.fusion_n0, device)
                actions, _, _ = actor.get_action(obs_t, prior, beta_k)
            actions = actions.cpu().numpy().reshape(args.num_envs, *action_space.shape)
        if store is not None:  # checked before the envs move: a bad action changes nothing
            store.check_actions(actions, args.num_envs)

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        global_step += args.num_envs
        progress.at(global_step)
        episodes.record(global_step, infos)
        if store is not None:  # CBD: credit (s_t, a_t) to the category s_t was given
            pairs.act(actions, None, rewards, terminations, truncations)

        # TRY NOT TO MODIFY: save data to reply buffer; handle `final_obs`
        real_next_obs = np.array(next_obs, dtype=np.float32)
        if "_final_obs" in infos:  # truncations are bootstrapped from the true last observation
            for idx in np.flatnonzero(infos["_final_obs"]):
                real_next_obs[idx] = infos["final_obs"][idx]
        rb.add(np.asarray(obs, np.float32), real_next_obs, actions, rewards, terminations)

        # TRY NOT TO MODIFY: CRUCIAL step easy to overlook
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step > args.learning_starts:
            data = rb.sample(args.batch_size)
            # Categories under the current centroids (refits move them), of the rows in use only:
            # the cost grows with the rows, and s is needed only when the actor trains.
            actor_updated = iteration % args.policy_frequency == 0
            current = args.prior_state == "current"
            k_obs = categorize(store, data.obs_np) if actor_updated or current else None
            k_target = k_obs if current else categorize(store, data.next_obs_np)
            target_prior = belief_prior(store, k_target, act_dim, device)
            target_beta = belief_beta(store, k_target, beta, args.fusion, args.fusion_n0, device)
            with torch.no_grad():
                next_actions, next_log_pi, _ = actor.get_action(
                    data.next_obs, target_prior, target_beta
                )
                qf1_next = qf1_target(data.next_obs, next_actions)
                qf2_next = qf2_target(data.next_obs, next_actions)
                min_qf_next = torch.min(qf1_next, qf2_next) - alpha * next_log_pi
                next_q_value = data.rewards + (1 - data.terminations) * args.gamma * (
                    min_qf_next.view(-1)
                )

            qf1_a_values = qf1(data.obs, data.actions).view(-1)
            qf2_a_values = qf2(data.obs, data.actions).view(-1)
            qf1_loss = F.mse_loss(qf1_a_values, next_q_value)
            qf2_loss = F.mse_loss(qf2_a_values, next_q_value)
            qf_loss = qf1_loss + qf2_loss

            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()

            if actor_updated:  # TD3-style delayed update
                prior = belief_prior(store, k_obs, act_dim, device)
                obs_beta = belief_beta(store, k_obs, beta, args.fusion, args.fusion_n0, device)
                for _ in range(args.policy_frequency):  # compensate for the delay
                    pi, log_pi, _ = actor.get_action(data.obs, prior, obs_beta)
                    qf1_pi = qf1(data.obs, pi)
                    qf2_pi = qf2(data.obs, pi)
                    min_qf_pi = torch.min(qf1_pi, qf2_pi)
                    actor_loss = ((alpha * log_pi) - min_qf_pi).mean()

                    actor_optimizer.zero_grad()
                    actor_loss.backward()
                    actor_optimizer.step()

                    if args.autotune:
                        with torch.no_grad():
                            _, log_pi, _ = actor.get_action(data.obs, prior, obs_beta)
                        alpha_loss = (-log_alpha.exp() * (log_pi + target_entropy)).mean()

                        a_optimizer.zero_grad()
                        alpha_loss.backward()
                        a_optimizer.step()
                        alpha = log_alpha.exp().item()

            if iteration % args.target_network_frequency == 0:
                with torch.no_grad():  # θ⁻ ← θ⁻ + τ(θ − θ⁻), every tensor in one call
                    torch._foreach_lerp_(target_params, q_params, args.tau)
            n_updates += 1

            if actor_updated and n_updates - last_log >= 100:
                last_log = n_updates
                sps = int(global_step / (time.time() - start_time))
                scalars: dict[str, float] = {
                    "losses/qf1_values": qf1_a_values.mean().item(),
                    "losses/qf2_values": qf2_a_values.mean().item(),
                    "losses/qf1_loss": qf1_loss.item(),
                    "losses/qf2_loss": qf2_loss.item(),
                    "losses/qf_loss": qf_loss.item() / 2.0,
                    "losses/actor_loss": actor_loss.item(),
                    "losses/alpha": alpha,
                    "charts/SPS": sps,
                    "cbd/beta": beta,
                }
                if args.autotune:
                    scalars["losses/alpha_loss"] = alpha_loss.item()
                if store is not None:
                    scalars["cbd/prior_entropy"] = float(store.prior_entropy(k_obs).mean())
                    scalars["cbd/categories_used"] = store.categories_used
                logger.log(global_step, scalars)
                progress.at(global_step, SPS=sps, beta=f"{beta:.3f}")

        # Evaluations every --eval-every steps; the final one is run after the loop.
        if args.eval_every and global_step - last_eval >= args.eval_every:
            last_eval = global_step
            if iteration < num_iterations - 1:
                run_eval(global_step, beta)
        if ckpt.due(global_step):
            state = dict(iteration=iteration + 1, updates=n_updates, alpha=alpha, obs=obs)
            state |= dict(last_eval=last_eval, last_log=last_log)
            ckpt.save(global_step, live | state, envs, store)

    progress.close()
    if pairs is not None:
        # credit the last pairs before evaluating and saving the beliefs (also those still
        # waiting for a return: the run ends)
        pairs.flush(cut=True)
    final_sps = global_step / (time.time() - start_time)
    logger.log(global_step, {runlog.SPS_KEY: int(final_sps)})
    eval_returns = run_eval(global_step, beta)

    if args.save_model:
        nets = dict(actor=actor, qf1=qf1, qf2=qf2, qf1_target=qf1_target, qf2_target=qf2_target)
        model = {name: net.state_dict() for name, net in nets.items()}
        if args.autotune:
            model["log_alpha"] = {"log_alpha": log_alpha.detach().cpu()}
        model["meta"] = {"env_id": args.env_id, "env_kwargs": env_kwargs, "beta": float(beta)}
        if args.gaussian_blend != "moment":  # how evaluation fuses, where not the default
            model["meta"]["gaussian_blend"] = args.gaussian_blend
        if args.fusion != "fixed":
            model["meta"] |= {"fusion": args.fusion, "fusion_n0": args.fusion_n0}
        models.save_model(run_dir, model, store)

    envs.close()
    eval_envs.close()
    logger.close()
    final_eval = float(np.mean(eval_returns)) if eval_returns else float("nan")
    runlog.finish_run(run_dir, global_step, final_eval, final_sps, args.track)
    return {
        "run_dir": run_dir,
        "global_step": global_step,
        runlog.EVAL_KEY: final_eval,
        runlog.SPS_KEY: final_sps,
        "eval_returns": list(eval_returns),
        "gradient_steps": n_updates,
        "beta": float(beta),
        "agent": actor,
        "store": store,
    }


def run_cli() -> None:
    """The command line (``cbd-sac``, ``python -m cleanrl_cbd.cbd_sac_continuous``)."""
    cli.run(main, Args, "cbd_sac_continuous", validate)


if __name__ == "__main__":
    run_cli()
