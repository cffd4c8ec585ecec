"""CBDPPO (Cognitive Belief-Driven PPO, paper Section 5.3 / Algorithm 4) and plain PPO on Atari.

One file, CleanRL style. The agent acts with the belief-preference policy of eq. 20,

    b(a|s) = (1 - β_t) π_θ(a|s) + β_t P_k(a|s),

where P_k is the action-frequency belief of the category C_k that contains s (a
:class:`cbd_wrappers.BeliefStore` with the pixel featuriser: pooled frames, a fixed random
projection, then online k-means). β_t rises linearly. ``--beta-final 0`` (or ``--no-cbd``) is
exactly PPO on the same code path: with β = 0 the blended log-probability is bit-for-bit
``log_softmax(logits)``.

**The importance ratio is b_θ / b_old, not the paper's b_θ / π_θold (eq. 21).** The actions in
the rollout were drawn from b_old = (1 - β)π_θold + βP_k, so the surrogate
E_{a~b_old}[b_θ(a|s)/b_old(a|s) · A] is the importance-sampled objective of b_θ, and the clip
keeps b_θ near the distribution that produced the data. With π_θold in the denominator the ratio
is not 1 at θ = θold (it is b_old/π_old), so the clip would act on a biased quantity and reject
or accept updates for reasons that have nothing to do with the step size. The same β and the
same P_k rows as at collection time are used in b_θ: both are stored per step in the rollout.

Other choices, each documented where it is made:

* Preprocessing: ``gym.make(id, frameskip=1)`` + Gymnasium's ``AtariPreprocessing`` (it does the
  4-frame skip with max-pooling, 30 no-op starts, 84×84 grayscale) + ``FrameStackObservation(4)``.
  v5 ids skip 4 frames themselves, so ``frameskip=1`` is passed to skip exactly once. Sticky
  actions stay at the v5 default (repeat_action_probability 0.25).
* Episode statistics come from the vector ``RecordEpisodeStatistics`` on the raw rewards, so the
  logged return is the full game score. Rewards are clipped to their sign for learning only.
* Life loss is treated as the end of an episode for bootstrapping only (no value bootstrap, the
  GAE trace is cut), the role of SB3's ``EpisodicLifeEnv``; the env itself is not reset, so the
  logged episode is the whole game. There is no FIRE-on-reset wrapper: in games that need FIRE to
  start (Breakout), the agent learns to press it.
* Truncation (the 108k-frame ALE cap) is bootstrapped: with SAME_STEP autoreset the true last
  observation is ``info["final_obs"]`` and γ·V(final_obs) is added to that step's reward.
* The entropy bonus is the entropy of π_θ (the network's own policy), as in PPO, so that β = 0 is
  exactly PPO and the bonus does not reward the fixed prior part of b.

Run:
    python cleanrl_cbd/cbd_ppo_atari.py --env-id ALE/Breakout-v5             # CBDPPO
    python cleanrl_cbd/cbd_ppo_atari.py --env-id ALE/Breakout-v5 --no-cbd    # PPO
"""

from __future__ import annotations

import json
import random
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import ale_py
import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.optim as optim
import tyro
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation
from torch.distributions.categorical import Categorical
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from cbd_wrappers import BeliefStore, ConstantSchedule, LinearSchedule, Schedule

gym.register_envs(ale_py)


@dataclass
class Args:
    exp_name: str = "cbd_ppo_atari"
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = True
    """if toggled, cuda will be used when available"""
    threads: int = 0
    """torch intra-op threads (0 keeps torch's default); 1 suits several runs in parallel"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases (optional import)"""
    wandb_project_name: str = "cbd-rl"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to capture videos of the agent (first env) into `<run>/videos`"""
    save_model: bool = False
    """whether to save `model.pt` (state_dicts) and `beliefs.npz` into the run folder"""
    output_dir: str = "runs"
    """the folder that holds the run folders"""
    run_name: str | None = None
    """the run folder's name (default: <env>__<variant>__<seed>__<time>)"""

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
    warmup: int = 4_096
    """observations seen before the first k-means fit (before it every state is category 0)"""
    refit_every: int = 50_000
    """observations between identity-preserving k-means refits"""
    alpha0: float = 1.0
    """Dirichlet smoothing of the action frequencies (P_k is never 0)"""
    decay: float = 1.0
    """forgetting factor of the action frequencies per observed pair (1 = plain counts)"""
    beta_start: float = 0.0
    """β at step 0"""
    beta_final: float = 0.2
    """β at the end of the ramp (0 = exactly PPO)"""
    beta_fraction: float = 1.0
    """fraction of total_timesteps over which β rises linearly from beta_start to beta_final"""

    # Evaluation
    eval_episodes: int = 8
    """episodes of the deterministic evaluation (argmax of b), one per eval env"""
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


