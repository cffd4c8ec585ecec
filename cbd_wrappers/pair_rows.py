"""The executed (observation, action) pairs a belief wrapper holds until it credits them."""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from cbd_wrappers.categories import reported_categories
from cbd_wrappers.store import BeliefStore


class PendingPairs:
    """Executed pairs waiting to be credited in one batched :meth:`BeliefStore.credit`.

    Each row holds what the store's :meth:`~BeliefStore.encode` gave for an observation (its
    featuriser input ``z`` and its category) and, once the env has stepped, the action executed
    in it. The observation is copied in when it is categorised, so an env that reuses its
    observation buffer is fine, and nothing is categorised again at the credit. Crediting pairs
    one at a time costs a dozen small numpy calls per step; batching them makes the wrapper's
    cost per step a categorisation and a lookup. The beliefs lag by at most ``flush_every``
    pairs, which is harmless for learning; :meth:`flush` credits them now.

    Rows ``[0, n)`` are complete pairs; rows ``[n, n + width)`` are the current observations,
    still waiting for their actions. Memory is fixed: ``flush_every + width`` rows.

    ``raw=True`` (the wrappers' ``cbd_info=False``): the rows hold the observations themselves,
    and the credit validates and categorises them in one :meth:`BeliefStore.encode` of the
    batch. Nothing in the store changes between credits, so these are the categories a
    per-step encode would have given.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("CartPole-v1")
        >>> store = BeliefStore(env.observation_space, env.action_space, n_categories=2, warmup=2)
        >>> rows = PendingPairs(store, flush_every=2, raw=True)
        >>> for action in (0, 1):
        ...     rows.observe_raw(env.reset(seed=action)[0][None])
        ...     rows.act_one(action)  # the second completes the batch: it is credited
        >>> store.n_observed, len(rows)
        (2, 0)
    """

    def __init__(
        self, store: BeliefStore, flush_every: int, width: int = 1, raw: bool = False
    ) -> None:
        if int(flush_every) < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.store = store
        self.flush_every = int(flush_every)
        self.width = int(width)
        self.raw = bool(raw)
        self.z: np.ndarray | None = None
        self.actions: np.ndarray | None = None
        self.k = np.zeros(self.flush_every + self.width, dtype=np.int64)
        self.n = 0
        store.attach(self)

    def observe(self, z: np.ndarray, k: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Put the current observations (all of them, or those of the env indices ``rows``)."""
        if self.z is None:
            self.z = np.empty((self.flush_every + self.width, *z.shape[1:]), z.dtype)
        start, stop = self.n, self.n + self.width
        if rows is None:
            self.z[start:stop] = z
            self.k[start:stop] = k
        else:
            self.z[start + rows] = z
            self.k[start + rows] = k

    def observe_one(self, z: np.ndarray, k: int) -> None:
        """:meth:`observe` for one env (``width == 1``): its row ``z`` (unbatched) and category."""
        rows = self.z
        if rows is None:
            rows = self.z = np.empty((self.flush_every + 1, *z.shape), z.dtype)
        n = self.n
        rows[n] = z
        self.k[n] = k

    def observe_raw(self, obs: np.ndarray, rows: np.ndarray | None = None) -> None:
        """:meth:`observe` of ``raw`` rows: the observations, whose layout the caller checked."""
        if self.z is None:
            self.z = np.empty((self.flush_every + self.width, *obs.shape[1:]), obs.dtype)
        start = self.n
        if rows is None:
            self.z[start : start + self.width] = obs
        else:
            self.z[start + rows] = obs

    def put_raw(self, obs: Any, batched: bool) -> None:
        """The ``raw`` rows' per-step call: the current observations as the env gave them, one
        unbatched observation or (``batched``) one per env. Their layout is checked here, at
        their step, except for an array of the rows' own dtype and shape; their values are
        checked at the credit."""
        z = self.z
        if z is not None and type(obs) is np.ndarray and obs.dtype == z.dtype:
            if not batched and obs.shape == z.shape[1:]:
                z[self.n] = obs
                return
            if batched and obs.ndim == z.ndim and obs.shape[1:] == z.shape[1:]:
                if obs.shape[0] == self.width:
                    z[self.n : self.n + self.width] = obs
                    return
        x = np.asarray(obs) if batched else np.asarray(obs)[None]
        self.store._check_layout(x)
        if len(x) != self.width:
            raise ValueError(f"expected {self.width} observations, one per env, got {len(x)}")
        self.observe_raw(x)

    def current_categories(self) -> np.ndarray:
        """(width,) int64 reported categories of the current observations (0 before a fit)."""
        return reported_categories(self.k[self.n : self.n + self.width])

    def act(self, actions: np.ndarray, credited: np.ndarray | None = None) -> None:
        """Complete the current rows (or the ``credited`` ones) with their executed actions."""
        n, width = self.n, self.width
        if self.actions is None:
            a = np.asarray(actions)
            self.actions = np.empty((self.flush_every + width, *a.shape[1:]), a.dtype)
        if credited is None:
            self.actions[n : n + width] = actions
            self.n = n + width
        else:
            m = int(credited.sum())
            assert self.z is not None
            self.z[n : n + m] = self.z[n : n + width][credited]
            self.k[n : n + m] = self.k[n : n + width][credited]
            self.actions[n : n + m] = np.asarray(actions)[credited]
            self.n = n + m
        if self.n >= self.flush_every:
            self._drain(keep_current=False)  # the current observations were just completed

    def act_one(self, action: Any) -> None:
        """:meth:`act` for one env (``width == 1``) and one unbatched action."""
        n = self.n
        actions = self.actions
        if actions is None:
            a = np.asarray(action)
            actions = self.actions = np.empty((self.flush_every + 1, *a.shape), a.dtype)
        actions[n] = action
        self.n = n + 1
        if n + 1 >= self.flush_every:
            self._drain(keep_current=False)

    def flush(self) -> None:
        """Credit the complete pairs now; the current observations stay."""
        self._drain(keep_current=True)

    def _drain(self, keep_current: bool) -> None:
        n = self.n
        if not n:
            return
        assert self.z is not None and self.actions is not None
        self.n = 0
        try:
            if self.raw:
                z, k = self._encode_raw(n)
                self.store.credit(z, self.actions[:n], k)
            else:
                self.store.credit(self.z[:n], self.actions[:n], self.k[:n])
        finally:
            if keep_current:  # they move to the front (numpy copes with the overlap)
                width = self.width
                self.z[:width] = self.z[n : n + width]
                self.k[:width] = self.k[n : n + width]

    def _encode_raw(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        assert self.z is not None
        try:
            return self.store.encode(self.z[:n])
        except ValueError as error:  # the store is untouched; these pairs cannot be credited
            raise ValueError(
                f"{error} (one of the {n} observations since the last credit: with cbd_info=False "
                "they are validated as a batch when they are credited; those pairs are dropped)"
            ) from error

    def __len__(self) -> int:
        return self.n

    def state_dict(self) -> dict[str, Any]:
        """The waiting pairs, as numpy arrays and JSON values: ``{"flush_every", "width", "raw",
        "n"}`` and, once there are rows, ``"z"`` and ``"k"`` (the ``n`` complete pairs, then the
        ``width`` current observations) and ``"actions"`` (the ``n`` executed actions). Copies.

        Example:
            >>> import gymnasium as gym
            >>> env = gym.make("CartPole-v1")
            >>> store = BeliefStore(env.observation_space, env.action_space, warmup=16)
            >>> rows = PendingPairs(store, flush_every=4)
            >>> rows.observe_one(*store.encode_one(env.reset(seed=0)[0]))
            >>> rows.act_one(1)
            >>> again = PendingPairs(store, flush_every=4)
            >>> again.load_state_dict(rows.state_dict())
            >>> len(again), again.actions[:1].tolist()
            (1, [1])
        """
        n, width = self.n, self.width
        state: dict[str, Any] = {
            "flush_every": self.flush_every,
            "width": width,
            "raw": self.raw,
            "n": n,
        }
        if self.z is not None:
            state["z"] = self.z[: n + width].copy()
            state["k"] = self.k[: n + width].copy()
        if self.actions is not None:
            state["actions"] = self.actions[:n].copy()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; ``ValueError`` (and nothing changed) if it does not fit:
        other settings, row counts that disagree, or actions the store refuses."""
        for key in ("flush_every", "width", "raw"):
            if state.get(key) != getattr(self, key):
                raise ValueError(
                    f"pending pairs of {key}={state.get(key)!r} do not fit these "
                    f"({key}={getattr(self, key)!r})"
                )
        n = state.get("n")
        if (
            isinstance(n, bool)
            or not isinstance(n, numbers.Integral)
            or not 0 <= n <= self.flush_every
        ):
            raise ValueError(f"pending pairs' n must be in [0, {self.flush_every}], got {n!r}")
        n, rows = int(n), int(n) + self.width
        z = k = actions = None
        if "z" in state:
            z, k = np.asarray(state["z"]), np.asarray(state["k"])
            if len(z) != rows or z.ndim < 1 or k.shape != (rows,) or k.dtype.kind not in "iu":
                raise ValueError(f"pending pairs need {rows} rows and categories")
            if z.dtype.kind == "f" and not self.raw and not np.isfinite(z[:n]).all():
                raise ValueError("pending pairs' rows contain NaN or inf")
            if ((k < -1) | (k >= self.store.n_categories)).any():
                raise ValueError("pending pairs' categories are out of range")
            if self.raw and n:
                self.store._check_layout(z[:n])
        elif n:
            raise ValueError(f"pending pairs' n is {n} but there are no rows")
        if "actions" in state:
            actions = np.asarray(state["actions"])
            if len(actions) != n:
                raise ValueError(f"pending pairs need {n} actions, got {len(actions)}")
            self.store.check_actions(actions, n)
        elif n:
            raise ValueError(f"pending pairs' n is {n} but there are no actions")
        capacity = self.flush_every + self.width
        if z is not None and k is not None:
            self.z = np.empty((capacity, *z.shape[1:]), z.dtype)
            self.z[:rows] = z
            self.k = np.zeros(capacity, dtype=np.int64)
            self.k[:rows] = k
        else:
            self.z = None
            self.k = np.zeros(capacity, dtype=np.int64)
        if actions is not None:
            self.actions = np.empty((capacity, *actions.shape[1:]), actions.dtype)
            self.actions[:n] = actions
        else:
            self.actions = None
        self.n = n


def __getattr__(name: str) -> Any:
    if name == "PairRows":  # the name until this release
        warnings.warn(
            "cbd_wrappers.pair_rows.PairRows is deprecated: it is PendingPairs",
            DeprecationWarning,
            stacklevel=2,
        )
        return PendingPairs
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
