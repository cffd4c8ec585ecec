"""Each script's own checks of its flags, its env and its model file, all made before anything
is written (``cleanrl_cbd.utils.cli`` turns what they raise into one line and exit status 2).

Two functions per script: ``check_<script>_flags`` checks the algorithm's flags (CBDPPO's also
fills in its derived sizes) and ``validate_<script>`` checks everything, making one env to see
its spaces. The store's flags follow the store's own rules (``BeliefStore.check_settings``, via
:func:`~cleanrl_cbd.utils.cli.check_store_flags`) and the flags every script shares those of
:func:`~cleanrl_cbd.utils.cli.check_run_flags`. A script's ``main`` calls its ``validate`` too,
so that a run started from Python writes nothing for bad input either.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cbd_wrappers.features import is_image_space
from cleanrl_cbd.utils.cli import (
    check_env_id,
    check_run_flags,
    check_store_flags,
    env_spaces,
    import_ale,
    parse_env_kwargs,
    require_above_zero,
    require_non_negative,
    require_positive,
    require_unit,
)
from cleanrl_cbd.utils.models import check_model


def headless_rendering(capture_video: bool) -> None:
    """Without a display, MuJoCo renders videos only through EGL (or OSMesa), and it reads its
    back end when it is first imported: call this before any env is made."""
    if capture_video and "DISPLAY" not in os.environ and "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl"


# ---------------------------------------------------------------- cbd_dqn


def check_dqn_flags(args: Any) -> None:
    """cbd_dqn's flags; each message names the flag."""
    require_positive(args, "total_timesteps", "num_envs", "buffer_size", "batch_size")
    require_positive(args, "train_frequency", "gradient_steps", "target_network_frequency")
    require_positive(args, "eval_episodes", "top_k", "log_every", "frame_stack")
    require_unit(args, "beta_start", "beta_final", "start_e", "end_e", "gamma")
    fractions = ("exploration_fraction", "beta_fraction", "temperature_fraction", "tau")
    require_unit(args, *fractions, open_left=True)
    require_non_negative(args, "learning_starts", "eval_every")
    require_above_zero(args, "learning_rate", "max_grad_norm")
    check_store_flags(args)  # the store's own rules, also with --no-cbd
    if args.smoothing != "max" and not (args.temperature_start > 0 and args.temperature_final > 0):
        raise ValueError("--temperature-start and --temperature-final must be > 0")
    if args.smoothing == "clipped_max" and max(args.temperature_start, args.temperature_final) > 1:
        raise ValueError("clipped_max uses the temperature as τ in [0, 1]")
    if args.batch_size > args.buffer_size:
        raise ValueError("--batch-size must not exceed --buffer-size")
    if not args.hidden_sizes or min(args.hidden_sizes) < 1:
        raise ValueError(f"--hidden-sizes must be positive, got {args.hidden_sizes}")
    if args.munchausen:  # without it its flags are unused, as in CleanRL: no check
        check_munchausen_flags(args)


def check_munchausen_flags(args: Any) -> None:
    """``--munchausen``: a DQN baseline target (M-DQN) whose policy is softmax(Q⁻/τ)."""
    if args.cbd:
        raise ValueError("--munchausen needs --no-cbd: CBD with Munchausen targets is not defined")
    if args.double:
        why = "M-DQN's policy softmax(Q⁻/τ) comes from the target network"
        raise ValueError(f"--munchausen is incompatible with --double: {why}")
    if args.smoothing != "max":
        raise ValueError("--munchausen uses its own softmax(Q⁻/τ): --smoothing must stay max")
    require_unit(args, "munchausen_alpha")
    require_above_zero(args, "munchausen_tau")
    clip = args.munchausen_clip
    if not (math.isfinite(clip) and clip < 0):
        raise ValueError(f"--munchausen-clip (l₀) must be finite and < 0, got {clip}")


def validate_dqn(args: Any, make_env: Callable[..., Callable[[], gym.Env]]) -> None:
    """Everything cbd_dqn checks before it writes: flags, env id, spaces, model file.

    ``make_env`` is the script's own (``make_env(env_id, seed, index, env_kwargs, frame_stack)``
    returning a thunk), so the spaces checked are those its run will make.
    """
    check_run_flags(args)
    check_dqn_flags(args)
    env = args.env_id
    if env.startswith("ALE/"):  # frames would pass the space checks, not the Atari protocol
        raise ValueError(f"cbd_dqn does not run Atari: use cbd_ppo_atari.py for {env}")
    make = make_env(env, 0, 0, parse_env_kwargs(args.env_kwargs), args.frame_stack)
    obs, act = env_spaces(make, env)
    if not isinstance(act, spaces.Discrete):
        use = f"{type(act).__name__}: use cbd_sac_continuous.py"
        raise TypeError(f"cbd_dqn needs a Discrete action space, {env} has {use}")
    if not isinstance(obs, spaces.Box | spaces.Discrete):
        fix = "flatten them (gymnasium.wrappers.FlattenObservation) in a registered env"
        raise TypeError(f"cbd_dqn needs Box or Discrete observations, {env} has {obs}: {fix}")
    if args.load_model:
        check_model(args, ["q_network"], "cbd_dqn")