def check_args(args: Args) -> None:
    """Fill in the derived sizes; raise ``ValueError`` with a clear message on bad input."""
    if not args.env_id.startswith("ALE/"):
        raise ValueError(f"env_id must be an Atari id such as ALE/Breakout-v5, got {args.env_id!r}")
    for name in ("num_envs", "num_steps", "num_minibatches", "update_epochs", "n_categories"):
        if getattr(args, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(args, name)}")
    args.batch_size = int(args.num_envs * args.num_steps)
    if args.batch_size % args.num_minibatches:
        raise ValueError(
            f"num_envs * num_steps ({args.batch_size}) must be divisible by num_minibatches "
            f"({args.num_minibatches})"
        )
    args.minibatch_size = args.batch_size // args.num_minibatches
    args.num_iterations = args.total_timesteps // args.batch_size
    if args.num_iterations < 1:
        raise ValueError(
            f"total_timesteps ({args.total_timesteps}) must be at least one batch "
            f"(num_envs * num_steps = {args.batch_size})"
        )
    for name in ("beta_start", "beta_final"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {getattr(args, name)}")
    if not 0.0 < args.beta_fraction <= 1.0:
        raise ValueError(f"beta_fraction must be in (0, 1], got {args.beta_fraction}")
    if args.max_episode_steps is not None and args.max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be >= 1, got {args.max_episode_steps}")
    if args.eval_episodes < 0 or args.eval_every < 0 or args.eval_max_steps < 1:
        raise ValueError("eval_episodes and eval_every must be >= 0, eval_max_steps >= 1")
    if not 0.0 <= args.gamma <= 1.0 or not 0.0 <= args.gae_lambda <= 1.0:
        raise ValueError("gamma and gae_lambda must be in [0, 1]")


def make_env(
    env_id: str, idx: int, capture_video: bool, run_dir: str, max_episode_steps: int | None = None
) -> Any:
    def thunk() -> gym.Env:
        render_mode = "rgb_array" if capture_video and idx == 0 else None
        # v5 ids skip 4 frames by default; AtariPreprocessing does the skip (with max-pooling of
        # the last two frames), so the env itself must not skip again.
        env = gym.make(env_id, frameskip=1, render_mode=render_mode)
        if capture_video and idx == 0:
            env = gym.wrappers.RecordVideo(env, f"{run_dir}/videos")
        env = AtariPreprocessing(
            env,
            noop_max=30,
            frame_skip=4,
            screen_size=84,
            terminal_on_life_loss=False,
            grayscale_obs=True,
        )
        if max_episode_steps is not None:
            env = gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)
        return FrameStackObservation(env, 4)

    return thunk


def make_vector_env(
    args: Args,
    n: int,
    run_dir: str,
    capture_video: bool = False,
    max_episode_steps: int | None = None,
) -> gym.vector.VectorEnv:
    fns = [make_env(args.env_id, i, capture_video, run_dir, max_episode_steps) for i in range(n)]
    # SAME_STEP: a done env is reset inside the step and the true last observation is in
    # info["final_obs"], which the truncation bootstrap needs.
    mode = gym.vector.AutoresetMode.SAME_STEP
    if args.async_envs:
        envs: gym.vector.VectorEnv = gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode)
    else:
        envs = gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    # Vector-level statistics on the raw rewards: the logged return is the game score, and every
    # env that finishes on a step gets its own entry (info["_episode"] mask).
    return gym.wrappers.vector.RecordEpisodeStatistics(envs)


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
        """uint8 (B, 4, 84, 84) frames -> policy logits (B, A) and values (B,)."""
        hidden = self.network(x.float() / 255.0)
        return self.actor(hidden), self.critic(hidden).squeeze(-1)


