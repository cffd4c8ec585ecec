"""CBDQ: Cognitive Belief-Driven Q-learning (paper §5.1, Alg. 2), with DQN, Double DQN and
Dueling DQN as baselines on the same code path.

The TD target replaces DQN's ``max_a Q⁻(s', a)`` with an expectation under the belief-preference
distribution (eqs. 12-13)::

    y = r + γ (1 - terminated) Σ_a b(a|s') Q⁻(s', a),   b = (1 - β_t) q(a|s') + β_t P_k(a|·)

* ``q`` is a smoothing of the next-state Q-values (``--smoothing``, Table 2). With ``--double``,
  ``q`` is computed from the online network and the expectation is taken over the target network,
  which is Double DQN's selection/evaluation split (with ``max`` it is exactly Double DQN).
* ``P_k`` is the action-frequency belief of the category of s' (``--prior-state next``, default)
  or of s (``--prior-state current``, the paper's literal ``P_k(a|s_t)``). Categories are looked
  up at sample time, so a replayed transition always uses the current clustering.
* ``--smoothing bayesian`` reads Table 2's "Bayesian inference" row as prior times likelihood:
  ``Q_adjusted = Q + τ log P_k`` and ``b ∝ exp(Q_adjusted / τ) = P_k(a) · exp(Q(s', a) / τ)``,
  with the category belief as the prior and the Q-values as the log-likelihood. Without a store
  (``--no-cbd``) the prior is uniform and this is a plain softmax.
* The belief store is fed with the executed (s, a) pairs by ``CBDBeliefVectorWrapper``.
* ``--no-cbd`` builds no store and no wrapper; with ``--smoothing max`` it is DQN. The learner
  and the random draws are the same in both modes, so ``--cbd`` with β = 0 gives the same losses.
* Exploration is ε-greedy. ``--explore belief`` draws the exploratory action from
  ``b(·|s_t) = (1 - β) q(·|s_t) + β P_k(·|s_t)`` (the paper's "actions sampled from b_t")
  instead of uniformly.

Image observations (a uint8 ``Box`` of shape (H, W) or (H, W, C), such as CarRacing-v3's
96×96×3 frames) go through Gymnasium's own ``GrayscaleObservation``, ``ResizeObservation`` to
84×84 and ``FrameStackObservation(--frame-stack)``, and the Q-network is the Nature CNN (conv
32×8×8/4, 64×4×4/2, 64×3×3/1, fc 512, input scaled by 1/255; with ``--dueling`` the value and
advantage heads share the fc 512 layer). The replay buffer keeps the uint8 frame stacks, allocated
once for ``--buffer-size`` transitions (2 × 28 KB each for 4×84×84), and categories come from the
store's pixel featuriser (pooled frames and a fixed random projection). ``--env-kwargs`` is a
JSON object handed to ``gym.make`` for the training, evaluation and video envs; CarRacing needs
``'{"continuous": false}'`` for its 5 discrete actions. Vector observations take the MLP path,
unchanged.

The MetaDrive maps of the paper are registered as ``cbd/MetaDrive-<blocks>-v0`` by
``cbd_wrappers.envs`` (imported here; it does not import MetaDrive). MetaDrive allows one
simulator per process, so with ``--vector-env auto`` those ids run in an ``AsyncVectorEnv``.

Defaults: the DQN part is rl-baselines3-zoo's tuned CartPole DQN (one env, a 256×256 network,
lr 2.3e-3, batch 64, buffer 100k, learning_starts 1k, 128 gradient steps every 256 env steps with
the target copied once per phase, ε 1 → 0.04 over 16% of the run). The CBD part, β 0 → 0.5 over
half the run with ``max`` smoothing, was chosen on tuning seeds 100-104 only: with β → 0.05
CartPole learned and then collapsed, and softmax smoothing at a fixed τ kept Acrobot from
learning (benchmarks/results/classic/TUNING.md). The benchmark suites for LunarLander, CarRacing
and MetaDrive use a cheaper set (4 envs, a 64×64 network, 64 gradient steps per phase, lr 1e-3
annealed to 0; ``benchmarks/suites.py``) to fit their budgets on two CPU cores.

Example:
    python cleanrl_cbd/cbd_dqn.py                                  # CBDQ on CartPole-v1
    python cleanrl_cbd/cbd_dqn.py --no-cbd --double                # Double DQN baseline
    python cleanrl_cbd/cbd_dqn.py --env-id Acrobot-v1 --total-timesteps 100000
    python cleanrl_cbd/cbd_dqn.py --env-id CarRacing-v3 --env-kwargs '{"continuous": false}'
    python cleanrl_cbd/cbd_dqn.py --env-id cbd/MetaDrive-XTOC-v0   # see cbd_wrappers.envs
    python cleanrl_cbd/cbd_dqn.py --eval-only --load-model runs/<run>/model.pt
"""

