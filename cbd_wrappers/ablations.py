"""The fair trial's ablations (``benchmarks/PROTOCOL.md``, question 2) as store classes.

Each asks whether the categories matter by removing what they carry, with everything else as in
:class:`~cbd_wrappers.store.BeliefStore`:

* :class:`UniformPriorStore` (``"uniform_prior"``): the beliefs are learnt as usual, but every
  prior handed out (``prior``, ``prior_torch``, ``prior_of``, ``sample``, ``summary``) is
  uniform over the actions (Discrete) or the base prior ``N(0, max(prior_var, var_floor))`` in
  pre-squash space (Box), whatever was observed.
* :class:`ShuffledCategoriesStore` (``"shuffled_categories"``): once the categories are fitted,
  every observation gets a uniformly random category from the store's own generator (seeded by
  ``seed``, part of its state and its file), so P_k carries no state information. The category
  reported is still the one credited, so beliefs are learnt per random category; the k-means
  itself keeps learning from the true nearest centroids.

``n_categories=1`` is the third ablation (one category) and needs no class.

``BeliefStore(..., ablation="uniform-prior")`` (hyphens may replace the underscores) builds the
class of that name, so scripts select an ablation with a setting; ``BeliefStore.load`` gives a
saved ablation back as its class (the file records it in its settings).

Example:
    >>> import gymnasium as gym
    >>> env = gym.make("CartPole-v1")
    >>> flat = BeliefStore(env.observation_space, env.action_space, n_categories=4,
    ...                    warmup=64, ablation="uniform-prior")
    >>> type(flat).__name__
    'UniformPriorStore'
    >>> obs = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
    >>> flat.observe(obs, np.zeros(64, dtype=np.int64))
    >>> flat.prior(np.array([0, 3])).tolist()
    [[0.5, 0.5], [0.5, 0.5]]
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from cbd_wrappers.beliefs import GaussianBelief
from cbd_wrappers.store import BeliefStore, store_class

__all__ = ["ShuffledCategoriesStore", "UniformPriorStore", "store_class"]


class UniformPriorStore(BeliefStore):
    """A :class:`BeliefStore` that learns its beliefs but hands out the uninformative prior."""

    ablation = "uniform_prior"

    def _table(self) -> Any:
        k, d = self.n_categories, self.n_actions
        if self.discrete:
            return np.full((k, d), 1.0 / d, dtype=np.float32)
        assert isinstance(self.belief, GaussianBelief)
        var = max(self.belief.prior_var, self.belief.var_floor)
        mean = np.full((k, d), self.belief.prior_mean, dtype=np.float32)
        return mean, np.full((k, d), var, dtype=np.float32)

    def _prior_unchecked(self, k: np.ndarray) -> Any:
        table = self._table()
        return (table[0][k], table[1][k]) if isinstance(table, tuple) else table[k]

    def _prior_row(self, category: int) -> Any:
        table = self._table()
        if isinstance(table, tuple):
            return table[0][category].copy(), table[1][category].copy()
        return table[category].copy()


class ShuffledCategoriesStore(BeliefStore):
    """A :class:`BeliefStore` whose fitted categories are uniformly random draws."""

    ablation = "shuffled_categories"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # Its own generator, independent of k-means' use of the seed.
        self._shuffle_rng = np.random.default_rng([self.seed, 0x5EED])
        self._row_is_obs = False  # its categories are drawn in encode, not k-means' own

    def _reported(self, k: np.ndarray) -> np.ndarray:
        """A uniformly random category for every row that has one (``-1``, not categorised
        before the first fit, stays ``-1``)."""
        if not len(k) or k.max() < 0:
            return k
        random = self._shuffle_rng.integers(0, self.n_categories, size=len(k), dtype=np.int64)
        return np.where(k >= 0, random, k)

    def _credit(
        self, z: np.ndarray, internal: np.ndarray, k: np.ndarray, returns: np.ndarray | None = None
    ) -> None:
        # k-means learns from the true nearest centroids (it categorises the -1 rows itself);
        # the belief from the random categories that were reported.
        credited, actions = self.ccf.credit(z, np.full(len(k), -1, np.int64), internal)
        if len(credited):
            credited = self._credited(k, len(credited))
        self._learn(credited, actions, self._credited_returns(returns, len(credited)))

    def _credited(self, reported: np.ndarray, n: int) -> np.ndarray:
        """The categories the belief learns from: the reported one where a row has one, a fresh
        random one elsewhere (rows held before the first fit)."""
        random = self._shuffle_rng.integers(0, self.n_categories, size=n, dtype=np.int64)
        if n == len(reported):
            return np.where(reported >= 0, reported, random)
        return random

    def state_dict(self) -> dict[str, Any]:
        """:meth:`BeliefStore.state_dict` and ``"shuffle_rng"``, the generator's
        ``bit_generator.state`` (so a resumed store goes on with the same draws)."""
        return {**super().state_dict(), "shuffle_rng": self._shuffle_rng.bit_generator.state}

    def _checked_extra(self, state: Mapping[str, Any]) -> np.random.Generator:
        if "shuffle_rng" not in state:
            raise ValueError("store state lacks the shuffled ablation's generator (shuffle_rng)")
        rng = np.random.default_rng()
        try:
            rng.bit_generator.state = state["shuffle_rng"]
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"store state's shuffle_rng is not a generator state: {exc}") from exc
        return rng

    def _restore(self, state: Mapping[str, Any], extra: Any) -> None:
        super()._restore(state, extra)
        self._shuffle_rng = extra
