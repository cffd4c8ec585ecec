"""Outcome crediting (Alg. 1 l. 11: "update P_k based on observed outcome"): return-to-go,
per-category baselines and the weight of each executed pair.

Frequency crediting (Prop. 4.6, the default) counts every executed (category, action) pair
once, so P_k says what the policy *did* in category k. Outcome crediting counts pair t with a
weight w_t that grows with how much better than usual in its category it turned out, so P_k says
what *did better* there. Three pieces, each vectorised over a batch and each with numpy state
that a checkpoint can hold (``state_dict`` / ``load_state_dict``, validated):

:class:`PendingReturns` (a)
    The discounted return-to-go over a bounded horizon H,
    ``G_t = Σ_{j=0}^{h−1} γ^j r_{t+j}``, ``h = min(H, steps to the end of t's episode)``,
    computed online for N envs. A pair waits until its G is known: H rewards after it (its own
    included) have arrived, or its episode ended. So at most H pairs per env are ever pending
    (a ring of H slots per env) and memory is O(H·N) whatever the run's length.
    :meth:`PendingReturns.push` takes one vector step; :meth:`PendingReturns.push_block` a
    (T, N) batch of steps in one vectorised pass, with the same result bit for bit: the way
    for a caller that already batches its pairs, since its cost is per batch (a loop over the
    H offsets), not per step. :func:`discounted_returns` is the same quantity for a whole
    (T, N) block with nothing pending (for rollouts, and the reference for the tests).

:class:`OutcomeCredit` (b, c)
    A running baseline m_k per category (an exponential moving average of the returns credited
    to k, bias-corrected), and the weight of each pair against it.

Truncation. A return is cut where its episode ends, by termination *or* by truncation (a time
limit). After a termination the cut is exact (every later reward is 0). After a truncation
the episode would have gone on, but its continuation is not observed: the next reward the env
hands out belongs to the episode that starts at the autoreset, whose outcome says nothing about
this pair's action, and this library has no value function of its own to bootstrap with (the
learners' critics are theirs and change under it). Adding the next episode's rewards would
credit actions with an unrelated outcome; waiting is impossible; so the return is cut, and each
released pair says so (``Released.cut``: truncated before H rewards), leaving a caller free to
drop or rescale those few pairs. The same holds for pairs still pending when a run stops or an
env is reset by hand (:meth:`PendingReturns.cut`).

The weight (c). With ``A_t = (G_t − m_k) / s`` (``s`` the running root-mean-square of
``G − m`` over all categories when ``normalize=True``, else ``s = 1``)::

    w_t = clip(exp(A_t / τ), w_min, w_max)

This is the exponentiated advantage of advantage-weighted regression (Peng et al., 2019; also
reward-weighted regression): the weighted frequency belief is then the maximum-likelihood
policy under weights exp(A/τ), the KL-regularised improvement of the policy that produced the
pairs. It is smooth (a return slightly above the baseline counts slightly more, where an
indicator 1[G ≥ m_k] jumps), it is never negative (counts stay counts, P_k stays a
distribution), and ``G = m_k`` gives exactly 1. It contains frequency crediting as a limit:
``τ → ∞`` (``temperature=math.inf``) gives every weight exactly 1.0, and then the beliefs are
the frequency beliefs bit for bit, which is why ``w_min ≤ 1 ≤ w_max`` is required.
Normalising by the running scale makes τ dimensionless, so one default serves CartPole's
returns of tens and MuJoCo's of thousands alike.

Defaults and why:

* ``gamma=0.99``: the learners' own discount (the wrappers should pass the learner's γ).
* ``horizon=100``: 1/(1 − γ), the usual effective horizon of γ = 0.99 (γ^100 ≈ 0.37): long
  enough for the consequences of an action to show (a pole falling, a car leaving the road),
  short enough that the belief lags by at most 100 steps and at most 100·N pairs are pending.
* ``rate=0.01``: the baseline averages over about the last 100 returns of its category
  (half-life ≈ 69), enough to average out the noise of one return while following a policy
  that improves over thousands of steps.
* ``temperature=1.0`` on normalised advantages: a pair one standard deviation better than usual
  counts e ≈ 2.7 times, one worse e⁻¹ ≈ 0.37 times.
* ``w_min=0.0, w_max=20.0``: AWR's clip; a single lucky return counts at most 20 pairs.

Example:
    >>> import numpy as np
    >>> pending = PendingReturns(n_envs=1, horizon=2, gamma=0.5)
    >>> credit = OutcomeCredit(n_categories=1, normalize=False)
    >>> out = pending.push(np.array([1.0]), np.array([False]), np.array([False]))
    >>> len(out.returns)  # G_0 waits for r_1
    0
    >>> out = pending.push(np.array([2.0]), np.array([True]), np.array([False]))
    >>> out.returns.tolist(), out.lengths.tolist()  # G_0 = 1 + 0.5·2, G_1 = 2 (terminated)
    ([2.0, 2.0], [2, 1])
    >>> credit.credit(np.array([0, 0]), out.returns).tolist()
    [1.0, 1.0]
"""

