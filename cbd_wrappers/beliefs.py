"""Per-category beliefs over actions (Def. 4.3): frequencies (Prop. 4.6) and Gaussians (Prop. 4.7).

Both keep O(K·A) sufficient statistics, take batched updates, and answer batched lookups with a
gather.  Forgetting (``decay`` in (0, 1]) is applied once per observed pair, to every category,
so a batch of B pairs gives exactly the same result as B single updates in a row.

Crediting. ``update(categories, actions)`` counts every executed pair once: frequency crediting
(Prop. 4.6, the default). ``update(categories, actions, weights=w)`` counts pair i ``w_i`` times
(frequency weights, finite and ≥ 0): outcome crediting passes the weights of
:class:`~cbd_wrappers.outcome.OutcomeCredit`, so the belief says what did better than usual in
the category (Alg. 1 l. 11, "update P_k based on observed outcome"). Weights of exactly 1 give
the frequency belief bit for bit, and ``weights=None`` runs the frequency code itself.

Evidence. :meth:`FrequencyBelief.evidence` and :meth:`GaussianBelief.evidence` are the (K,)
(weighted, forgotten) number of pairs behind each category's belief: the ``n_k`` of
:func:`~cbd_wrappers.preference.evidence_beta`.
"""

from __future__ import annotations

import numpy as np


def _decay_weights(n: int, decay: float) -> np.ndarray:
    """Weight of pair i of a batch of n after the remaining pairs have been forgotten over."""
    if decay == 1.0:
        return np.ones(n, dtype=np.float64)
    return decay ** np.arange(n - 1, -1, -1, dtype=np.float64)


def _check_decay(decay: float) -> float:
    decay = float(decay)
    if not 0.0 < decay <= 1.0:
        raise ValueError(f"decay must be in (0, 1], got {decay}")
    return decay


def _check_weights(weights: object, n: int) -> np.ndarray:
    """Per-pair weights as a (n,) float64 array; a clear error (and nothing changed) otherwise."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"weights must have one value per pair, shape ({n},), got {w.shape}")
    if not np.isfinite(w).all():
        raise ValueError("weights must be finite (no NaN or inf)")
    if (w < 0).any():
        raise ValueError(f"weights must be >= 0, got a minimum of {float(w.min())}")
    return w


def gaussian_posterior(
    prior_mean: np.ndarray,
    prior_var: np.ndarray,
    obs_mean: np.ndarray,
    obs_var: np.ndarray,
    n: np.ndarray | float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Conjugate update of a Gaussian mean with known noise (eqs. 10–11, Table 2).

    With ``n`` observations of mean ``obs_mean`` and per-observation variance ``obs_var``, the
    observed mean has variance ``obs_var / n``, and eqs. 10–11 read
    ``μ = (σ²_p·x̄ + (σ²_o/n)·μ_p) / (σ²_p + σ²_o/n)`` and ``σ² = (1/σ²_p + n/σ²_o)^-1``.
    ``n = 1`` is the paper's single-round form.

    Example:
        >>> mu, var = gaussian_posterior(0.0, 1.0, 2.0, 1.0)
        >>> float(mu), float(var)
        (1.0, 0.5)
    """
    n = np.asarray(n, dtype=np.float64)
    precision = 1.0 / np.asarray(prior_var, np.float64) + n / np.asarray(obs_var, np.float64)
    var = 1.0 / precision
    mean = var * (np.asarray(prior_mean) / prior_var + n * np.asarray(obs_mean) / obs_var)
    return mean, var


