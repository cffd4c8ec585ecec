"""Conceptual Category Formation (Def. 4.4): online k-means over featurised observations."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from sklearn.cluster import MiniBatchKMeans
from sklearn.exceptions import ConvergenceWarning

from cbd_wrappers.features import batch_length


class OnlineKMeans:
    """K centroids in feature space whose identities stay put across refits.

    * Before the first fit every point is in category 0.
    * The first fit runs scikit-learn's ``MiniBatchKMeans`` on the warm-up features.
    * Each refit is one weighted ``partial_fit`` step that starts from the current centroids, with
      each old centroid entered as a pseudo-point weighted by its (capped) count. A centroid lies
      in its own cell, so the step moves every centroid towards the mean of its own recent
      points, and category ``k`` stays category ``k``.
    * With fewer distinct points than categories, the distinct points become the centroids, and
      the spare categories duplicate the first one, so they stay empty.

    Assignment is a single (B, K) squared-distance matrix and an argmin, with no Python loop.

    Example:
        >>> km = OnlineKMeans(n_categories=2, seed=0)
        >>> x = np.array([[0.0], [0.1], [5.0], [5.1]], dtype=np.float32)
        >>> km.fit(x)
        >>> int(km.assign(x[:1])[0]) != int(km.assign(x[2:3])[0])
        True
    """

    def __init__(self, n_categories: int, seed: int = 0, memory: float = 10_000.0) -> None:
        if int(n_categories) < 1:
            raise ValueError(f"n_categories must be >= 1, got {n_categories}")
        self.n_categories = int(n_categories)
        self.seed = int(seed)
        self.memory = float(memory)
        self.centroids: np.ndarray | None = None
        self.weights = np.zeros(self.n_categories, dtype=np.float64)
        self.n_fits = 0

    @property
    def fitted(self) -> bool:
        return self.centroids is not None

    def distances(self, features: np.ndarray) -> np.ndarray:
        """(B, d) -> (B, K) squared Euclidean distances to the centroids."""
        if self.centroids is None:
            raise RuntimeError("categories are not fitted yet")
        c = self.centroids
        d2 = (features * features).sum(axis=1, keepdims=True) - 2.0 * features @ c.T
        d2 += self._c_sq
        return np.maximum(d2, 0.0, out=d2)

    def assign(self, features: np.ndarray) -> np.ndarray:
        """(B, d) -> (B,) int64 categories (all 0 before the first fit)."""
        if self.centroids is None:
            return np.zeros(len(features), dtype=np.int64)
        return self.distances(features).argmin(axis=1)

    def assign_with_distance(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Categories and the Euclidean distance of each point to its centroid."""
        if self.centroids is None:
            return np.zeros(len(features), np.int64), np.zeros(len(features), np.float32)
        d2 = self.distances(features)
        k = d2.argmin(axis=1)
        return k, np.sqrt(np.take_along_axis(d2, k[:, None], axis=1)[:, 0])

    def fit(self, features: np.ndarray) -> None:
        """First fit on the warm-up features."""
        features = np.ascontiguousarray(features, dtype=np.float32)
        unique = np.unique(features, axis=0)
        if len(unique) <= self.n_categories:
            pad = np.repeat(unique[:1], self.n_categories - len(unique), axis=0)
            centroids = np.concatenate([unique, pad], axis=0)
        else:
            km = MiniBatchKMeans(
                n_clusters=self.n_categories,
                n_init=3,
                random_state=self.seed,
                batch_size=min(len(features), 1024),
                reassignment_ratio=0.0,
            )
            km.fit(features)
            centroids = km.cluster_centers_
        self._set_centroids(centroids)
        self.weights = np.bincount(self.assign(features), minlength=self.n_categories).astype(
            np.float64
        )
        self.n_fits = 1

    def refit(self, features: np.ndarray) -> None:
        """One identity-preserving k-means step on recent features, from the current centroids."""
        if self.centroids is None:
            self.fit(features)
            return
        features = np.ascontiguousarray(features, dtype=np.float32)
        anchor = np.minimum(self.weights, self.memory)
        km = MiniBatchKMeans(
            n_clusters=self.n_categories,
            init=self.centroids,
            n_init=1,
            batch_size=len(features) + self.n_categories,
            reassignment_ratio=0.0,
            random_state=self.seed + self.n_fits,
            compute_labels=False,
        )
        x = np.concatenate([self.centroids, features], axis=0)
        w = np.concatenate([np.maximum(anchor, 1e-6), np.ones(len(features))]).astype(np.float32)
        with warnings.catch_warnings():
            # Duplicate (unused) centroids make scikit-learn warn; they are intended.
            warnings.simplefilter("ignore", ConvergenceWarning)
            km.partial_fit(x, sample_weight=w)
        self.weights = anchor + np.bincount(self.assign(features), minlength=self.n_categories)
        self._set_centroids(km.cluster_centers_)
        self.n_fits += 1

    def _set_centroids(self, centroids: np.ndarray) -> None:
        self.centroids = np.ascontiguousarray(centroids, dtype=np.float32)
        self._c_sq = (self.centroids * self.centroids).sum(axis=1)[None, :]

    def state_dict(self) -> dict[str, np.ndarray]:
        state = {"weights": self.weights, "n_fits": np.array(self.n_fits)}
        if self.centroids is not None:
            state["centroids"] = self.centroids
        return state

    def load_state_dict(self, state: dict[str, np.ndarray], dim: int | None = None) -> None:
        weights = np.asarray(state["weights"], dtype=np.float64)
        if weights.shape != (self.n_categories,):
            raise ValueError(f"category weights have shape {weights.shape}")
        centroids = state.get("centroids")
        if centroids is not None:
            centroids = np.asarray(centroids, dtype=np.float32)
            if centroids.ndim != 2 or len(centroids) != self.n_categories:
                raise ValueError(f"centroids have shape {centroids.shape}")
            if dim not in (None, -1) and centroids.shape[1] != dim:
                raise ValueError(f"centroids have width {centroids.shape[1]}, features {dim}")
            self._set_centroids(centroids)
        else:
            self.centroids = None
        self.weights = weights.copy()
        self.n_fits = int(state["n_fits"])


