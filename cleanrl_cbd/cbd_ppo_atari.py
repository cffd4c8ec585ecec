"""CBDPPO (Cognitive Belief-Driven PPO, paper Section 5.3 / Algorithm 4) and plain PPO on Atari.

One file, CleanRL style. The agent acts with eq. 20, b(a|s) = (1 - β_t) π_θ(a|s) + β_t P_k(a|s):
P_k is the action-frequency belief of the category of s (a :class:`cbd_wrappers.BeliefStore`
over pooled, randomly projected frames), β_t rises linearly. Eq. 20 is
:func:`cbd_wrappers.preference.mixture_log_probs`: log π bit for bit at β = 0, so
``--beta-final 0`` (or ``--no-cbd``) is exactly PPO.

**The ratio is b_θ / b_old, not the paper's b_θ / π_θold (eq. 21).** The rollout was drawn from
b_old, so E_{a~b_old}[b_θ/b_old · A] is the importance-sampled objective of b_θ and the clip
keeps b_θ near the distribution that produced the data; over π_θold the ratio is b_old/π_old ≠ 1
at θ = θold. The β and P_k rows of collection time are stored per step: b_θold = b_old exactly.

Also: the logged return is the raw game score, rewards are sign-clipped for learning only; a lost
life ends the episode for bootstrapping only (no FIRE-on-reset wrapper); truncations are
bootstrapped with γ·V(final_obs) (CleanRL's PPO treats them as terminations); the entropy bonus
is that of π_θ (see :mod:`cbd_wrappers.preference`). **Evaluation is ε-greedy on the argmax of
b**, ε = ``--eval-epsilon`` = 0.05 (the DQN / Machado et al. Atari protocol), from a generator
of its own seeded from ``--seed``: a greedy agent that never presses FIRE would play Breakout
until the 27k-step cap.

Run:
    python cleanrl_cbd/cbd_ppo_atari.py --env-id ALE/Breakout-v5             # CBDPPO
    python cleanrl_cbd/cbd_ppo_atari.py --env-id ALE/Breakout-v5 --no-cbd    # PPO
"""

from __future__ import annotations

import random
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.optim as optim
from gymnasium.vector import VectorEnv
from torch import Tensor

from cbd_wrappers import BeliefStore, ConstantSchedule, LinearSchedule, reported_categories
from cbd_wrappers.preference import (
    EVIDENCE_N0,
    categorical_entropy,
    fuse_beta,
    mixture_log_probs,
    sample_categorical,
)
from cleanrl_cbd.utils import cli, models, runlog
from cleanrl_cbd.utils.checkpoint import Checkpointer
from cleanrl_cbd.utils.checks import check_ppo_flags as check_args  # noqa: F401 (tests use it)
from cleanrl_cbd.utils.checks import validate_ppo as validate
from cleanrl_cbd.utils.cli import AblationArgs, BeliefArgs, RunArgs
from cleanrl_cbd.utils.episodes import EpisodeLog, first_episode_returns
from cleanrl_cbd.utils.perf import SectionTimer
from cleanrl_cbd.utils.progress import Progress


