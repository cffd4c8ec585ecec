"""Checkpoints and ``--resume``: what a run needs to continue as if it had never stopped.

A script says what its state is, a dict of live objects and plain values::

    live = {"q_network": q_network, "optimizer": optimizer, "rb": rb, "rng": rng, "pairs": pairs}
    ckpt = Checkpointer(run_dir, args, "cbd_dqn", logger)
    if args.resume:
        values = ckpt.resume(live, envs, store)      # loads the live objects in place
    ...
    if ckpt.due(global_step):
        ckpt.save(global_step, {**live, "global_step": global_step}, envs, store)

* Live objects are loaded in place: ``nn.Module`` and optimizers (``torch.save`` of plain state
  dicts, read back with ``torch.load(weights_only=True)``), tensors (SAC's log α), numpy
  generators, and anything with numpy ``state_dict()`` / ``load_state_dict()`` (the replay
  buffers, only their filled part). The executed pairs waiting to be credited to the store
  (``cbd_wrappers.pair_rows.PendingPairs``) are saved too. Plain values (ints, floats, lists,
  arrays) are returned.
* Every RNG is saved besides: Python's ``random``, numpy's global RNG, torch's CPU (and CUDA) RNG,
  each env's ``np_random`` and its spaces' RNGs.
* The envs: a ``SyncVectorEnv`` of classic-control, toy-text or MuJoCo envs (behind
  ``TimeLimit`` / ``OrderEnforcing`` / ``PassiveEnvChecker``) is captured whole (the physics
  state, ``_elapsed_steps``, the vector env's autoreset flags, ``RecordEpisodeStatistics``'
  running returns), so a resumed run is bit-identical. Other envs (ALE, Box2D, MetaDrive) cannot
  be captured: on resume the episodes in progress end as truncated and restart with seeds
  derived from the run's seed and step, which is printed and logged as a
  ``checkpoint/restarted_episodes`` record.
* The :class:`~cbd_wrappers.store.BeliefStore` is saved in its own npz format.
* The position of ``metrics.jsonl`` (its byte offset) is saved; on resume the file is truncated
  back to it and TensorBoard gets ``purge_step``.

Format (version :data:`VERSION`): ``<run>/checkpoints/step-<N>/`` holds ``tensors.pt``,
``arrays.npz``, ``state.json`` and ``beliefs.npz``; ``<run>/checkpoint.json`` is the manifest
(format, version, script, step, config, the folder and the SHA-256 of each file). Each file is
written under a temporary name, fsynced and renamed, and the manifest is replaced last, so a kill
at any moment leaves the previous checkpoint readable. Nothing is pickled. Version 3: the scripts
hold the store's waiting pairs themselves (no belief wrapper in the env chain), so a version-2
checkpoint would resume without them; older versions are refused by name before anything is
touched.

Example:
    >>> import tempfile, torch
    >>> with tempfile.TemporaryDirectory() as d:
    ...     net = torch.nn.Linear(2, 1)
    ...     ckpt = Checkpointer(d, {"seed": 1}, "demo", every=10)
    ...     ckpt.due(10), os.path.basename(ckpt.save(10, {"net": net, "step": 10}))
    ...     read_manifest(d, "demo")["step"]
    (True, 'step-000000000010')
    10
"""

from __future__ import annotations

import collections
import hashlib
import io
import json
import os
import random
import shutil
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import asdict, is_dataclass
from typing import Any, BinaryIO

import gymnasium as gym
import numpy as np
import torch

from cleanrl_cbd.utils.renamed import rename_config

