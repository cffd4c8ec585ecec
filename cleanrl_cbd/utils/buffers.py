"""Replay buffers (CleanRL imports Stable-Baselines3's; these are numpy rings with the same
semantics, any number of envs, and ``state_dict`` / ``load_state_dict`` for checkpoints).

The arrays are allocated once, so memory is bounded by the buffer's size and does not grow with
the number of steps. Sampling is uniform over the stored transitions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from gymnasium import spaces


def ring_rows(pos: int, n: int, size: int) -> slice | np.ndarray:
    """The rows ``pos, pos + 1, ...`` of ``n`` new entries in a ring of ``size``: a slice unless
    they wrap (basic slicing is several times cheaper per step than an index array).

    Example:
        >>> ring_rows(1, 2, 4), ring_rows(3, 2, 4).tolist()
        (slice(1, 3, None), [3, 0])
    """
    if pos + n <= size:
        return slice(pos, pos + n)
    return (pos + np.arange(n)) % size


def _load_rows(buffer: Any, state: Mapping[str, Any], names: Iterable[str]) -> None:
    """Copy saved rows into a buffer's arrays, checking that the shapes fit."""
    for name in names:
        rows = np.asarray(state[name])
        target = getattr(buffer, name)
        if rows.shape[1:] != target.shape[1:] or len(rows) > len(target):
            raise ValueError(
                f"replay buffer {name} has shape {rows.shape}, not (<= {target.shape})"
            )
        target[: len(rows)] = rows


class DiscreteReplayBuffer:
    """Ring buffer of (obs, action index, reward, next_obs, terminated), in the observation
    space's dtype (uint8 for frames). The caller draws the indices with its own generator.

    Example:
        >>> rb = DiscreteReplayBuffer(4, spaces.Box(-1, 1, (2,), np.float32))
        >>> rb.add(np.zeros((3, 2)), np.ones((3, 2)), np.array([0, 1, 0]), np.ones(3), np.zeros(3))
        >>> len(rb), bool(rb.sample_idx(5, np.random.default_rng(0)).max() < 3)
        (3, True)
    """

    NAMES = ("obs", "next_obs", "actions", "rewards", "terminated")

    def __init__(self, size: int, obs_space: spaces.Space[Any]) -> None:
        shape = tuple(obs_space.shape or ())
        dtype = obs_space.dtype if obs_space.dtype is not None else np.float32
        self.size = size
        self.pos = 0
        self.full = False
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
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.terminated[idx] = terminated
        self.full = self.full or self.pos + len(obs) >= self.size
        self.pos = int((self.pos + len(obs)) % self.size)

    def sample_idx(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """``batch_size`` uniform indices of stored transitions, from the caller's generator."""
        return rng.integers(0, len(self), size=batch_size)

    def state_dict(self) -> dict[str, Any]:
        """The filled part of the buffer and its position (a checkpoint's replay data)."""
        n = len(self)
        rows = {name: getattr(self, name)[:n] for name in self.NAMES}
        return {"pos": self.pos, "full": self.full} | rows

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        _load_rows(self, state, self.NAMES)
        self.pos = int(state["pos"])
        self.full = bool(state["full"])


class ContinuousReplayBuffer:
    """Ring buffer of float32 transitions for continuous actions, with its own generator (it
    does not touch the global RNG).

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
        self.capacity = int(capacity)
        self.device = device
        self.obs = np.zeros((self.capacity, *obs_shape), np.float32)
        self.next_obs = np.zeros((self.capacity, *obs_shape), np.float32)
        self.actions = np.zeros((self.capacity, act_dim), dtype=np.float32)
        self.rewards = np.zeros(self.capacity, np.float32)
        self.terminations = np.zeros(self.capacity, np.float32)
        self.pos = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def add(self, obs: Any, next_obs: Any, actions: Any, rewards: Any, terminations: Any) -> None:
        n = len(obs)
        idx = ring_rows(self.pos, n, self.capacity)
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = np.asarray(actions).reshape(n, -1)
        self.rewards[idx] = rewards
        self.terminations[idx] = terminations
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int) -> Any:
        """Tensors on the device, plus the host observations (``obs_np``, ``next_obs_np``)."""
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
        self.pos = int(state["pos"])
        self.size = int(state["size"])
        self.rng.bit_generator.state = state["rng"]