class FrequencyBelief:
    """Action frequencies per category with Dirichlet smoothing (Prop. 4.6).

    ``P_k(a) = (f_k(a) + α₀) / (Σ_b f_k(b) + A·α₀)``, so a category never seen is uniform and the
    ratio is never 0/0.  ``f`` is an exponentially forgotten count when ``decay < 1``; with
    ``weights`` it is the weighted count ``f_k(a) = Σ_i w_i·[k_i = k, a_i = a]`` (forgotten the
    same way).

    Example:
        >>> b = FrequencyBelief(n_categories=2, n_actions=3, alpha0=1.0)
        >>> b.update(np.array([0, 0, 0]), np.array([2, 2, 1]))
        >>> b.prior(np.array([0, 1])).astype(float).round(3).tolist()
        [[0.167, 0.333, 0.5], [0.333, 0.333, 0.333]]
        >>> b.update(np.array([1, 1]), np.array([0, 2]), weights=np.array([3.0, 0.0]))
        >>> b.prior(np.array([1])).astype(float).round(3).tolist()  # (3+1, 0+1, 0+1) / 6
        [[0.667, 0.167, 0.167]]
        >>> b.evidence().tolist()
        [3.0, 3.0]
    """

    def __init__(
        self, n_categories: int, n_actions: int, alpha0: float = 1.0, decay: float = 1.0
    ) -> None:
        if not float(alpha0) > 0.0:
            raise ValueError(f"alpha0 must be > 0 (Dirichlet smoothing), got {alpha0}")
        self.n_categories, self.n_actions = int(n_categories), int(n_actions)
        self.alpha0 = float(alpha0)
        self.decay = _check_decay(decay)
        self.counts = np.zeros((self.n_categories, self.n_actions), dtype=np.float64)
        self._table: np.ndarray | None = None
        self._rows: list[np.ndarray] | None = None

    @property
    def prior_pseudocount(self) -> float:
        """A·α₀: the Dirichlet prior's weight in pairs (the evidence at which data and prior
        weigh the same in ``P_k``)."""
        return self.n_actions * self.alpha0

    def update(
        self, categories: np.ndarray, actions: np.ndarray, weights: np.ndarray | None = None
    ) -> None:
        """Credit B executed pairs (``categories`` and ``actions`` (B,), already validated).

        ``weights`` (B,), finite and ≥ 0, counts pair i ``weights[i]`` times (outcome
        crediting); ``None`` counts each once (frequency crediting). Bad weights raise
        ``ValueError`` before anything changes.
        """
        if weights is not None:
            self._update_weighted(categories, actions, _check_weights(weights, len(categories)))
            return
        if self.decay != 1.0:
            self.counts *= self.decay ** len(categories)
        if len(categories) == 1:
            self.counts[categories[0], actions[0]] += 1.0
        else:
            flat = categories * self.n_actions + actions
            w = _decay_weights(len(categories), self.decay)
            self.counts += np.bincount(flat, weights=w, minlength=self.counts.size).reshape(
                self.counts.shape
            )
        self._table = None
        self._rows = None

    def _update_weighted(self, categories: np.ndarray, actions: np.ndarray, w: np.ndarray) -> None:
        """:meth:`update` with pair i counted ``w[i]`` times; w = 1 is the frequency update bit
        for bit (every product below is then a product by exactly 1.0)."""
        if self.decay != 1.0:
            self.counts *= self.decay ** len(categories)
        if len(categories) == 1:
            self.counts[categories[0], actions[0]] += w[0]
        else:
            flat = categories * self.n_actions + actions
            w = _decay_weights(len(categories), self.decay) * w
            self.counts += np.bincount(flat, weights=w, minlength=self.counts.size).reshape(
                self.counts.shape
            )
        self._table = None
        self._rows = None

    def evidence(self) -> np.ndarray:
        """(K,) float64 (weighted, forgotten) number of pairs credited to each category:
        Σ_a f_k(a)."""
        return self.counts.sum(axis=1)

    def table(self) -> np.ndarray:
        """(K, A) float32 prior for every category (cached until the next update)."""
        if self._table is None:
            smoothed = self.counts + self.alpha0
            self._table = (smoothed / smoothed.sum(axis=1, keepdims=True)).astype(np.float32)
        return self._table

    def table_rows(self) -> list[np.ndarray]:
        """:meth:`table` as K (A,) row views (cached): a list lookup is cheaper than indexing
        the table for the per-step prior of one category."""
        if self._rows is None:
            self._rows = list(self.table())
        return self._rows

    def prior(self, categories: np.ndarray) -> np.ndarray:
        return self.table()[categories]

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"counts": self.counts}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        counts = np.asarray(state["counts"], dtype=np.float64)
        if counts.shape != self.counts.shape:
            raise ValueError(
                f"belief counts have shape {counts.shape}, expected {self.counts.shape}"
            )
        if not np.isfinite(counts).all() or (counts < 0).any():
            raise ValueError("belief counts must be finite and non-negative")
        self.counts = counts.copy()
        self._table = None
        self._rows = None