FORMAT = "cbd-rl-checkpoint"
VERSION = 3
MANIFEST = "checkpoint.json"
FOLDER = "checkpoints"
FILES = ("tensors.pt", "arrays.npz", "state.json")
# Flags that may differ between a run and its resumption: they change nothing that is computed.
HARMLESS = frozenset(
    {"resume", "progress", "checkpoint_every", "track", "wandb_project_name", "wandb_entity"}
    | {"output_dir", "run_name", "log_progress_every"}
)
EXACT_ENV_MODULES = (
    "gymnasium.envs.classic_control",
    "gymnasium.envs.toy_text",
    "gymnasium.envs.mujoco",
)
EXACT_WRAPPERS = frozenset({"TimeLimit", "OrderEnforcing", "PassiveEnvChecker"})


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed (missing, corrupt, of another script or config)."""


# ---------------------------------------------------------------- atomic files


def fsync_dir(path: str) -> None:
    """Make a rename or a new file inside ``path`` durable (no-op where folders cannot be
    opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str, write: Callable[[BinaryIO], None]) -> None:
    """Write ``path`` through ``write(fh)`` so that it is either the old file or the new one:
    a temporary name in the same folder, fsync, ``os.replace``, fsync of the folder.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     atomic_write(os.path.join(d, "x"), lambda fh: fh.write(b"hi"))
        ...     open(os.path.join(d, "x"), "rb").read()
        b'hi'
    """
    folder = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(folder, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    fsync_dir(folder)


def sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _json_bytes(obj: Any) -> bytes:
    return json.dumps(obj, indent=1, sort_keys=True).encode()


# ---------------------------------------------------------------- values and live objects


def _is_torch_stateful(obj: Any) -> bool:
    return isinstance(obj, torch.nn.Module | torch.optim.Optimizer)


def _generator_state(gen: np.random.Generator) -> dict[str, Any]:
    return _plain(gen.bit_generator.state)


def _plain(obj: Any) -> Any:
    """numpy scalars and arrays inside a (bit generator) state -> JSON values."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


class _Packer:
    """Splits a state tree into JSON, numpy arrays (npz) and torch state dicts (``torch.save``)."""

    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}
        self.tensors: dict[str, Any] = {}

    def pack(self, obj: Any, path: str) -> Any:
        if _is_torch_stateful(obj):
            self.tensors[path] = obj.state_dict()
            return {"__torch__": path}
        if isinstance(obj, torch.Tensor):
            self.tensors[path] = obj.detach().cpu().clone()
            return {"__torch__": path}
        if isinstance(obj, np.random.Generator):
            return {"__generator__": _generator_state(obj)}
        if isinstance(obj, np.ndarray):
            if obj.dtype == object:
                raise TypeError(f"checkpoint: {path} is an object array (would need pickle)")
            self.arrays[path] = obj
            return {"__array__": path}
        if isinstance(obj, np.generic):
            return obj.item()
        if hasattr(obj, "state_dict") and hasattr(obj, "load_state_dict"):
            return {"__object__": self.pack(obj.state_dict(), path)}
        if isinstance(obj, Mapping):
            return {"__dict__": {str(k): self.pack(v, f"{path}.{k}") for k, v in obj.items()}}
        if isinstance(obj, list | tuple):
            return [self.pack(v, f"{path}.{i}") for i, v in enumerate(obj)]
        if obj is None or isinstance(obj, bool | int | float | str):
            return obj
        raise TypeError(f"checkpoint: cannot save {path} of type {type(obj).__name__}")


def _unpack(tree: Any, arrays: Mapping[str, np.ndarray], tensors: Mapping[str, Any]) -> Any:
    if isinstance(tree, list):
        return [_unpack(v, arrays, tensors) for v in tree]
    if not isinstance(tree, dict):
        return tree
    if "__torch__" in tree:
        return tensors[tree["__torch__"]]
    if "__array__" in tree:
        return np.array(arrays[tree["__array__"]])
    if "__generator__" in tree:
        return tree["__generator__"]
    if "__object__" in tree:
        return _unpack(tree["__object__"], arrays, tensors)
    return {k: _unpack(v, arrays, tensors) for k, v in tree["__dict__"].items()}


def _load_into(live: Any, saved: Any, name: str) -> Any:
    """Load ``saved`` into the live object in place; return the value for plain entries."""
    if _is_torch_stateful(live):
        live.load_state_dict(saved)
    elif isinstance(live, torch.Tensor):
        with torch.no_grad():
            live.copy_(saved)
    elif isinstance(live, np.random.Generator):
        live.bit_generator.state = saved
    elif hasattr(live, "state_dict") and hasattr(live, "load_state_dict"):
        live.load_state_dict(saved)
    else:
        return saved
    return live


# ---------------------------------------------------------------- global RNGs


def global_rng_state(packer: _Packer) -> dict[str, Any]:
    """Python's ``random``, numpy's global RNG, torch's CPU and (when initialised) CUDA RNGs."""
    np_state = np.random.get_state(legacy=False)  # noqa: NPY002 (the global RNG is the point)
    state = {"python": _plain(random.getstate()), "numpy": _plain(np_state)}
    state["torch"] = packer.pack(torch.get_rng_state(), "rng.torch")
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = [
            packer.pack(s, f"rng.cuda.{i}") for i, s in enumerate(torch.cuda.get_rng_state_all())
        ]
    return state


def set_global_rng_state(state: Mapping[str, Any], tensors: Mapping[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    np_state = dict(state["numpy"])
    np_state["state"] = {**np_state["state"], "key": np.array(np_state["state"]["key"], np.uint32)}
    np.random.set_state(np_state)  # noqa: NPY002
    torch.set_rng_state(_unpack(state["torch"], {}, tensors))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([_unpack(s, {}, tensors) for s in state["cuda"]])


# ---------------------------------------------------------------- env state


_SKIP_ATTRS = frozenset({"spec", "_saved_kwargs", "metadata", "_metadata", "_cached_spec"})


def _capture_attrs(obj: Any, path: str, packer: _Packer) -> dict[str, Any]:
    """Plain attributes (scalars, numeric arrays, generators, space RNGs, numeric deques)."""
    out: dict[str, Any] = {}
    for key, value in vars(obj).items():
        if key in _SKIP_ATTRS:
            continue
        if value is None or isinstance(value, bool | int | float | str):
            out[key] = value
        elif isinstance(value, np.ndarray) and value.dtype != object:
            out[key] = packer.pack(value, f"{path}.{key}")
        elif isinstance(value, np.random.Generator):
            out[key] = {"__generator__": _generator_state(value)}
        elif isinstance(value, gym.spaces.Space) and value._np_random is not None:
            out[key] = {"__space_rng__": _generator_state(value._np_random)}
        elif isinstance(value, collections.deque):
            items = [float(v) for v in value]
            out[key] = {"__deque__": items, "maxlen": value.maxlen}
    return out


def _restore_attrs(obj: Any, saved: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    for key, value in saved.items():
        if isinstance(value, dict) and "__generator__" in value:
            current = getattr(obj, key)
            if not isinstance(current, np.random.Generator):
                current = np.random.default_rng()
                setattr(obj, key, current)
            current.bit_generator.state = value["__generator__"]
        elif isinstance(value, dict) and "__space_rng__" in value:
            getattr(obj, key).np_random.bit_generator.state = value["__space_rng__"]
        elif isinstance(value, dict) and "__deque__" in value:
            setattr(obj, key, collections.deque(value["__deque__"], maxlen=value["maxlen"]))
        else:
            setattr(obj, key, _unpack(value, arrays, {}))


def _vector_chain(envs: Any) -> list[Any]:
    chain = [envs]
    while isinstance(chain[-1], gym.vector.VectorWrapper):
        chain.append(chain[-1].env)
    return chain


def _env_chain(env: gym.Env) -> list[Any]:
    chain = [env]
    while isinstance(chain[-1], gym.Wrapper):
        chain.append(chain[-1].env)
    return chain


def env_exact(envs: Any) -> bool:
    """Whether :func:`capture_envs` captures ``envs`` whole (a resumed run is bit-identical)."""
    base = _vector_chain(envs)[-1]
    if not isinstance(base, gym.vector.SyncVectorEnv):
        return False
    for env in base.envs:
        chain = _env_chain(env)
        if any(type(w).__name__ not in EXACT_WRAPPERS for w in chain[:-1]):
            return False
        if not type(chain[-1]).__module__.startswith(EXACT_ENV_MODULES):
            return False
    return True


def capture_envs(envs: Any, packer: _Packer) -> dict[str, Any]:
    """The vector wrappers' state (episode statistics; a layer's own ``state_dict`` where it
    has one, such as a belief wrapper's) and, where :func:`env_exact`, every sub-env's state."""
    state: dict[str, Any] = {"exact": env_exact(envs), "vector": [], "envs": []}
    for i, layer in enumerate(_vector_chain(envs)):
        if hasattr(layer, "state_dict") and hasattr(layer, "load_state_dict"):
            public = packer.pack(layer.state_dict(), f"env.v{i}")
            state["vector"].append({"type": type(layer).__name__, "state": public})
            continue
        if state["exact"] or isinstance(layer, gym.vector.VectorWrapper):
            attrs = _capture_attrs(layer, f"env.v{i}", packer)
        else:  # the base vector env of envs that restart: only its spaces' generators
            attrs = _capture_attrs(layer, "", _Packer())
            attrs = {k: v for k, v in attrs.items() if isinstance(v, dict) and "__space_rng__" in v}
        state["vector"].append({"type": type(layer).__name__, "attrs": attrs})
    if state["exact"]:
        base = _vector_chain(envs)[-1]
        for j, env in enumerate(base.envs):
            layers = []
            for i, layer in enumerate(_env_chain(env)):
                attrs = _capture_attrs(layer, f"env.e{j}.{i}", packer)
                if hasattr(layer, "data") and hasattr(layer, "model"):  # MuJoCo
                    attrs["__mujoco__"] = packer.pack(_mujoco_state(layer), f"env.e{j}.{i}.mj")
                layers.append({"type": type(layer).__name__, "attrs": attrs})
            state["envs"].append(layers)
    return state


def _mujoco_state(env: Any) -> np.ndarray:
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(env.model, spec), dtype=np.float64)
    mujoco.mj_getState(env.model, env.data, state, spec)
    return state


def restore_envs(envs: Any, state: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bool:
    """Put :func:`capture_envs`' state back; returns whether the envs were restored whole."""
    layers = _vector_chain(envs)
    saved = state["vector"]
    if [type(x).__name__ for x in layers] != [s["type"] for s in saved]:
        raise CheckpointError("the checkpoint's env wrappers differ from this run's")
    exact = bool(state["exact"]) and env_exact(envs)
    for layer, entry in zip(layers, saved, strict=True):
        if "state" in entry:
            layer.load_state_dict(_unpack(entry["state"], arrays, {}))
        else:
            _restore_attrs(layer, entry["attrs"], arrays)
    if exact:
        for env, env_state in zip(layers[-1].envs, state["envs"], strict=True):
            chain = _env_chain(env)
            if [type(x).__name__ for x in chain] != [s["type"] for s in env_state]:
                raise CheckpointError("the checkpoint's env wrappers differ from this run's")
            for layer, entry in zip(chain, env_state, strict=True):
                attrs = dict(entry["attrs"])
                mj = attrs.pop("__mujoco__", None)
                _restore_attrs(layer, attrs, arrays)
                if mj is not None:
                    import mujoco

                    spec = mujoco.mjtState.mjSTATE_INTEGRATION
                    mujoco.mj_setState(layer.model, layer.data, _unpack(mj, arrays, {}), spec)
    return exact


def derived_seed(seed: int, step: int) -> int:
    """The reset seed of envs restarted on resume at ``step`` (a function of seed and step)."""
    return int(np.random.SeedSequence([int(seed), int(step), 0xC4E]).generate_state(1)[0] >> 1)


# ---------------------------------------------------------------- the belief store


def _save_store(store: Any, path: str) -> None:
    buffer = io.BytesIO()
    # The waiting pairs are saved with the live state; crediting them here would change the
    # run and count them twice on resume.
    store.save(buffer, flush=False)
    atomic_write(path, lambda fh: fh.write(buffer.getvalue()))


def _load_store(store: Any, path: str) -> None:
    """Load the saved store into the live one, in place (the script and its waiting pairs hold
    it; it keeps its own thread limit)."""
    saved = type(store).load(path, store.observation_space, store.action_space)
    store.load_state_dict(saved.state_dict())


# ---------------------------------------------------------------- manifest


def config_of(args: Any) -> dict[str, Any]:
    """The run's flags as JSON values (tuples become lists)."""
    config = asdict(args) if is_dataclass(args) else dict(args)
    return json.loads(json.dumps(config, default=str))


def read_manifest(
    run_dir: str,
    script: str | None,
    config: Mapping[str, Any] | None = None,
    defaults: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Read and check ``<run_dir>/checkpoint.json`` and the files it names (checksums).

    Raises :class:`CheckpointError` (a ``ValueError``) with one line that names the problem:
    no folder, no checkpoint, a corrupt or truncated file, a checksum or version mismatch, a
    checkpoint of another script, or flags that differ from the checkpoint's (``config``).
    The stored flags are read with today's names (``cleanrl_cbd/utils/renamed.py``); a flag
    the checkpoint predates matches when ``config`` holds its value in ``defaults``.
    """
    if not os.path.isdir(run_dir):
        raise CheckpointError(f"--resume {run_dir!r}: no such folder")
    path = os.path.join(run_dir, MANIFEST)
    if not os.path.isfile(path):
        raise CheckpointError(
            f"--resume {run_dir!r} has no checkpoint ({MANIFEST}): "
            "start runs with --checkpoint-every N to resume them"
        )
    try:
        with open(path, encoding="utf-8") as fh:
            manifest = json.load(fh)
        fmt = manifest["format"]
        version = manifest["version"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"--resume {run_dir!r}: corrupt {MANIFEST} ({exc})") from None
    if fmt != FORMAT:
        raise CheckpointError(f"--resume {run_dir!r}: {MANIFEST} is not a {FORMAT} manifest")
    if version != VERSION:
        raise CheckpointError(
            f"--resume {run_dir!r}: checkpoint version {version} is not supported "
            f"(this code reads version {VERSION})"
        )
    if script is not None and manifest.get("script") != script:
        raise CheckpointError(
            f"--resume {run_dir!r} is a checkpoint of {manifest.get('script')}, not of {script}"
        )
    folder = os.path.join(run_dir, FOLDER, str(manifest.get("folder", "")))
    for name, digest in dict(manifest.get("sha256", {})).items():
        file = os.path.join(folder, name)
        if not os.path.isfile(file):
            raise CheckpointError(f"--resume {run_dir!r}: checkpoint file {name} is missing")
        if sha256(file) != digest:
            raise CheckpointError(
                f"--resume {run_dir!r}: checkpoint file {name} is corrupt or truncated "
                "(SHA-256 mismatch)"
            )
    if config is not None:
        saved = rename_config(dict(manifest.get("config", {})), str(manifest.get("script")))
        for key, value in dict(defaults or {}).items():
            saved.setdefault(key, value)
        differ = sorted(
            k
            for k in set(saved) | set(config)
            if k not in HARMLESS and saved.get(k) != config.get(k)
        )
        if differ:
            flags = ", ".join("--" + k.replace("_", "-") for k in differ)
            raise CheckpointError(
                f"--resume {run_dir!r}: {flags} differ from the checkpoint's flags; "
                "pass the flags the run was started with"
            )
    return manifest


# ---------------------------------------------------------------- the checkpointer


class Checkpointer:
    """Writes a checkpoint every ``every`` env steps and resumes from the last one.

    ``args`` is the script's dataclass (its ``checkpoint_every`` and ``resume`` are read) or a
    plain config mapping (then pass ``every``). ``logger`` is the run's ``MetricLogger``, whose
    file position is saved.

    Example:
        >>> import tempfile, torch
        >>> with tempfile.TemporaryDirectory() as d:  # doctest: +ELLIPSIS
        ...     net = torch.nn.Linear(2, 1)
        ...     folder = Checkpointer(d, {"seed": 1}, "demo", every=5).save(5, {"net": net, "n": 3})
        ...     other = torch.nn.Linear(2, 1)
        ...     values = Checkpointer(d, {"seed": 1}, "demo").resume({"net": other})
        ...     values["n"], torch.equal(net.weight, other.weight)
        resumed ... from the checkpoint of step 5
        (3, True)
    """

    def __init__(
        self,
        run_dir: str,
        args: Any,
        script: str,
        logger: Any = None,
        every: int | None = None,
        seed: int | None = None,
    ) -> None:
        self.run_dir, self.script, self.logger = run_dir, script, logger
        self.config = config_of(args)
        # a flag that a checkpoint predates matches its default (read_manifest)
        self.defaults = config_of(type(args)()) if is_dataclass(args) else None
        self.every = int(self.config.get("checkpoint_every", 0) if every is None else every)
        self.seed = int(self.config.get("seed", 0) if seed is None else seed)
        self.next_step = self.every if self.every > 0 else None
        self.total = self.config.get("total_timesteps")

    def due(self, step: int) -> bool:
        """A checkpoint is due at ``step`` (never at or past ``total_timesteps``: the run ends)."""
        if self.next_step is None or step < self.next_step:
            return False
        return self.total is None or step < int(self.total)

    def save(self, step: int, state: Mapping[str, Any], envs: Any = None, store: Any = None) -> str:
        """Write the checkpoint of ``step``; returns its folder. Changes nothing in the run."""
        packer = _Packer()
        tree = {
            "state": packer.pack(dict(state), "s"),
            "rng": global_rng_state(packer),
            "envs": None if envs is None else capture_envs(envs, packer),
        }
        metrics_offset = None
        if self.logger is not None:
            metrics_offset = self.logger.sync()
        root = os.path.join(self.run_dir, FOLDER)
        os.makedirs(root, exist_ok=True)
        name = f"step-{int(step):012d}"
        tmp = os.path.join(root, f".{name}.tmp-{os.getpid()}")
        if os.path.exists(tmp):
            shutil.rmtree(tmp)
        os.makedirs(tmp)
        tensors = io.BytesIO()
        torch.save(packer.tensors, tensors)
        arrays = io.BytesIO()
        np.savez(arrays, **packer.arrays)
        blobs = {"tensors.pt": tensors.getvalue(), "arrays.npz": arrays.getvalue()}
        blobs["state.json"] = _json_bytes(tree)
        for file, blob in blobs.items():
            atomic_write(os.path.join(tmp, file), lambda fh, b=blob: fh.write(b))
        if store is not None:
            _save_store(store, os.path.join(tmp, "beliefs.npz"))
        digests = {file: sha256(os.path.join(tmp, file)) for file in sorted(os.listdir(tmp))}
        final = os.path.join(root, name)
        if os.path.exists(final):
            shutil.rmtree(final)
        os.replace(tmp, final)
        fsync_dir(root)
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "script": self.script,
            "step": int(step),
            "folder": name,
            "sha256": digests,
            "metrics_offset": metrics_offset,
            "config": self.config,
        }
        atomic_write(
            os.path.join(self.run_dir, MANIFEST), lambda fh: fh.write(_json_bytes(manifest))
        )
        for old in os.listdir(root):  # earlier checkpoints and leftovers of a crashed write
            if old != name:
                shutil.rmtree(os.path.join(root, old), ignore_errors=True)
        if self.every > 0:
            self.next_step = (int(step) // self.every + 1) * self.every
        return final

    def resume(
        self, live: Mapping[str, Any], envs: Any = None, store: Any = None
    ) -> dict[str, Any]:
        """Load the last checkpoint into the ``live`` objects, ``envs`` and ``store``; return the
        saved entries by name (live ones loaded in place, plain values as saved).

        Where the envs cannot be restored whole, they are reset with a seed derived from the
        run's seed and the step (printed and logged), and ``values["__reset__"]`` is what the
        reset returned, ``(obs, info)``.
        """
        manifest = read_manifest(self.run_dir, self.script, self.config, self.defaults)
        folder = os.path.join(self.run_dir, FOLDER, manifest["folder"])
        try:
            tensors = torch.load(
                os.path.join(folder, "tensors.pt"), map_location="cpu", weights_only=True
            )
            with np.load(os.path.join(folder, "arrays.npz"), allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            with open(os.path.join(folder, "state.json"), encoding="utf-8") as fh:
                tree = json.load(fh)
        except (OSError, ValueError, RuntimeError, zipfile.BadZipFile, EOFError) as exc:
            msg = f"--resume {self.run_dir!r}: unreadable checkpoint ({exc})"
            raise CheckpointError(msg) from None
        saved = _unpack(tree["state"], arrays, tensors)
        missing = sorted(set(live) - set(saved))
        if missing:
            raise CheckpointError(f"--resume {self.run_dir!r}: checkpoint lacks {missing}")
        values = dict(saved)
        for name, obj in live.items():
            values[name] = _load_into(obj, saved[name], name)
        if store is not None:
            _load_store(store, os.path.join(folder, "beliefs.npz"))
        step = int(manifest["step"])
        set_global_rng_state(tree["rng"], tensors)
        if envs is not None and tree["envs"] is not None:
            if not restore_envs(envs, tree["envs"], arrays):
                seed = derived_seed(self.seed, step)
                values["__reset__"] = envs.reset(seed=seed)
                self.restarted(step, envs.num_envs, seed, str(self.config.get("env_id", "")))
        if self.every > 0:
            self.next_step = (step // self.every + 1) * self.every
        print(f"resumed {self.run_dir} from the checkpoint of step {step}")
        return values

    def restarted(self, step: int, n_envs: int, seed: int, env_id: str) -> None:
        """Say (print and a metrics record) that episodes in progress restarted on resume."""
        print(
            f"resume: the state of {env_id} cannot be captured; the {n_envs} episodes in progress "
            f"end as truncated and restart with reset seed {seed}"
        )
        if self.logger is not None:
            record = {"checkpoint/restarted_episodes": n_envs, "checkpoint/reset_seed": seed}
            self.logger.log(step, record)
