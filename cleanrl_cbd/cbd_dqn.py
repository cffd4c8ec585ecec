"""CBDQ: Cognitive Belief-Driven Q-learning (paper §5.1, Alg. 2); with ``--no-cbd`` the same code
is DQN, Double DQN (``--double``) or Dueling DQN (``--dueling``). The TD target (eqs. 12-13) is::

    y = r + γ (1 − terminated) Σ_a b(a|s') Q⁻(s', a),   b = (1 − β_t) q(·|s') + β_t P_k

* q smooths the next-state Q-values (``--smoothing``, Table 2; ``bayesian``: q ∝ P_k·exp(Q/τ));
  with ``--double`` the online net gives q. b is eq. 7 from ``cbd_wrappers.preference``.
* P_k is the belief of the category of s' (``--prior-state next``) or of s (``current``, the
  paper's literal P_k(a|s_t)), looked up at sample time: replay uses the current clusters.
* ``--no-cbd`` builds no store and no wrapper and draws the same random numbers, so β = 0 gives
  DQN's losses bit for bit with every smoothing except ``bayesian``, whose q itself uses P_k.
* ε-greedy explores uniformly; ``--explore belief`` draws the exploratory action from eq. 7 with
  that uniform policy as π, (1 − β)·Uniform + β·P_k(·|s_t) (uniform with ``--no-cbd``).
* Lemma 4.2 (convergence to Q*) needs max_a b(a|s') → 1: temperature → 0 and β → 0. With β* > 0
  the target backs up the mixed policy (1 − β*)·greedy + β*·P_k; its fixed point is that
  policy's Q, below Q* (tests/test_lemma.py).
* Images (uint8 (H, W[, C])) become 84×84 grayscale stacks of ``--frame-stack`` frames for the
  Nature CNN; replay keeps uint8. ``--env-kwargs`` goes to every ``gym.make`` (CarRacing-v3
  needs '{"continuous": false}'). MetaDrive ids run async with ``--vector-env auto``.
* ``--no-cbd --munchausen``: the Munchausen DQN baseline (see :func:`munchausen_target`).
* Defaults: rl-baselines3-zoo's CartPole DQN; β 0 → 0.5 over half the run, chosen on tuning
  seeds 100-104 (benchmarks/results/classic/TUNING.md; other suites: benchmarks/suites.py).

Example:
    python cleanrl_cbd/cbd_dqn.py --no-cbd --double                # Double DQN baseline
    python cleanrl_cbd/cbd_dqn.py --eval-only --load-model runs/<run>/model.pt
"""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from gymnasium import spaces

import cbd_wrappers.envs  # noqa: F401 (registers the cbd/MetaDrive-* ids, no MetaDrive import)
from cbd_wrappers import make_schedule, reported_categories
from cbd_wrappers.envs import one_instance_per_process
from cbd_wrappers.features import is_image_space
from cbd_wrappers.preference import (
    discrete_preference,
    fuse_beta,
    mixture_probs,
    sample_categorical,
)
from cbd_wrappers.smoothing import expected_value
from cleanrl_cbd.flat_params import FlatParameters
from cleanrl_cbd.utils import cli, models, runlog
from cleanrl_cbd.utils.buffers import DiscreteReplayBuffer as ReplayBuffer
from cleanrl_cbd.utils.checkpoint import Checkpointer
from cleanrl_cbd.utils.checks import check_dqn_flags as check_args  # noqa: F401 (tests use it)
from cleanrl_cbd.utils.checks import validate_dqn
from cleanrl_cbd.utils.cli import AblationArgs, BeliefArgs, RunArgs, parse_env_kwargs
from cleanrl_cbd.utils.episodes import EpisodeLog, first_episode_returns
from cleanrl_cbd.utils.perf import OneThread
from cleanrl_cbd.utils.progress import Progress