class GaussianBelief:
    """A diagonal Gaussian belief over pre-squash actions for each category (Prop. 4.7).

    The sufficient statistics per category are the (forgotten) number of actions ``n_k``, their
    sum and their sum of squares.  From them:

    * ``s²_k``: the within-category action variance. It is the posterior mean of a conjugate
      (inverse-gamma) prior on the variance worth ``prior_count`` pseudo-actions of variance
      ``prior_var``: ``s²_k = (ν₀·σ²₀ + M2_k) / (ν₀ + n_k)``, with ``M2_k`` the sum of squared
      deviations from the category's mean action. So a category with no evidence has the prior
      variance, one with a single action is still wide, and much evidence gives the sample
      variance: the least-known category has the widest belief, never the tightest. It is
      floored at ``var_floor`` and is the observation noise σ²_obs of eqs. 10–11.
    * the posterior over the category mean, by :func:`gaussian_posterior` from the base prior
      ``N(prior_mean, prior_var)``. With ``decay < 1`` the data's weight ``n_k`` is forgotten
      before each new pair, which inflates the posterior variance the next update starts from,
      so it never collapses; as ``n_k -> 0`` the belief returns smoothly to the prior (nothing is
      divided by a vanishing ``n_k``).
    * the prior handed to algorithms: the posterior predictive ``N(μ_post, σ²_post + s²_k)``.
      A variance over the mean alone would shrink to zero and remove all exploration.

    With ``weights`` (outcome crediting) the statistics are weighted: ``n_k = Σ w_i`` (the
    weighted count in the precision of eq. 11), ``sum_k = Σ w_i·a_i`` (the weighted mean
    ``x̄ = sum_k / n_k`` of eq. 10) and ``sum_sq_k = Σ w_i·a_i²``, so ``M2_k`` is the weighted sum
    of squared deviations from the weighted mean and ``s²_k`` the weighted within-category
    variance. These are frequency weights: a pair of weight 2 is the pair seen twice.

    Example:
        >>> b = GaussianBelief(n_categories=1, action_dim=1, prior_var=1.0, var_floor=1e-3)
        >>> b.update(np.array([0, 0]), np.array([[1.0], [2.0]]))
        >>> mean, var = b.prior(np.array([0]))
        >>> round(float(mean[0, 0]), 4), round(float(var[0, 0]), 4)
        (1.2, 0.7)
        >>> w = GaussianBelief(n_categories=1, action_dim=1, prior_var=1.0, var_floor=1e-3)
        >>> w.update(np.array([0, 0]), np.array([[1.0], [2.0]]), weights=np.array([1.0, 0.0]))
        >>> mean, var = w.prior(np.array([0]))  # only the action 1.0 counts
        >>> round(float(mean[0, 0]), 4), round(float(var[0, 0]), 4)
        (0.6667, 0.8333)
    """

    def __init__(
        self,
        n_categories: int,
        action_dim: int,
        prior_mean: float = 0.0,
        prior_var: float = 1.0,
        var_floor: float = 1e-2,
        decay: float = 1.0,
        prior_count: float = 1.0,
    ) -> None:
        if not float(prior_var) > 0.0 or not float(var_floor) > 0.0:
            raise ValueError("prior_var and var_floor must be > 0")
        if not float(prior_count) > 0.0:
            raise ValueError(f"prior_count must be > 0, got {prior_count}")
        self.n_categories, self.action_dim = int(n_categories), int(action_dim)
        self.prior_mean, self.prior_var = float(prior_mean), float(prior_var)
        self.var_floor = float(var_floor)
        self.prior_count = float(prior_count)
        self.decay = _check_decay(decay)
        k, d = self.n_categories, self.action_dim
        self.n = np.zeros(k, dtype=np.float64)
        self.sum = np.zeros((k, d), dtype=np.float64)
        self.sum_sq = np.zeros((k, d), dtype=np.float64)
        self._table: tuple[np.ndarray, np.ndarray] | None = None
        self._stacked: np.ndarray | None = None
        self._rows: list[np.ndarray] | None = None

    @property
    def prior_pseudocount(self) -> float:
        """ν₀ (``prior_count``): the variance prior's weight in pairs."""
        return self.prior_count

    def update(
        self, categories: np.ndarray, actions: np.ndarray, weights: np.ndarray | None = None
    ) -> None:
        """Credit B executed pairs: ``categories`` (B,) and pre-squash ``actions`` (B, D).

        ``weights`` (B,), finite and ≥ 0, weighs pair i by ``weights[i]`` in every sufficient
        statistic (outcome crediting); ``None`` weighs each by 1 (frequency crediting). Bad
        weights raise ``ValueError`` before anything changes.
        """
        if weights is not None:
            self._update_weighted(categories, actions, _check_weights(weights, len(categories)))
            return
        if self.decay != 1.0:
            factor = self.decay ** len(categories)
            self.n *= factor
            self.sum *= factor
            self.sum_sq *= factor
        a = np.asarray(actions, dtype=np.float64)
        if len(categories) == 1:
            k = categories[0]
            self.n[k] += 1.0
            self.sum[k] += a[0]
            self.sum_sq[k] += a[0] * a[0]
        else:
            w = _decay_weights(len(categories), self.decay)
            # A weighted one-hot product: far cheaper than np.add.at for batches of pairs.
            onehot = np.zeros((len(categories), self.n_categories))
            onehot[np.arange(len(categories)), categories] = w
            self.n += onehot.sum(axis=0)
            self.sum += onehot.T @ a
            self.sum_sq += onehot.T @ (a * a)
        self._table = None
        self._stacked = None
        self._rows = None

    def _update_weighted(self, categories: np.ndarray, actions: np.ndarray, w: np.ndarray) -> None:
        """:meth:`update` with pair i weighted by ``w[i]``; w = 1 is the unweighted update bit for
        bit (every product below is then a product by exactly 1.0)."""
        if self.decay != 1.0:
            factor = self.decay ** len(categories)
            self.n *= factor
            self.sum *= factor
            self.sum_sq *= factor
        a = np.asarray(actions, dtype=np.float64)
        if len(categories) == 1:
            k, wk = categories[0], w[0]
            self.n[k] += wk
            self.sum[k] += wk * a[0]
            self.sum_sq[k] += wk * (a[0] * a[0])
        else:
            w = _decay_weights(len(categories), self.decay) * w
            onehot = np.zeros((len(categories), self.n_categories))
            onehot[np.arange(len(categories)), categories] = w
            self.n += onehot.sum(axis=0)
            self.sum += onehot.T @ a
            self.sum_sq += onehot.T @ (a * a)
        self._table = None
        self._stacked = None
        self._rows = None

    def evidence(self) -> np.ndarray:
        """(K,) float64 (weighted, forgotten) number of pairs credited to each category, n_k."""
        return self.n.copy()

    def within_variance(self) -> np.ndarray:
        """(K, D) s²_k: ``(ν₀·prior_var + M2_k) / (ν₀ + n_k)``, floored at ``var_floor``."""
        n = self.n[:, None]
        # sum²/n written as sum·mean with mean = sum/n: 0 when n is 0, finite however small n is
        # (sum shrinks with n under forgetting).
        mean = np.divide(self.sum, n, out=np.zeros_like(self.sum), where=n > 0)
        m2 = np.maximum(self.sum_sq - self.sum * mean, 0.0)
        var = (self.prior_count * self.prior_var + m2) / (self.prior_count + n)
        return np.maximum(var, self.var_floor)

    def posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """(K, D) mean and variance of the posterior over each category's mean action.

        Eqs. 10–11 with ``n_k`` observations of mean ``sum_k / n_k``; written with ``sum_k``
        directly (``n·x̄ = sum``), so no division by ``n_k`` is needed.
        """
        n = self.n[:, None]
        noise = self.within_variance()
        var = 1.0 / (1.0 / self.prior_var + n / noise)
        mean = var * (self.prior_mean / self.prior_var + self.sum / noise)
        return mean, var

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        """(K, D) float32 predictive mean and variance (cached until the next update)."""
        if self._table is None:
            mean, var = self.posterior()
            predictive = np.maximum(var + self.within_variance(), self.var_floor)
            self._table = (mean.astype(np.float32), predictive.astype(np.float32))
        return self._table

    def stacked_table(self) -> np.ndarray:
        """(K, 2, D) float32: :meth:`table`'s mean and variance side by side (cached)."""
        if self._stacked is None:
            self._stacked = np.stack(self.table(), axis=1)
        return self._stacked

    def table_rows(self) -> list[np.ndarray]:
        """:meth:`stacked_table` as K (2, D) row views (cached), for the per-step prior of one
        category (a list lookup is cheaper than indexing the table)."""
        if self._rows is None:
            self._rows = list(self.stacked_table())
        return self._rows

    def prior(self, categories: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, var = self.table()
        return mean[categories], var[categories]

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"n": self.n, "sum": self.sum, "sum_sq": self.sum_sq}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        k, d = self.n_categories, self.action_dim
        for key, shape in (("n", (k,)), ("sum", (k, d)), ("sum_sq", (k, d))):
            value = np.asarray(state[key], dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"belief {key} has shape {value.shape}, expected {shape}")
            if not np.isfinite(value).all():
                raise ValueError(f"belief {key} holds NaN or inf")
        if (np.asarray(state["n"]) < 0).any():
            raise ValueError("belief n must be non-negative")
        self.n = np.array(state["n"], dtype=np.float64)
        self.sum = np.array(state["sum"], dtype=np.float64)
        self.sum_sq = np.array(state["sum_sq"], dtype=np.float64)
        self._table = None
        self._stacked = None
        self._rows = None
