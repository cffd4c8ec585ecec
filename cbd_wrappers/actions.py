"""What a belief learns from an action space's actions, and the checks that guard it.

:class:`ActionMap` validates env-space actions (a batch, or the wrappers' one action per step)
and maps them to what the beliefs learn from: 0-based indices for ``Discrete`` spaces, and for a
``Box`` the pre-squash values ``atanh((a - bias) / scale)`` of a bounded box (the raw values of
an unbounded one). :meth:`ActionMap.from_presquash` maps a belief's draws back.

Example:
    >>> from gymnasium import spaces
    >>> actions = ActionMap(spaces.Box(-2.0, 2.0, (1,)))
    >>> actions.to_presquash(np.array([[0.0], [1.0]])).round(4).tolist()
    [[0.0], [0.5493]]
    >>> actions.check_one(np.array([3.0]))
    Traceback (most recent call last):
    ...
    ValueError: actions are outside the bounds of Box(-2.0, 2.0, (1,), float32)
"""

from __future__ import annotations

import operator
from typing import Any

import numpy as np
from gymnasium import spaces

# Keeps atanh finite at the edges of a bounded action space: |u| <= atanh(1 - 1e-6) ≈ 7.25.
_SQUASH_EPS = 1e-6
# How far past its bounds a Box action may lie: this fraction of the dimension's half-width, and
# at least the absolute floor, so that an env's float32 roundings at the bounds still pass.
_BOUND_RTOL = 1e-5
_BOUND_ATOL = 1e-5
_FLOAT64_MAX = float(np.finfo(np.float64).max)
# The scalar types whose values the batch check reads as discrete actions. An exact type test:
# np.timedelta64 subclasses np.integer and bool subclasses int, but the batch check refuses both.
_INTEGER_TYPES = frozenset({int, *(np.dtype(c).type for c in np.typecodes["AllInteger"])})
# check_one compares small bounded Box actions (at most this many values) as Python numbers.
_QUICK_BOX_SIZE = 8


