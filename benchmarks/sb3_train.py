"""Train CBDDQN (``--cbd``) or Stable-Baselines3's DQN (``--no-cbd``), or SB3's PPO (``--algo
ppo --no-cbd``), and log like the scripts.

Both DQN variants use rl-baselines3-zoo's tuned CartPole-v1 DQN hyperparameters (the defaults
below); CBD adds only its own knobs. PPO takes the ``--ppo-*`` flags (the defaults are the
paper's Table 4 PPO column) and ``--learning-rate``, ``--gamma`` and ``--num-envs``.

The run writes ``<output-dir>/<run-name>/metrics.jsonl`` (``step`` plus
``charts/episodic_return``, ``charts/episodic_length``, ``charts/SPS`` or
``eval/episodic_return``; the last eval has ``"final": true``), ``config.json``, TensorBoard
events and, at the very end, the scripts' ``DONE`` summary (``cleanrl_cbd.utils.runlog``), so
the benchmark harness can run it. The store flags are the scripts' (``--cbd-warmup``,
``--cbd-refit-every``); the old ``--belief-warmup`` and ``--refit-every`` still parse.

Example:
    python benchmarks/sb3_train.py --env-id CartPole-v1 --total-timesteps 50000 --seed 100 --cbd
    python benchmarks/sb3_train.py --algo ppo --no-cbd --num-envs 10 --learning-rate 2.5e-4
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any, Literal

import torch
import tyro
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from cbd_wrappers.sb3 import CBDDQN
from cleanrl_cbd.utils.renamed import as_flag
from cleanrl_cbd.utils.runlog import write_config, write_done

if __package__ in (None, ""):
    # The harness runs this file by path, and `benchmarks` is not an installed package.
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.sb3_logging import MetricsCallback, make_env, save_model_files  # noqa: E402


@dataclass
class Args:
    algo: Literal["dqn", "ppo"] = "dqn"
    """DQN (CBDDQN with --cbd) or PPO (--no-cbd only)"""
    env_id: str = "CartPole-v1"
    """the id of the environment"""
    total_timesteps: int = 50_000
    """total timesteps of the experiment"""
    seed: int = 1
    """seed of the experiment (tune on 100-104, report on 0-4)"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = False
    """if toggled, train on the GPU when one is available"""
    threads: int = 1
    """torch intra-op threads (0: torch's default, one per core), as the scripts' `--threads`"""
    track: bool = False
    """if toggled, track the run with Weights and Biases (needs `wandb`)"""
    wandb_project_name: str = "cbd-rl"
    """the wandb project name"""
    capture_video: bool = False
    """if toggled, record videos of the final evaluation episodes into `<run>/videos`"""
    save_model: bool = False
    """if toggled, write `model.zip` (SB3 archive with the beliefs), `model.pt`, `beliefs.npz`"""
    output_dir: str = "runs"
    """the folder the run directory goes in"""
    run_name: str | None = None
    """the run directory's name (default: env__sb3_variant__seed__time)"""
    eval_every: int = 5_000
    """evaluate deterministically every this many steps (0: only at the end)"""
    eval_episodes: int = 10
    """episodes per evaluation"""
    num_envs: int = 1
    """the number of parallel training environments"""

    # Algorithm: rl-baselines3-zoo's tuned CartPole-v1 DQN
    learning_rate: float = 2.3e-3
    """the learning rate of the optimizer"""
    buffer_size: int = 100_000
    """the replay memory buffer size"""
    learning_starts: int = 1_000
    """timestep to start learning"""
    batch_size: int = 64
    """the batch size of samples from the replay memory"""
    gamma: float = 0.99
    """the discount factor gamma"""
    target_update_interval: int = 10
    """the timesteps it takes to update the target network"""
    train_freq: int = 256
    """collect this many steps between training phases"""
    gradient_steps: int = 128
    """gradient steps per training phase"""
    exploration_fraction: float = 0.16
    """the fraction of `total-timesteps` it takes from start-e to end-e"""
    exploration_final_eps: float = 0.04
    """the ending epsilon for exploration"""
    net_arch: tuple[int, ...] = (256, 256)
    """hidden layer sizes of the Q-network"""

    # PPO (--algo ppo): the paper's Table 4 PPO column
    ppo_n_steps: int = 128
    """steps per env per rollout (the horizon)"""
    ppo_n_epochs: int = 4
    """epochs over each rollout"""
    ppo_n_minibatches: int = 4
    """minibatches per epoch (batch size = num-envs x n-steps / n-minibatches)"""
    ppo_clip_range: float = 0.2
    """the surrogate's clip range"""
    ppo_gae_lambda: float = 0.95
    """GAE's lambda"""
    ppo_vf_coef: float = 0.25
    """the value loss coefficient"""
    ppo_ent_coef: float = 0.0
    """the entropy coefficient"""
    ppo_max_grad_norm: float = 0.5
    """gradient-norm clip"""
    ppo_normalize: bool = True
    """normalise observations and rewards (VecNormalize, both clipped at 5)"""
    ppo_net_arch: tuple[int, ...] = (256, 256)
    """hidden sizes of the actor and of the critic (separate networks, leaky ReLU)"""

    # CBD
    cbd: bool = True
    """CBDDQN when on; Stable-Baselines3's own DQN when off (`--no-cbd`)"""
    n_categories: int = 16
    """number of conceptual categories"""
    beta_start: float = 0.0
    """β at the start of training"""
    beta_final: float = 0.5
    """β after `beta-fraction` of training"""
    beta_fraction: float = 0.5
    """fraction of training over which β moves from start to final"""
    beta_schedule: str = "linear"
    """linear, cosine, exponential or constant"""
    smoothing: str = "softmax"
    """q over Q⁻(s'): max, softmax, clipped_max, clipped_softmax, bayesian"""
    temperature: float = 1.0
    """the smoothing's temperature"""
    prior_state: str = "next"
    """P_k at the category of s' (next) or of s (current)"""
    belief_forgetting: float = 1.0
    """per-pair forgetting factor of the action counts, in (0, 1]"""
    cbd_warmup: int = 1_000
    """observations before the first k-means fit"""
    cbd_refit_every: int = 10_000
    """observations between k-means refits"""