class ConceptualCategories:
    """CCF: featurise observations, cluster them, and keep per-category statistics.

    * Until ``warmup`` observations have been seen, every observation is in category 0 and the
      featuriser learns its statistics. The warm-up observations are held (a bounded buffer).
    * At the first fit the featuriser is frozen, k-means is fitted on the warm-up features, and
      :meth:`update` returns the real categories of all the held observations, so the caller can
      credit their actions.
    * After that, every ``refit_every`` observations the centroids take one identity-preserving
      step on a ring buffer of the last ``refit_every`` features. Memory is bounded and does not
      grow with the number of steps.
    * For each category it keeps the count, the semantic radius (the max and mean distance to the
      centroid, Def. 4.4(2)) and the per-feature spread.

    Example:
        >>> from cbd_wrappers.features import RunningNormalizer
        >>> cc = ConceptualCategories(2, RunningNormalizer((1,)), warmup=4, refit_every=100)
        >>> obs = np.array([[0.0], [0.1], [5.0], [5.1]])
        >>> cc.update(obs).tolist() in ([0, 0, 1, 1], [1, 1, 0, 0])
        True
    """

    def __init__(
        self,
        n_categories: int,
        featurizer: Any,
        warmup: int = 1_000,
        refit_every: int = 10_000,
        seed: int = 0,
    ) -> None:
        if int(warmup) < int(n_categories):
            raise ValueError(f"warmup ({warmup}) must be >= n_categories ({n_categories})")
        if int(refit_every) < 1:
            raise ValueError(f"refit_every must be >= 1, got {refit_every}")
        self.kmeans = OnlineKMeans(n_categories, seed=seed, memory=float(refit_every))
        self.n_categories = int(n_categories)
        self.featurizer = featurizer
        self.warmup = int(warmup)
        self.refit_every = int(refit_every)
        self.n_seen = 0
        self._pending: list[np.ndarray] = []
        self._ring: np.ndarray | None = None
        self._ring_pos = 0
        self._ring_full = False
        self._since_refit = 0
        k = self.n_categories
        self.counts = np.zeros(k, dtype=np.int64)
        self.radius_max = np.zeros(k, dtype=np.float64)
        self.radius_sum = np.zeros(k, dtype=np.float64)
        self.feature_sum: np.ndarray | None = None
        self.feature_sq: np.ndarray | None = None

    @property
    def fitted(self) -> bool:
        return self.kmeans.fitted

    @property
    def n_pending(self) -> int:
        return sum(len(p) for p in self._pending)

    def featurize(self, obs: Any) -> np.ndarray:
        return np.ascontiguousarray(self.featurizer(obs), dtype=np.float32)

    def categorize(self, obs: Any) -> np.ndarray:
        """(B, ...) observations -> (B,) int64 categories. Changes nothing."""
        if not self.fitted:
            return np.zeros(batch_length(obs), dtype=np.int64)
        return self.kmeans.assign(self.featurize(obs))

    def update(self, obs: Any) -> np.ndarray:
        """Learn from a batch; return the categories of the observations credited by this call.

        That is an empty array during warm-up, all the held observations plus this batch (in
        order) at the first fit, and this batch's categories afterwards.
        """
        n = batch_length(obs)
        if not self.fitted:
            stateless = getattr(self.featurizer, "stateless", True)
            # Featurise before touching any state, so a featuriser error changes nothing.
            held = self.featurize(obs) if stateless else np.array(obs, copy=True)
            if not stateless:
                self.featurizer.update(obs)
            self.n_seen += n
            self._pending.append(held)
            if self.n_pending < self.warmup:
                return np.zeros(0, dtype=np.int64)
            return self._first_fit(stateless)
        features = self.featurize(obs)
        self.n_seen += n
        k, dist = self.kmeans.assign_with_distance(features)
        self._record(features, k, dist)
        self._push_ring(features)
        self._since_refit += n
        if self._since_refit >= self.refit_every:
            self.kmeans.refit(self._ring_contents())
            self._since_refit = 0
        return k

    def _first_fit(self, stateless: bool) -> np.ndarray:
        self.featurizer.freeze()
        held = np.concatenate(self._pending, axis=0)
        features = held if stateless else self.featurize(held)
        self._pending = []
        self.kmeans.fit(features)
        k, dist = self.kmeans.assign_with_distance(features)
        self._record(features, k, dist)
        self._push_ring(features)
        return k

    def _record(self, features: np.ndarray, k: np.ndarray, dist: np.ndarray) -> None:
        kk = self.n_categories
        if self.feature_sum is None:
            self.feature_sum = np.zeros((kk, features.shape[1]), dtype=np.float64)
            self.feature_sq = np.zeros((kk, features.shape[1]), dtype=np.float64)
        assert self.feature_sq is not None
        self.counts += np.bincount(k, minlength=kk)
        self.radius_sum += np.bincount(k, weights=dist, minlength=kk)
        np.maximum.at(self.radius_max, k, dist)
        onehot = np.zeros((len(k), kk), dtype=np.float64)
        onehot[np.arange(len(k)), k] = 1.0
        f64 = features.astype(np.float64)
        self.feature_sum += onehot.T @ f64
        self.feature_sq += onehot.T @ (f64 * f64)

    def _push_ring(self, features: np.ndarray) -> None:
        cap = self.refit_every
        if self._ring is None:
            self._ring = np.zeros((cap, features.shape[1]), dtype=np.float32)
        features = features[-cap:]
        n = len(features)
        idx = (self._ring_pos + np.arange(n)) % cap
        self._ring[idx] = features
        self._ring_full = self._ring_full or self._ring_pos + n >= cap
        self._ring_pos = int((self._ring_pos + n) % cap)

    def _ring_contents(self) -> np.ndarray:
        assert self._ring is not None
        return self._ring if self._ring_full else self._ring[: self._ring_pos]

    def feature_spread(self) -> np.ndarray:
        """(K,) mean per-feature standard deviation within each category (Def. 4.4(3))."""
        if self.feature_sum is None or self.feature_sq is None:
            return np.zeros(self.n_categories)
        n = np.maximum(self.counts, 1)[:, None]
        mean = self.feature_sum / n
        var = np.maximum(self.feature_sq / n - mean * mean, 0.0)
        return np.sqrt(var).mean(axis=1)

    def state_dict(self) -> dict[str, np.ndarray]:
        state: dict[str, np.ndarray] = {
            f"kmeans.{key}": value for key, value in self.kmeans.state_dict().items()
        }
        state.update(
            {f"featurizer.{key}": value for key, value in self.featurizer.state_dict().items()}
        )
        state.update(
            counts=self.counts,
            radius_max=self.radius_max,
            radius_sum=self.radius_sum,
            n_seen=np.array(self.n_seen),
            since_refit=np.array(self._since_refit),
            ring_pos=np.array(self._ring_pos),
            ring_full=np.array(self._ring_full),
        )
        if self._pending:
            state["pending"] = np.concatenate(self._pending, axis=0)
        if self._ring is not None:
            state["ring"] = self._ring
        if self.feature_sum is not None and self.feature_sq is not None:
            state["feature_sum"], state["feature_sq"] = self.feature_sum, self.feature_sq
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        k = self.n_categories
        for key, shape in (("counts", (k,)), ("radius_max", (k,)), ("radius_sum", (k,))):
            if np.shape(state[key]) != shape:
                raise ValueError(f"{key} has shape {np.shape(state[key])}, expected {shape}")
        self.featurizer.load_state_dict(_prefixed(state, "featurizer."))
        self.kmeans.load_state_dict(
            _prefixed(state, "kmeans."), getattr(self.featurizer, "dim", None)
        )
        self.counts = np.asarray(state["counts"], dtype=np.int64).copy()
        self.radius_max = np.asarray(state["radius_max"], dtype=np.float64).copy()
        self.radius_sum = np.asarray(state["radius_sum"], dtype=np.float64).copy()
        self.n_seen = int(state["n_seen"])
        self._since_refit = int(state["since_refit"])
        self._ring_pos = int(state["ring_pos"])
        self._ring_full = bool(state["ring_full"])
        self._pending = [np.array(state["pending"])] if "pending" in state else []
        self._ring = np.array(state["ring"], dtype=np.float32) if "ring" in state else None
        if self._ring is not None and len(self._ring) != self.refit_every:
            raise ValueError(f"ring buffer has {len(self._ring)} rows, expected {self.refit_every}")
        if "feature_sum" in state:
            self.feature_sum = np.array(state["feature_sum"], dtype=np.float64)
            self.feature_sq = np.array(state["feature_sq"], dtype=np.float64)
        else:
            self.feature_sum = self.feature_sq = None


def _prefixed(state: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {key[len(prefix) :]: value for key, value in state.items() if key.startswith(prefix)}
