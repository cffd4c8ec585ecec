"""Featurisers: map a batch of raw observations to a (B, d) float32 feature matrix for CCF.

Every featuriser is a callable ``obs_batch -> (B, d) float32``.  The built-in ones also expose
``update(obs_batch)`` (learn running statistics), ``freeze()``, and ``state_dict()`` /
``load_state_dict()`` made only of numpy arrays, so a :class:`~cbd_wrappers.store.BeliefStore`
can persist them without pickle.

The built-in featurisers, chosen from the observation space (:func:`make_featurizer`):

* low-dimensional ``Box``: :class:`RunningNormalizer`; image ``Box``: :class:`PixelFeaturizer`;
  ``Discrete`` / ``MultiDiscrete``: :class:`OneHotFeaturizer`; ``MultiBinary``: normalised;
* ``Dict`` and ``Tuple`` of those leaves (``Box``, ``Discrete``, ``MultiDiscrete``,
  ``MultiBinary``; nested allowed): :class:`FlattenFeaturizer`, each observation flattened
  exactly as ``gymnasium.spaces.flatten`` flattens it (one-hot for the discrete leaves), in one
  vectorised pass over the batch, then normalised like a vector ``Box``.

**The custom featuriser contract.** ``featurizer=fn`` may be any callable that takes a batch of
B observations *in the space's own batched layout*, exactly as ``gymnasium.vector`` batches
them (``gymnasium.vector.utils.batch_space`` / ``concatenate``), and returns a (B, d) float
array with the same d on every call:

* ``Box``, ``Discrete``, ``MultiDiscrete``, ``MultiBinary``: a (B, *space.shape) array;
* ``Dict``: a dict with the space's keys, each the batched layout of its subspace (a (B, ...)
  array for an array leaf);
* ``Tuple``: a tuple with one batched layout per subspace;
* any other space (``Text``, ``Graph``, ``Sequence``...): a tuple of the B observations.

It is the same layout everywhere: in :meth:`BeliefStore.encode`, :meth:`~BeliefStore.categorize`
and :meth:`~BeliefStore.observe`, for one row (the single-env wrapper batches its observation
as a batch of one, :func:`batch_one`) and for many (the vector wrapper hands over what the
vector env returned). The output is checked: (B, d), finite, a constant width.

Example (the layout a custom featuriser receives for a ``Tuple`` space):
    >>> from gymnasium import spaces
    >>> space = spaces.Tuple((spaces.Box(-1, 1, (2,)), spaces.Discrete(3)))
    >>> one = (np.zeros(2, np.float32), 2)
    >>> batch = batch_one(space, one)
    >>> type(batch).__name__, batch[0].shape, batch[1].shape
    ('tuple', (1, 2), (1,))
    >>> FlattenFeaturizer(space).pre(batch).tolist()  # gymnasium.spaces.flatten, row by row
    [[0.0, 0.0, 0.0, 0.0, 1.0]]

Each built-in featuriser is split in two, ``self(obs) == self.from_pre(self.pre(obs))``:

* ``pre(obs)``: the stateless part (flatten, pool, one-hot, or the whole custom callable). Its
  rows ``z`` are what travels with an observation from its categorisation to its credit.
* ``from_pre(z)``: the rest, an affine map ``z @ A + b`` given by ``linear()`` (``None`` when it
  is the identity), so the nearest-centroid scores can be folded into one product on ``z``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

FeaturizerFn = Callable[[Any], np.ndarray]

SUPPORTED_OBSERVATION_SPACES = (
    "Box (vectors or images), Discrete, MultiDiscrete, MultiBinary, and Dict or Tuple spaces of "
    "those (nested allowed)"
)
# The spaces whose batched layout is one array with a leading batch axis.
ARRAY_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)
STRUCTURED_SPACES = (spaces.Dict, spaces.Tuple)


def batch_length(obs: Any, space: spaces.Space[Any] | None = None) -> int:
    """The leading (batch) length of a batch in a space's batched layout.

    With ``space``, the layout is checked (a ``Dict``'s keys, a ``Tuple``'s length, the same
    length in every part) and a mismatch raises ``ValueError``; without it, the length of an
    array or of the first part of a dict / tuple batch.

    Example:
        >>> from gymnasium import spaces
        >>> space = spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "b": spaces.Discrete(3)})
        >>> batch_length({"a": np.zeros((5, 2)), "b": np.zeros(5, np.int64)}, space)
        5
    """
    if space is not None and not isinstance(space, ARRAY_SPACES):
        return _structure_length(space, obs, "observations")
    if isinstance(obs, dict):
        return batch_length(next(iter(obs.values())))
    if isinstance(obs, tuple):
        return batch_length(obs[0])
    try:
        return len(obs)
    except TypeError as exc:
        raise ValueError("observations must be a batch with a leading axis") from exc


def _structure_length(space: spaces.Space[Any], obs: Any, where: str) -> int:
    """B of a batch in ``space``'s batched layout; ``ValueError`` naming ``where`` if the
    structure (keys, tuple length, batch lengths) does not fit the space."""
    lengths = list(_part_lengths(space, obs, where))
    if not lengths:
        raise ValueError(f"{where} hold no arrays for {space}")
    first_where, n = lengths[0]
    for part, m in lengths[1:]:
        if m != n:
            raise ValueError(
                f"observations must have one batch length: {first_where} has {n} rows, "
                f"{part} has {m}"
            )
    return n


def _part_lengths(space: spaces.Space[Any], obs: Any, where: str) -> Iterator[tuple[str, int]]:
    if isinstance(space, spaces.Dict):
        for key, sub in _dict_parts(space, obs, where):
            yield from _part_lengths(space[key], sub, f"{where}[{key!r}]")
        return
    if isinstance(space, spaces.Tuple):
        for i, sub in enumerate(_tuple_parts(space, obs, where)):
            yield from _part_lengths(space[i], sub, f"{where}[{i}]")
        return
    if isinstance(space, ARRAY_SPACES):
        shape = np.shape(obs)
        if not shape:
            raise ValueError(
                f"{where} must be a batch with a leading axis for {space}, got a scalar"
            )
        yield where, shape[0]
        return
    if not isinstance(obs, tuple | list):  # gymnasium batches other spaces as a tuple
        raise ValueError(
            f"{where} must be a tuple of observations for {space} (its batched layout), "
            f"got {type(obs).__name__}"
        )
    yield where, len(obs)


def _dict_parts(space: spaces.Dict, obs: Any, where: str) -> Iterator[tuple[str, Any]]:
    """The parts of a ``Dict`` batch in the space's key order; ``ValueError`` for wrong keys."""
    if not isinstance(obs, Mapping):
        raise ValueError(
            f"{where} must be a dict with the keys {list(space.spaces)} for {space}, "
            f"got {type(obs).__name__}"
        )
    if len(obs) != len(space.spaces) or any(key not in obs for key in space.spaces):
        missing = [key for key in space.spaces if key not in obs]
        extra = [key for key in obs if key not in space.spaces]
        raise ValueError(
            f"{where} must have the keys {list(space.spaces)} of the Dict space: "
            f"missing {missing}, unexpected {extra}"
        )
    for key in space.spaces:
        yield key, obs[key]