def build_ppo(args: Args, env: VecEnv, device: str) -> PPO:
    """SB3's PPO with the ``--ppo-*`` settings (separate actor and critic MLPs)."""
    arch = list(args.ppo_net_arch)
    return PPO(
        "MlpPolicy",
        env,
        learning_rate=args.learning_rate,
        n_steps=args.ppo_n_steps,
        batch_size=args.num_envs * args.ppo_n_steps // args.ppo_n_minibatches,
        n_epochs=args.ppo_n_epochs,
        gamma=args.gamma,
        gae_lambda=args.ppo_gae_lambda,
        clip_range=args.ppo_clip_range,
        ent_coef=args.ppo_ent_coef,
        vf_coef=args.ppo_vf_coef,
        max_grad_norm=args.ppo_max_grad_norm,
        normalize_advantage=True,
        policy_kwargs={"net_arch": {"pi": arch, "vf": arch}, "activation_fn": torch.nn.LeakyReLU},
        seed=args.seed,
        device=device,
        verbose=0,
    )


def build_model(args: Args, env: VecEnv, device: str) -> DQN | PPO:
    if args.algo == "ppo":
        return build_ppo(args, env, device)
    dqn_kwargs: dict[str, Any] = dict(
        learning_rate=args.learning_rate,
        buffer_size=args.buffer_size,
        learning_starts=args.learning_starts,
        batch_size=args.batch_size,
        gamma=args.gamma,
        target_update_interval=args.target_update_interval,
        train_freq=args.train_freq,
        gradient_steps=args.gradient_steps,
        exploration_fraction=args.exploration_fraction,
        exploration_final_eps=args.exploration_final_eps,
        policy_kwargs={"net_arch": list(args.net_arch)},
        seed=args.seed,
        device=device,
        verbose=0,
    )
    if not args.cbd:
        return DQN("MlpPolicy", env, **dqn_kwargs)
    return CBDDQN(
        "MlpPolicy",
        env,
        n_categories=args.n_categories,
        beta_start=args.beta_start,
        beta_final=args.beta_final,
        beta_fraction=args.beta_fraction,
        beta_schedule=args.beta_schedule,
        smoothing=args.smoothing,
        temperature=args.temperature,
        prior_state=args.prior_state,
        belief_forgetting=args.belief_forgetting,
        store_kwargs={"warmup": args.cbd_warmup, "refit_every": args.cbd_refit_every},
        **dqn_kwargs,
    )


def check_args(args: Args) -> None:
    """Reject settings this runner cannot run, before anything is written."""
    if args.threads < 0:
        raise ValueError(f"--threads must be >= 0, got {args.threads}")
    if args.algo == "ppo":
        if args.cbd:
            raise ValueError("--algo ppo runs SB3's PPO only: pass --no-cbd")
        counts = (args.num_envs, args.ppo_n_steps, args.ppo_n_epochs, args.ppo_n_minibatches)
        if min(counts) < 1:
            raise ValueError("--num-envs, --ppo-n-steps, --ppo-n-epochs, --ppo-n-minibatches >= 1")
        if (args.num_envs * args.ppo_n_steps) % args.ppo_n_minibatches:
            raise ValueError("--num-envs x --ppo-n-steps must divide by --ppo-n-minibatches")


