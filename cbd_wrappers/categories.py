"""Conceptual Category Formation (Def. 4.4): online k-means over featurised observations."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from sklearn.cluster import MiniBatchKMeans

from cbd_wrappers.features import RunningNormalizer, StatefulFeaturizer, batch_length

_REFIT_SAMPLE = 2_048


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

    def assign(self, features: np.ndarray) -> np.ndarray:
        """(B, d) -> (B,) int64 nearest centroids (all 0 before the first fit).

        ``argmin_k |x - c_k|²`` is ``argmin_k (|c_k|² - 2 x·c_k)``: one (B, d)·(d, K) product and
        a row-wise argmin; the ``|x|²`` term is the same for every k and is skipped.
        """
        if self.centroids is None:
            return np.zeros(len(features), dtype=np.int64)
        scores = features @ self._neg2_ct
        scores += self._c_sq
        return scores.argmin(axis=1)

    def fused(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scores for inputs ``z`` whose features are ``z @ a + b``: ``(W, c)`` with
        ``argmin(z @ W + c) == assign(z @ a + b)``, one product instead of two."""
        assert self.centroids is not None
        neg2_ct = self._neg2_ct.astype(np.float64)
        w = np.ascontiguousarray(np.asarray(a, dtype=np.float64) @ neg2_ct)
        return w, np.asarray(b, dtype=np.float64) @ neg2_ct + self._c_sq

    def distance_to(self, features: np.ndarray, categories: np.ndarray) -> np.ndarray:
        """(B,) Euclidean distance of each point to the centroid of its category."""
        if self.centroids is None:
            return np.zeros(len(features), dtype=np.float32)
        return np.linalg.norm(features - self.centroids[categories], axis=1)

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
        """One identity-preserving, weighted k-means (Lloyd) step on recent features.

        Each centroid moves to the weighted mean of itself (weight: its count, capped at
        ``memory``) and the recent points in its cell: ``c_k <- (w_k c_k + Σ x_i) / (w_k + n_k)``.
        This is the mini-batch k-means update (scikit-learn's ``partial_fit`` with those sample
        weights computes the same), written in numpy because scikit-learn's per-call overhead
        (input validation, thread-pool set-up) costs tens of milliseconds here, against well
        under one for the step itself.
        """
        if self.centroids is None:
            self.fit(features)
            return
        features = np.ascontiguousarray(features, dtype=np.float32)
        k = self.assign(features)
        n = np.bincount(k, minlength=self.n_categories).astype(np.float64)
        sums = np.zeros((self.n_categories, features.shape[1]), dtype=np.float64)
        np.add.at(sums, k, features.astype(np.float64))
        anchor = np.minimum(self.weights, self.memory)
        total = anchor + n
        moved = total > 0
        centroids = self.centroids.astype(np.float64)
        centroids[moved] = (anchor[moved, None] * centroids[moved] + sums[moved]) / total[
            moved, None
        ]
        self.weights = total
        self._set_centroids(centroids)
        self.n_fits += 1

    def _set_centroids(self, centroids: np.ndarray) -> None:
        self.centroids = np.ascontiguousarray(centroids, dtype=np.float32)
        self._c_sq = (self.centroids * self.centroids).sum(axis=1)
        self._neg2_ct = np.ascontiguousarray(-2.0 * self.centroids.T)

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
      step on a ring buffer of the last ``min(refit_every, buffer_size)`` features. Memory is
      bounded and does not grow with the number of steps.
    * It counts the observations credited to each category. :meth:`statistics` gives the semantic
      radius (the max and mean distance to the centroid, Def. 4.4(2)) and the per-feature spread
      (Def. 4.4(3)) over the ring buffer, i.e. the recent observations, under the current
      centroids; nothing but the count is paid for on each step.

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
        featurizer: StatefulFeaturizer,
        warmup: int = 1_000,
        refit_every: int = 10_000,
        seed: int = 0,
        buffer_size: int = 10_000,
    ) -> None:
        if int(warmup) < int(n_categories):
            raise ValueError(f"warmup ({warmup}) must be >= n_categories ({n_categories})")
        if int(refit_every) < 1:
            raise ValueError(f"refit_every must be >= 1, got {refit_every}")
        self.kmeans = OnlineKMeans(
            n_categories, seed=seed, memory=float(min(refit_every, buffer_size))
        )
        self.n_categories = int(n_categories)
        self.featurizer = featurizer
        self.warmup = int(warmup)
        self.refit_every = int(refit_every)
        self.buffer_size = max(1, min(int(buffer_size), self.refit_every))
        self.n_seen = 0
        self.counts = np.zeros(self.n_categories, dtype=np.int64)
        self._pending: list[np.ndarray] = []
        self._ring: np.ndarray | None = None
        self._ring_pos = 0
        self._ring_full = False
        self._since_refit = 0
        self._fused: tuple[np.ndarray, np.ndarray] | None = None
        self._linear: tuple[np.ndarray, np.ndarray] | None = None
        self._flat_input = False
        self._fused_at = -1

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
        return self._assign(obs)

    def categorize_one(self, obs: np.ndarray) -> int | None:
        """Category of one unbatched observation through the fused scores; ``None`` when there is
        no fused path (not fitted yet, or a non-linear featuriser). Raises ``ValueError`` for a
        NaN or inf observation: any non-finite input makes some score non-finite, and argmin
        then lands on a non-finite score, so checking that one score is enough."""
        fused = self._fused if self._fused_at == self.kmeans.n_fits else self._fused_scores()
        if fused is None:  # also the case before the first fit
            return None
        w, c = fused
        z = obs if obs.ndim == 1 and self._flat_input else self.featurizer.pre(obs[None])[0]
        scores = z @ w
        scores += c
        k = int(scores.argmin())
        if not math.isfinite(scores[k]):
            raise ValueError("observations contain NaN or inf")
        return k

    def _fused_scores(self) -> tuple[np.ndarray, np.ndarray] | None:
        if self._fused_at != self.kmeans.n_fits:
            linear = getattr(self.featurizer, "linear", None)
            fitted = self.kmeans.centroids is not None
            self._linear = linear() if linear and fitted else None
            # A normaliser's input is the observation itself: skip the reshapes on the hot path.
            self._flat_input = isinstance(self.featurizer, RunningNormalizer)
            self._fused = self.kmeans.fused(*self._linear) if self._linear else None
            self._fused_at = self.kmeans.n_fits
        return self._fused

    def _assign(self, obs: Any) -> np.ndarray:
        return self._featurize_and_assign(obs, need_features=False)[1]

    def _featurize_and_assign(
        self, obs: Any, need_features: bool = True
    ) -> tuple[np.ndarray | None, np.ndarray]:
        # A linear featuriser is folded into the centroid scores (computed once per fit), so the
        # hot path is one matrix product and an argmin. Every assignment after the first fit goes
        # through here, so categorize() and update() always agree; the featuriser's input (e.g.
        # the pooled frames) is computed once and serves both the features and the scores.
        fused = self._fused_scores()
        if fused is None:
            features = self.featurize(obs)
            return features, self.kmeans.assign(features)
        z = self.featurizer.pre(obs)
        w, c = fused
        scores = z @ w
        scores += c
        features = None
        if need_features:
            a, b = self._linear
            features = np.ascontiguousarray(z @ a + b, dtype=np.float32)
        return features, scores.argmin(axis=1)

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
        features, k = self._featurize_and_assign(obs)
        assert features is not None
        self.n_seen += n
        self._credit(features, k)
        self._since_refit += n
        if self._since_refit >= self.refit_every:
            recent = self._ring_contents()
            # An evenly strided subsample is plenty for one k-means step, and keeps a refit to a
            # few milliseconds however large the buffer is.
            self.kmeans.refit(recent[:: max(1, len(recent) // _REFIT_SAMPLE)])
            self._since_refit = 0
        return k

    def _first_fit(self, stateless: bool) -> np.ndarray:
        self.featurizer.freeze()
        held = np.concatenate(self._pending, axis=0)
        features = held if stateless else self.featurize(held)
        self._pending = []
        self.kmeans.fit(features)
        k = self.kmeans.assign(features) if stateless else self._assign(held)
        self._credit(features, k)
        return k

    def _credit(self, features: np.ndarray, k: np.ndarray) -> None:
        if len(k) == 1:
            self.counts[k[0]] += 1
        else:
            self.counts += np.bincount(k, minlength=self.n_categories)
        self._push_ring(features)

    def _push_ring(self, features: np.ndarray) -> None:
        cap = self.buffer_size
        if self._ring is None:
            self._ring = np.zeros((cap, features.shape[1]), dtype=np.float32)
        features = features[-cap:]
        n, pos = len(features), self._ring_pos
        head = min(n, cap - pos)
        self._ring[pos : pos + head] = features[:head]
        self._ring[: n - head] = features[head:]
        self._ring_full = self._ring_full or pos + n >= cap
        self._ring_pos = (pos + n) % cap

    def _ring_contents(self) -> np.ndarray:
        assert self._ring is not None
        return self._ring if self._ring_full else self._ring[: self._ring_pos]

    def statistics(self) -> dict[str, np.ndarray]:
        """(K,) ``radius_max``, ``radius_mean`` and ``feature_spread`` of the recent observations.

        The spread is the mean per-feature standard deviation inside the category. Categories
        with no recent observation get 0.
        """
        kk = self.n_categories
        zeros = {name: np.zeros(kk) for name in ("radius_max", "radius_mean", "feature_spread")}
        if self._ring is None or not self.fitted:
            return zeros
        x = self._ring_contents().astype(np.float64)
        k = self.kmeans.assign(x.astype(np.float32))
        dist = self.kmeans.distance_to(x.astype(np.float32), k).astype(np.float64)
        n = np.bincount(k, minlength=kk)
        safe = np.maximum(n, 1)
        radius_max = np.zeros(kk)
        np.maximum.at(radius_max, k, dist)
        onehot = np.zeros((len(k), kk))
        onehot[np.arange(len(k)), k] = 1.0
        mean = onehot.T @ x / safe[:, None]
        var = np.maximum(onehot.T @ (x * x) / safe[:, None] - mean * mean, 0.0)
        return {
            "radius_max": radius_max,
            "radius_mean": np.bincount(k, weights=dist, minlength=kk) / safe,
            "feature_spread": np.sqrt(var).mean(axis=1),
        }

    def state_dict(self) -> dict[str, np.ndarray]:
        state: dict[str, np.ndarray] = {
            f"kmeans.{key}": value for key, value in self.kmeans.state_dict().items()
        }
        state.update(
            {f"featurizer.{key}": value for key, value in self.featurizer.state_dict().items()}
        )
        state.update(
            counts=self.counts,
            n_seen=np.array(self.n_seen),
            since_refit=np.array(self._since_refit),
            ring_pos=np.array(self._ring_pos),
            ring_full=np.array(self._ring_full),
        )
        if self._pending:
            state["pending"] = np.concatenate(self._pending, axis=0)
        if self._ring is not None:
            state["ring"] = self._ring
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        counts = np.asarray(state["counts"])
        if counts.shape != (self.n_categories,) or (counts < 0).any():
            raise ValueError(f"category counts have shape {counts.shape} or are negative")
        dim = getattr(self.featurizer, "dim", None)
        ring = np.array(state["ring"], dtype=np.float32) if "ring" in state else None
        if ring is not None and (ring.ndim != 2 or len(ring) != self.buffer_size):
            raise ValueError(
                f"ring buffer has shape {ring.shape}, expected ({self.buffer_size}, d)"
            )
        self.featurizer.load_state_dict(_prefixed(state, "featurizer."))
        self.kmeans.load_state_dict(_prefixed(state, "kmeans."), dim)
        self.counts = counts.astype(np.int64)
        self.n_seen = int(state["n_seen"])
        self._since_refit = int(state["since_refit"])
        self._ring_pos = int(state["ring_pos"])
        self._ring_full = bool(state["ring_full"])
        self._pending = [np.array(state["pending"])] if "pending" in state else []
        self._ring = ring
        self._fused_at = -1


def _prefixed(state: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {key[len(prefix) :]: value for key, value in state.items() if key.startswith(prefix)}