from __future__ import annotations

import json
import os
import random
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from gymnasium import spaces
from torch.utils.tensorboard import SummaryWriter

import cbd_wrappers.envs  # registers the cbd/MetaDrive-* ids (without importing MetaDrive)
from cbd_wrappers import (
    SMOOTHINGS,
    BeliefStore,
    CBDBeliefVectorWrapper,
    expected_value,
    make_schedule,
    smooth,
)
from cbd_wrappers.features import is_image_space


@dataclass
class Args:
    exp_name: str = "cbd_dqn"
    """the name of this experiment (part of the default run name)"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = False
    """if toggled, cuda is used when available (small MLPs are faster on CPU)"""
    torch_threads: int = 1
    """torch intra-op threads (1 is fastest for these small networks)"""
    track: bool = False
    """if toggled, this experiment is tracked with Weights and Biases"""
    wandb_project_name: str = "cbd-rl"
    """the wandb project name"""
    wandb_entity: str | None = None
    """the entity (team) of the wandb project"""
    capture_video: bool = False
    """whether to capture videos of the agent (training env 0) into `<run>/videos`"""
    save_model: bool = False
    """whether to save `model.pt` (state_dicts) and `beliefs.npz` into the run directory"""
    output_dir: str = "runs"
    """directory under which the run directory is created"""
    run_name: str | None = None
    """run directory name (default: `<env>__<exp>__<variant>__<seed>__<time>`)"""
    progress: bool = True
    """show a progress bar (only when stdout is a TTY)"""

    # Algorithm specific arguments
    env_id: str = "CartPole-v1"
    """the id of the environment"""
    env_kwargs: str = "{}"
    """JSON object of keyword arguments for `gym.make` (training, eval and video envs), e.g.
    '{"continuous": false}' for CarRacing-v3's discrete actions"""
    frame_stack: int = 4
    """frames stacked for image observations (grayscale, 84x84); vector observations ignore it"""
    vector_env: Literal["auto", "sync", "async"] = "auto"
    """SyncVectorEnv or AsyncVectorEnv; auto is async only for envs that allow one instance per
    process (MetaDrive)"""
    total_timesteps: int = 100_000
    """total environment steps (summed over the vector envs)"""
    learning_rate: float = 2.3e-3
    """the learning rate of the optimizer"""
    anneal_lr: bool = False
    """anneal the learning rate linearly to 0 over the run"""
    num_envs: int = 1
    """the number of parallel game environments (SyncVectorEnv)"""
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
    """the fraction of `total-timesteps` it takes from start-e to go end-e"""
    learning_starts: int = 1_000
    """environment steps before learning starts"""
    train_frequency: int = 256
    """environment steps between training phases"""
    gradient_steps: int = 128
    """gradient steps per training phase (128 per 256 env steps: a replay ratio of 1/2)"""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """hidden layer sizes of the Q-network (vector observations; images use the Nature CNN)"""
    max_grad_norm: float = 10.0
    """gradient-norm clip"""
    double: bool = False
    """Double DQN: the online network picks q(·|s'), the target network evaluates it"""
    dueling: bool = False
    """Dueling architecture: Q = V + A - mean(A)"""

    # CBD arguments
    cbd: bool = True
    """use the category beliefs in the target (off: a plain DQN / Double / Dueling baseline)"""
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
    beta_schedule: Literal["constant", "linear", "cosine", "exponential"] = "linear"
    """shape of the β schedule"""
    beta_start: float = 0.0
    """β at step 0"""
    beta_final: float = 0.5
    """β limit β*"""
    beta_fraction: float = 0.5
    """fraction of `total-timesteps` over which β goes from start to final"""
    smoothing: Literal["max", "softmax", "clipped_max", "clipped_softmax", "bayesian"] = "max"
    """smoothing strategy q(a|s') over the next-state Q-values (Table 2)"""
    temperature_start: float = 0.1
    """temperature at step 0 (τ for softmax/clipped_max, 1/β for clipped_softmax/bayesian)"""
    temperature_final: float = 0.01
    """temperature limit (small → greedy, Lemma 4.2)"""
    temperature_fraction: float = 0.5
    """fraction of `total-timesteps` over which the temperature goes from start to final"""
    top_k: int = 2
    """size of the top-k set of clipped_softmax"""
    prior_state: Literal["next", "current"] = "next"
    """look up P_k at the category of s' (next) or of s (current)"""
    explore: Literal["uniform", "belief"] = "uniform"
    """exploratory action of ε-greedy: uniform, or drawn from b(·|s_t)"""

    # Evaluation
    eval_every: int = 10_000
    """environment steps between evaluations (0: only at the end)"""
    eval_episodes: int = 10
    """greedy episodes per evaluation, on separate eval envs"""
    eval_only: bool = False
    """only evaluate the model given by `--load-model` and exit"""
    load_model: str | None = None
    """path of a `model.pt` to evaluate (with `--eval-only`)"""