def _tuple_parts(space: spaces.Tuple, obs: Any, where: str) -> tuple[Any, ...] | list[Any]:
    """The parts of a ``Tuple`` batch; ``ValueError`` for a wrong type or length."""
    if not isinstance(obs, tuple | list) or len(obs) != len(space.spaces):
        got = f"length {len(obs)}" if isinstance(obs, tuple | list) else type(obs).__name__
        raise ValueError(
            f"{where} must be a tuple of {len(space.spaces)} parts for {space}, got {got}"
        )
    return obs


def batch_one(space: spaces.Space[Any], obs: Any) -> Any:
    """One unbatched observation as a batch of one in ``space``'s batched layout.

    What ``gymnasium.vector.utils.concatenate(space, [obs], ...)`` gives, without its copies:
    ``obs[None]`` for an array space, a dict / tuple of batches of one for ``Dict`` / ``Tuple``,
    ``(obs,)`` for any other space. ``ValueError`` if a ``Dict``'s keys or a ``Tuple``'s length
    do not fit the space.

    Example:
        >>> from gymnasium import spaces
        >>> space = spaces.Dict({"pos": spaces.Box(-1, 1, (2,)), "mode": spaces.Discrete(3)})
        >>> batch = batch_one(space, {"pos": np.zeros(2), "mode": 1})
        >>> {key: value.shape for key, value in batch.items()}
        {'mode': (1,), 'pos': (1, 2)}
    """
    return _batch_one(space, obs, "observation")


