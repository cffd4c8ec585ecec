"""What the three scripts share that is not the algorithm, written once (cf. CleanRL's
``cleanrl_utils``): the shared flags, the run folder, config and metric logging (jsonl,
TensorBoard, wandb), seeding, pixel and Atari preprocessing, episode bookkeeping of vector envs,
replay buffers and ``model.pt`` saving. The command line itself (parsing, checks, one-line
errors), progress lines and ``--eval-only``'s model files are in ``cleanrl_cbd/utils``.

Example:
    >>> RunArgs().threads
    1
"""

from __future__ import annotations

import json
import os
import random
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, is_dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from cbd_wrappers.features import is_image_space
from cleanrl_cbd.utils.cli import import_package, parse_env_kwargs
from cleanrl_cbd.utils.progress import summary_line

# ---------------------------------------------------------------- the shared flags


@dataclass
class RunArgs:
    """The flags every script shares and that are not the algorithm: seeding, device, logging,
    output, the env's keyword arguments, checkpoints and evaluation of a saved model. A script's
    Args subclasses it (tyro lists these first)."""

    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, cuDNN runs deterministically (torch.backends.cudnn.deterministic)"""
    cuda: bool = True
    """if toggled, cuda will be used when available"""
    threads: int = 1
    """torch intra-op threads (0: one per core); one keeps a run at speed beside other runs"""
    track: bool = False
    """if toggled, track the run with Weights and Biases (pip install "cbd-rl[wandb]")"""
    wandb_project_name: str = "cbd-rl"
    """the wandb project's name"""
    wandb_entity: str | None = None
    """the entity (team) of the wandb project"""
    capture_video: bool = False
    """whether to record videos of the agent (first env) into <run>/videos"""
    save_model: bool = False
    """whether to save model.pt (network weights) and beliefs.npz into the run folder"""
    output_dir: str = "runs"
    """the folder that holds the run folders"""
    run_name: str | None = None
    """the run folder's name (None: <env>__<variant>__<seed>__<time>)"""
    env_kwargs: str = "{}"
    """JSON object of keyword arguments for gym.make (training, evaluation and video envs)"""
    progress: bool = True
    """show a progress bar on a terminal, or plain progress lines when stdout is not one"""
    log_progress_every: int = 0
    """env steps between the plain progress lines (0: every 10% of the run)"""
    checkpoint_every: int = 0
    """env steps between checkpoints into <run>/checkpoints (0: none); see --resume"""
    resume: str | None = None
    """a run folder to continue from its last checkpoint, with the flags it was started with"""
    eval_only: bool = False
    """only evaluate the model of --load-model, on the env it was trained on, and exit"""
    load_model: str | None = None
    """a model.pt for --eval-only (the beliefs.npz beside it is read too)"""


@dataclass
class AblationArgs:
    """The ablations of the fair trial (benchmarks/PROTOCOL.md), for scripts with a store."""

    cbd_ablation: Literal["none", "uniform-prior", "shuffled-categories"] = "none"
    """ablation of CBD: uniform priors, or a random category for each observation"""


# ---------------------------------------------------------------- seeding and device


def seed_everything(seed: int, torch_deterministic: bool = True, threads: int = 1) -> None:
    """Python's, numpy's global and torch's RNGs; cuDNN determinism; torch threads (0: keep).

    It also flushes denormal floats to zero on the CPU: Adam's first moments of dead ReLU units
    decay into the denormal range (over half of a 256-256 Q-network's after 20k CartPole steps),
    and arithmetic on denormals is many times slower, so the optimizer step slowed as training
    went on. Values below 1.2e-38 change no update that matters.
    """
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 (libraries that still draw from the global RNG)
    torch.manual_seed(seed)
    torch.set_flush_denormal(True)
    torch.backends.cudnn.deterministic = torch_deterministic
    if threads > 0:
        torch.set_num_threads(threads)


class OneThread:
    """Run a block on one intra-op torch thread, then give torch back its thread count.

    Acting and evaluation forward a few observations at a time. An MLP's products are then too
    small to share, and with two threads each one waits for torch's second thread, which on
    busy cores is often descheduled: a 256-256 Q-network's one-row forward took 0.5-3 ms on two
    threads and 0.1 ms on one while other runs kept both cores busy, and about the same either
    way on a quiet machine (``benchmarks/results/speed-checks/acting-one-thread.md``). Training
    batches keep every thread, and so do convolutions on frames (``enabled=False``), which are
    big enough to share. Setting the count costs under a microsecond. One instance may be
    entered again and again (a script builds one before its loop), but not while it is inside.

    Example:
        >>> n = torch.get_num_threads()
        >>> with OneThread():
        ...     inside = torch.get_num_threads()
        >>> inside, torch.get_num_threads() == n
        (1, True)
    """

    __slots__ = ("_enabled", "_saved")

    def __init__(self, enabled: bool = True) -> None:
        self._enabled = enabled
        self._saved = 1

    def __enter__(self) -> None:
        self._saved = torch.get_num_threads() if self._enabled else 1
        if self._saved != 1:
            torch.set_num_threads(1)

    def __exit__(self, *exc: object) -> None:
        if self._saved != 1:
            torch.set_num_threads(self._saved)