def blend_log_probs(
    logits: torch.Tensor, prior: torch.Tensor, beta: float | torch.Tensor
) -> torch.Tensor:
    """log b for eq. 20, b = (1 - β)·softmax(logits) + β·prior, computed in log space.

    ``beta`` is a number or a (B,) tensor. ``logaddexp(log π + log(1 - β), log β + log P)`` is
    stable for tiny π, and at β = 0 the second term is -inf, so the result is exactly
    ``log_softmax(logits)`` (and its gradient exactly PPO's).
    """
    log_pi = torch.log_softmax(logits, dim=-1)
    beta_t = torch.as_tensor(beta, dtype=log_pi.dtype, device=log_pi.device)
    if beta_t.ndim == 1:
        beta_t = beta_t[:, None]
    return torch.logaddexp(log_pi + torch.log1p(-beta_t), torch.log(beta_t) + torch.log(prior))


def clipped_surrogate(
    new_logprob: torch.Tensor, old_logprob: torch.Tensor, advantages: torch.Tensor, clip: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """PPO-clip loss (to minimise) on ratio = b_θ(a|s) / b_old(a|s); returns (loss, ratio)."""
    ratio = (new_logprob - old_logprob).exp()
    loss = torch.max(-advantages * ratio, -advantages * torch.clamp(ratio, 1 - clip, 1 + clip))
    return loss.mean(), ratio


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    ends: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE over a (T, N) rollout; returns (advantages, returns).

    ``ends[t]`` is 1 when transition t ended the (learning) episode: a termination, a truncation
    or a lost life. Nothing is bootstrapped across it; a truncation's bootstrap γ·V(final_obs)
    is already in ``rewards[t]``. ``next_value`` is V of the observation after the last step.
    """
    num_steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(num_steps)):
        following = next_value if t == num_steps - 1 else values[t + 1]
        keep = 1.0 - ends[t]
        delta = rewards[t] + gamma * following * keep - values[t]
        last = delta + gamma * gae_lambda * keep * last
        advantages[t] = last
    return advantages, advantages + values


def learning_targets(
    reward: np.ndarray,
    terminations: np.ndarray,
    truncations: np.ndarray,
    life_lost: np.ndarray,
    final_obs: Any,
    value_fn: Any,
    gamma: float,
    clip_rewards: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """One vector step -> (learning reward (N,) float32, ended (N,) bool) for GAE.

    The reward is clipped to its sign when asked. A truncated episode (time limit, not a
    termination and not a lost life) gets γ·V(final_obs) added, so the cut is bootstrapped from
    the true last observation (SAME_STEP autoreset puts it in ``info["final_obs"]``); CleanRL's
    PPO treats it as a termination instead. ``ended`` cuts the GAE trace after every
    termination, truncation and (when counted) lost life.
    """
    learn = np.sign(reward) if clip_rewards else np.asarray(reward, dtype=np.float64)
    learn = learn.astype(np.float32)
    bootstrap = truncations & ~terminations & ~life_lost
    if bootstrap.any():
        idx = np.flatnonzero(bootstrap)
        values = value_fn(np.stack([final_obs[i] for i in idx]))
        learn[idx] += np.float32(gamma) * np.asarray(values, dtype=np.float32)
    return learn, terminations | truncations | life_lost


class MetricsLogger:
    """TensorBoard scalars plus one JSON object per line in ``metrics.jsonl``."""

    def __init__(self, run_dir: Path, writer: Any) -> None:
        self.writer = writer
        self.file = open(run_dir / "metrics.jsonl", "a", encoding="utf-8")  # noqa: SIM115

    def log(self, step: int, values: dict[str, float]) -> None:
        for key, value in values.items():
            self.writer.add_scalar(key, value, step)
        self.file.write(json.dumps({"step": int(step), **{k: float(v) for k, v in values.items()}}))
        self.file.write("\n")

    def close(self) -> None:
        self.file.close()
        self.writer.close()


@torch.no_grad()
def evaluate(
    agent: Agent,
    store: BeliefStore | None,
    beta: float,
    envs: gym.vector.VectorEnv,
    device: torch.device,
    seed: int,
) -> list[float]:
    """One greedy episode per eval env (argmax of b at the given β); returns the raw scores."""
    n = envs.num_envs
    n_actions = int(envs.single_action_space.n)
    uniform = torch.full((n, n_actions), 1.0 / n_actions, device=device)
    returns = np.full(n, np.nan)
    obs, _ = envs.reset(seed=seed)
    while np.isnan(returns).any():
        logits, _ = agent(torch.as_tensor(obs, device=device))
        prior = store.prior_torch(store.categorize(obs), device) if store is not None else uniform
        actions = blend_log_probs(logits, prior, beta).argmax(dim=1)
        obs, _, _, _, info = envs.step(actions.cpu().numpy())
        if "_episode" in info:
            for i in np.flatnonzero(info["_episode"]):
                if np.isnan(returns[i]):
                    returns[i] = info["episode"]["r"][i]
    return returns.tolist()


def main(args: Args) -> dict[str, Any]:
    """Train; return the run folder, the final step, SPS, per-section timings and the eval returns.

    Also returns the trained ``agent`` and the ``store`` (None with ``--no-cbd``) for callers that
    want to inspect them.
    """
    check_args(args)
    variant = "cbdppo" if args.cbd else "ppo"
    run_name = args.run_name or (
        f"{args.env_id.replace('/', '_')}__{variant}__{args.seed}__{int(time.time())}"
    )
    run_dir = Path(args.output_dir) / run_name
    run_dir.mkdir(parents=True, exist_ok=True)

    if args.track:
        import wandb

        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=vars(args),
            name=run_name,
            save_code=True,
        )
    writer = SummaryWriter(str(run_dir))
    writer.add_text(
        "hyperparameters",
        "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in vars(args).items()),
    )
    logger = MetricsLogger(run_dir, writer)

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)  # noqa: NPY002  (library code that still draws from it)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    shuffle_rng = np.random.default_rng(args.seed)

    config = {
        **asdict(args),
        "run_name": run_name,
        "variant": variant,
        "device": str(device),
        "versions": {
            "torch": torch.__version__,
            "gymnasium": gym.__version__,
            "ale_py": ale_py.__version__,
            "numpy": np.__version__,
        },
    }
    (run_dir / "config.json").write_text(json.dumps(config, indent=2), encoding="utf-8")

    # env setup
    envs = make_vector_env(
        args,
        args.num_envs,
        str(run_dir),
        capture_video=args.capture_video,
        max_episode_steps=args.max_episode_steps,
    )
    eval_envs = (
        make_vector_env(
            args, args.eval_episodes, str(run_dir), max_episode_steps=args.eval_max_steps
        )
        if args.eval_episodes > 0
        else None
    )
    obs_space, act_space = envs.single_observation_space, envs.single_action_space
    if not isinstance(act_space, gym.spaces.Discrete):
        raise ValueError(f"{args.env_id} has a {act_space} action space; CBDPPO needs Discrete")
    n_actions = int(act_space.n)

    agent = Agent(n_actions).to(device)
    optimizer = optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    # CBD: the store lives in the main process; one batched categorise per step for all envs.
    store: BeliefStore | None = None
    beta_schedule: Schedule = ConstantSchedule(0.0)
    if args.cbd:
        store = BeliefStore(
            obs_space,
            act_space,
            n_categories=args.n_categories,
            warmup=args.warmup,
            refit_every=args.refit_every,
            featurizer="auto",
            alpha0=args.alpha0,
            decay=args.decay,
            seed=args.seed,
        )
        beta_schedule = LinearSchedule(
            args.beta_start,
            args.beta_final,
            duration=max(1.0, args.beta_fraction * args.total_timesteps),
        )
    uniform_prior = torch.full((args.num_envs, n_actions), 1.0 / n_actions, device=device)

    # ALGO Logic: Storage setup (frames stay uint8: 4x less memory than float32)
    shape = (args.num_steps, args.num_envs)
    obs = torch.zeros(shape + obs_space.shape, dtype=torch.uint8, device=device)
    actions = torch.zeros(shape, dtype=torch.long, device=device)
    logprobs = torch.zeros(shape, device=device)
    rewards = torch.zeros(shape, device=device)
    ends = torch.zeros(shape, device=device)
    values = torch.zeros(shape, device=device)
    priors = torch.zeros(shape + (n_actions,), device=device)
    betas = torch.zeros(shape, device=device)

    # TRY NOT TO MODIFY: start the game
    global_step = 0
    timings: dict[str, float] = defaultdict(float)
    eval_seconds = 0.0
    eval_history: list[tuple[int, float]] = []
    next_eval = args.eval_every if args.eval_every > 0 else None
    next_obs_np, info = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(next_obs_np, device=device)
    prev_lives = np.asarray(info.get("lives", np.zeros(args.num_envs)), dtype=np.int64)
    last_losses: dict[str, float] = {}
    recent_returns: list[float] = []

    @torch.no_grad()
    def value_of(frames: np.ndarray) -> np.ndarray:
        return agent.get_value(torch.as_tensor(frames, device=device)).cpu().numpy()

    progress = tqdm(total=args.num_iterations * args.batch_size, disable=not sys.stdout.isatty())
    start_time = time.perf_counter()

    def run_eval(step: int) -> None:
        nonlocal eval_seconds
        if eval_envs is None:
            return
        t0 = time.perf_counter()
        agent.eval()
        scores = evaluate(agent, store, beta_schedule(step), eval_envs, device, args.seed + 10_000)
        agent.train()
        mean = float(np.mean(scores))
        eval_history.append((step, mean))
        logger.log(step, {"eval/episodic_return": mean, "eval/episodic_return_std": np.std(scores)})
        eval_seconds += time.perf_counter() - t0

    for iteration in range(1, args.num_iterations + 1):
        # Annealing the rate if instructed to do so.
        if args.anneal_lr:
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            optimizer.param_groups[0]["lr"] = frac * args.learning_rate

        for step in range(args.num_steps):
            beta = beta_schedule(global_step)
            global_step += args.num_envs
            obs[step] = next_obs
            step_obs_np = next_obs_np
            t0 = time.perf_counter()
            if store is not None:
                k = store.categorize(step_obs_np)
                prior = store.prior_torch(k, device)
            else:
                prior = uniform_prior
            t1 = time.perf_counter()
            timings["categorize"] += t1 - t0

            # ALGO LOGIC: act with b_old = (1 - β) π_old + β P_k and keep log b_old(a)
            with torch.no_grad():
                logits, value = agent(next_obs)
                log_b = blend_log_probs(logits, prior, beta)
                # One sampling path for CBD and PPO alike, so β = 0 draws the same numbers.
                action = Categorical(logits=log_b).sample()
                logprobs[step] = log_b.gather(1, action[:, None]).squeeze(1)
            values[step] = value
            actions[step] = action
            priors[step] = prior
            betas[step] = beta
            action_np = action.cpu().numpy()
            t2 = time.perf_counter()
            timings["act"] += t2 - t1

            # TRY NOT TO MODIFY: execute the game and log data.
            next_obs_np, reward, terminations, truncations, info = envs.step(action_np)
            t3 = time.perf_counter()
            timings["env"] += t3 - t2

            if store is not None:
                # Credit the executed action to the state it was taken in.
                store.observe(step_obs_np, action_np)
            t4 = time.perf_counter()
            timings["observe"] += t4 - t3

            done = np.logical_or(terminations, truncations)
            lives = np.asarray(info.get("lives", prev_lives), dtype=np.int64)
            life_lost = (lives < prev_lives) & ~done
            if not args.life_loss_terminal:
                life_lost[:] = False
            prev_lives = lives
            learn_reward, ended = learning_targets(
                reward,
                terminations,
                truncations,
                life_lost,
                info.get("final_obs"),
                value_of,
                args.gamma,
                args.clip_rewards,
            )
            rewards[step] = torch.as_tensor(learn_reward, device=device)
            ends[step] = torch.as_tensor(ended, dtype=torch.float32, device=device)
            next_obs = torch.as_tensor(next_obs_np, device=device)
            timings["bootstrap"] += time.perf_counter() - t4

            if "_episode" in info:
                for i in np.flatnonzero(info["_episode"]):
                    ret, length = float(info["episode"]["r"][i]), int(info["episode"]["l"][i])
                    recent_returns = (recent_returns + [ret])[-20:]
                    logger.log(
                        global_step,
                        {"charts/episodic_return": ret, "charts/episodic_length": length},
                    )
            progress.update(args.num_envs)

            if next_eval is not None and global_step >= next_eval:
                run_eval(global_step)
                next_eval += args.eval_every

        t0 = time.perf_counter()
        with torch.no_grad():
            next_value = agent.get_value(next_obs)
            advantages, returns = compute_gae(
                rewards, values, ends, next_value, args.gamma, args.gae_lambda
            )

        # flatten the batch
        b_obs = obs.reshape((-1,) + obs_space.shape)
        b_logprobs = logprobs.reshape(-1)
        b_actions = actions.reshape(-1)
        b_advantages = advantages.reshape(-1)
        b_returns = returns.reshape(-1)
        b_values = values.reshape(-1)
        b_priors = priors.reshape(-1, n_actions)
        b_betas = betas.reshape(-1)

        # Optimizing the policy and value network
        b_inds = np.arange(args.batch_size)
        clipfracs = []
        for _epoch in range(args.update_epochs):
            shuffle_rng.shuffle(b_inds)
            for start in range(0, args.batch_size, args.minibatch_size):
                mb = torch.as_tensor(b_inds[start : start + args.minibatch_size], device=device)
                new_logits, new_value = agent(b_obs[mb])
                # b_θ with the β and P_k rows of collection time: ratio = b_θ / b_old.
                new_log_b = blend_log_probs(new_logits, b_priors[mb], b_betas[mb])
                new_logprob = new_log_b.gather(1, b_actions[mb][:, None]).squeeze(1)
                logratio = new_logprob - b_logprobs[mb]

                mb_advantages = b_advantages[mb]
                if args.norm_adv:
                    mb_advantages = (mb_advantages - mb_advantages.mean()) / (
                        mb_advantages.std() + 1e-8
                    )
                pg_loss, ratio = clipped_surrogate(
                    new_logprob, b_logprobs[mb], mb_advantages, args.clip_coef
                )
                with torch.no_grad():
                    # http://joschu.net/blog/kl-approx.html
                    old_approx_kl = (-logratio).mean()
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs += [((ratio - 1.0).abs() > args.clip_coef).float().mean().item()]

                # Value loss
                if args.clip_vloss:
                    v_unclipped = (new_value - b_returns[mb]) ** 2
                    v_clipped = b_values[mb] + torch.clamp(
                        new_value - b_values[mb], -args.clip_coef, args.clip_coef
                    )
                    v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - b_returns[mb]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((new_value - b_returns[mb]) ** 2).mean()

                # Entropy of π_θ, not of b: the bonus acts on the learnt part only.
                entropy_loss = Categorical(logits=new_logits).entropy().mean()
                loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef

                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

            if args.target_kl is not None and approx_kl > args.target_kl:
                break

        y_pred, y_true = b_values.cpu().numpy(), b_returns.cpu().numpy()
        var_y = np.var(y_true)
        explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y
        timings["update"] += time.perf_counter() - t0

        # SPS leaves out evaluation time, so --eval-every does not change the training speed.
        train_seconds = time.perf_counter() - start_time - eval_seconds
        sps = global_step / max(train_seconds, 1e-9)
        last_losses = {
            "losses/value_loss": v_loss.item(),
            "losses/policy_loss": pg_loss.item(),
            "losses/entropy": entropy_loss.item(),
            "losses/old_approx_kl": old_approx_kl.item(),
            "losses/approx_kl": approx_kl.item(),
            "losses/clipfrac": float(np.mean(clipfracs)),
            "losses/explained_variance": float(explained_var),
        }
        cbd_metrics = {"cbd/beta": float(betas[-1, 0])}
        if store is not None:
            p = priors.reshape(-1, n_actions).double()
            cbd_metrics["cbd/prior_entropy"] = float(-(p * p.log()).sum(1).mean())
            cbd_metrics["cbd/categories_used"] = store.categories_used
            cbd_metrics["cbd/fitted"] = float(store.fitted)
        logger.log(
            global_step,
            {
                "charts/learning_rate": optimizer.param_groups[0]["lr"],
                **last_losses,
                **cbd_metrics,
                "charts/SPS": sps,
            },
        )
        if recent_returns:
            progress.set_postfix(sps=int(sps), ret=f"{np.mean(recent_returns):.1f}")

    progress.close()
    train_seconds = time.perf_counter() - start_time - eval_seconds
    run_eval(global_step)
    timings["eval"] = eval_seconds
    logger.log(global_step, {f"perf/{k}_s": v for k, v in timings.items()})

    if args.save_model:
        torch.save(
            {"agent": agent.state_dict(), "optimizer": optimizer.state_dict()},
            run_dir / "model.pt",
        )
        if store is not None:
            store.save(run_dir / "beliefs.npz")

    envs.close()
    if eval_envs is not None:
        eval_envs.close()
    logger.close()
    # The benchmark harness treats a run as finished only once this marker exists.
    (run_dir / "DONE").write_text(json.dumps({"global_step": global_step}) + "\n", "utf-8")
    return {
        "run_dir": str(run_dir),
        "global_step": global_step,
        "sps": global_step / max(train_seconds, 1e-9),
        "timings": dict(timings),
        "eval": eval_history,
        "losses": last_losses,
        "agent": agent,
        "store": store,
    }


if __name__ == "__main__":
    main(tyro.cli(Args))