def _batch_one(space: spaces.Space[Any], obs: Any, where: str) -> Any:
    if isinstance(space, spaces.Dict):
        return {
            key: _batch_one(space[key], sub, f"{where}[{key!r}]")
            for key, sub in _dict_parts(space, obs, where)
        }
    if isinstance(space, spaces.Tuple):
        parts = _tuple_parts(space, obs, where)
        return tuple(
            _batch_one(sub, part, f"{where}[{i}]")
            for i, (sub, part) in enumerate(zip(space.spaces, parts, strict=True))
        )
    if isinstance(space, ARRAY_SPACES):
        return np.asarray(obs)[None]
    return (obs,)


def take_rows(space: spaces.Space[Any], batch: Any, rows: np.ndarray) -> Any:
    """The rows ``rows`` (indices or a boolean mask) of a batch in ``space``'s batched layout.

    Example:
        >>> from gymnasium import spaces
        >>> space = spaces.Tuple((spaces.Box(-1, 1, (2,)), spaces.Discrete(3)))
        >>> part = take_rows(space, (np.zeros((4, 2)), np.arange(4)), np.array([1, 3]))
        >>> part[0].shape, part[1].tolist()
        ((2, 2), [1, 3])
    """
    if isinstance(space, spaces.Dict):
        parts = _dict_parts(space, batch, "observations")
        return {key: take_rows(space[key], sub, rows) for key, sub in parts}
    if isinstance(space, spaces.Tuple):
        parts = _tuple_parts(space, batch, "observations")
        return tuple(
            take_rows(sub, part, rows) for sub, part in zip(space.spaces, parts, strict=True)
        )
    if isinstance(space, ARRAY_SPACES):
        return np.asarray(batch)[rows]
    index = np.asarray(rows)
    if index.dtype == bool:
        index = np.flatnonzero(index)
    return tuple(batch[int(i)] for i in index)


def is_flattenable(space: spaces.Space[Any]) -> bool:
    """Whether ``space`` is a non-empty ``Dict`` / ``Tuple`` (nested allowed) of array leaves
    only, which :class:`FlattenFeaturizer` featurises.

    Example:
        >>> from gymnasium import spaces
        >>> is_flattenable(spaces.Tuple((spaces.Box(-1, 1, (2,)), spaces.Discrete(3))))
        True
        >>> is_flattenable(spaces.Dict({"name": spaces.Text(5)}))
        False
    """
    if isinstance(space, spaces.Dict | spaces.Tuple):
        parts = list(space.spaces.values()) if isinstance(space, spaces.Dict) else space.spaces
        return bool(parts) and all(
            isinstance(sub, ARRAY_SPACES) or is_flattenable(sub) for sub in parts
        )
    return False


def _leaves(space: spaces.Space[Any], where: str) -> Iterator[tuple[tuple[Any, ...], Any, str]]:
    """(path, leaf space, name) of every array leaf, in ``gymnasium.spaces.flatten``'s order."""
    if isinstance(space, spaces.Dict):
        for key, sub in space.spaces.items():
            for path, leaf, name in _leaves(sub, f"{where}[{key!r}]"):
                yield (key, *path), leaf, name
    elif isinstance(space, spaces.Tuple):
        for i, sub in enumerate(space.spaces):
            for path, leaf, name in _leaves(sub, f"{where}[{i}]"):
                yield (i, *path), leaf, name
    else:
        yield (), space, where


@runtime_checkable
class StatefulFeaturizer(Protocol):
    """The interface of the built-in featurisers (a custom one need only be callable)."""

    dim: int
    stateless: bool

    def __call__(self, obs: np.ndarray) -> np.ndarray: ...

    def pre(self, obs: Any) -> np.ndarray: ...

    def from_pre(self, z: np.ndarray) -> np.ndarray: ...

    def linear(self) -> tuple[np.ndarray, np.ndarray] | None: ...

    def update(self, obs: np.ndarray) -> None: ...

    def freeze(self) -> None: ...

    def state_dict(self) -> dict[str, np.ndarray]: ...

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None: ...