def pick_device(cuda: bool) -> torch.device:
    return torch.device("cuda" if cuda and torch.cuda.is_available() else "cpu")


def headless_rendering(capture_video: bool) -> None:
    """Without a display, MuJoCo renders videos only through EGL (or OSMesa), and it reads its
    back end when it is first imported: call this before any env is made."""
    if capture_video and "DISPLAY" not in os.environ and "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl"


# ---------------------------------------------------------------- run folder and logging


class MetricLogger:
    """Each record goes to TensorBoard (numbers only) and as one JSON line to ``metrics.jsonl``.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     logger = MetricLogger(d)
        ...     logger.log(10, {"charts/SPS": 100})
        ...     logger.close()
        ...     open(os.path.join(d, "metrics.jsonl")).read().strip()
        '{"step": 10, "charts/SPS": 100}'
    """

    def __init__(
        self,
        run_dir: str,
        hyperparameters: Mapping[str, Any] | None = None,
        purge_step: int | None = None,
        truncate_at: int | None = None,
    ) -> None:
        """``purge_step`` and ``truncate_at`` resume a run: TensorBoard drops the events from
        ``purge_step`` on and ``metrics.jsonl`` is cut back to ``truncate_at`` bytes."""
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(run_dir, purge_step=purge_step)
        if hyperparameters:
            rows = "\n".join(f"|{k}|{v}|" for k, v in hyperparameters.items())
            self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + rows)
        path = os.path.join(run_dir, "metrics.jsonl")
        if truncate_at is not None:
            if not os.path.isfile(path) or os.path.getsize(path) < truncate_at:
                raise ValueError(f"{path} is shorter than the checkpoint's position {truncate_at}")
            os.truncate(path, truncate_at)
        self.file = open(path, "a", encoding="utf-8")  # noqa: SIM115

    def sync(self) -> int:
        """Flush both logs to disk; returns the byte offset of ``metrics.jsonl`` (a checkpoint's
        metric position)."""
        self.file.flush()
        os.fsync(self.file.fileno())
        self.writer.flush()
        return self.file.tell()

    def log(self, step: int, values: Mapping[str, Any]) -> None:
        for key, value in values.items():
            if isinstance(value, int | float | np.number) and not isinstance(value, bool):
                self.writer.add_scalar(key, value, step)
        record = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in values.items()}
        self.file.write(json.dumps({"step": int(step), **record}) + "\n")

    def close(self) -> None:
        self.file.close()
        self.writer.close()


def start_run(
    args: Any, default_name: str, extra_config: Mapping[str, Any] | None = None
) -> tuple[str, MetricLogger]:
    """Create ``<output_dir>/<run_name>``, write ``config.json``, start wandb if ``--track``.

    ``args`` is the script's dataclass; it must have ``output_dir``, ``run_name``, ``track``,
    ``wandb_project_name`` and ``wandb_entity``. Returns (run folder, metric logger).
    """
    config = asdict(args) if is_dataclass(args) else dict(vars(args))
    if getattr(args, "resume", None):  # the run's own folder, config.json as it was written
        from cleanrl_cbd import checkpoint

        run_dir = args.resume
        manifest = checkpoint.read_manifest(run_dir, None)
        offset = manifest["metrics_offset"]
        return run_dir, MetricLogger(run_dir, None, int(manifest["step"]), offset)
    run_name = args.run_name or default_name
    run_dir = os.path.join(args.output_dir, run_name)
    try:
        os.makedirs(run_dir, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create the run folder {run_dir!r}: {exc.strerror}") from None
    meta = {"run_name": run_name, "torch": torch.__version__, "gymnasium": gym.__version__}
    with open(os.path.join(run_dir, "config.json"), "w", encoding="utf-8") as fh:
        json.dump({**config, **meta, **dict(extra_config or {})}, fh, indent=2)
    if args.track:
        try:
            import wandb
        except ImportError as exc:
            raise ImportError('--track needs wandb: pip install "cbd-rl[wandb]"') from exc
        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=config,
            name=run_name,
            save_code=True,
        )
    return run_dir, MetricLogger(run_dir, config)


