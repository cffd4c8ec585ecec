"""Conceptual Category Formation (Def. 4.4): online k-means over featurised observations."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cbd_wrappers.features import StatefulFeaturizer
from cbd_wrappers.threads import MIN_WORK_ONE_ROW, ThreadLimit


class OnlineKMeans:
    """K centroids in feature space whose identities stay put across refits.

    * Before the first fit every point is in category 0.
    * The first fit runs scikit-learn's ``MiniBatchKMeans`` on the warm-up features.
    * Each refit is one weighted ``partial_fit`` step that starts from the current centroids, with
      each old centroid entered as a pseudo-point weighted by its count capped at ``memory``.
      A centroid lies in its own cell, so the step moves every centroid towards the mean of its
      own recent points, and category ``k`` stays category ``k``: with ``n_k`` recent points of
      mean ``x̄_k``, ``c_k`` moves by the fraction ``n_k / (min(w_k, memory) + n_k)`` of the way
      to ``x̄_k``.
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

    def __init__(
        self,
        n_categories: int,
        seed: int = 0,
        memory: float = 10_000.0,
        threads: ThreadLimit | None = None,
    ) -> None:
        if int(n_categories) < 1:
            raise ValueError(f"n_categories must be >= 1, got {n_categories}")
        self.n_categories = int(n_categories)
        self.seed = int(seed)
        self.memory = float(memory)
        self.threads = threads or ThreadLimit()
        self.centroids: np.ndarray | None = None
        self.weights = np.zeros(self.n_categories, dtype=np.float64)
        self.n_fits = 0
        # Imported with the first k-means, not with the package: scikit-learn takes about a second
        # to import, which a run without CBD should not pay, and a run with CBD should pay before
        # its training loop starts rather than at the first fit inside it.
        from sklearn.cluster import MiniBatchKMeans

        self._minibatch_kmeans = MiniBatchKMeans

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
        with self.threads.scope(features.size * self.n_categories):
            scores = np.dot(features, self._neg2_ct)
        scores += self._c_sq[None]
        return scores.argmin(axis=1)

    def fused(self, linear: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        """Scores for inputs ``z`` whose features are ``z @ a + b``: ``(W, c)`` with
        ``argmin(z @ W + c) == assign(z @ a + b)``, one product instead of two. ``linear=None``
        (features are ``z``) gives :meth:`assign`'s own ``(-2 Cᵀ, |c|²)``."""
        assert self.centroids is not None
        if linear is None:
            return self._neg2_ct, self._c_sq
        a, b = linear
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
            km = self._minibatch_kmeans(
                n_clusters=self.n_categories,
                n_init=3,
                random_state=self.seed,
                batch_size=min(len(features), 1024),
                reassignment_ratio=0.0,
            )
            with self.threads.fit_scope():
                km.fit(features)
            centroids = km.cluster_centers_
        self._set_centroids(centroids)
        self.weights = np.bincount(self.assign(features), minlength=self.n_categories).astype(
            np.float64
        )
        self.n_fits = 1

    def refit(self, features: np.ndarray, categories: np.ndarray | None = None) -> None:
        """One identity-preserving, weighted k-means (Lloyd) step on recent features.

        Each centroid moves to the weighted mean of itself (weight: its count, capped at
        ``memory``) and the recent points in its cell: ``c_k <- (w_k c_k + Σ x_i) / (w_k + n_k)``,
        every recent point counted once. This is the mini-batch k-means update (scikit-learn's
        ``partial_fit`` with those sample weights computes the same), written in numpy because
        scikit-learn's per-call overhead (input validation, thread-pool set-up) costs tens of
        milliseconds here, against well under one for the step itself.

        ``categories`` are the cells of the points when they were categorised; the centroids do
        not move between refits, so they are the assignment under the current centroids, and
        passing them saves assigning again. Without them the points are assigned here.
        """
        if self.centroids is None:
            self.fit(features)
            return
        features = np.ascontiguousarray(features, dtype=np.float32)
        k = self.assign(features) if categories is None else np.asarray(categories, np.int64)
        n = np.bincount(k, minlength=self.n_categories).astype(np.float64)
        # Per-category sums without np.add.at or a BLAS product: sort by category, reduce runs.
        order = np.argsort(k, kind="stable")
        starts = np.flatnonzero(n)
        offsets = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)[starts]
        sums = np.zeros((self.n_categories, features.shape[1]), dtype=np.float64)
        if len(k):
            sums[starts] = np.add.reduceat(features[order].astype(np.float64), offsets, axis=0)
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

    One observation takes one way through: :meth:`encode` validates and categorises it once,
    giving its featuriser input ``z`` (see :mod:`cbd_wrappers.features`) and its category;
    ``(z, category)`` then travel with the observation's action until :meth:`credit` credits
    them, so the category learnt from is the one that was reported, even if a refit happened in
    between. :meth:`update` is the two in a row, for a batch of observations alone.

    * Until ``warmup`` observations have been credited, every observation is in category 0 (its
      category is reported as 0 and is held as ``-1``, "not categorised yet") and the featuriser
      learns its statistics. The warm-up rows are held, with whatever travels with them (the
      store's actions), in one bounded buffer.
    * At the first fit the featuriser is frozen, k-means is fitted on the warm-up features, and
      :meth:`credit` returns the real categories of all the held rows and their payload, so the
      caller can credit their actions. Rows categorised before the fit and credited after it are
      categorised then, once.
    * After that, every ``refit_every`` observations the centroids take one identity-preserving
      step on a ring buffer of the last ``min(refit_every, buffer_size)`` features and their
      credited categories. Memory is bounded and does not grow with the number of steps.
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
        threads: ThreadLimit | None = None,
    ) -> None:
        if int(warmup) < int(n_categories):
            raise ValueError(f"warmup ({warmup}) must be >= n_categories ({n_categories})")
        if int(refit_every) < 1:
            raise ValueError(f"refit_every must be >= 1, got {refit_every}")
        self.threads = threads or ThreadLimit()
        self.kmeans = OnlineKMeans(
            n_categories,
            seed=seed,
            memory=float(min(refit_every, buffer_size)),
            threads=self.threads,
        )
        self.n_categories = int(n_categories)
        self.featurizer = featurizer
        self.warmup = int(warmup)
        self.refit_every = int(refit_every)
        self.buffer_size = max(1, min(int(buffer_size), self.refit_every))
        self.n_seen = 0
        self.counts = np.zeros(self.n_categories, dtype=np.int64)
        self._pending: list[np.ndarray] = []  # held warm-up rows z
        self._pending_payload: list[Any] = []  # what travels with them (e.g. actions)
        self._ring: np.ndarray | None = None
        self._ring_k = np.zeros(self.buffer_size, dtype=np.int64)
        self._ring_pos = 0
        self._ring_full = False
        self._since_refit = 0
        self._scores: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._scores_at = -1
        self._work_per_row = 0
        self._min_work = 0
        self._min_work_one_row = 0

    @property
    def fitted(self) -> bool:
        return self.kmeans.fitted

    @property
    def n_pending(self) -> int:
        return sum(len(p) for p in self._pending)

    def featurize(self, obs: Any) -> np.ndarray:
        return np.ascontiguousarray(self.featurizer(obs), dtype=np.float32)

    # ------------------------------------------------------------------ the one way through
    def encode(self, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        """Categorise a batch once: ``(z, k)``, ``z`` the featuriser input rows (B, p) and ``k``
        the (B,) int64 categories, ``-1`` before the first fit. Changes nothing.

        Raises ``ValueError`` for NaN or inf observations. After the first fit this costs no
        pass of its own: a non-finite input makes every one of its row's scores non-finite.
        """
        z = self.featurizer.pre(obs)
        return z, self.assign_pre(z)

    def assign_pre(self, z: np.ndarray) -> Any:
        """The nearest-centroid search on featuriser inputs ``z``: (B, p) rows give (B,) int64
        categories, ``-1`` before the first fit; one unbatched row (p,) gives its category as an
        int, the number ``z[None]`` would get. Raises ``ValueError`` for non-finite rows (see
        :meth:`encode`).

        One row is the single-env wrappers' per-step call: the same product, sum and argmin on
        a vector instead of a (1, p) batch. numpy computes both by the same matrix-vector
        product, so the scores are equal bit for bit; the batch's 2-D bookkeeping is what a
        vector saves, and at one row it costs more than the arithmetic.
        """
        if self._scores_at != self.kmeans.n_fits:
            self._refresh_scores()
        fused = self._scores
        one = z.ndim == 1
        if fused is None:
            if z.dtype.kind == "f" and not np.isfinite(z).all():
                raise ValueError("observations contain NaN or inf")
            return -1 if one else np.full(len(z), -1, dtype=np.int64)
        w, c_row, c_vec = fused  # adding a (1, K) row is much cheaper than broadcasting (K,)
        if one:
            if self._work_per_row < self._min_work_one_row:  # too small for BLAS to thread
                scores = np.dot(z, w)
            else:
                with self.threads.limit():
                    scores = np.dot(z, w)
            scores += c_vec
            k = int(scores.argmin())
            # A non-finite row makes every score non-finite, the argmin's one too.
            if not math.isfinite(scores[k]):
                _raise_non_finite(z)
            return k
        n = len(z)
        if n * self._work_per_row < (self._min_work if n > 1 else self._min_work_one_row):
            # too small for BLAS to thread
            scores = np.dot(z, w)  # np.dot: less per-call overhead than the @ ufunc
        else:
            with self.threads.limit():
                scores = np.dot(z, w)
        scores += c_row
        k = scores.argmin(axis=1)
        # Every score of a non-finite row is non-finite, so its argmin lands on a non-finite one;
        # for a single row that one score is all there is to check.
        worst = scores[0, k[0]] if n == 1 else (scores.min() if n else 0.0)
        if not math.isfinite(worst):
            _raise_non_finite(z)
        return k

    def _refresh_scores(self) -> None:
        """The fused (W, c) of the current centroids (one product per assignment)."""
        fitted = self.kmeans.centroids is not None
        self._scores = None
        if fitted:
            w, c = self.kmeans.fused(self.featurizer.linear())
            row = np.ascontiguousarray(np.reshape(c, (1, -1)))
            self._scores = (w, row, row[0])  # c as a row for batches and as a vector for one
        self._scores_at = self.kmeans.n_fits
        self._work_per_row = 0 if self._scores is None else self._scores[0].size
        self._min_work = self.threads.min_work if self.threads.n_threads else 1 << 62
        self._min_work_one_row = min(self._min_work, MIN_WORK_ONE_ROW)

    def categorize(self, obs: Any) -> np.ndarray:
        """(B, ...) observations -> (B,) int64 categories (0 before the first fit). Changes
        nothing."""
        return reported_categories(self.encode(obs)[1])

    def credit(self, z: np.ndarray, k: np.ndarray, payload: Any = None) -> tuple[np.ndarray, Any]:
        """Learn from rows :meth:`encode` produced; return ``(categories, payload)`` credited now.

        That is nothing during warm-up (the rows and their ``payload``, a batch-aligned array,
        are held), all the held rows plus these at the first fit (in order), and these rows with
        their own categories afterwards. Rows categorised before the first fit (``k == -1``) and
        credited after it are categorised here, once.
        """
        n = len(z)
        if not self.fitted:
            self._pending.append(np.array(z, copy=True))
            if payload is not None:
                self._pending_payload.append(np.array(payload, copy=True))
            if not getattr(self.featurizer, "stateless", True):
                self.featurizer.update(z)
            self.n_seen += n
            if self.n_pending < self.warmup:
                return np.zeros(0, dtype=np.int64), None
            return self._first_fit()
        if n and k.min() < 0:
            late = k < 0
            k = k.copy()
            k[late] = self.assign_pre(z[late])
        self.n_seen += n
        self._credit(self._features(z), k)
        return k, payload

    def update(self, obs: Any) -> np.ndarray:
        """Encode and credit a batch; return the categories credited by this call (see
        :meth:`credit`)."""
        return self.credit(*self.encode(obs))[0]

    def _features(self, z: np.ndarray) -> np.ndarray:
        with self.threads.scope(z.size * max(1, getattr(self.featurizer, "dim", 1))):
            return np.ascontiguousarray(self.featurizer.from_pre(z), dtype=np.float32)

    def _first_fit(self) -> tuple[np.ndarray, Any]:
        self.featurizer.freeze()
        held = np.concatenate(self._pending, axis=0)
        payload = np.concatenate(self._pending_payload, axis=0) if self._pending_payload else None
        self._pending, self._pending_payload = [], []
        features = self._features(held)
        self.kmeans.fit(features)
        k = self.kmeans.assign(features)
        self._credit(features, k, count=False)  # the fit itself is this data's k-means step
        return k, payload

    def _credit(self, features: np.ndarray, k: np.ndarray, count: bool = True) -> None:
        n = len(k)
        if n == 1:
            self.counts[k[0]] += 1
        else:
            self.counts += np.bincount(k, minlength=self.n_categories)
        self._push_ring(features, k)
        if not count:
            return
        self._since_refit += n
        if self._since_refit >= self.refit_every:
            recent, recent_k = self._ring_contents()
            with self.threads.scope(recent.size):
                self.kmeans.refit(recent, recent_k)
            self._since_refit = 0

    def _push_ring(self, features: np.ndarray, k: np.ndarray) -> None:
        cap = self.buffer_size
        if self._ring is None:
            self._ring = np.zeros((cap, features.shape[1]), dtype=np.float32)
        features, k = features[-cap:], k[-cap:]
        n, pos = len(features), self._ring_pos
        head = min(n, cap - pos)
        self._ring[pos : pos + head] = features[:head]
        self._ring[: n - head] = features[head:]
        self._ring_k[pos : pos + head] = k[:head]
        self._ring_k[: n - head] = k[head:]
        self._ring_full = self._ring_full or pos + n >= cap
        self._ring_pos = (pos + n) % cap

    def _ring_contents(self) -> tuple[np.ndarray, np.ndarray]:
        assert self._ring is not None
        if self._ring_full:
            return self._ring, self._ring_k
        return self._ring[: self._ring_pos], self._ring_k[: self._ring_pos]

    def statistics(self) -> dict[str, np.ndarray]:
        """(K,) ``radius_max``, ``radius_mean`` and ``feature_spread`` of the recent observations.

        The spread is the mean per-feature standard deviation inside the category. Categories
        with no recent observation get 0.
        """
        kk = self.n_categories
        zeros = {name: np.zeros(kk) for name in ("radius_max", "radius_mean", "feature_spread")}
        if self._ring is None or not self.fitted:
            return zeros
        ring = self._ring_contents()[0]
        x = ring.astype(np.float64)
        k = self.kmeans.assign(ring)
        dist = self.kmeans.distance_to(ring, k).astype(np.float64)
        n = np.bincount(k, minlength=kk)
        safe = np.maximum(n, 1)
        radius_max = np.zeros(kk)
        np.maximum.at(radius_max, k, dist)
        onehot = np.zeros((len(k), kk))
        onehot[np.arange(len(k)), k] = 1.0
        with self.threads.scope(x.size * kk):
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
            state["ring_k"] = self._ring_k
        return state

    def pending_payload(self) -> np.ndarray | None:
        """The payload held with the warm-up rows (concatenated), or ``None``."""
        if not self._pending_payload:
            return None
        return np.concatenate(self._pending_payload, axis=0)

    def load_state_dict(self, state: dict[str, np.ndarray], payload: Any = None) -> None:
        """Restore :meth:`state_dict`; ``payload`` is what was held with the warm-up rows.

        A state without ``ring`` (and ``ring_k``) starts with an empty ring: the statistics are
        zeros and the next refit steps on the observations credited after the load only.
        """
        counts = np.asarray(state["counts"])
        if counts.shape != (self.n_categories,) or (counts < 0).any():
            raise ValueError(f"category counts have shape {counts.shape} or are negative")
        dim = getattr(self.featurizer, "dim", None)
        ring = np.array(state["ring"], dtype=np.float32) if "ring" in state else None
        if ring is not None and (ring.ndim != 2 or len(ring) != self.buffer_size):
            raise ValueError(
                f"ring buffer has shape {ring.shape}, expected ({self.buffer_size}, d)"
            )
        ring_k = np.zeros(self.buffer_size, dtype=np.int64)
        if ring is not None:
            ring_k = np.array(state["ring_k"], dtype=np.int64)
            if (
                ring_k.shape != (self.buffer_size,)
                or ((ring_k < 0) | (ring_k >= self.n_categories)).any()
            ):
                raise ValueError("ring categories have the wrong shape or are out of range")
        ring_pos, ring_full = int(state["ring_pos"]), bool(state["ring_full"])
        if not 0 <= ring_pos < self.buffer_size or (ring is None and (ring_pos or ring_full)):
            raise ValueError(f"ring position {ring_pos} does not fit the ring")
        pending = np.array(state["pending"]) if "pending" in state else None
        if payload is not None and (pending is None or len(payload) != len(pending)):
            raise ValueError("the held warm-up rows and their payload disagree in length")
        self.featurizer.load_state_dict(_prefixed(state, "featurizer."))
        self.kmeans.load_state_dict(_prefixed(state, "kmeans."), dim)
        self.counts = counts.astype(np.int64)
        self.n_seen = int(state["n_seen"])
        self._since_refit = int(state["since_refit"])
        self._ring_pos, self._ring_full = ring_pos, ring_full
        self._pending = [] if pending is None else [pending]
        self._pending_payload = [] if payload is None else [np.asarray(payload)]
        self._ring = ring
        self._ring_k = ring_k
        self._scores_at = -1


def reported_categories(k: np.ndarray) -> np.ndarray:
    """:meth:`ConceptualCategories.encode`'s categories as they are reported: ``-1`` (a row
    categorised before the first fit) is category 0, whose prior is then the uniform one.

    The single-env wrappers' per-step paths write the same rule inline for one int.

    Example:
        >>> reported_categories(np.array([-1, 3])).tolist()
        [0, 3]
    """
    return np.maximum(k, 0)


def _raise_non_finite(z: np.ndarray) -> None:
    """The error for rows whose category scores came out non-finite."""
    if z.dtype.kind == "f" and not np.isfinite(z).all():
        raise ValueError("observations contain NaN or inf")
    raise ValueError("observations are too large: their category scores overflow")


def _prefixed(state: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {key[len(prefix) :]: value for key, value in state.items() if key.startswith(prefix)}