class RunningNormalizer:
    """Flatten, then standardise with a running mean and variance (Chan's parallel update).

    The statistics are learnt until :meth:`freeze` is called.  The store freezes them at the first
    k-means fit, so that the feature space the centroids live in never moves under them.

    A (near-)constant dimension has no spread to standardise by: ``1/sqrt(var + eps)`` would be
    about ``1e4``, and once the statistics are frozen a tiny later wiggle in that dimension would
    outweigh every other one.  A dimension whose standard deviation is below ``rel_tol`` times
    the median standard deviation of the other dimensions is therefore scaled as a typical
    dimension is (by ``1 / median std``; by 1 when every dimension is constant). The featuriser
    stays affine.

    Example:
        >>> f = RunningNormalizer((3,))
        >>> f.update(np.array([[0.0, 1.0, 2.0], [2.0, 3.0, 4.0]]))
        >>> f(np.array([[1.0, 2.0, 3.0]])).round(3).tolist()
        [[0.0, 0.0, 0.0]]
        >>> g = RunningNormalizer((2,))
        >>> g.update(np.array([[0.0, 5.0], [4.0, 5.0]]))  # dimension 1 is constant
        >>> g(np.array([[2.0, 5.5]])).round(3).tolist()
        [[0.0, 0.25]]
    """

    def __init__(
        self, shape: tuple[int, ...], epsilon: float = 1e-8, rel_tol: float = 1e-3
    ) -> None:
        self.dim = int(np.prod(shape)) if len(shape) else 1
        self.epsilon = epsilon
        self.rel_tol = float(rel_tol)
        self.mean = np.zeros(self.dim, dtype=np.float64)
        self.var = np.ones(self.dim, dtype=np.float64)
        self.count = 0.0
        self.frozen = False
        self.stateless = False
        self._refresh()

    def scale(self) -> np.ndarray:
        """(d,) float64 multipliers: ``1/std``, or the neutral ``1/median std`` where constant."""
        std = np.sqrt(np.maximum(self.var, 0.0))
        # A spread below float rounding of the values is no spread at all.
        live = std > 1e-12 * np.maximum(1.0, np.abs(self.mean))
        reference = float(np.median(std[live])) if live.any() else 1.0
        degenerate = std < self.rel_tol * reference
        return np.where(degenerate, 1.0 / reference, 1.0 / np.sqrt(self.var + self.epsilon))

    def _refresh(self) -> None:
        self._mean32 = self.mean.astype(np.float32)
        self._inv_std32 = self.scale().astype(np.float32)

    def update(self, obs: np.ndarray) -> None:
        if self.frozen:
            return
        x = obs.reshape(len(obs), -1).astype(np.float64)
        n = len(x)
        if n == 0:
            return
        b_mean, b_var = x.mean(axis=0), x.var(axis=0)
        total = self.count + n
        delta = b_mean - self.mean
        self.mean = self.mean + delta * n / total
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        self.var = m2 / total
        self.count = total
        self._refresh()

    def freeze(self) -> None:
        self.frozen = True

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.from_pre(self.pre(obs))

    def pre(self, obs: np.ndarray) -> np.ndarray:
        """The input of the affine part: the flattened batch (in its own float dtype)."""
        return obs.reshape(len(obs), -1)

    def from_pre(self, z: np.ndarray) -> np.ndarray:
        """(B, d) flattened observations -> (B, d) float32 standardised features."""
        # No clipping: it would break the affine form that linear() exposes, and k-means does not
        # need it (an outlier is still assigned to its nearest centroid).
        return (z - self._mean32) * self._inv_std32

    def linear(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, b)`` with ``self(obs) == self.pre(obs) @ A + b``."""
        return np.diag(self._inv_std32), -self._mean32 * self._inv_std32

    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "mean": self.mean,
            "var": self.var,
            "count": np.array(self.count),
            "frozen": np.array(self.frozen),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        mean, var = np.asarray(state["mean"], np.float64), np.asarray(state["var"], np.float64)
        if mean.shape != (self.dim,) or var.shape != (self.dim,):
            raise ValueError(f"normaliser state has shape {mean.shape}, expected ({self.dim},)")
        if not (np.isfinite(mean).all() and np.isfinite(var).all()) or (var < 0).any():
            raise ValueError("normaliser state must be finite with a non-negative variance")
        self.mean, self.var = mean.copy(), var.copy()
        self.count = float(state["count"])
        self.frozen = bool(state["frozen"])
        self._refresh()


class PixelFeaturizer:
    """Average-pool image observations to a small grid, then apply a fixed random projection.

    The two largest axes of the observation are taken as the spatial ones, so (H, W, C),
    (C, H, W) and stacked frames such as (4, 84, 84) all work.  The projection matrix comes from
    scikit-learn's :class:`~sklearn.random_projection.GaussianRandomProjection` and is fixed by
    ``seed``; it is applied as one matrix product per batch.

    Example:
        >>> f = PixelFeaturizer((4, 84, 84), grid=(6, 6), n_components=16, seed=0)
        >>> f(np.zeros((2, 4, 84, 84), dtype=np.uint8)).shape
        (2, 16)
    """

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        grid: tuple[int, int] = (8, 8),
        n_components: int = 32,
        scale: float = 1.0 / 255.0,
        seed: int = 0,
    ) -> None:
        if len(obs_shape) < 2:
            raise ValueError(f"an image observation needs at least 2 axes, got shape {obs_shape}")
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.scale = float(scale)
        spatial = sorted(np.argsort(self.obs_shape, kind="stable")[-2:].tolist())
        self._spatial = tuple(spatial)
        self._channel_axes = tuple(i for i in range(len(obs_shape)) if i not in spatial)
        gh, gw = (min(g, self.obs_shape[a]) for g, a in zip(grid, spatial, strict=True))
        self.grid = (gh, gw)
        # Crop to a multiple of the grid so pooling is one reshape + mean, with no Python loop.
        self._crop = (self.obs_shape[spatial[0]] // gh * gh, self.obs_shape[spatial[1]] // gw * gw)
        n_channels = int(np.prod([self.obs_shape[i] for i in self._channel_axes])) or 1
        self.pooled_dim = gh * gw * n_channels
        self.dim = min(int(n_components), self.pooled_dim)
        from sklearn.random_projection import GaussianRandomProjection  # ~1 s: only when used

        projection = GaussianRandomProjection(n_components=self.dim, random_state=seed)
        projection.fit(np.zeros((1, self.pooled_dim), dtype=np.float32))
        self.components = np.ascontiguousarray(projection.components_.T, dtype=np.float32)
        self.stateless = True

    def pool(self, obs: np.ndarray) -> np.ndarray:
        """(B, *obs_shape) -> (B, pooled_dim) float32 block averages."""
        b = len(obs)
        order = (0, *(1 + a for a in self._channel_axes), *(1 + a for a in self._spatial))
        x = np.transpose(obs, order)[..., : self._crop[0], : self._crop[1]]
        gh, gw = self.grid
        x = x.reshape(b, -1, gh, self._crop[0] // gh, gw, self._crop[1] // gw)
        return x.mean(axis=(3, 5), dtype=np.float32).reshape(b, -1) * np.float32(self.scale)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.from_pre(self.pool(obs))

    def pre(self, obs: np.ndarray) -> np.ndarray:
        """The input of the linear part: the pooled frames."""
        return self.pool(obs)

    def from_pre(self, z: np.ndarray) -> np.ndarray:
        """(B, pooled_dim) pooled frames -> (B, dim) projected features."""
        return z @ self.components

    def linear(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, b)`` with ``self(obs) == self.pre(obs) @ A + b``."""
        return self.components, np.zeros(self.dim, dtype=np.float32)

    def update(self, obs: np.ndarray) -> None:
        """Stateless: the projection is fixed at construction."""

    def freeze(self) -> None:
        """Stateless: nothing to freeze."""

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"components": self.components}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        components = np.asarray(state["components"], dtype=np.float32)
        if components.shape != self.components.shape:
            raise ValueError(
                f"projection has shape {components.shape}, expected {self.components.shape}"
            )
        self.components = np.ascontiguousarray(components)