@dataclass
class Args(BeliefArgs, AblationArgs, RunArgs):
    """Train CBDQ (Cognitive Belief-Driven Q-learning) on a Gymnasium env with discrete actions,
    or, with --no-cbd, its DQN baseline on the same code (--double, --dueling). A run writes
    config.json, metrics.jsonl and TensorBoard logs into --output-dir/<run name>."""

    cuda: bool = False
    """if toggled, cuda is used when available (small MLPs are faster on CPU)"""

    # Algorithm specific arguments
    env_id: str = "CartPole-v1"
    """the id of the environment (Discrete actions; vector, Discrete or image observations)"""
    frame_stack: int = 4
    """frames stacked for image observations (grayscale, 84x84); vector observations ignore it"""
    vector_env: Literal["auto", "sync", "async"] = "auto"
    """SyncVectorEnv or AsyncVectorEnv; auto is async only for one-instance-per-process envs"""
    total_timesteps: int = 100_000
    """total environment steps (summed over the vector envs)"""
    learning_rate: float = 2.3e-3
    """the learning rate of the optimizer"""
    anneal_lr: bool = False
    """anneal the learning rate linearly to 0 over the run"""
    num_envs: int = 1
    """the number of parallel game environments"""
    buffer_size: int = 100_000
    """the replay memory buffer size"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 1.0
    """the target network update rate (1.0 = hard copy)"""
    target_network_frequency: int = 128
    """gradient steps between target network updates (128: one copy per training phase)"""
    batch_size: int = 64
    """the batch size of samples from the replay memory"""
    start_e: float = 1.0
    """the starting epsilon for exploration"""
    end_e: float = 0.04
    """the ending epsilon for exploration"""
    exploration_fraction: float = 0.16
    """the fraction of the run over which epsilon goes from start-e to end-e"""
    learning_starts: int = 1_000
    """environment steps before learning starts"""
    train_frequency: int = 256
    """environment steps between training phases"""
    gradient_steps: int = 128
    """gradient steps per training phase"""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """hidden layer sizes of the Q-network (vector observations; images use the Nature CNN)"""
    max_grad_norm: float = 10.0
    """gradient-norm clip"""
    double: bool = False
    """Double DQN: the online network picks q(·|s'), the target network evaluates it"""
    dueling: bool = False
    """Dueling architecture: Q = V + A - mean(A)"""
    munchausen: bool = False
    """Munchausen DQN's target (Vieillard et al., 2020): needs --no-cbd, not with --double"""
    munchausen_alpha: float = 0.9
    """M-DQN's α in [0, 1], the weight of the bonus α·[τ ln π(a|s)] (0: soft DQN)"""
    munchausen_tau: float = 0.03
    """M-DQN's entropy temperature τ > 0 of π = softmax(Q⁻/τ) (not --tau, the target update)"""
    munchausen_clip: float = -1.0
    """M-DQN's l₀ < 0: the bonus τ ln π(a|s) is clipped to [l₀, 0]"""
    log_every: int = 100
    """env steps between losses/*, charts/SPS and cbd/* records (at the next training phase)"""

    # CBD arguments
    cbd: bool = True
    """use the beliefs (off: DQN; β = 0 gives DQN's losses, except bayesian's q, which uses P_k)"""
    n_categories: int = 16
    """number of conceptual categories (CCF k-means clusters)"""
    cbd_warmup: int = 1_000
    """observations before the first category fit (priors are uniform before it)"""
    cbd_refit_every: int = 10_000
    """observations between category refits"""
    cbd_alpha0: float = 1.0
    """Dirichlet pseudo-count of the frequency beliefs"""
    cbd_decay: float = 1.0
    """per-update forgetting factor of the frequency beliefs (1 = none)"""
    cbd_flush_every: int = 256
    """executed pairs are credited to the store in batches of this many (1: every step)"""
    beta_schedule: Literal["constant", "linear", "cosine", "exponential"] = "linear"
    """shape of the β schedule"""
    beta_start: float = 0.0
    """β at step 0"""
    beta_final: float = 0.5
    """β limit β* (> 0: the target backs up a mixed policy, below Q*; Lemma 4.2 needs β → 0)"""
    beta_fraction: float = 0.5
    """fraction of the run over which β goes from start to final"""
    smoothing: Literal["max", "softmax", "clipped_max", "clipped_softmax", "bayesian"] = "max"
    """smoothing q(a|s') of the Q-values (Table 2); bayesian's q ∝ P_k·exp(Q/τ) uses P_k at β = 0"""
    temperature_start: float = 0.1
    """temperature at step 0 (τ for softmax/clipped_max, 1/β for clipped_softmax/bayesian)"""
    temperature_final: float = 0.01
    """temperature limit (small → greedy)"""
    temperature_fraction: float = 0.5
    """fraction of the run over which the temperature goes from start to final"""
    top_k: int = 2
    """size of the top-k set of clipped_softmax"""
    prior_state: Literal["next", "current"] = "next"
    """look up P_k at the category of s' (next) or of s (current)"""
    explore: Literal["uniform", "belief"] = "uniform"
    """ε-greedy's exploratory action: uniform, or from (1 − β)·Uniform + β·P_k(·|s_t)"""

    # Evaluation
    eval_every: int = 10_000
    """environment steps between evaluations (0: only at the end)"""
    eval_episodes: int = 10
    """greedy episodes per evaluation, on separate eval envs"""


def is_pixel_space(space: spaces.Space[Any]) -> bool:
    """Raw image observations: a uint8 Box of shape (H, W) or (H, W, C), both sides >= 8."""
    return is_image_space(space) and len(space.shape or ()) in (2, 3)


def preprocess_pixels(env: gym.Env, frame_stack: int) -> gym.Env:
    """Grayscale, resize to 84×84 and stack the last ``frame_stack`` frames: uint8 (S, 84, 84).

    Example:
        >>> env = preprocess_pixels(gym.make("CarRacing-v3", continuous=False), 4)
        >>> env.observation_space.shape, env.observation_space.dtype
        ((4, 84, 84), dtype('uint8'))
    """
    shape = env.observation_space.shape
    assert shape is not None
    if len(shape) == 3:
        if shape[-1] == 3:
            env = gym.wrappers.GrayscaleObservation(env)
        elif shape[-1] == 1:
            env = gym.wrappers.ReshapeObservation(env, shape[:2])
        else:
            raise TypeError(
                f"image observations must be (H, W), (H, W, 1) or RGB (H, W, 3), got {shape}"
            )
    env = gym.wrappers.ResizeObservation(env, (84, 84))
    return gym.wrappers.FrameStackObservation(env, frame_stack)


def make_env(
    env_id: str,
    seed: int,
    idx: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    frame_stack: int = 4,
    video_dir: str | None = None,
) -> Callable[[], gym.Env]:
    """A thunk for a vector env: ``gym.make(env_id, **env_kwargs)``, a video of env ``idx == 0``
    into ``video_dir`` (None: no video), image observations through :func:`preprocess_pixels`,
    a seeded action space.

    Example:
        >>> make_env("CartPole-v1", seed=0)().observation_space.shape
        (4,)
    """
    kwargs = dict(env_kwargs or {})

    def thunk() -> gym.Env:
        if video_dir is not None and idx == 0:
            env = gym.make(env_id, render_mode="rgb_array", **kwargs)
            env = gym.wrappers.RecordVideo(env, video_dir)
        else:
            env = gym.make(env_id, **kwargs)
        if is_pixel_space(env.observation_space):
            env = preprocess_pixels(env, frame_stack)
        env.action_space.seed(seed)
        return env

    return thunk


def validate(args: Args) -> None:
    """Every check before anything is written, on the env this script's ``make_env`` makes."""
    validate_dqn(args, make_env)


def make_vector_env(
    env_id: str,
    n: int,
    seed: int,
    env_kwargs: dict[str, Any],
    frame_stack: int,
    vector_env: str = "auto",
    video_dir: str | None = None,
) -> gym.vector.VectorEnv:
    """``n`` envs (env i seeded with ``seed + i``) with SAME_STEP autoreset: the true last
    observation is in ``info["final_obs"]`` (truncations are bootstrapped from it) and no
    reset-step transition is returned. ``vector_env`` "auto" is async only for ids that allow
    one instance per process (the MetaDrive maps)."""
    fns = [make_env(env_id, seed + i, i, env_kwargs, frame_stack, video_dir) for i in range(n)]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if vector_env == "async" or (vector_env == "auto" and one_instance_per_process(env_id)):
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode)
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