def check_args(args: Args) -> None:
    """Reject bad settings with a message that names the flag."""
    positive = {
        "total_timesteps": args.total_timesteps,
        "num_envs": args.num_envs,
        "buffer_size": args.buffer_size,
        "batch_size": args.batch_size,
        "train_frequency": args.train_frequency,
        "gradient_steps": args.gradient_steps,
        "target_network_frequency": args.target_network_frequency,
        "n_categories": args.n_categories,
        "eval_episodes": args.eval_episodes,
        "torch_threads": args.torch_threads,
        "top_k": args.top_k,
        "frame_stack": args.frame_stack,
    }
    for name, value in positive.items():
        if value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    unit = {
        "beta_start": args.beta_start,
        "beta_final": args.beta_final,
        "start_e": args.start_e,
        "end_e": args.end_e,
        "tau": args.tau,
        "gamma": args.gamma,
    }
    for name, value in unit.items():
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"--{name.replace('_', '-')} must be in [0, 1], got {value}")
    for name in ("exploration_fraction", "beta_fraction", "temperature_fraction"):
        value = getattr(args, name)
        if not 0.0 < value <= 1.0:
            raise ValueError(f"--{name.replace('_', '-')} must be in (0, 1], got {value}")
    if args.smoothing not in SMOOTHINGS:
        raise ValueError(f"--smoothing must be one of {SMOOTHINGS}, got {args.smoothing!r}")
    if args.smoothing != "max" and not (args.temperature_start > 0 and args.temperature_final > 0):
        raise ValueError("--temperature-start and --temperature-final must be > 0")
    if args.smoothing == "clipped_max" and max(args.temperature_start, args.temperature_final) > 1:
        raise ValueError("clipped_max uses the temperature as τ in [0, 1]")
    if args.learning_rate <= 0:
        raise ValueError(f"--learning-rate must be > 0, got {args.learning_rate}")
    if args.learning_starts < 0 or args.eval_every < 0:
        raise ValueError("--learning-starts and --eval-every must be >= 0")
    if args.batch_size > args.buffer_size:
        raise ValueError("--batch-size must not exceed --buffer-size")
    if args.eval_only and not args.load_model:
        raise ValueError("--eval-only needs --load-model PATH")
    if not args.hidden_sizes or min(args.hidden_sizes) < 1:
        raise ValueError(f"--hidden-sizes must be positive, got {args.hidden_sizes}")
    parse_env_kwargs(args.env_kwargs)