@dataclass
class Args(BeliefArgs, AblationArgs, RunArgs):
    """Train CBDPPO (PPO acting on a mix of its policy and per-category beliefs over actions)
    on an Atari game, or, with --no-cbd, plain PPO on the same code. A run writes config.json,
    metrics.jsonl and TensorBoard logs into --output-dir/<run name>."""

    # Algorithm specific arguments
    env_id: str = "ALE/Breakout-v5"
    """the id of the environment (any ALE/<Game>-v5)"""
    total_timesteps: int = 10_000_000
    """total agent steps (all envs; each is 4 frames)"""
    learning_rate: float = 2.5e-4
    """the learning rate of the optimizer"""
    num_envs: int = 8
    """the number of parallel game environments"""
    async_envs: bool = False
    """if toggled, use AsyncVectorEnv (subprocesses) instead of SyncVectorEnv"""
    num_steps: int = 128
    """the number of steps to run in each environment per policy rollout"""
    anneal_lr: bool = True
    """toggle learning rate annealing for policy and value networks"""
    gamma: float = 0.99
    """the discount factor gamma"""
    gae_lambda: float = 0.95
    """the lambda for the general advantage estimation"""
    num_minibatches: int = 4
    """the number of mini-batches"""
    update_epochs: int = 4
    """the K epochs to update the policy"""
    norm_adv: bool = True
    """toggles advantages normalization"""
    clip_coef: float = 0.1
    """the surrogate clipping coefficient"""
    clip_vloss: bool = True
    """toggles whether or not to use a clipped loss for the value function"""
    ent_coef: float = 0.01
    """coefficient of the entropy (of π_θ)"""
    vf_coef: float = 0.5
    """coefficient of the value function"""
    max_grad_norm: float = 0.5
    """the maximum norm for the global gradient clipping"""
    target_kl: float | None = None
    """the target KL divergence threshold (None: no early stop)"""
    clip_rewards: bool = True
    """clip rewards to their sign for learning (the logged return stays the raw game score)"""
    life_loss_terminal: bool = True
    """treat a lost life as an episode end for bootstrapping only (EpisodicLife semantics)"""
    max_episode_steps: int | None = None
    """truncate training episodes after this many agent steps (None: ALE's 108k-frame cap)"""

    # CBD (eq. 20): b = (1 - β) π + β P_k
    cbd: bool = True
    """use the category beliefs (--no-cbd is PPO: no store, β = 0)"""
    n_categories: int = 16
    """number of conceptual categories (k-means clusters over pixel features)"""
    cbd_warmup: int = 4_096
    """observations seen before the first k-means fit (before it every state is category 0)"""
    cbd_refit_every: int = 50_000
    """observations between identity-preserving k-means refits"""
    cbd_alpha0: float = 1.0
    """Dirichlet smoothing of the action frequencies (P_k is never 0)"""
    cbd_decay: float = 1.0
    """forgetting factor of the action frequencies per observed pair (1 = plain counts)"""
    cbd_flush_every: int = 1
    """executed pairs are credited to the store in batches of this many (1: every step)"""
    beta_start: float = 0.0
    """β at step 0"""
    beta_final: float = 0.2
    """β at the end of the ramp (0 = exactly PPO)"""
    beta_fraction: float = 1.0
    """fraction of the run over which β rises linearly from --beta-start to --beta-final"""

    # Evaluation
    eval_episodes: int = 8
    """episodes of each evaluation, one per eval env (0: no evaluation)"""
    eval_epsilon: float = 0.05
    """ε of the ε-greedy evaluation on the argmax of b (DQN / Machado et al.; own RNG from seed)"""
    eval_every: int = 0
    """agent steps between evaluations during training (0: only at the end)"""
    eval_max_steps: int = 27_000
    """agent steps after which an eval episode is truncated (27k = ALE's 108k-frame cap)"""

    # filled in at runtime
    batch_size: int = 0
    """the batch size (computed in runtime)"""
    minibatch_size: int = 0
    """the mini-batch size (computed in runtime)"""
    num_iterations: int = 0
    """the number of iterations (computed in runtime)"""


def make_env(
    env_id: str,
    video_dir: str | None = None,
    max_episode_steps: int | None = None,
    frame_stack: int = 4,
    env_kwargs: Mapping[str, Any] | None = None,
) -> gym.Env:
    """An ALE v5 game with Gymnasium's own ``AtariPreprocessing``: uint8 (4, 84, 84) frames.

    ``AtariPreprocessing`` skips 4 frames (max-pooling the last two), starts with up to 30
    no-ops and resizes to 84×84 grayscale; the game is made with ``frameskip=1`` because v5 ids
    skip 4 frames themselves. Sticky actions stay at the v5 default (0.25). A lost life does
    not end the episode (the loop decides what it means). ``video_dir`` records videos;
    ``max_episode_steps`` adds a ``TimeLimit`` in agent steps; ``env_kwargs`` go to ``gym.make``.

    Example:
        >>> make_env("ALE/Pong-v5").observation_space.shape
        (4, 84, 84)
    """
    cli.import_ale()
    render_mode = "rgb_array" if video_dir else None
    env = gym.make(env_id, frameskip=1, render_mode=render_mode, **dict(env_kwargs or {}))
    if video_dir:
        env = gym.wrappers.RecordVideo(env, video_dir)
    env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4)
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)
    return gym.wrappers.FrameStackObservation(env, frame_stack)