from __future__ import annotations

import math
import numbers
from typing import Any, NamedTuple

import numpy as np


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if int(value) < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _check_gamma(gamma: Any) -> float:
    gamma = float(gamma)
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    return gamma


def _discounts(gamma: float, horizon: int) -> np.ndarray:
    """(H,) γ^j for j = 0..H−1 (one array, so the streaming and block returns agree bit for bit)."""
    return gamma ** np.arange(horizon, dtype=np.float64)


def _flags(name: str, value: Any, n: int) -> np.ndarray:
    flags = np.asarray(value)
    if flags.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {flags.shape}")
    if flags.dtype != np.bool_:
        if flags.dtype.kind not in "biu" or not np.isin(flags, (0, 1)).all():
            raise ValueError(f"{name} must be booleans, got dtype {flags.dtype}")
        flags = flags.astype(bool)
    return flags


def _finite(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return array


def discounted_returns(
    rewards: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    gamma: float = 0.99,
    horizon: int = 100,
) -> tuple[np.ndarray, np.ndarray]:
    """The H-step discounted return-to-go of every step of a time-major (T, N) block.

    ``G[t] = Σ_{j<h} γ^j rewards[t+j]`` with ``h = min(H, T − t, steps to the first end of an
    episode at or after t, that step included)``: step t's return stops at its episode's end
    (``terminated | truncated``) and at the block's end. Returns ``(G, h)``, float64 and int64,
    of ``rewards``' shape ((T,) for one env). The loop runs over the H offsets, each a
    vectorised (T, N) operation; nothing loops over samples. A row is the same as
    :class:`PendingReturns` releases for it, bit for bit, when that is complete.

    Example:
        >>> r = np.array([1.0, 2.0, 4.0, 8.0])
        >>> end = np.array([False, True, False, False])
        >>> G, h = discounted_returns(r, end, np.zeros(4, bool), gamma=0.5, horizon=2)
        >>> G.tolist(), h.tolist()  # 1 + 0.5·2 | 2 (ended) | 4 + 0.5·8 | 8 (block ends)
        ([2.0, 2.0, 8.0, 8.0], [2, 1, 2, 1])
    """
    gamma = _check_gamma(gamma)
    horizon = _check_int("horizon", horizon, 1)
    r = np.asarray(rewards, dtype=np.float64)
    if r.ndim not in (1, 2):
        raise ValueError(f"rewards must be (T,) or (T, N), got shape {r.shape}")
    r = _finite("rewards", r, r.shape)
    ends = _flags("terminated", np.ravel(terminated), r.size).reshape(r.shape)
    ends = ends | _flags("truncated", np.ravel(truncated), r.size).reshape(r.shape)
    t = r.shape[0]
    returns = np.zeros(r.shape, dtype=np.float64)
    lengths = np.zeros(r.shape, dtype=np.int64)
    alive = np.ones(r.shape, dtype=bool)  # step t + j still belongs to step t's episode
    discounts = _discounts(gamma, horizon)
    for j in range(min(horizon, t)):
        live = alive[: t - j]
        returns[: t - j] += np.where(live, discounts[j] * r[j:], 0.0)
        lengths[: t - j] += live
        live &= ~ends[j:]
    return returns, lengths


class Released(NamedTuple):
    """Pairs whose return is known, released by :class:`PendingReturns` (R of them).

    Order: by env, and within an env oldest first.
    """

    envs: np.ndarray
    """(R,) int64: the env each pair came from."""
    returns: np.ndarray
    """(R,) float64: its discounted return-to-go G."""
    lengths: np.ndarray
    """(R,) int64: the number of rewards in G (H, or fewer where the episode ended)."""
    cut: np.ndarray
    """(R,) bool: G stopped before H rewards by truncation or :meth:`PendingReturns.cut`,
    not by termination (so it is shorter than the episode's true H-step return)."""
    payload: dict[str, np.ndarray]
    """The payload each pair was pushed with, e.g. ``{"k": (R,), "z": (R, d), "a": (R,)}``."""


class PendingReturns:
    """Pairs waiting for their H-step discounted return, for N envs: a ring of H slots per env.

    Call :meth:`push` once per vector step with the rewards, ``terminated`` and ``truncated``
    that the step's actions produced, and the pairs' ``payload`` (a dict of (N, ...) arrays:
    whatever must travel with a pair to its belief update, e.g. its category, featurised
    observation and internal action). Each env with ``active`` True adds one pending pair; its
    reward is added, discounted, to the return of every pair of that env still pending. Then
    :meth:`push` releases (returns) every pair whose return is complete: the oldest pair of an
    env once it has H rewards, and all of an env's pairs when its episode ends. So no env ever
    has more than H pairs pending (H − 1 between calls).

    ``active=False`` for an env adds nothing and changes nothing for it: the step after an
    episode's end under ``AutoresetMode.NEXT_STEP`` (the env ignores that action, there is no
    pair, and its reward 0 belongs to no episode), or a step the caller does not credit. Under
    ``SAME_STEP`` every env is active every step. ``horizon=1`` releases every pair at once with
    G = its own reward. Bad input (shapes, NaN/inf rewards, a payload that does not match the
    first one) raises ``ValueError`` before anything changes.

    Example:
        >>> import numpy as np
        >>> p = PendingReturns(n_envs=2, horizon=3, gamma=0.5)
        >>> for r in ([1.0, 1.0], [2.0, 2.0]):
        ...     out = p.push(np.array(r), np.zeros(2, bool), np.array([False, True]),
        ...                  payload={"k": np.array([3, 4])})
        >>> out.envs.tolist(), out.returns.tolist(), out.cut.tolist(), out.payload["k"].tolist()
        ([1], [2.0], [True], [4])
        >>> p.pending.tolist()  # env 0 waits for a third reward
        [2, 0]
    """

    def __init__(self, n_envs: int, horizon: int = 100, gamma: float = 0.99) -> None:
        self.n_envs = _check_int("n_envs", n_envs, 1)
        self.horizon = _check_int("horizon", horizon, 1)
        self.gamma = _check_gamma(gamma)
        h = self.horizon
        self._slots = np.arange(h)
        # _discount[new, s] = γ^age of the pair in slot s when the newest pair is in slot
        # ``new`` (age (new − s) mod H): one gather a step instead of building the ages.
        self._discount = _discounts(self.gamma, h)[(self._slots[:, None] - self._slots) % h]
        self._all = np.arange(self.n_envs)
        # Env-major rings: row e holds env e's H slots.
        self._returns = np.zeros((self.n_envs, h), dtype=np.float64)
        self._rewards = np.zeros((self.n_envs, h), dtype=np.float64)  # each pair's own reward
        self._head = np.zeros(self.n_envs, dtype=np.int64)  # slot of each env's oldest pair
        self._count = np.zeros(self.n_envs, dtype=np.int64)
        self._payload: dict[str, np.ndarray] = {}

    @property
    def pending(self) -> np.ndarray:
        """(N,) int64: the number of pairs each env has waiting (at most H − 1 between calls)."""
        return self._count.copy()

    def __len__(self) -> int:
        return int(self._count.sum())

    def _check_payload(
        self, payload: dict[str, Any] | None, lead: tuple[int, ...]
    ) -> dict[str, np.ndarray]:
        """The payload as arrays of shape ``(*lead, ...)``; while pairs are pending it must have
        their layout (keys, row shapes, dtypes); with none pending a new layout is taken."""
        if payload is None:
            payload = {}
        arrays = {str(name): np.asarray(value) for name, value in payload.items()}
        m = len(lead)
        for name, value in arrays.items():
            if value.shape[:m] != lead:
                raise ValueError(
                    f"payload {name!r} must have one row per pair, ({', '.join(map(str, lead))}, "
                    f"...), got shape {value.shape}"
                )
        if not self._count.any():
            return arrays
        if set(arrays) != set(self._payload):
            raise ValueError(
                f"payload keys {sorted(arrays)} differ from the pending pairs' "
                f"{sorted(self._payload)}"
            )
        for name, value in arrays.items():
            ring = self._payload[name]
            if value.shape[m:] != ring.shape[2:] or (
                value.dtype != ring.dtype and not np.can_cast(value.dtype, ring.dtype, "same_kind")
            ):
                raise ValueError(
                    f"payload {name!r} has rows {value.shape[m:]} of {value.dtype}, but the "
                    f"pending pairs have {ring.shape[2:]} of {ring.dtype}"
                )
        return arrays

    def _layout(self, arrays: dict[str, np.ndarray], m: int) -> None:
        """Allocate the payload rings for a new layout (only ever with no pair pending)."""
        same = set(arrays) == set(self._payload) and all(
            value.shape[m:] == self._payload[name].shape[2:]
            and value.dtype == self._payload[name].dtype
            for name, value in arrays.items()
        )
        if not same:
            self._payload = {
                name: np.zeros((self.n_envs, self.horizon, *value.shape[m:]), dtype=value.dtype)
                for name, value in arrays.items()
            }

    def push(
        self,
        rewards: Any,
        terminated: Any,
        truncated: Any,
        active: Any = None,
        payload: dict[str, Any] | None = None,
    ) -> Released:
        """Add one step of N envs; return the pairs whose return is now known (see the class).

        ``rewards`` (N,) finite floats; ``terminated``, ``truncated`` and ``active`` (N,)
        booleans (``active=None``: every env).
        """
        n, h = self.n_envs, self.horizon
        r = _finite("rewards", rewards, (n,))
        term = _flags("terminated", terminated, n)
        trunc = _flags("truncated", truncated, n)
        every = active is None
        cols = self._all if every else np.flatnonzero(_flags("active", active, n))
        arrays = self._check_payload(payload, (n,))
        if not len(cols):
            return self._empty()
        if not self._count.any():
            self._layout(arrays, 1)
        if not every:
            r, term, trunc = r[cols], term[cols], trunc[cols]
        head, count = self._head[cols], self._count[cols]
        new = (head + count) % h  # the new pair's slot: free, since count <= H - 1
        for name, value in arrays.items():
            self._payload[name][cols, new] = value if every else value[cols]
        self._rewards[cols, new] = r
        self._returns[cols, new] = 0.0
        # Every pending pair of an env gains γ^age·r (the same product, in the same order, as
        # discounted_returns). Free slots gain it too and are never read: a slot is zeroed
        # when a pair takes it, and the state_dict holds the pending slots only.
        if every:
            self._returns += self._discount[new] * r[:, None]
        else:
            self._returns[cols] += self._discount[new] * r[:, None]
        count = count + 1
        ended = term | trunc
        if not ended.any():  # the usual step: at most the oldest pair of each env is complete
            full = np.flatnonzero(count == h)
            released = (
                self._release(cols[full], head[full], np.full(len(full), h), None)
                if len(full)
                else self._empty()
            )
            count[full] = h - 1
            head[full] = (head[full] + 1) % h
        else:
            full = ~ended & (count == h)
            offsets = self._slots[None, :]  # (1, H): offset from the oldest pair
            out = (ended[:, None] & (offsets < count[:, None])) | (full[:, None] & (offsets == 0))
            row, offset = np.nonzero(out)  # env-major, oldest first
            lengths = (count[row] - offset).astype(np.int64)
            cut = (trunc & ~term)[row] & (lengths < h)
            released = self._release(cols[row], (head[row] + offset) % h, lengths, cut)
            count = np.where(ended, 0, np.where(full, h - 1, count))
            head = np.where(ended, 0, np.where(full, (head + 1) % h, head))
        self._count[cols] = count
        self._head[cols] = head
        return released

    def push_block(
        self,
        rewards: Any,
        terminated: Any,
        truncated: Any,
        active: Any = None,
        payload: dict[str, Any] | None = None,
    ) -> Released:
        """:meth:`push` for T steps at once, time-major: the same pairs released with the same
        returns, bit for bit, in one vectorised pass (a loop over the H offsets, none over
        steps or samples), so a caller that already holds a batch of pairs (the wrappers'
        ``PendingPairs``) pays per batch, not per step.

        ``rewards``, ``terminated``, ``truncated`` and ``active`` are (T, N) and the payload
        arrays (T, N, ...). The release order is by env, then oldest first (a pair pending from
        an earlier call before this block's). Bad input raises ``ValueError`` before anything
        changes.

        Example:
            >>> import numpy as np
            >>> p = PendingReturns(n_envs=2, horizon=2, gamma=0.5)
            >>> r = np.array([[1.0, 10.0], [2.0, 20.0], [4.0, 40.0]])
            >>> end = np.array([[False, False], [False, True], [False, False]])
            >>> out = p.push_block(r, np.zeros((3, 2), bool), end)
            >>> out.envs.tolist(), out.returns.tolist(), out.cut.tolist()
            ([0, 0, 1, 1], [2.0, 4.0, 20.0, 20.0], [False, False, False, True])
            >>> p.pending.tolist()  # env 0 waits with r = 4, env 1 with r = 40
            [1, 1]
        """
        n, h = self.n_envs, self.horizon
        r = np.asarray(rewards, dtype=np.float64)
        if r.ndim != 2 or r.shape[1] != n:
            raise ValueError(f"rewards must have shape (T, {n}), got {r.shape}")
        t = r.shape[0]
        r = _finite("rewards", r, (t, n))
        term = _flags("terminated", np.ravel(terminated), t * n).reshape(t, n)
        trunc = _flags("truncated", np.ravel(truncated), t * n).reshape(t, n)
        if np.shape(terminated) != (t, n) or np.shape(truncated) != (t, n):
            raise ValueError(f"terminated and truncated must have shape ({t}, {n})")
        act = np.ones((t, n), dtype=bool)
        if active is not None:
            if np.shape(active) != (t, n):
                raise ValueError(f"active must have shape ({t}, {n}), got {np.shape(active)}")
            act = _flags("active", np.ravel(active), t * n).reshape(t, n)
        arrays = self._check_payload(payload, (t, n))
        if not act.any():
            return self._empty()
        if not self._count.any():
            self._layout(arrays, 2)
        envs = self._all[None, :]
        # Each env's sequence: its pending pairs (right-justified in P = H − 1 rows), then its
        # active block steps, moved up in order (a stable sort puts the inactive ones last).
        p_rows = h - 1
        order = np.argsort(~act, axis=0, kind="stable")
        n_active = act.sum(axis=0)
        carry = np.arange(p_rows)[:, None] - (p_rows - self._count)[None, :]  # index in carry
        carry_slots = (self._head[None, :] + np.maximum(carry, 0)) % h
        valid = np.concatenate([carry >= 0, np.arange(t)[:, None] < n_active[None, :]])
        seq_r = np.concatenate([self._rewards[envs, carry_slots], r[order, envs]])
        seq_term = np.concatenate([np.zeros((p_rows, n), bool), term[order, envs]])
        seq_trunc = np.concatenate([np.zeros((p_rows, n), bool), trunc[order, envs]])
        ends = seq_term | seq_trunc
        m = p_rows + t
        returns = np.zeros((m, n), dtype=np.float64)
        lengths = np.zeros((m, n), dtype=np.int64)
        alive = valid.copy()
        by_term = np.zeros((m, n), dtype=bool)
        by_trunc = np.zeros((m, n), dtype=bool)
        discounts = _discounts(self.gamma, h)
        for j in range(min(h, m)):
            live = alive[: m - j] & valid[j:]
            returns[: m - j] += np.where(live, discounts[j] * seq_r[j:], 0.0)
            lengths[: m - j] += live
            by_term[: m - j] |= live & seq_term[j:]
            by_trunc[: m - j] |= live & seq_trunc[j:]
            alive[: m - j] = live & ~ends[j:]
        done = valid & ((lengths == h) | by_term | by_trunc)
        waiting = valid & ~done  # the trailing steps of each env, fewer than H

        def rows_of(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            env, row = np.nonzero(mask.T)  # env-major, oldest first
            return row, env

        def payload_at(row: np.ndarray, env: np.ndarray) -> dict[str, np.ndarray]:
            old = row < p_rows
            out = {}
            for name, ring in self._payload.items():
                value = np.empty((len(row), *ring.shape[2:]), dtype=ring.dtype)
                value[old] = ring[env[old], carry_slots[row[old], env[old]]]
                new = ~old
                value[new] = arrays[name][order[row[new] - p_rows, env[new]], env[new]]
                out[name] = value
            return out

        row, env = rows_of(done)
        cut = by_trunc[row, env] & ~by_term[row, env] & (lengths[row, env] < h)
        released = Released(
            env.astype(np.int64),
            returns[row, env],
            lengths[row, env],
            cut,
            payload_at(row, env),
        )
        # The new pending pairs, oldest in slot 0.
        row, env = rows_of(waiting)
        count = waiting.sum(axis=0)
        slot = np.arange(len(row)) - (np.cumsum(count) - count)[env]
        kept = payload_at(row, env)
        kept_r, kept_g = seq_r[row, env], returns[row, env]
        for name, ring in self._payload.items():
            ring[env, slot] = kept[name]
        self._rewards[env, slot] = kept_r
        self._returns[env, slot] = kept_g
        self._head[:] = 0
        self._count[:] = count
        return released

    def cut(self, envs: Any = None) -> Released:
        """Release every pending pair of ``envs`` (indices or an (N,) mask; ``None``: all) with
        its return so far, marked ``cut``: at the end of a run, before a checkpoint that will not
        hold them, or when an env is reset by hand in the middle of an episode.

        Example:
            >>> import numpy as np
            >>> p = PendingReturns(n_envs=1, horizon=4, gamma=1.0)
            >>> _ = p.push(np.array([1.0]), np.array([False]), np.array([False]))
            >>> _ = p.push(np.array([1.0]), np.array([False]), np.array([False]))
            >>> out = p.cut()
            >>> out.returns.tolist(), out.cut.tolist(), len(p)
            ([2.0, 1.0], [True, True], 0)
        """
        if envs is None:
            cols = self._all
        else:
            index = np.asarray(envs)
            if index.dtype == np.bool_:
                cols = np.flatnonzero(_flags("envs", index, self.n_envs))
            else:
                if index.dtype.kind not in "iu":
                    raise ValueError(f"envs must be env indices or an (N,) mask, got {index.dtype}")
                cols = np.unique(index.astype(np.int64).ravel())
                if len(cols) and (cols[0] < 0 or cols[-1] >= self.n_envs):
                    raise ValueError(f"envs must be in [0, {self.n_envs}), got {index.tolist()}")
        count = self._count[cols]
        out = self._slots[None, :] < count[:, None]
        row, offset = np.nonzero(out)
        h = self.horizon
        released = self._release(
            cols[row].astype(np.int64),
            (self._head[cols][row] + offset) % h,
            (count[row] - offset).astype(np.int64),
            np.ones(len(row), dtype=bool),
        )
        self._count[cols] = 0
        self._head[cols] = 0
        return released

    def _release(
        self, envs: np.ndarray, slots: np.ndarray, lengths: np.ndarray, cut: np.ndarray | None
    ) -> Released:
        """The pairs in ``slots`` of ``envs`` (copies; the caller frees the slots)."""
        return Released(
            envs,  # int64 already: every caller's is a fresh index array
            self._returns[envs, slots],  # fancy indexing: a copy
            lengths,
            np.zeros(len(envs), dtype=bool) if cut is None else cut,
            {name: ring[envs, slots] for name, ring in self._payload.items()},
        )

    def _empty(self) -> Released:
        nothing = np.zeros(0, dtype=np.int64)
        return Released(
            nothing,
            np.zeros(0),
            nothing,
            np.zeros(0, dtype=bool),
            {name: ring[nothing, nothing] for name, ring in self._payload.items()},
        )

    def _live_slots(self, head: np.ndarray, count: np.ndarray) -> np.ndarray:
        """(N, H) bool: the slots that hold a pending pair."""
        return (self._slots[None, :] - head[:, None]) % self.horizon < count[:, None]

    def state_dict(self) -> dict[str, np.ndarray]:
        """The pending pairs and their partial returns as plain arrays (npz-ready, no pickle).

        Holds ``horizon``, ``gamma`` and ``n_envs`` too, so a mismatched load is refused."""
        state = {
            "config": np.array([self.n_envs, self.horizon], dtype=np.int64),
            "gamma": np.array(self.gamma, dtype=np.float64),
            "returns": np.where(self._live_slots(self._head, self._count), self._returns, 0.0),
            "rewards": np.where(self._live_slots(self._head, self._count), self._rewards, 0.0),
            "head": self._head.copy(),
            "count": self._count.copy(),
        }
        state.update({f"payload.{name}": ring.copy() for name, ring in self._payload.items()})
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; ``ValueError`` (nothing changed) if it does not fit."""
        n, h = self.n_envs, self.horizon
        try:
            config = np.asarray(state["config"]).tolist()
            gamma = float(np.asarray(state["gamma"]))
            returns = np.array(state["returns"], dtype=np.float64)
            rewards = np.array(state["rewards"], dtype=np.float64)
            head = np.array(state["head"])
            count = np.array(state["count"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"pending-returns state is incomplete or malformed: {exc}") from exc
        if config != [n, h] or gamma != self.gamma:
            raise ValueError(
                f"pending-returns state is for n_envs, horizon = {config} and gamma = {gamma}, "
                f"not [{n}, {h}] and {self.gamma}"
            )
        if returns.shape != (n, h) or rewards.shape != (n, h):
            raise ValueError("pending-returns state has arrays of the wrong shape")
        if head.shape != (n,) or count.shape != (n,):
            raise ValueError("pending-returns state has arrays of the wrong shape")
        if head.dtype.kind not in "iu" or count.dtype.kind not in "iu":
            raise ValueError("pending-returns head and count must be integers")
        if not (np.isfinite(returns).all() and np.isfinite(rewards).all()):
            raise ValueError("pending-returns state holds NaN or inf returns or rewards")
        if (head < 0).any() or (head >= h).any() or (count < 0).any() or (count >= h).any():
            raise ValueError(f"pending-returns head and count must lie in [0, {h})")
        payload = {}
        for key, value in state.items():
            if key.startswith("payload."):
                ring = np.array(value)
                if ring.ndim < 2 or ring.shape[:2] != (n, h):
                    raise ValueError(f"pending-returns {key} must be ({n}, {h}, ...)")
                payload[key[len("payload.") :]] = ring
        self._head, self._count = head.astype(np.int64), count.astype(np.int64)
        live = self._live_slots(self._head, self._count)
        self._returns = np.where(live, returns, 0.0)
        self._rewards = np.where(live, rewards, 0.0)
        self._payload = payload


class _BaselineState(NamedTuple):
    mean: np.ndarray  # (K,) raw EMA of the returns
    power: np.ndarray  # (K,) (1 − rate)^{n_k}: 1 for a category with no return yet
    sq: float  # raw EMA of the squared advantages
    sq_power: float  # (1 − rate)^{n}


class OutcomeCredit:
    """Per-category return baselines m_k and the outcome weight of each pair (module docstring).

    ``m_k`` is an exponential moving average, at ``rate`` α per return, of the returns credited
    to category k, bias-corrected like Adam's moments: ``m̂_k = m_k / (1 − (1 − α)^{n_k})``, so
    the first return of a category is its baseline exactly and no arbitrary initial value
    lingers. With ``normalize=True`` the advantages ``G − m̂_k`` are divided by their running
    root-mean-square ``s`` (one scalar EMA over all categories, at the same rate).

    :meth:`credit` judges a batch against the baselines as they stood before it (a return must
    not judge itself), then moves them; a category's first batch is judged against its own
    mean. The EMA of a batch equals that of its pairs one at a time, in order. The scale ``s``
    includes the batch being judged, so it is positive whenever an advantage is not 0.
    :meth:`weights` computes the same weights and changes nothing.

    Example:
        >>> import numpy as np
        >>> c = OutcomeCredit(n_categories=2, rate=0.5, temperature=1.0, normalize=False)
        >>> c.credit(np.array([0]), np.array([1.0])).tolist()  # its own baseline: exp(0)
        [1.0]
        >>> c.baseline().tolist()
        [1.0, nan]
        >>> w = c.credit(np.array([0, 0]), np.array([2.0, 1.0]))  # exp(+1), exp(0)
        >>> w.round(4).tolist(), c.baseline().round(4).tolist()  # (.125·1 + .25·2 + .5·1) / .875
        ([2.7183, 1.0], [1.2857, nan])
    """

    def __init__(
        self,
        n_categories: int,
        rate: float = 0.01,
        temperature: float = 1.0,
        w_min: float = 0.0,
        w_max: float = 20.0,
        normalize: bool = True,
    ) -> None:
        self.n_categories = _check_int("n_categories", n_categories, 1)
        self.rate = float(rate)
        if not 0.0 < self.rate <= 1.0:
            raise ValueError(f"rate must be in (0, 1], got {rate}")
        self.temperature = float(temperature)
        if not self.temperature > 0.0:  # inf allowed: the frequency limit
            raise ValueError(
                f"temperature must be > 0 (math.inf: every weight 1), got {temperature}"
            )
        self.w_min, self.w_max = float(w_min), float(w_max)
        if not (0.0 <= self.w_min <= 1.0 <= self.w_max < math.inf):
            raise ValueError(
                f"weights need 0 <= w_min <= 1 <= w_max < inf (1 is the weight of a pair at the "
                f"baseline), got w_min={w_min}, w_max={w_max}"
            )
        self.normalize = bool(normalize)
        k = self.n_categories
        self._state = _BaselineState(np.zeros(k), np.ones(k), 0.0, 1.0)

    def baseline(self) -> np.ndarray:
        """(K,) float64 m̂_k; NaN for a category no return was credited to yet."""
        mean, power = self._state.mean, self._state.power
        seen = power < 1.0
        return np.divide(mean, 1.0 - power, out=np.full_like(mean, np.nan), where=seen)

    def scale(self) -> float:
        """The running root-mean-square s of the advantages (NaN before the first)."""
        sq, power = self._state.sq, self._state.sq_power
        return math.sqrt(sq / (1.0 - power)) if power < 1.0 else math.nan

    def _check(self, categories: Any, returns: Any) -> tuple[np.ndarray, np.ndarray]:
        k = np.asarray(categories)
        if k.ndim != 1 or k.dtype.kind not in "iu":
            raise ValueError(f"categories must be a (B,) integer array, got {k.dtype} {k.shape}")
        if len(k) and (k.min() < 0 or k.max() >= self.n_categories):
            raise ValueError(f"categories must be in [0, {self.n_categories})")
        return k.astype(np.int64), _finite("returns", returns, k.shape)

    def _step(self, k: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, _BaselineState]:
        """The weights of a batch and the state after it (nothing is changed here)."""
        if len(k) == 1:
            return self._step_one(int(k[0]), float(g[0]))
        return self._step_many(k, g)

    def _step_one(self, k: int, g: float) -> tuple[np.ndarray, _BaselineState]:
        """:meth:`_step_many` for one pair, in scalars: the same operations, the same bits."""
        state, keep, rate = self._state, 1.0 - self.rate, self.rate
        mean_k, power_k = float(state.mean[k]), float(state.power[k])
        advantage = g - (mean_k / (1.0 - power_k) if power_k < 1.0 else g)
        mean, power = state.mean.copy(), state.power.copy()
        mean[k] = mean_k * keep + rate * g
        power[k] = power_k * keep
        sq, sq_power, z = state.sq, state.sq_power, advantage
        if self.normalize:
            sq = sq * keep + rate * (advantage * advantage)
            sq_power = sq_power * keep
            s = math.sqrt(sq / (1.0 - sq_power))
            z = advantage / s if s > 0.0 else 0.0
        return self._weights(np.array([z])), _BaselineState(mean, power, sq, sq_power)

    def _weights(self, z: np.ndarray) -> np.ndarray:
        # exp below its overflow (e^700 ≈ 1e304), then the clip: w_min and w_max exactly.
        return np.clip(np.exp(np.minimum(z / self.temperature, 700.0)), self.w_min, self.w_max)

    def _step_many(self, k: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, _BaselineState]:
        state, keep, n_cat = self._state, 1.0 - self.rate, self.n_categories
        counts = np.bincount(k, minlength=n_cat)
        seen = state.power < 1.0
        batch_mean = np.bincount(k, weights=g, minlength=n_cat) / np.maximum(counts, 1)
        reference = np.where(seen, self.baseline(), batch_mean)
        advantage = g - reference[k]
        # Exponent of each return in its category's EMA: the number of later returns of that
        # category in the batch (0 for the last), as if the pairs came one at a time.
        order = np.argsort(k, kind="stable")
        starts = np.cumsum(counts) - counts
        later = np.empty(len(k), dtype=np.int64)
        later[order] = counts[k[order]] - 1 - (np.arange(len(k)) - starts[k[order]])
        mean = state.mean * keep**counts + np.bincount(
            k, weights=self.rate * keep**later * g, minlength=n_cat
        )
        power = state.power * keep**counts
        sq, sq_power = state.sq, state.sq_power
        z = advantage
        if self.normalize and len(k):
            age = np.arange(len(k) - 1, -1, -1)
            sq = sq * keep ** len(k) + float(
                np.sum(self.rate * keep**age * (advantage * advantage))
            )
            sq_power = sq_power * keep ** len(k)
            s = math.sqrt(sq / (1.0 - sq_power))
            z = advantage / s if s > 0.0 else np.zeros_like(advantage)
        return self._weights(z), _BaselineState(mean, power, sq, sq_power)

    def weights(self, categories: Any, returns: Any) -> np.ndarray:
        """(B,) float64 weights of pairs with these categories and returns; nothing changes."""
        return self._step(*self._check(categories, returns))[0]

    def credit(self, categories: Any, returns: Any) -> np.ndarray:
        """:meth:`weights`, then move the baselines (and the scale) by this batch."""
        weights, self._state = self._step(*self._check(categories, returns))
        return weights

    def update(self, categories: Any, returns: Any) -> None:
        """Move the baselines by a batch without asking for its weights."""
        self.credit(categories, returns)

    def state_dict(self) -> dict[str, np.ndarray]:
        s = self._state
        return {
            "mean": s.mean.copy(),
            "power": s.power.copy(),
            "scale": np.array([s.sq, s.sq_power], dtype=np.float64),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; ``ValueError`` (nothing changed) if it does not fit."""
        k = self.n_categories
        try:
            mean = np.array(state["mean"], dtype=np.float64)
            power = np.array(state["power"], dtype=np.float64)
            scale = np.array(state["scale"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"outcome-credit state is incomplete or malformed: {exc}") from exc
        if mean.shape != (k,) or power.shape != (k,) or scale.shape != (2,):
            raise ValueError(
                f"outcome-credit state has shapes {mean.shape}, {power.shape}, {scale.shape}; "
                f"expected ({k},), ({k},), (2,)"
            )
        if not (np.isfinite(mean).all() and np.isfinite(scale).all()):
            raise ValueError("outcome-credit state holds NaN or inf")
        if ((power < 0) | (power > 1)).any() or not 0.0 <= scale[1] <= 1.0 or scale[0] < 0:
            raise ValueError("outcome-credit state: powers must lie in [0, 1], the scale >= 0")
        self._state = _BaselineState(mean, power, float(scale[0]), float(scale[1]))