def finish_run(run_dir: str, summary: Mapping[str, Any], track: bool = False) -> None:
    """Write the ``DONE`` marker (the benchmark runner treats a run as finished only then) and
    print the run's summary line (``eval/episodic_return`` and ``charts/SPS`` of ``summary``)."""
    with open(os.path.join(run_dir, "DONE"), "w", encoding="utf-8") as fh:
        fh.write(json.dumps(dict(summary)) + "\n")
    print(summary_line(run_dir, summary), flush=True)
    if track:
        import wandb

        wandb.finish()


def run_timestamp() -> int:
    return int(time.time())


class SectionTimer:
    """Wall-clock seconds per named section of a loop, for the ``perf/<section>_s`` record.

    ``lap(name)`` adds the time since the previous ``lap`` (or ``start``) to ``name``, so a loop
    body is timed with one line per section and no nesting.

    Example:
        >>> timer = SectionTimer()
        >>> timer.lap("env")
        >>> list(timer.record())
        ['perf/env_s']
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.last = time.perf_counter()

    def start(self) -> None:
        self.last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self.last
        self.last = now

    def record(self) -> dict[str, float]:
        return {f"perf/{name}_s": seconds for name, seconds in self.seconds.items()}


# ---------------------------------------------------------------- vector-env bookkeeping


class EpisodeLog:
    """Logs one point per finished episode, for every env (none dropped on a shared step).

    It reads the vector ``RecordEpisodeStatistics`` layout (``info["episode"]`` with the
    ``info["_episode"]`` mask) and keeps the last ``window`` returns for the progress bar.
    """

    def __init__(self, logger: MetricLogger, window: int = 20) -> None:
        self.logger, self.window = logger, window
        self.recent: list[float] = []

    def record(self, step: int, info: Mapping[str, Any]) -> None:
        if "_episode" not in info:
            return
        for i in np.flatnonzero(info["_episode"]):
            ret, length = float(info["episode"]["r"][i]), int(info["episode"]["l"][i])
            self.recent = (self.recent + [ret])[-self.window :]
            self.logger.log(step, {"charts/episodic_return": ret, "charts/episodic_length": length})

    @property
    def recent_mean(self) -> float:
        # Plain Python: numpy's call overhead on 20 numbers is most of a fast env's step.
        return sum(self.recent) / len(self.recent) if self.recent else float("nan")

    def postfix(self, last_eval: float) -> dict[str, str]:
        """The progress bar's text: the recent training return and the last evaluation."""
        return {"ret": f"{self.recent_mean:.1f}", "eval": f"{last_eval:.1f}"}


def first_episode_returns(
    envs: gym.vector.VectorEnv, policy: Any, seed: int | None = None
) -> list[float]:
    """Step ``envs`` with ``policy(obs) -> actions`` until every env has finished an episode.

    Returns each env's first episode return, read from the vector ``RecordEpisodeStatistics``
    layout (so the raw score, whatever reward wrappers sit inside); later episodes of envs that
    finish early are ignored. The caller bounds the episode length (``TimeLimit``). Envs
    without the statistics wrapper get one for this call.
    """
    layer: Any = envs
    while not isinstance(layer, gym.wrappers.vector.RecordEpisodeStatistics):
        if not isinstance(layer, gym.vector.VectorWrapper):
            envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
            break
        layer = layer.env
    returns = np.full(envs.num_envs, np.nan)
    obs, _ = envs.reset(seed=seed)
    while np.isnan(returns).any():
        obs, _, _, _, info = envs.step(policy(obs))
        for i in np.flatnonzero(info.get("_episode", [])):
            if np.isnan(returns[i]):
                returns[i] = info["episode"]["r"][i]
    return returns.tolist()


def true_next_obs(next_obs: np.ndarray, info: Mapping[str, Any], dtype: Any = None) -> np.ndarray:
    """``next_obs`` with the true last observation of every env whose episode ended this step.

    Under SAME_STEP autoreset ``next_obs`` already holds the reset observation of those envs;
    the last one is ``info["final_obs"]`` (used to bootstrap truncations).
    """
    real = np.array(next_obs, dtype=dtype, copy=True)
    if "_final_obs" in info:
        for i in np.flatnonzero(info["_final_obs"]):
            real[i] = info["final_obs"][i]
    return real


# ---------------------------------------------------------------- envs and pixels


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


def import_ale() -> Any:
    """``ale_py`` with its ``ALE/<Game>-v5`` ids registered, or a clear ``MissingPackage``."""
    ale_py = import_package("ale_py", "an Atari env")
    gym.register_envs(ale_py)
    return ale_py