# ---------------------------------------------------------------- cbd_sac_continuous


def check_sac_flags(args: Any) -> None:
    """cbd_sac_continuous's flags; each message names the flag."""
    require_positive(args, "total_timesteps", "num_envs", "batch_size", "policy_frequency")
    require_positive(args, "target_network_frequency")
    require_non_negative(args, "learning_starts", "eval_episodes", "eval_every")
    if args.total_timesteps < args.num_envs:
        raise ValueError("--total-timesteps must be >= --num-envs")
    if args.buffer_size < args.batch_size:
        raise ValueError("need --batch-size <= --buffer-size")
    require_unit(args, "beta_start", "beta_final", "gamma")
    require_unit(args, "beta_fraction", "tau", open_left=True)
    require_above_zero(args, "policy_lr", "q_lr", "alpha")
    check_store_flags(args)  # the store's own rules, also with --no-cbd


def validate_sac(args: Any) -> None:
    """Everything cbd_sac_continuous checks before it writes: flags, env id, spaces, model."""
    check_run_flags(args)
    check_sac_flags(args)
    headless_rendering(args.capture_video)  # before MuJoCo is first imported
    env = args.env_id
    kwargs = parse_env_kwargs(args.env_kwargs)
    obs, act = env_spaces(lambda: gym.make(env, **kwargs), env)
    if not isinstance(act, gym.spaces.Box):
        use = f"{type(act).__name__}: use cbd_dqn.py"
        raise TypeError(f"cbd_sac_continuous needs a Box action space, {env} has {use}")
    if not (np.isfinite(act.low).all() and np.isfinite(act.high).all()):
        raise ValueError(f"{env}'s action space {act} must be bounded (tanh squashing)")
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        fix = "flatten them"
        if is_image_space(obs):
            fix = "cbd_dqn.py takes images (CarRacing-v3: --env-kwargs '{\"continuous\": false}')"
        need = "cbd_sac_continuous needs vector (1-D Box) observations"
        raise TypeError(f"{need}, {env} has {obs}: {fix}")
    if args.load_model:
        check_model(args, ["actor"], "cbd_sac_continuous")


# ---------------------------------------------------------------- cbd_ppo_atari


def check_ppo_flags(args: Any) -> None:
    """cbd_ppo_atari's flags (each message names the flag); fills in the derived sizes."""
    if not args.env_id.startswith("ALE/"):
        raise ValueError(f"--env-id must be an Atari id (ALE/<Game>-v5), got {args.env_id!r}")
    import_ale()
    check_env_id(args.env_id)
    require_positive(args, "total_timesteps", "num_envs", "num_steps", "num_minibatches")
    require_positive(args, "update_epochs", "eval_max_steps")
    require_non_negative(args, "eval_episodes", "eval_every", "ent_coef", "vf_coef")
    require_unit(args, "beta_start", "beta_final", "gamma", "gae_lambda", "eval_epsilon")
    require_unit(args, "beta_fraction", open_left=True)
    require_above_zero(args, "learning_rate", "clip_coef", "max_grad_norm")
    check_store_flags(args)  # the store's own rules, also with --no-cbd
    if args.target_kl is not None:
        require_above_zero(args, "target_kl")
    if args.max_episode_steps is not None:
        require_positive(args, "max_episode_steps")
    args.batch_size = int(args.num_envs * args.num_steps)
    if args.batch_size % args.num_minibatches:
        raise ValueError(
            f"--num-envs * --num-steps ({args.batch_size}) must be divisible by "
            f"--num-minibatches ({args.num_minibatches})"
        )
    args.minibatch_size = args.batch_size // args.num_minibatches
    args.num_iterations = args.total_timesteps // args.batch_size
    if args.num_iterations < 1:
        raise ValueError(
            f"--total-timesteps ({args.total_timesteps}) must be at least one batch "
            f"(num_envs * num_steps = {args.batch_size})"
        )


def validate_ppo(args: Any) -> None:
    """Everything cbd_ppo_atari checks before it writes: flags, game, model file."""
    check_run_flags(args)
    check_ppo_flags(args)
    if args.load_model:
        check_model(args, ["agent"], "cbd_ppo_atari")