# ALGO LOGIC: initialize agent here:
class QNetwork(nn.Module):
    """An MLP for vectors (one-hot for Discrete observations), the Nature CNN for uint8
    (C, H, W) frame stacks (scaled by 1/255 inside); ``dueling``: Q = V + A − mean(A)."""

    def __init__(
        self,
        obs_space: spaces.Space[Any],
        n_actions: int,
        hidden_sizes: tuple[int, ...] = (64, 64),
        dueling: bool = False,
    ) -> None:
        super().__init__()
        self.n_obs = int(obs_space.n) if isinstance(obs_space, spaces.Discrete) else 0
        self.discrete_obs = self.n_obs > 0
        self.dueling = dueling
        self.pixels = is_pixel_space(obs_space) and len(obs_space.shape or ()) == 3
        if self.pixels:
            assert obs_space.shape is not None
            nature = [(obs_space.shape[0], 32, 8, 4), (32, 64, 4, 2), (64, 64, 3, 1)]  # c, c', k, s
            conv = nn.Sequential(
                *[m for c in nature for m in (nn.Conv2d(*c), nn.ReLU())], nn.Flatten()
            )
            with torch.no_grad():  # 64·7·7 for 84×84 frames; other sizes work too
                n_flat = int(conv(torch.zeros(1, *obs_space.shape)).shape[1])
            self.body = nn.Sequential(*conv, nn.Linear(n_flat, 512), nn.ReLU())
            in_dim = 512
        else:
            in_dim = self.n_obs if self.discrete_obs else int(np.prod(obs_space.shape))
            layers: list[nn.Module] = []
            for size in hidden_sizes:
                layers += [nn.Linear(in_dim, size), nn.ReLU()]
                in_dim = size
            self.body = nn.Sequential(*layers)
        if dueling:
            self.value = nn.Linear(in_dim, 1)
            self.advantage = nn.Linear(in_dim, n_actions)
        else:
            self.head = nn.Linear(in_dim, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.discrete_obs:
            x = F.one_hot(x.long().reshape(-1), self.n_obs).float()
        elif self.pixels:
            x = x.float() / 255.0  # only the sampled batch is ever float
        else:
            x = x.float().reshape(len(x), -1)
        h = self.body(x)
        if self.dueling:
            adv = self.advantage(h)
            return self.value(h) + adv - adv.mean(dim=1, keepdim=True)
        return self.head(h)


def belief_beta(
    args: Args, store: Any, beta: float, categories: Any, device: torch.device
) -> float | torch.Tensor:
    """eq. 7's β for rows of these categories: β_t (``--fusion fixed``, the number itself), or
    each row's β_k = β_t·n_k/(n_k + n₀) (``--fusion evidence``, a (B,) tensor)."""
    if args.fusion == "fixed":
        return beta
    return fuse_beta(beta, store.evidence_torch(categories, device), "evidence", args.fusion_n0)


def munchausen_target(
    q_now: torch.Tensor,
    actions: torch.Tensor,
    rewards: torch.Tensor,
    not_done: torch.Tensor,
    q_next: torch.Tensor,
    gamma: float,
    alpha: float,
    tau: float,
    clip: float,
) -> torch.Tensor:
    """M-DQN's target (Vieillard, Pietquin, Geist, "Munchausen Reinforcement Learning",
    NeurIPS 2020), all from the target net: ``q_now`` = Q⁻(s, ·), ``q_next`` = Q⁻(s', ·)::

        y = r + α [τ ln π(a|s)]_{l₀}^0 + γ (1 − d) Σ_a' π(a'|s') (Q⁻(s', a') − τ ln π(a'|s'))

    π = softmax(Q⁻/τ), ln π by ``log_softmax`` (Q⁻/τ − logsumexp(Q⁻/τ): stable at small τ);
    ``clip`` = l₀ < 0 bounds the bonus, as ln π(a|s) → −∞ when π(a|s) → 0; d does not mask it."""
    tau_log_pi = tau * torch.log_softmax(q_now / tau, dim=1)
    bonus = alpha * tau_log_pi.gather(1, actions)[:, 0].clamp(clip, 0.0)
    log_pi_next = torch.log_softmax(q_next / tau, dim=1)
    soft_value = (log_pi_next.exp() * (q_next - tau * log_pi_next)).sum(dim=1)
    return rewards + bonus + gamma * not_done * soft_value


def evaluate(
    q_network: QNetwork, envs: gym.vector.VectorEnv, seed: int, device: torch.device
) -> np.ndarray:
    """Greedy returns of one episode per eval env (the same reset seeds every call)."""
    start = int(envs.single_action_space.start)  # Q-values index 0..n-1, the env start..start+n-1

    @torch.no_grad()
    def policy(obs: np.ndarray) -> np.ndarray:
        return q_network(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy() + start

    with OneThread(enabled=not q_network.pixels):  # a few rows per forward
        return np.asarray(first_episode_returns(envs, policy, seed))


def variant_name(args: Args) -> str:
    """``cbdq`` or ``dqn``, then ``-double``, ``-dueling``, ``-munchausen`` as given."""
    variant = "cbdq" if args.cbd else "dqn"
    if args.double:
        variant += "-double"
    if args.dueling:
        variant += "-dueling"
    if args.munchausen:
        variant += "-munchausen"
    return variant


def eval_only(args: Args) -> runlog.RunResult:
    """Evaluate --load-model's Q-network on the file's env, network, frame stack and
    --env-kwargs (unless given)."""
    model, meta = models.read_for_eval(args, ["q_network"], "cbd_dqn")
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    eval_seed = args.seed + 100_000
    kwargs = parse_env_kwargs(args.env_kwargs) or meta.get("env_kwargs", {})
    frame_stack = int(meta.get("frame_stack", 4))
    envs = make_vector_env(
        args.env_id, args.eval_episodes, eval_seed, kwargs, frame_stack, args.vector_env
    )
    hidden_sizes = tuple(int(h) for h in meta.get("hidden_sizes", (64, 64)))
    obs_space = envs.single_observation_space
    n_actions = int(envs.single_action_space.n)
    q_network = QNetwork(obs_space, n_actions, hidden_sizes, meta.get("dueling", False))
    q_network.load_state_dict(model["q_network"])
    returns = evaluate(q_network.to(device), envs, eval_seed, device)
    envs.close()
    name = runlog.default_run_name(args.env_id, "eval", args.seed)
    return models.write_eval_only(args, name, returns)


@torch.no_grad()  # autograd is on only where a loss is built, in the training phase
def main(args: Args) -> runlog.RunResult:
    """Train (or, with ``eval_only``, evaluate) and return the run's result."""
    validate(args)
    if args.eval_only:
        return eval_only(args)
    run_dir, logger = runlog.start_run(
        args, runlog.default_run_name(args.env_id, variant_name(args), args.seed)
    )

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
    # ε, exploratory actions and replay indices: one generator, identically with and without CBD
    rng = np.random.default_rng(args.seed)
    eval_seed = args.seed + 100_000
    env_kwargs = parse_env_kwargs(args.env_kwargs)

    # env setup
    video_dir = os.path.join(run_dir, "videos") if args.capture_video else None
    envs = make_vector_env(
        args.env_id,
        args.num_envs,
        args.seed,
        env_kwargs,
        args.frame_stack,
        args.vector_env,
        video_dir,
    )
    pixels = is_pixel_space(envs.single_observation_space)  # uint8 (S, 84, 84) stacks
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    eval_envs = make_vector_env(
        args.env_id, args.eval_episodes, eval_seed, env_kwargs, args.frame_stack, args.vector_env
    )
    obs_space = envs.single_observation_space
    n_actions = int(envs.single_action_space.n)
    action_start = int(envs.single_action_space.start)

    # CBD: the store categorises each observation once and learns from the executed pairs
    store = None
    pairs = None
    if args.cbd:
        featurizer = "pixels" if pixels else "auto"
        # The store's own seed (its k-means initialisation) is 0 whatever --seed is: the
        # published cbd_dqn runs were made so, and reproduce with it.
        store, pairs = cli.make_store(args, envs, seed=0, featurizer=featurizer)
    beta_schedule = make_schedule(
        args.beta_schedule,
        args.beta_start,
        args.beta_final,
        args.beta_fraction * args.total_timesteps,
    )
    temperature = make_schedule(
        "linear",
        args.temperature_start,
        args.temperature_final,
        args.temperature_fraction * args.total_timesteps,
    )

    q_network = QNetwork(obs_space, n_actions, args.hidden_sizes, args.dueling).to(device)
    target_network = QNetwork(obs_space, n_actions, args.hidden_sizes, args.dueling).to(device)
    target_network.load_state_dict(q_network.state_dict())
    # Flat parameters and gradients: clip, fused Adam and target update in one pass each, not six.
    online_flat = FlatParameters(q_network)
    target_flat = FlatParameters(target_network, False)
    optimizer = torch.optim.Adam([online_flat.param], lr=args.learning_rate, fused=True)
    rb = ReplayBuffer(args.buffer_size, obs_space)
    if pixels:
        print(f"replay buffer: {(rb.obs.nbytes + rb.next_obs.nbytes) / 2**30:.1f} GiB of uint8")
    uniform_policy = torch.full((args.num_envs, n_actions), 1.0 / n_actions)  # eq. 7 mixes it

    live = dict(q_network=q_network, target_network=target_network, optimizer=optimizer, rb=rb)
    live["rng"] = rng
    if pairs is not None:
        live["pairs"] = pairs
    ckpt = Checkpointer(run_dir, args, "cbd_dqn", logger)
    episodes = EpisodeLog(logger)
    progress = Progress.of(args, args.total_timesteps, episodes)
    one_thread = OneThread(enabled=not pixels)  # for acting: see OneThread
    start_time = time.time()
    eval_time = 0.0
    global_step = 0
    n_gradient_steps = 0
    next_train = args.learning_starts
    next_eval = args.eval_every if args.eval_every > 0 else args.total_timesteps + 1
    returns = np.array([])
    last_eval = float("nan")
    beta = 0.0

    # TRY NOT TO MODIFY: start the game
    obs, _ = envs.reset(seed=args.seed)
    if args.resume:  # everything above was built as at the start; now the checkpoint's state
        saved = ckpt.resume(live, envs, store)
        global_step = saved["global_step"]
        n_gradient_steps = saved["gradient_steps"]
        next_train = saved["next_train"]
        next_eval = saved["next_eval"]
        last_eval = saved["last_eval"]
        returns = np.asarray(saved["returns"])
        obs = saved["__reset__"][0] if "__reset__" in saved else saved["obs"]
    while global_step < args.total_timesteps:
        beta = beta_schedule(global_step) if store is not None else 0.0
        temp = temperature(global_step)
        if store is not None:  # CBD: s_t is categorised once, for its prior and for its credit
            z, categories = store.encode(obs)
            pairs.observe(z, categories)

        # ALGO LOGIC: ε-greedy; both uniforms are drawn every step: both modes use the RNG alike
        frac_e = min(global_step / (args.exploration_fraction * args.total_timesteps), 1.0)
        epsilon = args.start_e + frac_e * (args.end_e - args.start_e)
        draws = rng.random(2 * args.num_envs)  # the same stream as two calls, in one
        explore_mask = draws[: args.num_envs] < epsilon
        uniforms = draws[args.num_envs :]
        n_explore = np.count_nonzero(explore_mask)  # each kind of action is made only if used
        if n_explore and args.explore == "belief" and store is not None and beta > 0:
            now = reported_categories(categories)
            prior_now = store.prior_torch(now)
            beta_now = belief_beta(args, store, beta, now, torch.device("cpu"))
            explore_probs = mixture_probs(uniform_policy, prior_now, beta_now)  # eq. 7, π = Uniform
            actions = sample_categorical(explore_probs, torch.from_numpy(uniforms)).numpy()
        elif n_explore:  # the uniform draw itself (eq. 7 at β = 0), without torch's overhead
            actions = np.minimum((uniforms * n_actions).astype(np.int64), n_actions - 1)
        if n_explore < args.num_envs:  # no Q-network forward when every env explores
            with one_thread:
                greedy = q_network(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy()
            actions = np.where(explore_mask, actions, greedy) if n_explore else greedy
        actions = actions + action_start
        if store is not None:  # checked before the envs move: a bad action changes nothing
            store.check_actions(actions, args.num_envs)

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        global_step += args.num_envs
        episodes.record(global_step, infos)  # one point per finished episode, for every env
        if store is not None:  # CBD: credit (s_t, a_t) to the category s_t was given
            pairs.act(actions, None, rewards, terminations, truncations)

        # TRY NOT TO MODIFY: save data to reply buffer; handle `final_obs`
        real_next_obs = next_obs.copy()
        if "_final_obs" in infos:  # truncations are bootstrapped from the true last observation
            for idx in np.flatnonzero(infos["_final_obs"]):
                real_next_obs[idx] = infos["final_obs"][idx]
        rb.add(obs, real_next_obs, actions - action_start, rewards, terminations)

        # TRY NOT TO MODIFY: CRUCIAL step easy to overlook
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step >= next_train:
            next_train += args.train_frequency
            if args.anneal_lr:
                frac = 1.0 - global_step / args.total_timesteps
                optimizer.param_groups[0]["lr"] = frac * args.learning_rate
            # The store does not change during a phase, so the phase's batches are drawn and
            # categorised at once: the same as a lookup per batch, in one vectorised call.
            n_batch = args.batch_size
            idx = rb.sample_idx(args.gradient_steps * n_batch, rng)
            phase_obs = torch.as_tensor(rb.obs[idx], device=device)
            phase_next = torch.as_tensor(rb.next_obs[idx], device=device)
            phase_actions = torch.as_tensor(rb.actions[idx], device=device)[:, None]
            phase_rewards = torch.as_tensor(rb.rewards[idx], device=device)
            phase_not_done = 1.0 - torch.as_tensor(rb.terminated[idx], device=device)
            phase_prior = None
            phase_beta: Any = beta
            if store is not None:
                lookup = rb.next_obs[idx] if args.prior_state == "next" else rb.obs[idx]
                phase_categories = store.categorize(lookup)
                phase_prior = store.prior_torch(phase_categories, device)
                phase_beta = belief_beta(args, store, beta, phase_categories, device)
            tnf = args.target_network_frequency
            chunk_end = 0
            for g in range(args.gradient_steps):
                if g == chunk_end:  # one target pass for every batch until the target net changes
                    chunk_start = g
                    chunk_end = g + (1 if args.double else tnf - n_gradient_steps % tnf)
                    rows = slice(g * n_batch, min(chunk_end, args.gradient_steps) * n_batch)
                    target_q = target_network(phase_next[rows])
                    if args.munchausen:  # Q⁻ at s as well: the bonus is τ ln π(a|s)
                        td_targets = munchausen_target(
                            target_network(phase_obs[rows]),
                            phase_actions[rows],
                            phase_rewards[rows],
                            phase_not_done[rows],
                            target_q,
                            args.gamma,
                            args.munchausen_alpha,
                            args.munchausen_tau,
                            args.munchausen_clip,
                        )
                    else:
                        select_q = q_network(phase_next[rows]) if args.double else target_q
                        prior = None if phase_prior is None else phase_prior[rows]
                        rows_beta = (
                            phase_beta if isinstance(phase_beta, float) else phase_beta[rows]
                        )
                        b = discrete_preference(
                            select_q, prior, rows_beta, args.smoothing, temp, args.top_k
                        )
                        next_value = expected_value(target_q, b)  # Σ_a b(a|s') Q⁻(s', a)
                        td_targets = (
                            phase_rewards[rows] + args.gamma * phase_not_done[rows] * next_value
                        )
                batch = slice(g * n_batch, (g + 1) * n_batch)
                td_target = td_targets[batch.start - chunk_start * n_batch :][:n_batch]
                with torch.enable_grad():
                    old_val = q_network(phase_obs[batch]).gather(1, phase_actions[batch])[:, 0]
                    loss = F.smooth_l1_loss(old_val, td_target)

                # optimize the model
                online_flat.zero_grad()
                loss.backward()
                online_flat.clip_grad_norm_(args.max_grad_norm)
                optimizer.step()
                n_gradient_steps += 1

                # update target network
                if n_gradient_steps % args.target_network_frequency == 0:
                    target_flat.lerp_(online_flat, args.tau)

            # .item() syncs and a JSON line: at the phase after each multiple of log_every
            if global_step % args.log_every < args.train_frequency:
                sps = int(global_step / max(time.time() - start_time - eval_time, 1e-9))
                record = {
                    "losses/td_loss": loss.item(),
                    "losses/q_values": old_val.mean().item(),
                    runlog.SPS_KEY: sps,
                    "charts/epsilon": epsilon,
                    "charts/gradient_steps": n_gradient_steps,
                    "cbd/temperature": temp,
                    "cbd/beta": beta,
                }
                if store is not None:
                    entropy = store.prior_entropy(phase_categories).mean()
                    record["cbd/prior_entropy"] = float(entropy)
                    record["cbd/categories_used"] = store.categories_used
                logger.log(global_step, record)

        if global_step >= next_eval or global_step >= args.total_timesteps:
            next_eval += args.eval_every
            eval_start = time.time()
            returns = evaluate(q_network, eval_envs, eval_seed, device)
            eval_time += time.time() - eval_start
            last_eval = float(returns.mean())
            sps = int(global_step / max(time.time() - start_time - eval_time, 1e-9))
            record = {
                runlog.EVAL_KEY: last_eval,
                runlog.SPS_KEY: sps,
                "eval/episodic_return_std": float(returns.std()),
                runlog.FINAL_KEY: global_step >= args.total_timesteps,
            }
            logger.log(global_step, record)

        if ckpt.due(global_step):
            state = dict(global_step=global_step, gradient_steps=n_gradient_steps)
            state |= dict(next_train=next_train, next_eval=next_eval, last_eval=last_eval)
            state |= dict(returns=returns, obs=obs)
            ckpt.save(global_step, live | state, envs, store)
        postfix = global_step % 500 < args.num_envs  # the bar's text: not every step
        progress.at(global_step, **(episodes.postfix(last_eval) if postfix else {}))

    sps = int(global_step / max(time.time() - start_time - eval_time, 1e-9))
    progress.close()
    if args.save_model:
        if pairs is not None:
            pairs.flush(cut=True)  # the run ends: pairs still waiting for a return count too
        meta = {
            "env_id": args.env_id,
            "hidden_sizes": list(args.hidden_sizes),
            "dueling": args.dueling,
            "env_kwargs": env_kwargs,
            "frame_stack": args.frame_stack,
        }
        model = {
            "q_network": q_network.state_dict(),
            "target_network": target_network.state_dict(),
            "meta": meta,
        }
        models.save_model(run_dir, model, store)  # every executed pair credited first

    envs.close()
    eval_envs.close()
    logger.close()
    runlog.finish_run(run_dir, global_step, last_eval, sps, args.track)
    return {
        "run_dir": run_dir,
        "global_step": global_step,
        runlog.EVAL_KEY: last_eval,
        runlog.SPS_KEY: float(sps),
        "eval_returns": returns.tolist(),
        "gradient_steps": n_gradient_steps,
        "beta": beta,
        "agent": q_network,
        "store": store,
    }


def run_cli() -> None:
    """The command line (``cbd-dqn``, ``python -m cleanrl_cbd.cbd_dqn``): bad flags are one line."""
    cli.run(main, Args, "cbd_dqn", validate)


if __name__ == "__main__":
    run_cli()
