"""The executed (observation, action) pairs a belief wrapper holds until it credits them."""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from cbd_wrappers.categories import reported_categories
from cbd_wrappers.outcome import PendingReturns, Released
from cbd_wrappers.store import BeliefStore

_NEEDS_REWARDS = (
    "the store credits by outcome (belief_credit='outcome'): each step's rewards, terminated and "
    "truncated must reach the pending pairs (act(actions, rewards=..., terminated=..., "
    "truncated=...))"
)


def _step_flags(name: str, value: Any, n: int) -> np.ndarray:
    flags = np.asarray(value)
    if flags.shape != (n,) or flags.dtype.kind not in "biu":
        raise ValueError(f"{name} must be ({n},) booleans, got {flags.dtype} {flags.shape}")
    return flags.astype(bool)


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

    Outcome crediting (a store with ``belief_credit="outcome"``): each completed row also holds
    its step's reward, ``terminated`` and ``truncated``, which :meth:`act` / :meth:`act_one`
    must then be given (``ValueError`` otherwise). At a flush the batch goes, time-major, into
    a :class:`~cbd_wrappers.outcome.PendingReturns` (:attr:`returns`) in one
    :meth:`~cbd_wrappers.outcome.PendingReturns.push_block`, and a pair is credited, with
    ``returns=G``, once its H-step return is known or its episode has ended; the others wait
    there (at most ``credit_horizon`` − 1 per env, so memory stays bounded). A step whose env
    does not credit its action (``credited`` False: the reset step of ``NEXT_STEP``) is no pair
    and its reward belongs to no return. ``flush(cut=True)`` also credits the waiting pairs
    with their return so far (the end of a run, ``store.freeze()``), and :meth:`end_episode`
    ends an env's episode by hand (a reset in the middle of one).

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
        self.outcome = store.outcome is not None
        self.returns: PendingReturns | None = None
        """The pairs waiting for their return (outcome crediting only)."""
        if self.outcome:
            capacity = self.flush_every + self.width
            self.returns = PendingReturns(self.width, store.credit_horizon, store.credit_gamma)
            self.rewards = np.zeros(capacity, dtype=np.float64)
            self.terminated = np.zeros(capacity, dtype=bool)
            self.truncated = np.zeros(capacity, dtype=bool)
            self.row_env = np.zeros(capacity, dtype=np.int64)
            self.row_step = np.zeros(capacity, dtype=np.int64)
            self.n_steps = 0
            self._envs = np.arange(self.width, dtype=np.int64)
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

    def act(
        self,
        actions: np.ndarray,
        credited: np.ndarray | None = None,
        rewards: Any = None,
        terminated: Any = None,
        truncated: Any = None,
    ) -> None:
        """Complete the current rows (or the ``credited`` ones) with their executed actions.

        ``rewards``, ``terminated`` and ``truncated`` (width,): the step's, one per env (all of
        them, also with ``credited``); needed with outcome crediting, unused otherwise.
        """
        n, width = self.n, self.width
        if self.outcome:
            self._outcome_rows(credited, rewards, terminated, truncated)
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

    def _outcome_rows(
        self, credited: np.ndarray | None, rewards: Any, terminated: Any, truncated: Any
    ) -> None:
        """Write the step's rewards and ends into the rows :meth:`act` completes (checked first:
        a bad value changes nothing)."""
        if rewards is None or terminated is None or truncated is None:
            raise ValueError(_NEEDS_REWARDS)
        width = self.width
        r = np.asarray(rewards, dtype=np.float64).reshape(-1)
        if r.shape != (width,) or not np.isfinite(r).all():
            raise ValueError(f"rewards must be ({width},) finite numbers, got {np.shape(rewards)}")
        term = _step_flags("terminated", terminated, width)
        trunc = _step_flags("truncated", truncated, width)
        envs = self._envs if credited is None else np.flatnonzero(credited)
        rows = slice(self.n, self.n + len(envs))
        self.rewards[rows] = r[envs]
        self.terminated[rows] = term[envs]
        self.truncated[rows] = trunc[envs]
        self.row_env[rows] = envs
        self.row_step[rows] = self.n_steps
        self.n_steps += 1

    def act_one(
        self, action: Any, reward: Any = None, terminated: Any = None, truncated: Any = None
    ) -> None:
        """:meth:`act` for one env (``width == 1``) and one unbatched action (and, with outcome
        crediting, its step's reward, ``terminated`` and ``truncated``)."""
        n = self.n
        if self.outcome:
            if reward is None or terminated is None or truncated is None:
                raise ValueError(_NEEDS_REWARDS)
            r = float(reward)
            if not np.isfinite(r):
                raise ValueError(f"rewards must be finite numbers, got {reward!r}")
            self.rewards[n] = r
            self.terminated[n] = bool(terminated)
            self.truncated[n] = bool(truncated)
            self.row_env[n] = 0
            self.row_step[n] = self.n_steps
            self.n_steps += 1
        actions = self.actions
        if actions is None:
            a = np.asarray(action)
            actions = self.actions = np.empty((self.flush_every + 1, *a.shape), a.dtype)
        actions[n] = action
        self.n = n + 1
        if n + 1 >= self.flush_every:
            self._drain(keep_current=False)

    def flush(self, cut: bool = False) -> None:
        """Credit the complete pairs now; the current observations stay. With outcome crediting
        the pairs whose return is not known yet keep waiting, unless ``cut``: then they are
        credited too, with their return so far."""
        self._drain(keep_current=True, cut=cut)

    def end_episode(self, envs: Any = None) -> None:
        """The episodes of ``envs`` (env indices; ``None``: all) ended without the env saying so
        (a reset by hand in the middle of one): their pairs' returns stop at their last step.
        A no-op for frequency crediting."""
        if not self.outcome:
            return
        assert self.returns is not None
        chosen = self._envs if envs is None else np.unique(np.asarray(envs, dtype=np.int64))
        n = self.n
        gone = []
        for env in chosen.tolist():
            rows = np.flatnonzero(self.row_env[:n] == env)
            if len(rows):  # its last step in the batch ends the episode, unless it already did
                last = rows[-1]
                self.truncated[last] |= not self.terminated[last]
            else:
                gone.append(env)
        if gone:
            self._credit_released(self.returns.cut(np.array(gone, dtype=np.int64)))

    def _drain(self, keep_current: bool, cut: bool = False) -> None:
        n = self.n
        if self.outcome:
            self._drain_outcome(n, keep_current, cut)
            return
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

    def _drain_outcome(self, n: int, keep_current: bool, cut: bool) -> None:
        """The batch into :attr:`returns` in one ``push_block``; credit what it releases."""
        assert self.returns is not None
        released = []
        if n:
            assert self.z is not None and self.actions is not None
            steps = self.n_steps
            self.n = 0
            self.n_steps = 0
            try:
                z, k = self._encode_raw(n) if self.raw else (self.z[:n], self.k[:n])
                t = self.row_step[:n]
                e = self.row_env[:n]
                shape = (steps, self.width)
                rewards = np.zeros(shape)
                terminated = np.zeros(shape, dtype=bool)
                truncated = np.zeros(shape, dtype=bool)
                active = np.zeros(shape, dtype=bool)
                rewards[t, e] = self.rewards[:n]
                terminated[t, e] = self.terminated[:n]
                truncated[t, e] = self.truncated[:n]
                active[t, e] = True
                payload = {}
                for name, rows in (("z", z), ("k", k), ("a", self.actions[:n])):
                    block = np.zeros((*shape, *rows.shape[1:]), dtype=rows.dtype)
                    block[t, e] = rows
                    payload[name] = block
                released.append(
                    self.returns.push_block(rewards, terminated, truncated, active, payload)
                )
            finally:
                if keep_current:
                    width = self.width
                    self.z[:width] = self.z[n : n + width]
                    self.k[:width] = self.k[n : n + width]
        if cut:
            released.append(self.returns.cut())
        for out in released:
            self._credit_released(out)

    def _credit_released(self, out: Released) -> None:
        if len(out.returns):
            self.store.credit(out.payload["z"], out.payload["a"], out.payload["k"], out.returns)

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
        if self.returns is not None:  # outcome crediting: the rows' steps, and what waits
            state["outcome"] = {
                "rewards": self.rewards[:n].copy(),
                "terminated": self.terminated[:n].copy(),
                "truncated": self.truncated[:n].copy(),
                "row_env": self.row_env[:n].copy(),
                "row_step": self.row_step[:n].copy(),
                "n_steps": self.n_steps,
                "returns": self.returns.state_dict(),
            }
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
        outcome = self._checked_outcome(state, n)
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
        if outcome is not None:
            returns, rows_state = outcome
            assert self.returns is not None
            self.returns = returns
            for key in ("rewards", "terminated", "truncated", "row_env", "row_step"):
                getattr(self, key)[:n] = rows_state[key]
            self.n_steps = rows_state["n_steps"]

    def _checked_outcome(self, state: Mapping[str, Any], n: int) -> Any:
        """The outcome part of a state, checked: ``(PendingReturns, rows)`` or ``None``."""
        if not self.outcome:
            if "outcome" in state:
                raise ValueError("pending pairs of outcome crediting do not fit a frequency store")
            return None
        saved = state.get("outcome")
        if not isinstance(saved, Mapping):
            raise ValueError("pending pairs lack their outcome state (rewards and returns)")
        assert self.returns is not None
        try:
            rows = {
                "rewards": np.asarray(saved["rewards"], dtype=np.float64),
                "terminated": np.asarray(saved["terminated"]),
                "truncated": np.asarray(saved["truncated"]),
                "row_env": np.asarray(saved["row_env"]),
                "row_step": np.asarray(saved["row_step"]),
                "n_steps": saved["n_steps"],
            }
        except KeyError as exc:
            raise ValueError(f"pending pairs' outcome state lacks {exc}") from exc
        steps = rows["n_steps"]
        if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 0:
            raise ValueError(f"pending pairs' n_steps must be an integer >= 0, got {steps!r}")
        for key in ("rewards", "terminated", "truncated", "row_env", "row_step"):
            if rows[key].shape != (n,):
                raise ValueError(f"pending pairs' outcome {key} must be ({n},)")
        if not np.isfinite(rows["rewards"]).all():
            raise ValueError("pending pairs' rewards hold NaN or inf")
        for key in ("row_env", "row_step"):
            if rows[key].dtype.kind not in "iu":
                raise ValueError(f"pending pairs' outcome {key} must be integers")
        if n and (rows["row_env"].max() >= self.width or rows["row_env"].min() < 0):
            raise ValueError("pending pairs' outcome row_env is out of range")
        if n and (rows["row_step"].max() >= steps or rows["row_step"].min() < 0):
            raise ValueError("pending pairs' outcome row_step is out of range")
        returns = PendingReturns(self.width, self.returns.horizon, self.returns.gamma)
        returns.load_state_dict(saved["returns"])
        return returns, rows


def __getattr__(name: str) -> Any:
    if name == "PairRows":  # the name until this release
        warnings.warn(
            "cbd_wrappers.pair_rows.PairRows is deprecated: it is PendingPairs",
            DeprecationWarning,
            stacklevel=2,
        )
        return PendingPairs
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