class OneHotFeaturizer:
    """One-hot encode ``Discrete`` or ``MultiDiscrete`` observations (concatenated per factor).

    Factor ``i`` takes the values ``start[i] .. start[i] + nvec[i] - 1``, as in Gymnasium's
    ``Discrete(n, start=s)`` and ``MultiDiscrete(nvec, start=...)``; :meth:`from_space` reads both
    from the space. A value outside its range raises ``ValueError`` (it would otherwise land on
    another value's, or another factor's, column).

    Example:
        >>> OneHotFeaturizer([3])(np.array([0, 2])).tolist()
        [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
        >>> from gymnasium import spaces
        >>> OneHotFeaturizer.from_space(spaces.Discrete(3, start=-1))(np.array([-1, 1])).tolist()
        [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """

    def __init__(self, nvec: list[int] | np.ndarray, start: list[int] | np.ndarray | None = None):
        self.nvec = np.asarray(nvec, dtype=np.int64).reshape(-1)
        self.start = (
            np.zeros_like(self.nvec)
            if start is None
            else np.broadcast_to(np.asarray(start, dtype=np.int64).reshape(-1), self.nvec.shape)
        )
        self._offsets = np.concatenate([[0], np.cumsum(self.nvec)[:-1]]) - self.start
        self.dim = int(self.nvec.sum())
        self.stateless = True

    @classmethod
    def from_space(cls, space: spaces.Discrete | spaces.MultiDiscrete) -> OneHotFeaturizer:
        """The one-hot featuriser of a ``Discrete`` or ``MultiDiscrete`` space, with its start."""
        if isinstance(space, spaces.Discrete):
            return cls([int(space.n)], [int(space.start)])
        if isinstance(space, spaces.MultiDiscrete):
            return cls(space.nvec, getattr(space, "start", None))
        raise TypeError(f"one-hot features need a Discrete or MultiDiscrete space, got {space}")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.pre(obs)

    def pre(self, obs: Any) -> np.ndarray:
        """(B,) or (B, factors) integer observations -> (B, dim) float32 one-hot rows."""
        x = np.asarray(obs)
        n = len(x)
        values = x.astype(np.int64).reshape(n, -1)
        if values.shape[1] != len(self.nvec):
            raise ValueError(
                f"observations have {values.shape[1]} factors, expected {self.nvec.size}"
            )
        rel = values - self.start
        if n and ((rel < 0).any() or (rel >= self.nvec).any()):
            raise ValueError(
                f"observations out of range: factor values must lie in [start, start + n) with "
                f"start={self.start.tolist()}, n={self.nvec.tolist()}"
            )
        out = np.zeros((n, self.dim), dtype=np.float32)
        np.put_along_axis(out, values + self._offsets, 1.0, axis=1)
        return out

    def from_pre(self, z: np.ndarray) -> np.ndarray:
        """The identity: the one-hot rows are the features."""
        return z

    def linear(self) -> None:
        """``None``: :meth:`from_pre` is the identity."""
        return None

    def update(self, obs: np.ndarray) -> None:
        """Stateless."""

    def freeze(self) -> None:
        """Stateless."""

    def state_dict(self) -> dict[str, np.ndarray]:
        return {}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Stateless."""


class FlattenFeaturizer(RunningNormalizer):
    """``Dict`` / ``Tuple`` observations: flattened as ``gymnasium.spaces.flatten`` does, then
    normalised with running statistics (:class:`RunningNormalizer`).

    :meth:`pre` takes a batch in the space's batched layout (a dict of (B, ...) arrays for a
    ``Dict``, a tuple for a ``Tuple``, nested as the space is) and returns the (B, d) rows that
    ``np.stack([gymnasium.spaces.flatten(space, o) for o in observations])`` would give (in
    float32, or float64 when a ``Box`` leaf is float64): one pass per leaf over the whole batch,
    with no loop over the observations. Discrete leaves become one-hot rows, so a category's
    centroid is a frequency per value.

    Every leaf is validated on the way (``ValueError`` naming the leaf, e.g.
    ``observations['pos']``): the keys and tuple lengths of the space, shape ``(B, *shape)``,
    a numeric dtype, finite values, integers in range for ``Discrete`` / ``MultiDiscrete``,
    0 or 1 for ``MultiBinary``.

    Example:
        >>> from gymnasium import spaces
        >>> space = spaces.Dict({"pos": spaces.Box(-1, 1, (2,)), "mode": spaces.Discrete(3)})
        >>> f = FlattenFeaturizer(space)
        >>> f.pre({"pos": np.array([[0.5, -0.5]]), "mode": np.array([2])}).tolist()
        [[0.0, 0.0, 1.0, 0.5, -0.5]]
        >>> f.dim == spaces.flatdim(space)
        True
    """

    def __init__(self, space: spaces.Dict | spaces.Tuple) -> None:
        if not is_flattenable(space):
            raise TypeError(
                f"FlattenFeaturizer needs a Dict or Tuple space of Box, Discrete, MultiDiscrete "
                f"or MultiBinary leaves, got {space}"
            )
        self.space = space
        super().__init__((int(spaces.flatdim(space)),))
        layout = []
        start = 0
        wide = False
        for path, leaf, name in _leaves(space, "observations"):
            width = int(spaces.flatdim(leaf))
            layout.append((path, leaf, name, start, start + width))
            start += width
            wide = wide or (isinstance(leaf, spaces.Box) and leaf.dtype == np.float64)
        self._layout = tuple(layout)
        self.dtype = np.dtype(np.float64 if wide else np.float32)

    def pre(self, obs: Any) -> np.ndarray:
        """(B, d) flattened rows of a batch in the space's batched layout (validated)."""
        n = _structure_length(self.space, obs, "observations")
        out = np.zeros((n, self.dim), dtype=self.dtype)
        for path, leaf, name, start, stop in self._layout:
            part = obs
            for key in path:
                part = part[key]
            _flatten_leaf(leaf, np.asarray(part), n, name, out[:, start:stop])
        return out