def make_atari_env(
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
    not end the episode (the caller decides what it means). ``video_dir`` records videos;
    ``max_episode_steps`` adds a ``TimeLimit`` in agent steps; ``env_kwargs`` go to ``gym.make``.

    Example:
        >>> make_atari_env("ALE/Pong-v5").observation_space.shape
        (4, 84, 84)
    """
    import_ale()
    render_mode = "rgb_array" if video_dir else None
    env = gym.make(env_id, frameskip=1, render_mode=render_mode, **dict(env_kwargs or {}))
    if video_dir:
        env = gym.wrappers.RecordVideo(env, video_dir)
    env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4)
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)
    return gym.wrappers.FrameStackObservation(env, frame_stack)


def atari_vector_env(
    args: Any, n: int, video_dir: str | None = None, max_steps: int | None = None
) -> gym.vector.VectorEnv:
    """``n`` games of ``args.env_id`` with ``--env-kwargs`` (the first recorded into
    ``video_dir``), Sync or Async (``args.async_envs``), with SAME_STEP autoreset (a truncation
    bootstrap needs ``final_obs``) and statistics on the raw score."""
    kwargs = parse_env_kwargs(args.env_kwargs)
    videos = [video_dir] + [None] * (n - 1)
    fns = [lambda v=v: make_atari_env(args.env_id, v, max_steps, env_kwargs=kwargs) for v in videos]
    async_envs = args.async_envs
    mode = gym.vector.AutoresetMode.SAME_STEP
    vector_cls = gym.vector.AsyncVectorEnv if async_envs else gym.vector.SyncVectorEnv
    return gym.wrappers.vector.RecordEpisodeStatistics(vector_cls(fns, autoreset_mode=mode))


# ---------------------------------------------------------------- env construction and replay


def save_model(run_dir: str, model: Mapping[str, Any], store: Any = None) -> str:
    """Write ``model.pt`` (state_dicts and plain data: no pickle needed to load it) and, with a
    belief store, ``beliefs.npz``. Returns the path of ``model.pt``."""
    path = os.path.join(run_dir, "model.pt")
    torch.save(dict(model), path)
    if store is not None:
        store.save(os.path.join(run_dir, "beliefs.npz"))
    print(f"model saved to {path}")
    return path


def env_thunk(
    env_id: str,
    seed: int,
    idx: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    frame_stack: int = 4,
    video_dir: str | None = None,
) -> Callable[[], gym.Env]:
    """A thunk for a vector env: ``gym.make(env_id, **env_kwargs)``, a video of env ``idx == 0``
    into ``video_dir`` (None: no video), image observations through :func:`preprocess_pixels`,
    a seeded action space.

    Example:
        >>> env_thunk("CartPole-v1", seed=0)().observation_space.shape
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


def build_vector_env(
    fns: list[Callable[[], gym.Env]], env_id: str, kind: str = "auto"
) -> gym.vector.VectorEnv:
    """``SyncVectorEnv`` or ``AsyncVectorEnv`` of ``fns``, with SAME_STEP autoreset.

    SAME_STEP puts the true last observation in ``info["final_obs"]`` (truncations can be
    bootstrapped from it) and never returns a reset-step transition. ``kind`` is "sync", "async"
    or "auto": async only for ids that allow one instance per process (the MetaDrive maps).
    """
    from cbd_wrappers.envs import one_instance_per_process

    mode = gym.vector.AutoresetMode.SAME_STEP
    if kind == "async" or (kind == "auto" and one_instance_per_process(env_id)):
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode)
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


def ring_rows(pos: int, n: int, size: int) -> slice | np.ndarray:
    """The rows ``pos, pos + 1, ...`` of ``n`` new entries in a ring of ``size``: a slice unless
    they wrap (basic slicing is several times cheaper per step than an index array)."""
    if pos + n <= size:
        return slice(pos, pos + n)
    return (pos + np.arange(n)) % size