def normalization(args: Args) -> dict[str, Any] | None:
    """VecNormalize's settings for PPO with ``--ppo-normalize`` (both clipped at 5), else None."""
    if args.algo == "ppo" and args.ppo_normalize:
        return {"clip_obs": 5.0, "clip_reward": 5.0, "gamma": args.gamma}
    return None


def make_eval_env(args: Args, video_dir: str | None = None) -> VecEnv:
    """One env on its own seeds (it never shares episodes with training); for a normalised PPO
    it reads the training statistics (synced before each evaluation) and leaves rewards raw."""
    env = make_env(args.env_id, args.seed + 10_000, 1, video_dir=video_dir)
    norm = normalization(args)
    if norm is None:
        return env
    return VecNormalize(env, training=False, norm_reward=False, **norm)


def make_train_env(args: Args) -> VecEnv:
    env = make_env(args.env_id, args.seed, args.num_envs)
    norm = normalization(args)
    return env if norm is None else VecNormalize(env, **norm)


def main(args: Args) -> dict[str, Any]:
    check_args(args)
    variant = "ppo" if args.algo == "ppo" else "cbddqn" if args.cbd else "dqn"
    env_name = args.env_id.replace("/", "-")
    run_name = args.run_name or f"{env_name}__sb3_{variant}__{args.seed}__{int(time.time())}"
    run_dir = os.path.join(args.output_dir, run_name)
    os.makedirs(run_dir, exist_ok=True)
    write_config(run_dir, {**asdict(args), "variant": variant, "run_name": run_name})
    if args.track:
        import wandb  # optional dependency

        wandb.init(
            project=args.wandb_project_name,
            sync_tensorboard=True,
            config=vars(args),
            name=run_name,
            save_code=True,
        )

    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.threads > 0:
        # torch's OpenMP workers spin while they wait: two runs of two threads on two cores
        # slow each other many times over, one thread each does not (docs/speed.md).
        torch.set_num_threads(args.threads)
    device = "cuda" if args.cuda and torch.cuda.is_available() else "cpu"
    env = make_train_env(args)
    eval_env = make_eval_env(args)
    model = build_model(args, env, device)
    # SB3's own keys (train/loss, cbd/*, rollout/*) go to TensorBoard beside ours.
    model.set_logger(configure(os.path.join(run_dir, "sb3"), ["tensorboard"]))
    callback = MetricsCallback(args, run_dir, eval_env, hyperparameters=asdict(args))
    model.learn(args.total_timesteps, callback=callback, progress_bar=sys.stdout.isatty())

    if args.capture_video:
        eval_env.close()
        callback.eval_env = make_eval_env(args, video_dir=os.path.join(run_dir, "videos"))
    final = callback.evaluate(final=True)
    sps = callback.sps()
    callback.close()
    if args.save_model:
        save_model_files(model, run_dir)
    env.close()
    callback.eval_env.close()
    write_done(run_dir, int(model.num_timesteps), final, sps)  # the scripts' DONE schema
    if not sys.stdout.isatty():
        print(f"{run_name}: final eval return {final:.1f}, {sps:.0f} steps/s")
    return {"run_dir": run_dir, "final_eval": final, "sps": sps}


# Old field -> new field: the scripts' names for the same store knobs. The old flags still parse
# for one release, hidden from --help, with a note each (as cleanrl_cbd.utils.renamed does for
# the scripts).
RENAMED = {"belief_warmup": "cbd_warmup", "refit_every": "cbd_refit_every"}


def parse_args(argv: list[str] | None = None) -> Args:
    """The ``Args`` of a command line; each old flag name is replaced by its new one, with a
    note on stderr.

    Example:
        >>> args = parse_args(["--belief-warmup", "64", "--cbd-refit-every=128"])
        >>> args.cbd_warmup, args.cbd_refit_every
        (64, 128)
    """
    renamed = {as_flag(old): as_flag(new) for old, new in RENAMED.items()}
    tokens = []
    for token in sys.argv[1:] if argv is None else argv:
        name, sep, value = token.partition("=")
        new = renamed.get(name.replace("_", "-")) if token.startswith("--") else None
        if new is not None:
            print(
                f"note: {name} is deprecated and goes in the next release; use {new}",
                file=sys.stderr,
            )
            token = new + sep + value
        tokens.append(token)
    return tyro.cli(Args, args=tokens)


if __name__ == "__main__":
    main(parse_args())