def _flatten_leaf(
    space: spaces.Space[Any], x: np.ndarray, n: int, name: str, out: np.ndarray
) -> None:
    """Write ``gymnasium.spaces.flatten`` of each of the n rows of leaf ``x`` into ``out``."""
    shape = (n, *(space.shape or ()))
    if x.shape != shape:
        expected = ", ".join(["B", *map(str, shape[1:])])
        raise ValueError(f"{name} must have shape ({expected}) for {space} (B={n}), got {x.shape}")
    kind = x.dtype.kind
    if kind not in "biuf":
        raise ValueError(f"{name} must be numeric, got dtype {x.dtype}")
    if kind == "f" and not np.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")
    if isinstance(space, spaces.Box):
        out[:] = x.reshape(n, -1)
        return
    if kind == "f" and not (x == np.round(x)).all():
        raise ValueError(f"{name} must hold integers for {space}")
    if isinstance(space, spaces.MultiBinary):
        if ((x != 0) & (x != 1)).any():
            raise ValueError(f"{name} must hold 0 or 1 for {space}")
        out[:] = x.reshape(n, -1)
        return
    if isinstance(space, spaces.Discrete):
        rel = x.astype(np.int64) - int(space.start)
        if n and ((rel < 0).any() or (rel >= int(space.n)).any()):
            raise ValueError(f"{name} out of range for {space}")
        out[np.arange(n), rel] = 1
        return
    assert isinstance(space, spaces.MultiDiscrete)
    rel = (x.astype(np.int64) - space.start).reshape(n, -1)
    nvec = space.nvec.reshape(-1)
    if n and ((rel < 0).any() or (rel >= nvec).any()):
        raise ValueError(f"{name} out of range for {space}")
    offsets = np.concatenate([[0], np.cumsum(nvec)[:-1]])
    np.put_along_axis(out, rel + offsets, 1, axis=1)