def make_vector_env(
    args: Args, n: int, video_dir: str | None = None, max_steps: int | None = None
) -> VectorEnv:
    """``n`` games of ``args.env_id`` with ``--env-kwargs`` (the first recorded into
    ``video_dir``), Sync or Async (``--async-envs``), with SAME_STEP autoreset (a truncation
    bootstrap needs ``final_obs``) and statistics on the raw score."""
    kwargs = cli.parse_env_kwargs(args.env_kwargs)
    videos = [video_dir] + [None] * (n - 1)
    fns = [lambda v=v: make_env(args.env_id, v, max_steps, env_kwargs=kwargs) for v in videos]
    mode = gym.vector.AutoresetMode.SAME_STEP
    vector_cls = gym.vector.AsyncVectorEnv if args.async_envs else gym.vector.SyncVectorEnv
    return gym.wrappers.vector.RecordEpisodeStatistics(vector_cls(fns, autoreset_mode=mode))


def layer_init(layer: nn.Module, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Module:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """The Nature-CNN actor-critic: a shared torso, a policy head and a value head."""

    def __init__(self, n_actions: int) -> None:
        super().__init__()
        self.network = nn.Sequential(
            layer_init(nn.Conv2d(4, 32, 8, stride=4)),
            nn.ReLU(),
            layer_init(nn.Conv2d(32, 64, 4, stride=2)),
            nn.ReLU(),
            layer_init(nn.Conv2d(64, 64, 3, stride=1)),
            nn.ReLU(),
            nn.Flatten(),
            layer_init(nn.Linear(64 * 7 * 7, 512)),
            nn.ReLU(),
        )
        self.actor = layer_init(nn.Linear(512, n_actions), std=0.01)
        self.critic = layer_init(nn.Linear(512, 1), std=1)

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(self.network(x.float() / 255.0)).squeeze(-1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 (B, 4, 84, 84) frames -> log π (B, A) and values (B,)."""
        hidden = self.network(x.float() / 255.0)
        return torch.log_softmax(self.actor(hidden), dim=-1), self.critic(hidden).squeeze(-1)


def clipped_surrogate(logratio: Tensor, advantages: Tensor, clip: float) -> tuple[Tensor, Tensor]:
    """PPO-clip loss (to minimise) on ratio = b_θ(a|s) / b_old(a|s); returns (loss, ratio)."""
    ratio = logratio.exp()
    loss = torch.max(-advantages * ratio, -advantages * torch.clamp(ratio, 1 - clip, 1 + clip))
    return loss.mean(), ratio


def compute_gae(
    rewards: Tensor, values: Tensor, ends: Tensor, next_value: Tensor, gamma: float, lam: float
) -> tuple[Tensor, Tensor]:
    """GAE over a (T, N) rollout -> (advantages, returns). ``ends[t]`` = 1: transition t ended the
    learning episode, nothing is bootstrapped across it; ``next_value`` is V after the last step.
    """
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(rewards.shape[0])):
        following = next_value if t == rewards.shape[0] - 1 else values[t + 1]
        keep = 1.0 - ends[t]
        delta = rewards[t] + gamma * following * keep - values[t]
        last = delta + gamma * lam * keep * last
        advantages[t] = last
    return advantages, advantages + values


def truncation_bootstrap(
    terminal: np.ndarray, truncated: np.ndarray, final_obs: Any, value_fn: Any
) -> np.ndarray:
    """V(final_obs) (N,) float32 of each env truncated this step and not ``terminal`` (a
    termination or a counted lost life), else 0: one batched ``value_fn`` call."""
    bootstrap = np.zeros(len(truncated), dtype=np.float32)
    idx = np.flatnonzero(truncated & ~terminal)
    if len(idx):
        bootstrap[idx] = value_fn(np.stack([final_obs[i] for i in idx]))
    return bootstrap


def belief_beta(
    store: BeliefStore | None, k: np.ndarray, beta: float, fusion: str, n0: float, device: Any
) -> float | Tensor:
    """eq. 7's β for rows of categories ``k``: β_t (``--fusion fixed``, or no store), or each
    row's β_k = β_t·n_k/(n_k + n₀) (``--fusion evidence``, a (B,) tensor)."""
    if store is None or fusion == "fixed":
        return beta
    return fuse_beta(beta, store.evidence_torch(k, device), "evidence", n0)


@torch.no_grad()
def evaluate(
    agent: Agent,
    store: BeliefStore | None,
    beta: float,
    envs: VectorEnv,
    seed: int,
    epsilon: float,
    fusion: str = "fixed",
    n0: float = EVIDENCE_N0,
) -> list[float]:
    """One episode per eval env, ε-greedy on the argmax of b at β; returns the raw scores. The
    random actions come from a generator of their own seeded with ``seed``: an evaluation never
    moves the training RNG, and two evaluations of one agent are identical."""
    device = next(agent.parameters()).device
    rng = np.random.default_rng(seed)
    n = envs.num_envs
    n_actions = int(envs.single_action_space.n)
    log_uniform = torch.full((n, n_actions), -np.log(n_actions), device=device)

    def policy(obs: np.ndarray) -> np.ndarray:
        log_pi, _ = agent(torch.as_tensor(obs, device=device))
        log_prior = log_uniform
        beta_k: float | Tensor = beta
        if store is not None:
            k = store.categorize(obs)
            log_prior = store.prior_torch(k, device).log()
            beta_k = belief_beta(store, k, beta, fusion, n0, device)
        greedy = mixture_log_probs(log_pi, log_prior, beta_k).argmax(dim=1).cpu().numpy()
        explore = rng.random(n) < epsilon  # both draws every step: a fixed stream per seed
        return np.where(explore, rng.integers(n_actions, size=n), greedy)

    return first_episode_returns(envs, policy, seed)


def eval_only(args: Args) -> runlog.RunResult:
    """Evaluate --load-model's agent with the beliefs and the final β saved beside it."""
    model, meta = models.read_for_eval(args, ["agent"], "cbd_ppo_atari")
    envs = make_vector_env(args, args.eval_episodes, None, args.eval_max_steps)
    agent = Agent(int(envs.single_action_space.n))
    agent.load_state_dict(model["agent"])
    store = models.beliefs_beside(str(args.load_model), envs)
    beta = float(meta.get("beta", 0.0))
    fusion = str(meta.get("fusion", "fixed"))
    n0 = float(meta.get("fusion_n0", EVIDENCE_N0))
    scores = evaluate(agent, store, beta, envs, args.seed + 10_000, args.eval_epsilon, fusion, n0)
    envs.close()
    name = runlog.default_run_name(args.env_id, "eval", args.seed)
    return models.write_eval_only(args, name, scores)


def main(args: Args) -> runlog.RunResult:
    """Train (or, with ``eval_only``, evaluate) and return the run's result."""
    validate(args)
    if args.eval_only:
        return eval_only(args)
    variant = "cbdppo" if args.cbd else "ppo"
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    name = runlog.default_run_name(args.env_id, variant, args.seed)
    extra = {"variant": variant, "device": str(device), "ale_py": cli.import_ale().__version__}
    run_dir, logger = runlog.start_run(args, name, extra)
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
    shuffle_rng = np.random.default_rng(args.seed)

    # env setup
    video_dir = f"{run_dir}/videos" if args.capture_video else None
    envs = make_vector_env(args, args.num_envs, video_dir, args.max_episode_steps)
    eval_envs = None
    if args.eval_episodes > 0:
        eval_envs = make_vector_env(args, args.eval_episodes, None, args.eval_max_steps)
    obs_space = envs.single_observation_space
    n_actions = int(envs.single_action_space.n)  # every ALE game has a Discrete action space

    agent = Agent(n_actions).to(device)
    optimizer = optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5, fused=True)

    # CBD: the store categorises each observation once and learns from the executed pairs; it
    # lives in the main process, one batched call per step for all envs.
    store = None
    pairs = None
    beta_schedule: ConstantSchedule | LinearSchedule = ConstantSchedule(0.0)
    if args.cbd:
        store, pairs = cli.make_store(args, envs)
        duration = max(1.0, args.beta_fraction * args.total_timesteps)
        beta_schedule = LinearSchedule(args.beta_start, args.beta_final, duration=duration)
    # --no-cbd blends a uniform prior at β = 0: the same code path, exactly log π.
    log_uniform = torch.full((args.num_envs, n_actions), -np.log(n_actions), device=device)

    # ALGO Logic: Storage setup (frames stay uint8: 4x less memory than float32). The log-prior
    # rows and β of each step are kept so that b_θ is rebuilt with the P_k of collection time.
    shape = (args.num_steps, args.num_envs)
    obs = torch.zeros(shape + obs_space.shape, dtype=torch.uint8, device=device)
    actions = torch.zeros(shape, dtype=torch.long, device=device)
    logprobs = torch.zeros(shape, device=device)
    rewards = torch.zeros(shape, device=device)
    ends = torch.zeros(shape, device=device)
    values = torch.zeros(shape, device=device)
    log_priors = torch.zeros(shape + (n_actions,), device=device)
    betas = torch.zeros(shape, device=device)

    # TRY NOT TO MODIFY: start the game
    global_step = 0
    n_updates = 0
    timer = SectionTimer()
    eval_history: list[tuple[int, float]] = []
    next_eval = args.eval_every if args.eval_every > 0 else None
    next_obs_np, info = envs.reset(seed=args.seed)
    live = dict(agent=agent, optimizer=optimizer, shuffle_rng=shuffle_rng)
    if pairs is not None:
        live["pairs"] = pairs
    first = 1
    ckpt = Checkpointer(run_dir, args, "cbd_ppo_atari", logger)
    if args.resume:  # ALE's state is not captured: its episodes restart from a derived seed
        saved = ckpt.resume(live, envs, store)
        first = saved["iteration"]
        global_step = saved["step"]
        next_eval = saved["next_eval"]
        n_updates = saved["updates"]
        if "__reset__" in saved:
            next_obs_np, info = saved["__reset__"]
        else:
            next_obs_np = saved["next_obs"]
            info = {"lives": saved["prev_lives"]}
        eval_history = [(int(step), float(mean)) for step, mean in saved["evals"]]
    eval_scores: list[float] = []
    next_obs = torch.as_tensor(next_obs_np, device=device)
    prev_lives = np.asarray(info.get("lives", np.zeros(args.num_envs)), dtype=np.int64)

    @torch.no_grad()
    def value_of(frames: np.ndarray) -> np.ndarray:
        return agent.get_value(torch.as_tensor(frames, device=device)).cpu().numpy()

    def run_eval(step: int) -> list[float]:
        if eval_envs is None:
            return []
        timer.start()
        beta = beta_schedule(step)
        seed = args.seed + 10_000
        fusion = (args.fusion, args.fusion_n0)
        scores = evaluate(agent, store, beta, eval_envs, seed, args.eval_epsilon, *fusion)
        mean = float(np.mean(scores))
        eval_history.append((step, mean))
        record = {runlog.EVAL_KEY: mean, "eval/episodic_return_std": float(np.std(scores))}
        logger.log(step, record)
        timer.lap("eval")
        return scores

    progress = Progress.of(args, args.num_iterations * args.batch_size, episodes)
    start_time = time.perf_counter()
    for iteration in range(first, args.num_iterations + 1):
        # Annealing the rate if instructed to do so.
        if args.anneal_lr:
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            optimizer.param_groups[0]["lr"] = frac * args.learning_rate

        for step in range(args.num_steps):
            beta = beta_schedule(global_step)
            global_step += args.num_envs
            obs[step] = next_obs
            timer.start()
            log_prior = log_uniform
            beta_k: float | Tensor = beta
            if store is not None:  # CBD: s_t is categorised once, for its prior and for its credit
                z, categories = store.encode(next_obs_np)
                pairs.observe(z, categories)
                k = reported_categories(categories)
                log_prior = store.prior_torch(k, device).log()
                beta_k = belief_beta(store, k, beta, args.fusion, args.fusion_n0, device)
            timer.lap("categorize")

            # ALGO LOGIC: act with b_old = (1 - β) π_old + β P_k and keep log b_old(a)
            with torch.no_grad():
                log_pi, value = agent(next_obs)
                log_b = mixture_log_probs(log_pi, log_prior, beta_k)
                # One sampling path for CBD and PPO alike, so β = 0 draws the same numbers.
                action = sample_categorical(log_b.exp(), torch.rand(args.num_envs, device=device))
                logprobs[step] = log_b.gather(1, action[:, None]).squeeze(1)
            values[step] = value
            actions[step] = action
            log_priors[step] = log_prior
            betas[step] = beta_k  # the ratio's b_θ uses the β (β_k) of collection time
            action_np = action.cpu().numpy()
            if store is not None:  # checked before the envs move: a bad action changes nothing
                store.check_actions(action_np, args.num_envs)
            timer.lap("act")

            # TRY NOT TO MODIFY: execute the game and log data.
            next_obs_np, reward, terminations, truncations, info = envs.step(action_np)
            timer.lap("env")
            if store is not None:  # CBD: credit (s_t, a_t) to the category s_t was given
                pairs.act(action_np, None, reward, terminations, truncations)
            timer.lap("observe")

            # A lost life is terminal for learning only (EpisodicLife); truncations bootstrap.
            lives = np.asarray(info.get("lives", prev_lives), dtype=np.int64)
            life_lost = (lives < prev_lives) & ~(terminations | truncations)
            terminal = terminations | (life_lost & args.life_loss_terminal)
            prev_lives = lives
            bootstrap = truncation_bootstrap(terminal, truncations, info.get("final_obs"), value_of)
            learn_reward = np.sign(reward) if args.clip_rewards else reward
            rewards[step] = torch.as_tensor(learn_reward + args.gamma * bootstrap, device=device)
            ends[step] = torch.as_tensor(terminal | truncations, device=device)
            next_obs = torch.as_tensor(next_obs_np, device=device)
            timer.lap("bootstrap")
            episodes.record(global_step, info)

            if next_eval is not None and global_step >= next_eval:
                run_eval(global_step)
                next_eval += args.eval_every

        timer.start()
        with torch.no_grad():
            next_value = agent.get_value(next_obs)
            advantages, returns = compute_gae(
                rewards, values, ends, next_value, args.gamma, args.gae_lambda
            )

        # flatten the batch
        b_obs = obs.reshape((-1,) + obs_space.shape)
        b_log_priors = log_priors.reshape(-1, n_actions)
        b_logprobs = logprobs.reshape(-1)
        b_actions = actions.reshape(-1)
        b_advantages = advantages.reshape(-1)
        b_returns = returns.reshape(-1)
        b_values = values.reshape(-1)
        b_betas = betas.reshape(-1)

        # Optimizing the policy and value network
        b_inds = np.arange(args.batch_size)
        clipfracs = []
        for _epoch in range(args.update_epochs):
            shuffle_rng.shuffle(b_inds)
            for start in range(0, args.batch_size, args.minibatch_size):
                mb = torch.as_tensor(b_inds[start : start + args.minibatch_size], device=device)
                new_log_pi, new_value = agent(b_obs[mb])
                # b_θ with the β and P_k rows of collection time: ratio = b_θ / b_old.
                new_log_b = mixture_log_probs(new_log_pi, b_log_priors[mb], b_betas[mb])
                new_logprob = new_log_b.gather(1, b_actions[mb][:, None]).squeeze(1)
                logratio = new_logprob - b_logprobs[mb]

                mb_adv = b_advantages[mb]
                if args.norm_adv:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss, ratio = clipped_surrogate(logratio, mb_adv, args.clip_coef)
                with torch.no_grad():
                    # http://joschu.net/blog/kl-approx.html
                    old_approx_kl = (-logratio).mean()
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs += [((ratio - 1.0).abs() > args.clip_coef).float().mean().item()]

                # Value loss
                v_loss = 0.5 * (new_value - b_returns[mb]) ** 2
                if args.clip_vloss:
                    delta = (new_value - b_values[mb]).clamp(-args.clip_coef, args.clip_coef)
                    v_loss = torch.max(v_loss, 0.5 * (b_values[mb] + delta - b_returns[mb]) ** 2)
                v_loss = v_loss.mean()

                # Entropy of π_θ, not of b: P_k is a constant of the loss (preference.py).
                entropy_loss = categorical_entropy(new_log_pi).mean()
                loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef

                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
                n_updates += 1

            if args.target_kl is not None and approx_kl > args.target_kl:
                break

        y_pred = b_values.cpu().numpy()
        y_true = b_returns.cpu().numpy()
        var_y = np.var(y_true)
        explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y
        timer.lap("update")

        # SPS leaves out evaluation time, so --eval-every does not change the training speed.
        train_seconds = time.perf_counter() - start_time - timer.seconds.get("eval", 0.0)
        sps = global_step / max(train_seconds, 1e-9)
        names = ("value_loss", "policy_loss", "entropy", "old_approx_kl", "approx_kl")
        losses = (v_loss, pg_loss, entropy_loss, old_approx_kl, approx_kl)
        last_losses = {f"losses/{k}": x.item() for k, x in zip(names, losses, strict=True)}
        last_losses["losses/clipfrac"] = float(np.mean(clipfracs))
        last_losses["losses/explained_variance"] = float(explained_var)
        cbd_metrics: dict[str, float] = {"cbd/beta": float(betas[-1, 0])}
        if store is not None:
            entropy = categorical_entropy(log_priors.reshape(-1, n_actions).double()).mean()
            cbd_metrics["cbd/prior_entropy"] = float(entropy)
            cbd_metrics["cbd/categories_used"] = store.categories_used
            cbd_metrics["cbd/fitted"] = float(store.fitted)
        lr = optimizer.param_groups[0]["lr"]
        record = {"charts/learning_rate": lr, **last_losses, **cbd_metrics, runlog.SPS_KEY: sps}
        logger.log(global_step, record)
        progress.at(global_step, sps=int(sps))
        if ckpt.due(global_step):
            state = dict(iteration=iteration + 1, step=global_step, next_eval=next_eval)
            state |= dict(next_obs=next_obs_np, prev_lives=prev_lives, evals=eval_history)
            state["updates"] = n_updates
            ckpt.save(global_step, live | state, envs, store)

    progress.close()
    eval_scores = run_eval(global_step)
    logger.log(global_step, timer.record())

    if args.save_model:
        meta = {"env_id": args.env_id, "env_kwargs": cli.parse_env_kwargs(args.env_kwargs)}
        meta["beta"] = float(beta_schedule(global_step))  # the final evaluation's β
        if args.fusion != "fixed":
            meta |= {"fusion": args.fusion, "fusion_n0": args.fusion_n0}
        if pairs is not None:
            pairs.flush(cut=True)  # the run ends: pairs still waiting for a return count too
        model = {"agent": agent.state_dict(), "optimizer": optimizer.state_dict(), "meta": meta}
        models.save_model(run_dir, model, store)

    envs.close()
    if eval_envs is not None:
        eval_envs.close()
    logger.close()
    last_eval = eval_history[-1][1] if eval_history else float("nan")
    runlog.finish_run(run_dir, global_step, last_eval, sps, args.track)
    return {
        "run_dir": run_dir,
        "global_step": global_step,
        runlog.EVAL_KEY: last_eval,
        runlog.SPS_KEY: sps,
        "eval_returns": list(eval_scores),
        "gradient_steps": n_updates,
        "beta": float(beta_schedule(global_step)),
        "agent": agent,
        "store": store,
    }


def run_cli() -> None:
    """The command line (``cbd-ppo-atari``, ``python -m cleanrl_cbd.cbd_ppo_atari``)."""
    cli.run(main, Args, "cbd_ppo_atari", validate)


if __name__ == "__main__":
    run_cli()