def parse_env_kwargs(text: str) -> dict[str, Any]:
    """``--env-kwargs`` (a JSON object) -> keyword arguments for ``gym.make``.

    Example:
        >>> parse_env_kwargs('{"continuous": false}')
        {'continuous': False}
    """
    try:
        kwargs = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"--env-kwargs must be a JSON object such as '{{\"continuous\": false}}', got "
            f"{text!r} ({exc})"
        ) from None
    if not isinstance(kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {type(kwargs).__name__}")
    if "render_mode" in kwargs:
        raise ValueError("--env-kwargs must not set render_mode (--capture-video sets it)")
    return kwargs


def is_pixel_space(space: spaces.Space[Any]) -> bool:
    """Raw image observations: a uint8 Box of shape (H, W) or (H, W, C), both sides >= 8."""
    return is_image_space(space) and len(space.shape) in (2, 3)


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
    idx: int,
    capture_video: bool,
    video_dir: str,
    env_kwargs: dict[str, Any] | None = None,
    frame_stack: int = 4,
) -> Callable[[], gym.Env]:
    kwargs = dict(env_kwargs or {})

    def thunk() -> gym.Env:
        if capture_video and idx == 0:
            env = gym.make(env_id, render_mode="rgb_array", **kwargs)
            env = gym.wrappers.RecordVideo(env, video_dir)
        else:
            env = gym.make(env_id, **kwargs)
        if is_pixel_space(env.observation_space):
            env = preprocess_pixels(env, frame_stack)
        env.action_space.seed(seed)
        return env

    return thunk


def make_vector_env(
    env_id: str,
    num_envs: int,
    seed: int,
    capture_video: bool = False,
    video_dir: str = "",
    env_kwargs: dict[str, Any] | None = None,
    frame_stack: int = 4,
    vector_env: str = "auto",
) -> gym.vector.VectorEnv:
    fns = [
        make_env(env_id, seed + i, i, capture_video, video_dir, env_kwargs, frame_stack)
        for i in range(num_envs)
    ]
    # SAME_STEP autoreset puts the true last observation in info["final_obs"], so truncated
    # episodes can be bootstrapped from it and no reset-step transition is ever stored.
    mode = gym.vector.AutoresetMode.SAME_STEP
    own_process = cbd_wrappers.envs.one_instance_per_process(env_id)
    if vector_env == "async" or (vector_env == "auto" and own_process):
        envs: gym.vector.VectorEnv = gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode)
    else:
        envs = gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
    if not isinstance(envs.single_action_space, spaces.Discrete):
        envs.close()
        raise TypeError(
            f"cbd_dqn needs a Discrete action space, {env_id} has {envs.single_action_space}"
        )
    obs_space = envs.single_observation_space
    if not isinstance(obs_space, spaces.Box | spaces.Discrete):
        envs.close()
        raise TypeError(
            f"cbd_dqn supports Box or Discrete observations, {env_id} has {type(obs_space)}"
        )
    return envs