class DiscreteReplayBuffer:
    """Ring buffer of (obs, action index, reward, next_obs, terminated) for any number of envs.

    The arrays are allocated once, in the observation space's dtype (uint8 for frames), so
    memory is bounded by ``size`` and does not grow with the number of steps.

    Example:
        >>> rb = DiscreteReplayBuffer(4, spaces.Box(-1, 1, (2,), np.float32))
        >>> rb.add(np.zeros((3, 2)), np.ones((3, 2)), np.array([0, 1, 0]), np.ones(3), np.zeros(3))
        >>> len(rb), bool(rb.sample_idx(5, np.random.default_rng(0)).max() < 3)
        (3, True)
    """

    def __init__(self, size: int, obs_space: spaces.Space[Any]) -> None:
        shape = tuple(obs_space.shape or ())
        dtype = obs_space.dtype if obs_space.dtype is not None else np.float32
        self.size, self.pos, self.full = size, 0, False
        self.obs = np.zeros((size, *shape), dtype=dtype)
        self.next_obs = np.zeros((size, *shape), dtype=dtype)
        self.actions = np.zeros(size, dtype=np.int64)
        self.rewards = np.zeros(size, dtype=np.float32)
        self.terminated = np.zeros(size, dtype=np.float32)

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
        idx = ring_rows(self.pos, len(obs), self.size)
        self.obs[idx], self.next_obs[idx], self.actions[idx] = obs, next_obs, actions
        self.rewards[idx], self.terminated[idx] = rewards, terminated
        self.full = self.full or self.pos + len(obs) >= self.size
        self.pos = int((self.pos + len(obs)) % self.size)

    def sample_idx(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """``batch_size`` uniform indices of stored transitions, from the caller's generator."""
        return rng.integers(0, len(self), size=batch_size)

    def state_dict(self) -> dict[str, Any]:
        """The filled part of the buffer and its position (a checkpoint's replay data)."""
        n = len(self)
        names = ("obs", "next_obs", "actions", "rewards", "terminated")
        return {"pos": self.pos, "full": self.full} | {k: getattr(self, k)[:n] for k in names}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        _load_rows(self, state, ("obs", "next_obs", "actions", "rewards", "terminated"))
        self.pos, self.full = int(state["pos"]), bool(state["full"])


def _load_rows(buffer: Any, state: Mapping[str, Any], names: Iterable[str]) -> None:
    """Copy saved rows into a buffer's arrays, checking that the shapes fit."""
    for name in names:
        rows, target = np.asarray(state[name]), getattr(buffer, name)
        if rows.shape[1:] != target.shape[1:] or len(rows) > len(target):
            raise ValueError(
                f"replay buffer {name} has shape {rows.shape}, not (<= {target.shape})"
            )
        target[: len(rows)] = rows


class ContinuousReplayBuffer:
    """Fixed-size numpy ring buffer of float32 transitions with its own generator (it does not
    touch the global RNG), for continuous actions.

    Example:
        >>> rb = ContinuousReplayBuffer(4, (2,), 1, seed=0, device="cpu")
        >>> rb.add(np.zeros((3, 2)), np.ones((3, 2)), np.zeros((3, 1)), np.ones(3), np.zeros(3))
        >>> rb.size, tuple(rb.sample(5).obs.shape)
        (3, (5, 2))
    """

    NAMES = ("obs", "next_obs", "actions", "rewards", "terminations")

    def __init__(
        self, capacity: int, obs_shape: tuple[int, ...], act_dim: int, seed: int, device: Any
    ) -> None:
        self.capacity, self.device = int(capacity), device
        obs_rows = (self.capacity, *obs_shape)
        self.obs, self.next_obs = np.zeros(obs_rows, np.float32), np.zeros(obs_rows, np.float32)
        self.actions = np.zeros((self.capacity, act_dim), dtype=np.float32)
        self.rewards, self.terminations = np.zeros((2, self.capacity), np.float32)
        self.pos, self.size = 0, 0
        self.rng = np.random.default_rng(seed)

    def add(self, obs: Any, next_obs: Any, actions: Any, rewards: Any, terminations: Any) -> None:
        n = len(obs)
        idx = ring_rows(self.pos, n, self.capacity)
        self.obs[idx], self.next_obs[idx] = obs, next_obs
        self.actions[idx] = np.asarray(actions).reshape(n, -1)
        self.rewards[idx], self.terminations[idx] = rewards, terminations
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int) -> Any:
        """Tensors on the device, plus the host observations (``obs_np``, ``next_obs_np``)."""
        from types import SimpleNamespace

        idx = self.rng.integers(0, self.size, size=batch_size)
        host = {name: getattr(self, name)[idx] for name in self.NAMES}
        batch = {name: torch.as_tensor(x, device=self.device) for name, x in host.items()}
        return SimpleNamespace(obs_np=host["obs"], next_obs_np=host["next_obs"], **batch)

    def state_dict(self) -> dict[str, Any]:
        """The filled part, the position and the generator (a checkpoint's replay data)."""
        rows = {name: getattr(self, name)[: self.size] for name in self.NAMES}
        return {"pos": self.pos, "size": self.size, "rng": self.rng} | rows

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        _load_rows(self, state, self.NAMES)
        self.pos, self.size = int(state["pos"]), int(state["size"])
        self.rng.bit_generator.state = state["rng"]