class CallableFeaturizer:
    """Adapt a user callable ``obs_batch -> (B, d)`` to the featuriser interface.

    The callable receives batches in the observation space's batched layout (the contract in
    this module's docstring); with ``space`` given, a batch's structure (a ``Dict``'s keys, a
    ``Tuple``'s length, one batch length) is checked before the call. Its output is checked: it
    must be two-dimensional with one row per observation, finite, and of a constant width.

    Example:
        >>> from gymnasium import spaces
        >>> space = spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "b": spaces.Box(-1, 1, (1,))})
        >>> f = CallableFeaturizer(lambda o: np.concatenate([o["a"], o["b"]], axis=1), space)
        >>> f({"a": np.zeros((3, 2)), "b": np.ones((3, 1))}).shape
        (3, 3)
    """

    def __init__(self, fn: FeaturizerFn, space: spaces.Space[Any] | None = None) -> None:
        self.fn = fn
        self.space = space
        self.dim = -1
        self.stateless = True

    def __call__(self, obs: Any) -> np.ndarray:
        n = batch_length(obs, self.space)
        x = np.asarray(self.fn(obs), dtype=np.float32)
        if x.ndim != 2 or len(x) != n:
            raise ValueError(
                f"custom featurizer must return a (B, d) array for B={n} observations, "
                f"got shape {x.shape}"
            )
        if self.dim not in (-1, x.shape[1]):
            raise ValueError(f"custom featurizer changed its output width from {self.dim}")
        if not np.isfinite(x).all():
            raise ValueError("custom featurizer returned NaN or inf features")
        self.dim = x.shape[1]
        return x

    def pre(self, obs: Any) -> np.ndarray:
        """The whole callable (checked): a custom featuriser has no separate affine part."""
        return self(obs)

    def from_pre(self, z: np.ndarray) -> np.ndarray:
        """The identity."""
        return z

    def linear(self) -> None:
        """``None``: :meth:`from_pre` is the identity."""
        return None

    def update(self, obs: np.ndarray) -> None:
        """A plain callable keeps no statistics."""

    def freeze(self) -> None:
        """A plain callable keeps no statistics."""

    def state_dict(self) -> dict[str, np.ndarray]:
        return {}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """A plain callable keeps no statistics."""