class ActionMap:
    """The checks and the env <-> belief mapping of one ``Discrete`` or ``Box`` action space.

    A ``Box`` must be bounded in every dimension or in none; other spaces raise ``TypeError``.
    """

    def __init__(self, action_space: spaces.Space[Any]) -> None:
        self.action_space = action_space
        if isinstance(action_space, spaces.Discrete):
            self.discrete = True
            self.size = int(action_space.n)
        elif isinstance(action_space, spaces.Box):
            self.discrete = False
            low, high = action_space.low.reshape(-1), action_space.high.reshape(-1)
            bounded = np.isfinite(low) & np.isfinite(high)
            if bounded.any() and not bounded.all():
                raise TypeError(
                    "Box action spaces must be bounded in every dimension or in none, "
                    f"got low={low}, high={high}"
                )
            self._squash = bool(bounded.all())
            self._scale: np.ndarray | None = None
            self._bias: np.ndarray | None = None
            if self._squash:
                self._scale, self._bias, self._inv_scale = _unit_rescaling(low, high)
                self._low_limit, self._high_limit = _tolerance_limits(low, high)
                # check_one's copy of the limits, for its comparisons of Python floats.
                self._quick_low = self._low_limit.tolist()
                self._quick_high = self._high_limit.tolist()
            self.size = int(low.size)
        else:
            raise TypeError(
                f"unsupported action space {type(action_space).__name__}: BeliefStore supports "
                "Discrete (frequency beliefs) and Box (Gaussian beliefs) actions"
            )
        self._action_shape = tuple(action_space.shape or ())
        self._quick_box = not self.discrete and self._squash and self.size <= _QUICK_BOX_SIZE
        self._one_action_shape = (1, *self._action_shape)
        self._vector_action = len(self._action_shape) == 1
        self._action_start = int(getattr(action_space, "start", 0))

    def check_batch(self, actions: Any, n: int) -> np.ndarray:
        """Raise ``ValueError`` unless ``actions`` is a valid batch of ``n``; return them checked.

        Discrete actions must be integers (or integral floats) in range; they come back as
        0-based int64 indices.

        Box actions must be finite. For a bounded box each value must also lie within
        ``[low - tol, high + tol]`` of its dimension, where ``tol = max(1e-5, 1e-5 * (high -
        low) / 2)``: a tolerance relative to the half-width with an absolute floor, which lets
        an env's roundings at the bounds pass. The two limits are computed once, in float64 from
        the bounds themselves, rounded once and clipped to float64's finite range (so that
        ``inf`` never passes), and each value is compared with them exactly, whatever its dtype
        (integers beyond 2**53 excepted, which numpy compares as float64). So every box has the
        same edge, however narrow, wide or far from zero it is.

        Box actions come back as the (n, D) array, rescaled to about [-1, 1] when the box is
        bounded (``(a - bias) / scale``, see :func:`_unit_rescaling` and :meth:`internal`); a
        dimension of zero width maps to 0.
        """
        a = np.asarray(actions)
        if self.discrete:
            if a.shape != (n,):
                raise ValueError(f"discrete actions must have shape ({n},), got {a.shape}")
            kind = a.dtype.kind
            if kind == "f":
                if not np.isfinite(a).all():
                    raise ValueError("actions contain NaN or inf")
                if (a != np.round(a)).any():
                    raise ValueError("discrete actions must be integers")
            elif kind not in "iu":
                raise ValueError(f"discrete actions must be integers, got dtype {a.dtype}")
            idx = a.astype(np.int64) - self._action_start
            if n == 1:
                bad = not 0 <= int(idx[0]) < self.size
            else:
                bad = n > 0 and (idx.min() < 0 or idx.max() >= self.size)
            if bad:
                first = a[(idx < 0) | (idx >= self.size)][0]
                raise ValueError(f"action {first} is out of range for {self.action_space}")
            return idx
        if a.shape != (n, *self._action_shape):
            raise ValueError(f"actions must have shape ({n}, {self._action_shape}), got {a.shape}")
        if a.dtype.kind not in "iuf":
            raise ValueError(f"actions must be numeric, got dtype {a.dtype}")
        flat = a.reshape(n, -1)
        if not self._squash:
            if not np.isfinite(flat).all():
                raise ValueError("actions contain NaN or inf")
            return flat
        # The finite limits catch NaN, inf and out-of-bounds alike (NaN compares False).
        if not ((flat >= self._low_limit) & (flat <= self._high_limit)).all():
            if not np.isfinite(flat).all():
                raise ValueError("actions contain NaN or inf")
            raise ValueError(f"actions are outside the bounds of {self.action_space}")
        return (flat - self._bias) * self._inv_scale

    def check_one(self, action: Any, batch_of_one: bool = False) -> None:
        """Raise ``ValueError`` unless ``action`` is one valid action for the action space:
        unbatched, or with ``batch_of_one`` a batch of one shaped ``(1, *shape)`` (a vector env
        of one).

        Accepts and refuses exactly what the batch check does, ``check_batch(action, 1)`` of
        the batch of one (``np.asarray(action)[None]`` when unbatched), with its messages. It is
        the wrappers' per-step check, so where it can vouch for an action itself it skips the
        batch check's numpy round trip, which costs several times as much. It vouches only for

        * a small bounded Box action of float16, float32 or float64 whose values all lie within
          the batch check's limits ``[low - tol, high + tol]``, compared as Python floats with
          the same float64 limits (exact for those dtypes, as numpy's comparisons are; NaN
          fails every comparison and the limits are finite, so inf fails too);
        * a discrete action that is an integer in range: an integer scalar or an integer array
          of the action's own shape, or with ``batch_of_one`` an integer array of shape ``(1,)``.

        Everything else, valid or not, goes to the batch check, so one test of what a quick
        valid action is serves both forms and cannot drift from the batch check's verdicts.
        """
        if self._quick_box:
            a = action if type(action) is np.ndarray else np.asarray(action)
            # Not longdouble: tolist() would not give Python floats (the batch check compares it
            # exactly).
            if a.dtype.char in "efd" and a.shape == (
                self._one_action_shape if batch_of_one else self._action_shape
            ):
                if self._vector_action:  # (D,), or (1, D) whose one row holds the values
                    values = a.tolist()
                    if batch_of_one:
                        values = values[0]
                else:
                    values = a.reshape(-1).tolist()
                if all(map(operator.le, self._quick_low, values)) and all(
                    map(operator.le, values, self._quick_high)
                ):
                    return
        elif self.discrete:
            kind = type(action)
            if kind in _INTEGER_TYPES:
                # A scalar is one unbatched action; a batch of one must be an array.
                if not batch_of_one and 0 <= int(action) - self._action_start < self.size:
                    return
            elif (
                kind is np.ndarray
                and action.shape == ((1,) if batch_of_one else ())
                and action.dtype.kind in "iu"
                and 0 <= action.item() - self._action_start < self.size
            ):
                return
        self.check_batch(action if batch_of_one else np.asarray(action)[None], 1)

    def internal_unchecked(self, actions: np.ndarray) -> np.ndarray:
        """:meth:`internal` of env-space actions that were validated already."""
        a = np.asarray(actions)
        if self.discrete:
            return a.astype(np.int64).reshape(len(a)) - self._action_start
        flat = a.reshape(len(a), -1)
        return self.internal(flat if not self._squash else (flat - self._bias) * self._inv_scale)

    def internal(self, checked: np.ndarray) -> np.ndarray:
        """What the belief learns from: indices, or pre-squash (atanh of the unit action)."""
        if self.discrete or not self._squash:
            return checked if self.discrete else checked.astype(np.float64)
        return np.arctanh(np.clip(checked, -1.0 + _SQUASH_EPS, 1.0 - _SQUASH_EPS))

    def to_presquash(self, actions: np.ndarray) -> np.ndarray:
        """Env-space Box actions (B, *shape) -> pre-squash (B, D) float64 (validated)."""
        return self.internal(self.check_batch(actions, len(actions)))

    def from_presquash(self, u: np.ndarray) -> np.ndarray:
        """Pre-squash (B, D) -> env-space actions (B, *shape) in the action space's dtype."""
        assert isinstance(self.action_space, spaces.Box)
        u = np.asarray(u, dtype=np.float64)
        a = np.tanh(u) * self._scale + self._bias if self._squash else u
        return a.reshape(len(u), *self.action_space.shape).astype(self.action_space.dtype)