class QNetwork(nn.Module):
    """Q-network: an MLP for vectors, the Nature CNN for uint8 (C, H, W) frame stacks.

    With ``dueling`` the last layer splits into value and advantage heads.

    Example:
        >>> frames = spaces.Box(0, 255, (4, 84, 84), np.uint8)
        >>> QNetwork(frames, 5)(torch.zeros(2, 4, 84, 84, dtype=torch.uint8)).shape
        torch.Size([2, 5])
    """

    def __init__(
        self,
        obs_space: spaces.Space[Any],
        n_actions: int,
        hidden_sizes: tuple[int, ...] = (64, 64),
        dueling: bool = False,
    ) -> None:
        super().__init__()
        self.discrete_obs = isinstance(obs_space, spaces.Discrete)
        self.n_obs = int(obs_space.n) if isinstance(obs_space, spaces.Discrete) else 0
        self.pixels = is_image_space(obs_space) and len(obs_space.shape or ()) == 3
        if self.pixels:
            assert obs_space.shape is not None
            conv = nn.Sequential(
                nn.Conv2d(obs_space.shape[0], 32, 8, stride=4),
                nn.ReLU(),
                nn.Conv2d(32, 64, 4, stride=2),
                nn.ReLU(),
                nn.Conv2d(64, 64, 3, stride=1),
                nn.ReLU(),
                nn.Flatten(),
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
        self.dueling = dueling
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


class ReplayBuffer:
    """Ring buffer of (obs, action, reward, next_obs, terminated) for any number of envs.

    The arrays are allocated once, in the observation space's dtype (uint8 for frames), so
    memory is bounded by ``size`` and does not grow with the number of steps.
    """

    def __init__(self, size: int, obs_space: spaces.Space[Any]) -> None:
        shape = tuple(obs_space.shape or ())
        dtype = obs_space.dtype if obs_space.dtype is not None else np.float32
        self.size = size
        self.obs = np.zeros((size, *shape), dtype=dtype)
        self.next_obs = np.zeros((size, *shape), dtype=dtype)
        self.actions = np.zeros(size, dtype=np.int64)
        self.rewards = np.zeros(size, dtype=np.float32)
        self.terminated = np.zeros(size, dtype=np.float32)
        self.pos = 0
        self.full = False

    def __len__(self) -> int:
        return self.size if self.full else self.pos

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        idx = (self.pos + np.arange(len(obs))) % self.size
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.terminated[idx] = terminated
        self.full = self.full or self.pos + len(obs) >= self.size
        self.pos = int((self.pos + len(obs)) % self.size)

    def sample_idx(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        return rng.integers(0, len(self), size=batch_size)


class MetricLogger:
    """Writes each record to TensorBoard and as one JSON line to ``metrics.jsonl``."""

    def __init__(self, run_dir: str, args: Args) -> None:
        self.writer = SummaryWriter(run_dir)
        self.writer.add_text(
            "hyperparameters",
            "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in vars(args).items()),
        )
        self.file = open(os.path.join(run_dir, "metrics.jsonl"), "a", encoding="utf-8")

    def log(self, step: int, **values: Any) -> None:
        for key, value in values.items():
            if isinstance(value, int | float) and not isinstance(value, bool):
                self.writer.add_scalar(key, value, step)
        self.file.write(json.dumps({"step": int(step), **values}) + "\n")

    def close(self) -> None:
        self.file.close()
        self.writer.close()


def linear_schedule(start: float, end: float, duration: float, t: int) -> float:
    return start + min(t / duration, 1.0) * (end - start)


def evaluate(
    q_network: QNetwork,
    envs: gym.vector.VectorEnv,
    seed: int,
    device: torch.device,
) -> np.ndarray:
    """Greedy returns of one episode per eval env (same reset seeds every call)."""
    n = envs.num_envs
    obs, _ = envs.reset(seed=[seed + i for i in range(n)])
    returns = np.zeros(n)
    running = np.ones(n, dtype=bool)
    was_training = q_network.training
    q_network.eval()
    with torch.no_grad():
        while running.any():
            actions = q_network(torch.as_tensor(obs, device=device)).argmax(dim=1).cpu().numpy()
            obs, rewards, terminated, truncated, _ = envs.step(actions)
            returns += rewards * running
            running &= ~(terminated | truncated)
    q_network.train(was_training)
    return returns


def load_checkpoint(path: str, device: torch.device | str = "cpu") -> dict[str, Any]:
    """The ``model.pt`` written by ``--save-model`` (tensors and plain data only, no pickle)."""
    checkpoint = torch.load(path, map_location=device, weights_only=True)
    if not isinstance(checkpoint, dict) or "q_network" not in checkpoint:
        raise ValueError(f"{path} is not a cbd_dqn model.pt (no 'q_network' state_dict)")
    return checkpoint


def q_network_from_checkpoint(
    checkpoint: dict[str, Any], obs_space: spaces.Space[Any], n_actions: int, device: torch.device
) -> QNetwork:
    """Rebuild the Q-network of a checkpoint from ``load_checkpoint``."""
    meta = checkpoint.get("meta", {})
    network = QNetwork(
        obs_space,
        n_actions,
        tuple(int(h) for h in meta.get("hidden_sizes", (64, 64))),
        bool(meta.get("dueling", False)),
    ).to(device)
    network.load_state_dict(checkpoint["q_network"])
    return network


def evaluate_saved_model(
    path: str,
    env_id: str,
    eval_episodes: int = 10,
    seed: int = 0,
    device: str = "cpu",
    env_kwargs: dict[str, Any] | None = None,
    vector_env: str = "auto",
) -> np.ndarray:
    """Greedy returns of a saved ``model.pt`` on ``eval_episodes`` fresh episodes.

    The env is built with the model's own ``--env-kwargs`` and ``--frame-stack`` unless
    ``env_kwargs`` is given.

    Example:
        >>> evaluate_saved_model("runs/<run>/model.pt", "CartPole-v1")  # doctest: +SKIP
    """
    dev = torch.device(device)
    checkpoint = load_checkpoint(path, dev)
    meta = checkpoint.get("meta", {})
    if env_kwargs is None:
        env_kwargs = dict(meta.get("env_kwargs", {}))
    frame_stack = int(meta.get("frame_stack", 4))
    envs = make_vector_env(
        env_id,
        eval_episodes,
        seed,
        env_kwargs=env_kwargs,
        frame_stack=frame_stack,
        vector_env=vector_env,
    )
    try:
        network = q_network_from_checkpoint(
            checkpoint, envs.single_observation_space, envs.single_action_space.n, dev
        )
        return evaluate(network, envs, seed, dev)
    finally:
        envs.close()


def default_run_name(args: Args) -> str:
    variant = "cbdq" if args.cbd else "dqn"
    if args.double:
        variant += "-double"
    if args.dueling:
        variant += "-dueling"
    env = args.env_id.replace("/", "-")
    return f"{env}__{args.exp_name}__{variant}__{args.seed}__{int(time.time())}"


def main(args: Args) -> dict[str, Any]:
    """Train (or, with ``eval_only``, evaluate) and return a summary of the run."""
    check_args(args)
    run_name = args.run_name or default_run_name(args)
    run_dir = os.path.join(args.output_dir, run_name)
    os.makedirs(run_dir, exist_ok=True)

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)  # noqa: NPY002 (libraries that still use the global RNG)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    # The script's own draws (ε, exploratory actions, replay indices) all come from this one
    # generator, identically with and without CBD.
    rng = np.random.default_rng(args.seed)
    eval_seed = args.seed + 100_000

    if args.eval_only:
        assert args.load_model is not None
        returns = evaluate_saved_model(
            args.load_model,
            args.env_id,
            args.eval_episodes,
            eval_seed,
            str(device),
            env_kwargs=parse_env_kwargs(args.env_kwargs) or None,
            vector_env=args.vector_env,
        )
        summary = {"eval/episodic_return": float(returns.mean()), "returns": returns.tolist()}
        with open(os.path.join(run_dir, "eval.json"), "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=2)
        print(f"eval/episodic_return={returns.mean():.2f} ± {returns.std():.2f}")
        return summary

    with open(os.path.join(run_dir, "config.json"), "w", encoding="utf-8") as fh:
        json.dump({**asdict(args), "run_name": run_name, "torch": torch.__version__}, fh, indent=2)
    if args.track:
        try:
            import wandb
        except ImportError as exc:
            raise ImportError("--track needs wandb: pip install wandb") from exc
        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=vars(args),
            name=run_name,
            save_code=True,
        )
    logger = MetricLogger(run_dir, args)

    # env setup
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    envs: gym.vector.VectorEnv = make_vector_env(
        args.env_id,
        args.num_envs,
        args.seed,
        args.capture_video,
        os.path.join(run_dir, "videos"),
        env_kwargs,
        args.frame_stack,
        args.vector_env,
    )
    pixels = is_image_space(envs.single_observation_space)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    beta_schedule = make_schedule(
        args.beta_schedule,
        args.beta_start,
        args.beta_final,
        args.beta_fraction * args.total_timesteps,
    )
    store: BeliefStore | None = None
    if args.cbd:
        envs = CBDBeliefVectorWrapper(
            envs,
            beta=beta_schedule,
            n_categories=args.n_categories,
            warmup=args.cbd_warmup,
            refit_every=args.cbd_refit_every,
            alpha0=args.cbd_alpha0,
            decay=args.cbd_decay,
            featurizer="pixels" if pixels else "auto",
            seed=args.seed,
        )
        store = envs.store
    eval_envs = make_vector_env(
        args.env_id,
        args.eval_episodes,
        eval_seed,
        env_kwargs=env_kwargs,
        frame_stack=args.frame_stack,
        vector_env=args.vector_env,
    )
    obs_space = envs.single_observation_space
    n_actions = int(envs.single_action_space.n)
    action_start = int(envs.single_action_space.start)
    temperature = make_schedule(
        "linear",
        args.temperature_start,
        args.temperature_final,
        args.temperature_fraction * args.total_timesteps,
    )

    q_network = QNetwork(obs_space, n_actions, args.hidden_sizes, args.dueling).to(device)
    # The fused kernel does one pass over all parameters: ~2x faster updates for small MLPs on CPU.
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, fused=True)
    target_network = QNetwork(obs_space, n_actions, args.hidden_sizes, args.dueling).to(device)
    target_network.load_state_dict(q_network.state_dict())
    rb = ReplayBuffer(args.buffer_size, obs_space)
    if pixels:
        gib = (rb.obs.nbytes + rb.next_obs.nbytes) / 2**30
        print(f"replay buffer: 2 x {args.buffer_size} uint8 {obs_space.shape} ({gib:.1f} GiB)")
    target_params = list(target_network.parameters())
    online_params = list(q_network.parameters())

    def belief_probs(
        q_values: torch.Tensor, prior: torch.Tensor | None, beta: float, temp: float
    ) -> torch.Tensor:
        """b = (1-β) q + β P_k for a batch; q from ``q_values`` by the chosen smoothing."""
        prior_mean: torch.Tensor | float = 0.0
        if args.smoothing == "bayesian" and prior is not None:
            prior_mean = temp * torch.log(prior)
        probs = smooth(args.smoothing, q_values, temp, args.top_k, prior_mean)
        if prior is not None:
            probs = (1.0 - beta) * probs + beta * prior
        return probs

    progress = None
    if args.progress and sys.stdout.isatty():
        from tqdm import tqdm

        progress = tqdm(total=args.total_timesteps, unit="step", dynamic_ncols=True)

    start_time = time.time()
    eval_time = 0.0
    global_step = 0
    n_gradient_steps = 0
    next_train = args.learning_starts
    next_eval = args.eval_every if args.eval_every > 0 else args.total_timesteps + 1
    recent_returns: list[float] = []
    last_eval = float("nan")
    obs, info = envs.reset(seed=args.seed)
    exploration_steps = args.exploration_fraction * args.total_timesteps

    # TRY NOT TO MODIFY: start the game
    while global_step < args.total_timesteps:
        # ALGO LOGIC: ε-greedy; every draw happens each step so both modes use the RNG alike
        epsilon = linear_schedule(args.start_e, args.end_e, exploration_steps, global_step)
        beta = beta_schedule(global_step)
        temp = temperature(global_step)
        explore_mask = rng.random(args.num_envs) < epsilon
        uniform_draw = rng.random(args.num_envs)
        with torch.no_grad():
            q_now = q_network(torch.as_tensor(obs, device=device))
        actions = q_now.argmax(dim=1).cpu().numpy()
        if args.explore == "uniform":
            explore_actions = np.minimum((uniform_draw * n_actions).astype(np.int64), n_actions - 1)
        else:
            prior_now = None
            if store is not None:
                prior_now = torch.as_tensor(info["cbd"]["prior"], device=device)
            with torch.no_grad():
                b_now = belief_probs(q_now, prior_now, beta, temp).double().cpu().numpy()
            cdf = np.cumsum(b_now, axis=1)
            explore_actions = np.minimum(
                (uniform_draw[:, None] * cdf[:, -1:] >= cdf).sum(axis=1), n_actions - 1
            )
        actions = np.where(explore_mask, explore_actions, actions) + action_start

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, info = envs.step(actions)
        global_step += args.num_envs

        if "episode" in info:
            done_envs = np.flatnonzero(info["_episode"])
            for i in done_envs:  # every env that finished on this step gets its own point
                ret, length = float(info["episode"]["r"][i]), int(info["episode"]["l"][i])
                recent_returns = (recent_returns + [ret])[-20:]
                logger.log(
                    global_step, **{"charts/episodic_return": ret, "charts/episodic_length": length}
                )

        # Store the true last observation of finished episodes and bootstrap on truncation.
        real_next_obs = next_obs.copy()
        if "final_obs" in info:
            for i in np.flatnonzero(info["_final_obs"]):
                real_next_obs[i] = info["final_obs"][i]
        rb.add(obs, real_next_obs, actions - action_start, rewards, terminations)
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step >= next_train:
            next_train += args.train_frequency
            if args.anneal_lr:
                frac = 1.0 - global_step / args.total_timesteps
                optimizer.param_groups[0]["lr"] = frac * args.learning_rate
            # The whole phase's batches are drawn and categorised at once: the store does not
            # change during a phase, so this equals a lookup per batch, in one vectorised call.
            n_steps, n_batch = args.gradient_steps, args.batch_size
            idx = rb.sample_idx(n_steps * n_batch, rng)
            phase_obs = torch.as_tensor(rb.obs[idx], device=device)
            phase_next = torch.as_tensor(rb.next_obs[idx], device=device)
            phase_actions = torch.as_tensor(rb.actions[idx], device=device)[:, None]
            phase_rewards = torch.as_tensor(rb.rewards[idx], device=device)
            phase_not_done = 1.0 - torch.as_tensor(rb.terminated[idx], device=device)
            phase_prior = None
            if store is not None:
                lookup = rb.next_obs[idx] if args.prior_state == "next" else rb.obs[idx]
                categories = store.categorize(lookup)
                phase_prior = store.prior_torch(categories, device)
            for g in range(n_steps):
                batch = slice(g * n_batch, (g + 1) * n_batch)
                b_obs, b_next = phase_obs[batch], phase_next[batch]
                with torch.no_grad():
                    target_q = target_network(b_next)
                    select_q = q_network(b_next) if args.double else target_q
                    b_prior = None if phase_prior is None else phase_prior[batch]
                    b_next_probs = belief_probs(select_q, b_prior, beta, temp)
                    next_value = expected_value(target_q, b_next_probs)
                    td_target = (
                        phase_rewards[batch] + args.gamma * phase_not_done[batch] * next_value
                    )
                q_all = q_network(b_obs)
                old_val = q_all.gather(1, phase_actions[batch])
                loss = F.smooth_l1_loss(old_val.squeeze(1), td_target)

                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(q_network.parameters(), args.max_grad_norm)
                optimizer.step()
                n_gradient_steps += 1

                if n_gradient_steps % args.target_network_frequency == 0:
                    with torch.no_grad():
                        torch._foreach_lerp_(target_params, online_params, args.tau)

            train_time = time.time() - start_time - eval_time
            record: dict[str, Any] = {
                "losses/td_loss": float(loss.item()),
                "losses/q_values": float(old_val.mean().item()),
                "charts/SPS": int(global_step / max(train_time, 1e-9)),
                "charts/epsilon": epsilon,
                "charts/gradient_steps": n_gradient_steps,
                "cbd/beta": beta if store is not None else 0.0,
                "cbd/temperature": temp,
            }
            if store is not None:
                record["cbd/prior_entropy"] = float(store.prior_entropy(categories).mean())
                record["cbd/categories_used"] = store.categories_used
            logger.log(global_step, **record)

        if global_step >= next_eval or global_step >= args.total_timesteps:
            next_eval += args.eval_every
            eval_start = time.time()
            returns = evaluate(q_network, eval_envs, eval_seed, device)
            eval_time += time.time() - eval_start
            last_eval = float(returns.mean())
            final = global_step >= args.total_timesteps
            logger.log(
                global_step,
                **{
                    "eval/episodic_return": last_eval,
                    "eval/episodic_return_std": float(returns.std()),
                    "charts/SPS": int(
                        global_step / max(time.time() - start_time - eval_time, 1e-9)
                    ),
                },
                **({"final": True} if final else {}),
            )

        if progress is not None:
            progress.update(args.num_envs)
            if global_step % 500 < args.num_envs:
                recent = np.mean(recent_returns) if recent_returns else float("nan")
                progress.set_postfix(ret=f"{recent:.1f}", eval=f"{last_eval:.1f}")

    sps = int(global_step / max(time.time() - start_time - eval_time, 1e-9))
    if progress is not None:
        progress.close()
    if args.save_model:
        torch.save(
            {
                "q_network": q_network.state_dict(),
                "target_network": target_network.state_dict(),
                "meta": {
                    "env_id": args.env_id,
                    "hidden_sizes": list(args.hidden_sizes),
                    "dueling": args.dueling,
                    "env_kwargs": env_kwargs,
                    "frame_stack": args.frame_stack,
                },
            },
            os.path.join(run_dir, "model.pt"),
        )
        if store is not None:
            if hasattr(envs, "flush"):
                envs.flush()  # the wrapper credits pairs in batches; save every executed pair
            store.save(os.path.join(run_dir, "beliefs.npz"))
        print(f"model saved to {os.path.join(run_dir, 'model.pt')}")
    envs.close()
    eval_envs.close()
    logger.close()
    with open(os.path.join(run_dir, "DONE"), "w", encoding="utf-8") as fh:
        fh.write(json.dumps({"eval/episodic_return": last_eval, "charts/SPS": sps}) + "\n")
    print(f"{run_name}: eval/episodic_return={last_eval:.2f} SPS={sps}")
    return {
        "run_dir": run_dir,
        "eval/episodic_return": last_eval,
        "charts/SPS": sps,
        "gradient_steps": n_gradient_steps,
    }


if __name__ == "__main__":
    main(tyro.cli(Args))