def is_image_space(space: spaces.Space[Any]) -> bool:
    """A uint8 Box with at least two axes of size >= 8 is treated as pixels."""
    if not isinstance(space, spaces.Box) or space.dtype != np.uint8 or len(space.shape) < 2:
        return False
    return sorted(space.shape)[-2] >= 8


def make_featurizer(
    observation_space: spaces.Space[Any], featurizer: str | FeaturizerFn = "auto", seed: int = 0
) -> StatefulFeaturizer:
    """Choose the featuriser for ``observation_space`` (``"auto"``), or wrap a custom callable.

    ``featurizer`` may be ``"auto"``, ``"normalize"``, ``"pixels"``, ``"onehot"`` or a callable
    (the contract in this module's docstring). Raises ``TypeError`` for spaces that have no
    built-in featuriser (``Text``, ``Graph``, ``Sequence``, or a ``Dict`` / ``Tuple`` holding one).
    """
    if callable(featurizer):
        return CallableFeaturizer(featurizer, observation_space)
    kinds = ("auto", "normalize", "pixels", "onehot")
    if featurizer not in kinds:
        raise ValueError(f"featurizer must be one of {kinds} or a callable, got {featurizer!r}")
    space = observation_space
    if isinstance(space, spaces.Box):
        if featurizer == "pixels" or (featurizer == "auto" and is_image_space(space)):
            return PixelFeaturizer(space.shape, seed=seed)
        if featurizer in ("auto", "normalize"):
            return RunningNormalizer(space.shape)
    elif isinstance(space, spaces.Discrete) and featurizer in ("auto", "onehot"):
        return OneHotFeaturizer.from_space(space)
    elif isinstance(space, spaces.MultiDiscrete) and featurizer in ("auto", "onehot"):
        return OneHotFeaturizer.from_space(space)
    elif isinstance(space, spaces.MultiBinary) and featurizer in ("auto", "normalize"):
        return RunningNormalizer(tuple(np.atleast_1d(space.shape)))
    elif is_flattenable(space) and featurizer in ("auto", "normalize"):
        return FlattenFeaturizer(space)  # type: ignore[arg-type]
    if featurizer != "auto":
        raise TypeError(f"featurizer {featurizer!r} does not apply to {space}")
    raise TypeError(
        f"unsupported observation space {type(space).__name__}: the built-in featurisers handle "
        f"{SUPPORTED_OBSERVATION_SPACES}. For other spaces pass featurizer=<callable mapping a "
        "batch of observations in the space's batched layout (as gymnasium.vector batches it: "
        "a dict of (B, ...) arrays for Dict, a tuple of the B observations for Text) to a "
        "(B, d) float array>; see cbd_wrappers.features."
    )