def _unit_rescaling(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(scale, bias, 1 / scale)`` of a bounded Box, float64 per dimension: ``(a - bias) / scale``
    maps ``[low, high]`` onto ``[-1, 1]``, the unit action that :meth:`ActionMap.internal`
    squashes.

    Scale and bias are the half-width and centre computed in the space's own dtype, then
    widened, so that saved beliefs and published runs keep the numbers they learnt. (They are not
    the bounds check's arithmetic, which works from the bounds in float64.) A dimension whose
    scale has no finite reciprocal (zero width, or a float64 width so small that ``1 / scale``
    overflows) carries no information and maps every value to 0: its ``1 / scale`` is 0, and a
    zero-width dimension's bias is its bound (the centre, unless ``high + low`` overflowed).
    A box whose width overflows the dtype has an infinite scale, and its values map to 0 too.
    """
    with np.errstate(over="ignore", divide="ignore"):
        scale = ((high - low) / 2.0).astype(np.float64)
        bias = ((high + low) / 2.0).astype(np.float64)
        inv_scale = 1.0 / scale
    inv_scale[~np.isfinite(inv_scale)] = 0.0
    zero = scale == 0.0
    bias[zero] = low[zero]
    return scale, bias, inv_scale


def _tolerance_limits(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The float64 limits ``low - tol`` and ``high + tol`` of a bounded Box's bounds check
    (:meth:`ActionMap.check_batch`), ``tol = max(atol, rtol * (high - low) / 2)``, clipped to
    float64's finite range so that a comparison with them also refuses ``inf`` and NaN."""
    low, high = low.astype(np.float64), high.astype(np.float64)
    half_width = 0.5 * high - 0.5 * low  # (high - low) / 2, without overflow for any bounds
    tol = np.maximum(_BOUND_ATOL, _BOUND_RTOL * half_width)
    with np.errstate(over="ignore"):  # past float64's range: the clip brings it back
        return (
            np.maximum(low - tol, -_FLOAT64_MAX),
            np.minimum(high + tol, _FLOAT64_MAX),
        )
