"""BeliefStore: the service that wrappers and learners share.

It categorises observations (CCF), keeps a belief over actions for each category, and answers
batched prior lookups. All state is numpy arrays; it saves to one ``.npz`` file with a JSON header
and never uses pickle.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import weakref
import zipfile
import zlib
from collections.abc import Mapping
from functools import partial
from typing import Any, BinaryIO, ClassVar

import numpy as np
import torch
from gymnasium import spaces

from cbd_wrappers.actions import ActionMap
from cbd_wrappers.beliefs import FrequencyBelief, GaussianBelief
from cbd_wrappers.categories import ConceptualCategories, reported_categories
from cbd_wrappers.features import (
    ARRAY_SPACES,
    STRUCTURED_SPACES,
    FeaturizerFn,
    RunningNormalizer,
    batch_length,
    batch_one,
    make_featurizer,
)
from cbd_wrappers.outcome import OutcomeCredit
from cbd_wrappers.threads import DEFAULT_THREADS, ThreadLimit

FORMAT = "cbd-rl/belief-store"
# Version 1 (raw warm-up rows, a ring without its categories) was written only by development
# commits before any file was published; every published file is version 2.
FORMAT_VERSION = 2
_READABLE_VERSIONS = (2,)
# The ablations of the fair trial (benchmarks/PROTOCOL.md), each a store class of
# cbd_wrappers.ablations; "none" is CBD itself.
ABLATIONS = ("none", "uniform_prior", "shuffled_categories")
# How executed pairs are credited to the beliefs (Alg. 1 l. 11): counted (Prop. 4.6), or weighted
# by their outcome (cbd_wrappers.outcome).
BELIEF_CREDITS = ("frequency", "outcome")
# The outcome-crediting settings and their defaults (see OutcomeCredit and PendingReturns).
CREDIT_DEFAULTS: dict[str, Any] = {
    "credit_gamma": 0.99,
    "credit_horizon": 100,
    "credit_rate": 0.01,
    "credit_temperature": 1.0,
    "credit_max_weight": 20.0,
}
# Header entries of a store file that are not part of its state_dict.
_FILE_ONLY = ("format", "version", "config", "observation_space", "action_space")
# Index tensors that Tensor.index_select takes (an unsigned numpy batch becomes another dtype).
_INDEX_DTYPES = (torch.int64, torch.int32)


class BeliefStore:
    """Categorise observations and keep a per-category belief over actions.

    * Discrete actions: :class:`~cbd_wrappers.beliefs.FrequencyBelief`; ``prior(k)`` is (B, A)
      float32 with rows that sum to 1.
    * Box actions: :class:`~cbd_wrappers.beliefs.GaussianBelief` over pre-squash actions
      (``atanh`` of the action rescaled to [-1, 1] when the box is bounded); ``prior(k)`` is
      ``(mean, var)``, each (B, D) float32, with ``var >= var_floor``.

    Observations go in as a batch in the observation space's batched layout, as
    ``gymnasium.vector`` batches them: a (B, *shape) array for ``Box``, ``Discrete``,
    ``MultiDiscrete`` and ``MultiBinary``; a dict of batches (one per key) for ``Dict``; a tuple
    of batches for ``Tuple``. ``Dict`` and ``Tuple`` spaces of array leaves work without a
    featuriser (:class:`~cbd_wrappers.features.FlattenFeaturizer`: ``gymnasium.spaces.flatten``
    of every row, then normalised). A custom ``featurizer`` is a callable that takes exactly
    that batch and returns a (B, d) float array; it gets the same layout from every method
    (:meth:`encode`, :meth:`categorize`, :meth:`observe`, and the one-row :meth:`encode_one`,
    which batches its observation as a batch of one), so it serves both wrappers alike (see
    :mod:`cbd_wrappers.features`).

    Bad input (NaN/inf, wrong shapes or keys, out-of-range actions) raises ``ValueError`` before
    any state changes. ``freeze()`` stops all learning, as for Gymnasium's
    ``NormalizeObservation``; pairs still waiting in an attached wrapper's batch are credited
    first.

    One observation takes one way through (see :class:`ConceptualCategories`): it is validated
    and categorised once (:meth:`encode`, or inside :meth:`observe`), and its category travels
    with its action to the belief update. Wrappers call :meth:`encode` for the category they
    report and :meth:`credit` later with the same rows, so nothing is categorised twice.

    The store's own numpy and scikit-learn work runs on at most ``threads`` BLAS / OpenMP
    threads (default 1; ``None`` leaves the libraries' settings alone), so that it does not
    oversubscribe the cores beside torch (see :mod:`cbd_wrappers.threads`).

    ``prior_count`` (Box actions) is the weight, in pseudo-actions, of ``prior_var`` in each
    category's within-category action variance (see :class:`GaussianBelief`).

    ``belief_credit="outcome"`` weighs each credited pair by its outcome instead of counting it
    (Alg. 1 l. 11; :mod:`cbd_wrappers.outcome`): :meth:`credit` and :meth:`observe` then take
    each pair's discounted return (``returns=``), which :class:`PendingPairs` and the wrappers
    compute from the rewards (``credit_gamma``, ``credit_horizon``), and :attr:`outcome` keeps the
    per-category baselines (``credit_rate``, ``credit_temperature``, ``credit_max_weight``).
    :meth:`evidence` is the n_k of evidence fusion. For example::

        store = BeliefStore(obs_space, act_space, belief_credit="outcome", credit_gamma=0.99)
        store.observe(obs, actions, returns=np.array([1.5, -0.2]))

    ``ablation`` selects one of the fair trial's ablations, which ask whether the categories
    matter: ``BeliefStore(..., ablation="uniform-prior")`` (hyphens may replace the
    underscores) builds a :class:`~cbd_wrappers.ablations.UniformPriorStore`, and
    ``"shuffled-categories"`` a :class:`~cbd_wrappers.ablations.ShuffledCategoriesStore`; see
    :mod:`cbd_wrappers.ablations` for what each changes. :meth:`load` restores a saved ablation
    as its class. ``n_categories=1`` is the third ablation (one category) and needs no option.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("CartPole-v1")
        >>> store = BeliefStore(env.observation_space, env.action_space, n_categories=4,
        ...                     warmup=64, seed=0)
        >>> obs = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
        >>> store.observe(obs, np.zeros(64, dtype=np.int64))
        >>> store.prior(store.categorize(obs[:2])).shape
        (2, 2)
        >>> sum(row["count"] for row in store.summary())
        64
    """

    #: The ablation this class implements ("none": CBD itself); see :mod:`cbd_wrappers.ablations`.
    ablation = "none"
    #: The store class of each ablation's name. A subclass that names its own ``ablation`` adds
    #: itself when it is defined, so the store never imports the classes it builds; the package
    #: imports :mod:`cbd_wrappers.ablations`, so every name is here before a store is built.
    _classes: ClassVar[dict[str, type[BeliefStore]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "ablation" in cls.__dict__:
            BeliefStore._classes[cls.ablation] = cls

    def __new__(cls, *args: Any, ablation: str | None = None, **kwargs: Any) -> BeliefStore:
        """``BeliefStore(..., ablation=name)`` builds the store class of that ablation."""
        if cls is BeliefStore and ablation is not None:
            return super().__new__(store_class(ablation))
        return super().__new__(cls)

    def __init__(
        self,
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        n_categories: int = 16,
        warmup: int = 1_000,
        refit_every: int = 10_000,
        featurizer: str | FeaturizerFn = "auto",
        alpha0: float = 1.0,
        decay: float = 1.0,
        seed: int = 0,
        *,
        prior_var: float = 1.0,
        var_floor: float = 1e-2,
        prior_count: float = 1.0,
        threads: int | None = DEFAULT_THREADS,
        ablation: str | None = None,
        belief_credit: str = "frequency",
        credit_gamma: float = 0.99,
        credit_horizon: int = 100,
        credit_rate: float = 0.01,
        credit_temperature: float = 1.0,
        credit_max_weight: float = 20.0,
    ) -> None:
        credit = {
            "credit_gamma": credit_gamma,
            "credit_horizon": credit_horizon,
            "credit_rate": credit_rate,
            "credit_temperature": credit_temperature,
            "credit_max_weight": credit_max_weight,
        }
        self.check_settings(
            n_categories=n_categories,
            warmup=warmup,
            refit_every=refit_every,
            alpha0=alpha0,
            decay=decay,
            prior_var=prior_var,
            var_floor=var_floor,
            prior_count=prior_count,
            threads=threads,
            ablation=self.ablation if ablation is None else ablation,
            belief_credit=belief_credit,
            **credit,
        )
        if ablation is not None and ablation.replace("-", "_") != self.ablation:
            raise ValueError(
                f"{type(self).__name__} is ablation {self.ablation!r}, not {ablation!r}"
            )
        self.observation_space = observation_space
        self.action_space = action_space
        self.n_categories = int(n_categories)
        self.seed = int(seed)
        self._featurizer_kind = "custom" if callable(featurizer) else str(featurizer)
        self._config = {
            "n_categories": self.n_categories,
            "warmup": int(warmup),
            "refit_every": int(refit_every),
            "alpha0": float(alpha0),
            "decay": float(decay),
            "seed": self.seed,
            "prior_var": float(prior_var),
            "var_floor": float(var_floor),
            "prior_count": float(prior_count),
        }
        if self.ablation != "none":  # default stores write the files they always wrote
            self._config["ablation"] = self.ablation
        self.belief_credit = str(belief_credit)
        self.outcome: OutcomeCredit | None = None
        """The per-category return baselines of outcome crediting (``None``: frequency)."""
        if self.belief_credit == "outcome":  # a frequency store writes the files it always wrote
            self._config["belief_credit"] = self.belief_credit
            self._config["credit_gamma"] = float(credit_gamma)
            self._config["credit_horizon"] = int(credit_horizon)
            self._config["credit_rate"] = float(credit_rate)
            self._config["credit_temperature"] = float(credit_temperature)
            self._config["credit_max_weight"] = float(credit_max_weight)
            self.outcome = OutcomeCredit(
                self.n_categories,
                rate=credit_rate,
                temperature=credit_temperature,
                w_min=0.0,
                w_max=credit_max_weight,
            )
        self.credit_gamma = float(credit_gamma)
        self.credit_horizon = int(credit_horizon)
        # Returns of the pairs the categoriser holds before its first fit (outcome crediting):
        # their weights need their categories, known at the fit.
        self._held_returns: list[np.ndarray] = []
        self._threads = ThreadLimit(threads)
        self.actions = ActionMap(action_space)
        self.discrete = self.actions.discrete
        self.belief: FrequencyBelief | GaussianBelief
        if self.discrete:
            self.belief = FrequencyBelief(self.n_categories, self.actions.size, alpha0, decay)
        else:
            self.belief = GaussianBelief(
                self.n_categories, self.actions.size, 0.0, prior_var, var_floor, decay, prior_count
            )
        self.ccf = ConceptualCategories(
            self.n_categories,
            make_featurizer(observation_space, featurizer, seed=self.seed),
            warmup=warmup,
            refit_every=refit_every,
            seed=self.seed,
            threads=self._threads,
        )
        self._flat_input = isinstance(self.ccf.featurizer, RunningNormalizer)
        self._obs_shape = tuple(observation_space.shape or ())
        self._obs_ndim = len(self._obs_shape) + 1
        self._custom_featurizer = self._featurizer_kind == "custom"
        # Dict / Tuple batches, flattened (and validated) by the FlattenFeaturizer's pre().
        self._structured = not self._custom_featurizer and isinstance(
            observation_space, STRUCTURED_SPACES
        )
        # Observations whose batch is one array (what cbd_info=False can hold in its rows).
        self.array_observations = not self._custom_featurizer and not self._structured
        # One observation as a batch of one: obs[None] for array spaces, else the space's layout.
        self._batch_one = (
            None
            if isinstance(observation_space, ARRAY_SPACES)
            else partial(batch_one, observation_space)
        )
        self._obs_range: tuple[Any, Any] | None = None
        if isinstance(observation_space, spaces.Discrete):
            start = int(observation_space.start)
            self._obs_range = (start, start + int(observation_space.n))
        elif isinstance(observation_space, spaces.MultiDiscrete):
            self._obs_range = (
                observation_space.start,
                observation_space.start + observation_space.nvec,
            )
        elif isinstance(observation_space, spaces.MultiBinary):
            self._obs_range = (0, 2)
        self._plain_layout = self.array_observations and self._obs_range is None
        # encode_one's shortcut: one vector observation goes to the k-means as it is (a store
        # whose categories are not k-means' own turns it off).
        self._row_is_obs = self._plain_layout and self._flat_input and len(self._obs_shape) == 1
        self.frozen = False
        self._torch_cache: dict[str, Any] = {}
        self._feeders: weakref.WeakSet[Any] = weakref.WeakSet()

    @staticmethod
    def check_settings(
        *,
        n_categories: Any,
        warmup: Any,
        refit_every: Any,
        alpha0: Any,
        decay: Any,
        prior_var: Any = 1.0,
        var_floor: Any = 1e-2,
        prior_count: Any = 1.0,
        threads: Any = 1,
        ablation: Any = "none",
        belief_credit: Any = "frequency",
        credit_gamma: Any = 0.99,
        credit_horizon: Any = 100,
        credit_rate: Any = 0.01,
        credit_temperature: Any = 1.0,
        credit_max_weight: Any = 20.0,
        names: Mapping[str, str] | None = None,
    ) -> None:
        """Raise ``ValueError`` unless every setting is one the store accepts; change nothing.

        The one place the store's rules live: :meth:`__init__` calls it before it builds any
        state, and a command line calls it to check its flags before a run starts. Each message
        names the setting, the rule and the value. ``names`` maps a setting to the name to print
        instead (a command line's flag), e.g. ``{"warmup": "--cbd-warmup"}``.

        The rules: ``n_categories``, ``warmup`` and ``refit_every`` are integers with
        ``n_categories >= 1``, ``warmup >= n_categories`` (k-means needs one warm-up
        observation per category for its first fit) and ``refit_every >= 1``; ``alpha0``,
        ``prior_var``, ``var_floor`` and ``prior_count`` are finite and > 0; ``decay`` is in
        (0, 1]; ``threads`` is ``None`` or an integer >= 1; ``ablation`` is one of
        :data:`ABLATIONS` (hyphens may replace the underscores); ``belief_credit`` is one of
        :data:`BELIEF_CREDITS`. Outcome crediting's settings: ``credit_gamma`` in [0, 1],
        ``credit_horizon`` an integer >= 1, ``credit_rate`` in (0, 1], ``credit_temperature``
        > 0 (``math.inf``: every weight 1, the frequency belief), ``credit_max_weight`` finite
        and >= 1; with ``belief_credit="frequency"`` they must keep their defaults (a setting
        that would do nothing is refused, not ignored).

        Example:
            >>> BeliefStore.check_settings(n_categories=16, warmup=1_000, refit_every=10_000,
            ...                            alpha0=1.0, decay=1.0)
            >>> BeliefStore.check_settings(n_categories=16, warmup=10, refit_every=10_000,
            ...                            alpha0=1.0, decay=1.0,
            ...                            names={"warmup": "--cbd-warmup",
            ...                                   "n_categories": "--n-categories"})
            Traceback (most recent call last):
            ...
            ValueError: --cbd-warmup must be >= --n-categories (16) so k-means can fit, got 10
        """
        shown = dict(names or {})

        def name(key: str) -> str:
            return shown.get(key, key)

        def integer(key: str, value: Any) -> int:
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(f"{name(key)} must be an integer, got {value!r}")
            return int(value)

        def real(key: str, value: Any) -> float:
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ValueError(f"{name(key)} must be a number, got {value!r}")
            return float(value)

        k = integer("n_categories", n_categories)
        if k < 1:
            raise ValueError(f"{name('n_categories')} must be >= 1, got {k}")
        w = integer("warmup", warmup)
        if w < k:
            raise ValueError(
                f"{name('warmup')} must be >= {name('n_categories')} ({k}) so k-means can fit, "
                f"got {w}"
            )
        r = integer("refit_every", refit_every)
        if r < 1:
            raise ValueError(f"{name('refit_every')} must be >= 1, got {r}")
        for key, value, why in (
            ("alpha0", alpha0, " (Dirichlet smoothing)"),
            ("prior_var", prior_var, ""),
            ("var_floor", var_floor, ""),
            ("prior_count", prior_count, ""),
        ):
            x = real(key, value)
            if not (math.isfinite(x) and x > 0.0):
                raise ValueError(f"{name(key)} must be finite and > 0{why}, got {value!r}")
        d = real("decay", decay)
        if not 0.0 < d <= 1.0:  # NaN fails too
            raise ValueError(f"{name('decay')} must be in (0, 1], got {decay!r}")
        if threads is not None and integer("threads", threads) < 1:
            raise ValueError(f"{name('threads')} must be >= 1 or None (no limit), got {threads}")
        if not isinstance(ablation, str) or ablation.replace("-", "_") not in ABLATIONS:
            choices = ", ".join(ABLATIONS)
            raise ValueError(
                f"{name('ablation')} must be one of {choices} (hyphens allowed), got {ablation!r}"
            )
        if belief_credit not in BELIEF_CREDITS:
            choices = ", ".join(BELIEF_CREDITS)
            raise ValueError(
                f"{name('belief_credit')} must be one of {choices}, got {belief_credit!r}"
            )
        credit = {
            "credit_gamma": credit_gamma,
            "credit_horizon": credit_horizon,
            "credit_rate": credit_rate,
            "credit_temperature": credit_temperature,
            "credit_max_weight": credit_max_weight,
        }
        g = real("credit_gamma", credit_gamma)
        if not 0.0 <= g <= 1.0:
            raise ValueError(f"{name('credit_gamma')} must be in [0, 1], got {credit_gamma!r}")
        if integer("credit_horizon", credit_horizon) < 1:
            raise ValueError(f"{name('credit_horizon')} must be >= 1, got {credit_horizon}")
        rate = real("credit_rate", credit_rate)
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"{name('credit_rate')} must be in (0, 1], got {credit_rate!r}")
        if not real("credit_temperature", credit_temperature) > 0.0:
            raise ValueError(
                f"{name('credit_temperature')} must be > 0 (inf: every weight 1), "
                f"got {credit_temperature!r}"
            )
        w = real("credit_max_weight", credit_max_weight)
        if not (math.isfinite(w) and w >= 1.0):
            raise ValueError(
                f"{name('credit_max_weight')} must be finite and >= 1 (1 is the weight of a "
                f"pair at its category's baseline), got {credit_max_weight!r}"
            )
        if belief_credit == "frequency":
            for key, value in credit.items():
                if value != CREDIT_DEFAULTS[key]:
                    raise ValueError(
                        f"{name(key)} applies to outcome crediting only: set "
                        f"{name('belief_credit')} to outcome, or leave {name(key)} out"
                    )

    # ------------------------------------------------------------------ properties
    @property
    def n_actions(self) -> int:
        """Number of discrete actions, or the action dimension for Box actions."""
        if isinstance(self.belief, FrequencyBelief):
            return self.belief.n_actions
        return self.belief.action_dim

    @property
    def n_observed(self) -> int:
        """(observation, action) pairs observed so far."""
        return self.ccf.n_seen

    @property
    def fitted(self) -> bool:
        return self.ccf.fitted

    @property
    def categories_used(self) -> int:
        """Categories that have been credited at least one pair."""
        return int((self.ccf.counts > 0).sum())

    @property
    def threads(self) -> int | None:
        """BLAS / OpenMP threads the store's own calls may use (``None``: no limit)."""
        return self._threads.n_threads

    @threads.setter
    def threads(self, n_threads: int | None) -> None:
        self._threads.n_threads = ThreadLimit(n_threads).n_threads
        self.ccf._scores_at = -1  # re-read the limit on the next assignment

    def attach(self, feeder: Any) -> None:
        """Register an object whose ``flush()`` credits pairs it holds back (a wrapper's batch),
        so that :meth:`freeze` credits them first. Held by a weak reference."""
        self._feeders.add(feeder)

    def flush(self) -> None:
        """Credit the pairs still waiting in the batches of attached wrappers now (see
        :meth:`attach`), e.g. before :meth:`save` or reading counts mid-run. With outcome
        crediting, pairs whose return is not known yet keep waiting (see :class:`PendingPairs`).

        Example:
            >>> import gymnasium as gym
            >>> from cbd_wrappers import CBDBeliefWrapper
            >>> env = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=2, warmup=8)
            >>> _ = env.reset(seed=0)
            >>> _ = env.step(0)
            >>> env.store.n_observed, (env.store.flush(), env.store.n_observed)[1]
            (0, 1)
        """
        for feeder in list(self._feeders):
            feeder.flush()

    def freeze(self) -> None:
        """Stop learning: ``observe`` becomes a no-op; lookups keep working.

        The pairs still waiting in the batches of attached wrappers are credited first: they were
        executed while the store was learning. With outcome crediting that includes the pairs
        still waiting for their return, credited with their return so far (cut): nothing is
        credited while frozen, and the episodes they belong to do not go on learning.
        """
        if self.outcome is None:
            self.flush()
        else:
            for feeder in list(self._feeders):
                feeder.flush(cut=True)
        self.frozen = True

    def unfreeze(self) -> None:
        self.frozen = False

    # ------------------------------------------------------------------ core API
    def encode(self, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        """Validate and categorise a batch once: ``(z, k)`` (see
        :meth:`ConceptualCategories.encode`); ``k`` is ``-1`` before the first fit, where the
        reported category is 0. Changes nothing."""
        if not self.array_observations:  # the featuriser's pre() validates the batch's layout
            z, k = self.ccf.encode(obs)
            return z, self._reported(k)
        x = obs if type(obs) is np.ndarray else np.asarray(obs)
        if not (
            self._plain_layout
            and x.shape[1:] == self._obs_shape
            and x.ndim == self._obs_ndim
            and x.dtype.kind == "f"
        ):  # a float batch of the right shape needs no more checks here (see _check_layout)
            self._check_layout(x)
        ccf = self.ccf
        # A normaliser's input is the flat batch itself (its pre() is a reshape).
        z = x if self._flat_input and x.ndim == 2 else ccf.featurizer.pre(x)
        return z, self._reported(ccf.assign_pre(z))

    def categorize(self, obs: Any) -> np.ndarray:
        """A batch of B observations (the space's batched layout, e.g. (B, *obs_shape)) -> (B,)
        int64 categories. Changes nothing."""
        k = self.encode(obs)[1]
        # Only rows categorised before the first fit are -1; after it k is final (and fresh).
        return k if self.ccf.kmeans.centroids is not None else reported_categories(k)

    def encode_one(self, obs: Any) -> tuple[np.ndarray, int]:
        """:meth:`encode` of one unbatched observation: ``(z[0], int(k[0]))`` of
        ``encode(obs[None])``, with the same checks and the same numbers. The per-step call of
        the single-env wrapper; ``z`` may be ``obs`` itself (copy it to keep it)."""
        if (
            self._row_is_obs
            and type(obs) is np.ndarray
            and obs.shape == self._obs_shape
            and obs.dtype.kind == "f"
        ):  # a vector observation is its normaliser's input row: categorised as it is
            return obs, self.ccf.assign_pre(obs)
        one = self._batch_one
        z, k = self.encode(np.asarray(obs)[None] if one is None else one(obs))
        return z[0], int(k[0])

    def categorize_one(self, obs: Any) -> int:
        """The category of one unbatched observation: ``categorize(obs[None])[0]``."""
        return max(self.encode_one(obs)[1], 0)

    def observe(self, obs: Any, actions: Any, returns: Any = None) -> None:
        """Credit a batch of executed (observation, action) pairs to their categories.

        ``returns`` (B,): each pair's discounted return-to-go, which outcome crediting
        (``belief_credit="outcome"``) needs and frequency crediting refuses (see :meth:`credit`).
        """
        if self.frozen:
            return
        if self._structured:  # flattening validates every leaf: done once, before the actions
            z = self.ccf.featurizer.pre(obs)
            internal = self.actions.internal(self.check_actions(actions, len(z)))
            g = self._check_returns(returns, len(z))
            k = self.ccf.assign_pre(z)
        else:
            n = self._check_layout(obs)
            internal = self.actions.internal(self.check_actions(actions, n))
            g = self._check_returns(returns, n)
            z, k = self.ccf.encode(obs)  # the last check (finite values) before any state changes
        self._credit(z, internal, self._reported(k), g)

    def credit(
        self, z: np.ndarray, actions: np.ndarray, categories: np.ndarray, returns: Any = None
    ) -> None:
        """Credit pairs whose observations :meth:`encode` gave ``(z, categories)`` and whose
        executed ``actions`` (env space, a batch) were already validated, e.g. by
        :meth:`check_action` before the env stepped. Nothing is validated or categorised again:
        the category learnt from is the one :meth:`encode` reported.

        ``returns`` (B,) finite: each pair's discounted return-to-go G, for outcome crediting,
        which weighs pair i by :class:`~cbd_wrappers.outcome.OutcomeCredit`'s
        ``exp((G_i − m_k)/(s·τ))`` (clipped) against its category's running baseline m_k; a
        store that credits by frequency refuses them, and one that credits by outcome refuses
        to run without them (``ValueError``, nothing changed). A frozen store credits nothing.
        """
        if self.frozen:
            return
        g = self._check_returns(returns, len(categories))
        self._credit(z, self.actions.internal_unchecked(actions), categories, g)

    def _check_returns(self, returns: Any, n: int) -> np.ndarray | None:
        """The returns of n pairs as (n,) float64 (``None`` for frequency crediting)."""
        if self.outcome is None:
            if returns is not None:
                raise ValueError(
                    "returns were given to a store that credits by frequency: build it with "
                    'belief_credit="outcome" to weigh pairs by their returns'
                )
            return None
        if returns is None:
            raise ValueError(
                'belief_credit="outcome" weighs each pair by its return: pass returns= (the '
                "wrappers and PendingPairs pass them, given each step's rewards, terminated "
                "and truncated)"
            )
        g = np.asarray(returns, dtype=np.float64)
        if g.shape != (n,):
            raise ValueError(f"returns must have one value per pair, ({n},), got {g.shape}")
        if not np.isfinite(g).all():
            raise ValueError("returns must be finite (no NaN or inf)")
        return g

    def _reported(self, k: np.ndarray) -> np.ndarray:
        """The categories reported for rows that k-means assigned ``k``: those same ones here
        (an ablation may report others; they are then the ones credited)."""
        return k

    def _credit(
        self, z: np.ndarray, internal: np.ndarray, k: np.ndarray, returns: np.ndarray | None = None
    ) -> None:
        credited, actions = self.ccf.credit(z, k, internal)
        self._learn(credited, actions, self._credited_returns(returns, len(credited)))

    def _credited_returns(self, returns: np.ndarray | None, n_credited: int) -> np.ndarray | None:
        """The returns of the ``n_credited`` pairs the categoriser credited now: ``returns``
        themselves, or (before and at its first fit) those it held, in its order."""
        if returns is None:
            return None
        if n_credited == len(returns) and not self._held_returns:
            return returns
        self._held_returns.append(np.array(returns, dtype=np.float64))
        if not n_credited:
            return np.zeros(0)
        held = np.concatenate(self._held_returns)
        self._held_returns = []
        if len(held) != n_credited:  # the categoriser and the store disagree: a bug, not input
            raise AssertionError(f"{n_credited} pairs credited, {len(held)} returns held")
        return held

    def _learn(self, credited: np.ndarray, actions: Any, returns: np.ndarray | None = None) -> None:
        """Update the beliefs with the pairs the categoriser credited now (weighted by their
        outcome when ``returns`` are given)."""
        if len(credited):
            with self._threads.scope(len(credited) * self.n_categories * actions[0].size):
                if returns is None:
                    self.belief.update(credited, actions)
                else:
                    assert self.outcome is not None
                    weights = self.outcome.credit(credited, returns)
                    self.belief.update(credited, actions, weights=weights)
            self._torch_cache.clear()

    def _table(self) -> Any:
        """The (K, ·) prior table handed out."""
        return self.belief.table()

    def prior(self, categories: Any) -> Any:
        """Belief for each category: (B, A) probabilities, or ``(mean, var)`` each (B, D)."""
        return self._prior_unchecked(self._check_categories(categories))

    def _prior_unchecked(self, k: np.ndarray) -> Any:
        """:meth:`prior` of a (B,) int64 array of categories known to be in range (the wrappers'
        own): the gather without the checks."""
        return self.belief.prior(k)

    def prior_of(self, category: int) -> Any:
        """The prior of one category (a copy): (A,) probabilities or ``(mean, var)``, each (D,)."""
        if not 0 <= int(category) < self.n_categories:
            raise ValueError(f"category must be in [0, {self.n_categories}), got {category}")
        return self._prior_row(int(category))

    def _prior_row(self, category: int) -> Any:
        """:meth:`prior_of` of a category known to be in range."""
        row = self.belief.table_rows()[category].copy()
        if self.discrete:
            return row
        # One copy of the stacked (mean, var) row, split into two views of that copy.
        return row[0], row[1]

    def prior_torch(self, categories: Any, device: str | torch.device = "cpu") -> Any:
        """:meth:`prior` as tensors on ``device``; ``categories`` may be a tensor already there.

        The (K, ·) table is moved to the device once per belief update, so lookups are a gather
        on the device with no host round-trip.
        """
        device = torch.device(device)
        key = str(device)
        table = self._torch_cache.get(key)
        if table is None:
            host = self._table()
            if isinstance(host, tuple):
                table = tuple(torch.as_tensor(t, device=device) for t in host)
            else:
                table = torch.as_tensor(host, device=device)
            self._torch_cache[key] = table
        if isinstance(categories, torch.Tensor):
            if categories.dtype not in (torch.int64, torch.int32):
                raise ValueError(f"categories must be an integer tensor, got {categories.dtype}")
            idx = categories.to(device=device, dtype=torch.int64)
        else:
            idx = torch.as_tensor(self._check_categories(categories), device=device)
            if idx.dtype in _INDEX_DTYPES:
                # Checked, 1-D and in range: index_select is table[idx] (the same rows, a fresh
                # contiguous tensor) at half the cost of the general indexing machinery. A
                # tensor passed in keeps table[idx] and its behaviour for any index.
                if isinstance(table, tuple):
                    return table[0].index_select(0, idx), table[1].index_select(0, idx)
                return table.index_select(0, idx)
        if isinstance(table, tuple):
            return table[0][idx], table[1][idx]
        return table[idx]

    def evidence(self, categories: Any) -> np.ndarray:
        """(B,) float64 evidence n_k behind the belief of each category: the (weighted,
        forgotten) number of pairs credited to it, the ``n_k`` of evidence fusion
        (:func:`~cbd_wrappers.preference.fuse_beta`). The (K,) table is cached until the next
        belief update, like the prior's. An ablation's evidence is its learnt belief's.

        Example:
            >>> import gymnasium as gym
            >>> from cbd_wrappers.preference import fuse_beta
            >>> env = gym.make("CartPole-v1")
            >>> store = BeliefStore(env.observation_space, env.action_space, n_categories=1,
            ...                     warmup=1)
            >>> store.observe(np.zeros((10, 4)), np.zeros(10, np.int64))
            >>> n = store.evidence(np.array([0]))
            >>> n.tolist(), fuse_beta(0.5, n, "evidence", n0=10.0).tolist()
            ([10.0], [0.25])
        """
        return self._evidence_table()[self._check_categories(categories)]

    def _evidence_table(self) -> np.ndarray:
        table = self._torch_cache.get("evidence")
        if table is None:
            table = self._torch_cache["evidence"] = self.belief.evidence()
        return table

    def evidence_torch(
        self,
        categories: Any,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """:meth:`evidence` as a (B,) tensor on ``device`` (float32 by default, the dtype of the
        priors); ``categories`` may be a tensor already there. The table moves to the device once
        per belief update, as :meth:`prior_torch`'s does."""
        device = torch.device(device)
        key = f"evidence:{device}:{dtype}"
        table = self._torch_cache.get(key)
        if table is None:
            host = torch.as_tensor(self._evidence_table(), dtype=dtype)
            table = self._torch_cache[key] = host.to(device)
        if isinstance(categories, torch.Tensor):
            if categories.dtype not in _INDEX_DTYPES:
                raise ValueError(f"categories must be an integer tensor, got {categories.dtype}")
            return table[categories.to(device=device, dtype=torch.int64)]
        idx = torch.as_tensor(self._check_categories(categories), device=device)
        return table.index_select(0, idx.to(torch.int64))

    def prior_entropy(self, categories: Any) -> np.ndarray:
        """(B,) entropy of each prior (nats; differential entropy for Gaussians)."""
        prior = self.prior(categories)
        if self.discrete:
            p = prior.astype(np.float64)
            return -(p * np.log(np.maximum(p, 1e-12))).sum(axis=1)
        return 0.5 * np.log(2 * np.pi * np.e * prior[1].astype(np.float64)).sum(axis=1)

    # ------------------------------------------------------------------ actions
    def to_presquash(self, actions: np.ndarray) -> np.ndarray:
        """Env-space Box actions (B, *shape) -> pre-squash (B, D) float64 (validated)."""
        return self.actions.to_presquash(actions)

    def from_presquash(self, u: np.ndarray) -> np.ndarray:
        """Pre-squash (B, D) -> env-space actions (B, *shape) in the action space's dtype."""
        return self.actions.from_presquash(u)

    def sample(self, categories: Any, rng: np.random.Generator) -> np.ndarray:
        """Draw one env-space action per category from its prior, with the caller's generator."""
        prior = self.prior(categories)
        if self.discrete:
            cdf = np.cumsum(prior.astype(np.float64), axis=1)
            u = rng.random(len(cdf))[:, None] * cdf[:, -1:]
            idx = np.minimum((u >= cdf).sum(axis=1), cdf.shape[1] - 1)
            return idx.astype(np.int64) + int(self.action_space.start)
        mean, var = prior
        z = rng.standard_normal(mean.shape)
        return self.from_presquash(mean + np.sqrt(var) * z)

    # ------------------------------------------------------------------ validation
    def _check_layout(self, obs: Any) -> int:
        """Raise ``ValueError`` unless ``obs`` is a batch of the space's layout, shapes, dtype
        and range; return B. Not finiteness, which :meth:`encode` checks on the scores it
        computes anyway."""
        if self._custom_featurizer:
            return batch_length(obs, self.observation_space)
        if self._structured:  # every leaf, its values too: a Dict / Tuple has no cheaper check
            return len(self.ccf.featurizer.pre(obs))
        x = obs if type(obs) is np.ndarray else np.asarray(obs)
        shape = x.shape
        if shape[1:] != self._obs_shape or len(shape) != self._obs_ndim:
            expected = ", ".join(map(str, self._obs_shape))
            raise ValueError(
                f"observations must have shape (B, {expected}) for {self.observation_space}, "
                f"got {shape}; pass obs[None] for a single observation"
            )
        kind = x.dtype.kind
        if kind not in "biuf":
            raise ValueError(f"observations must be numeric, got dtype {x.dtype}")
        if self._obs_range is not None:
            low, high = self._obs_range
            if kind == "f" and not (x == np.round(x)).all():  # NaN fails too
                raise ValueError("discrete observations must be integers")
            if x.size and ((x < low).any() or (x >= high).any()):
                raise ValueError(f"observations out of range for {self.observation_space}")
        return shape[0]

    def check_actions(self, actions: Any, n: int) -> np.ndarray:
        """Raise ``ValueError`` unless ``actions`` is a valid batch of ``n``; return them checked
        (see :meth:`ActionMap.check_batch`)."""
        return self.actions.check_batch(actions, n)

    def check_action(self, action: Any, batch_of_one: bool = False) -> None:
        """Raise ``ValueError`` unless ``action`` is one valid action: unbatched, or with
        ``batch_of_one`` shaped ``(1, *shape)``; the wrappers' per-step check, which accepts and
        refuses exactly what :meth:`check_actions` does (see :meth:`ActionMap.check_one`)."""
        self.actions.check_one(action, batch_of_one)

    def _check_categories(self, categories: Any) -> np.ndarray:
        k = np.asarray(categories)
        if k.ndim != 1 or k.dtype.kind not in "iu":
            raise ValueError(f"categories must be a 1-D integer array, got {k.dtype} {k.shape}")
        if k.size and (k.min() < 0 or k.max() >= self.n_categories):
            raise ValueError(f"categories must be in [0, {self.n_categories})")
        return k

    # ------------------------------------------------------------------ reporting
    def summary(self) -> list[dict[str, Any]]:
        """One dict per category: count, semantic radius, spread and the belief's preference.

        ``count`` is every pair credited so far; the radius and spread describe the recent
        observations (the last ``refit_every``) under the current centroids.
        """
        counts = self.ccf.counts.copy()
        if not self.fitted:
            counts[0] += self.ccf.n_pending  # before the first fit everything is category 0
        stats = self.ccf.statistics()
        table = self._table()
        rows = []
        for k in range(self.n_categories):
            row: dict[str, Any] = {
                "category": k,
                "count": int(counts[k]),
                "radius_max": float(stats["radius_max"][k]),
                "radius_mean": float(stats["radius_mean"][k]),
                "feature_spread": float(stats["feature_spread"][k]),
            }
            if isinstance(table, tuple):
                mean, var = table[0][k], table[1][k]
                row["mean"] = mean.astype(float).tolist()
                row["var"] = var.astype(float).tolist()
                row["mean_action"] = self.from_presquash(mean[None])[0].reshape(-1).tolist()
            else:
                row["preferred_action"] = int(table[k].argmax()) + int(self.action_space.start)
                row["probs"] = table[k].astype(float).tolist()
            rows.append(row)
        return rows

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        """Everything the store has learnt, as numpy arrays and JSON values (no pickle).

        One flat dict: ``"config"`` (the settings, a dict), ``"featurizer"`` (its kind),
        ``"frozen"``, the categoriser's arrays under ``"ccf.<name>"`` and the belief's under
        ``"belief.<name>"``, ``"pending_actions"`` (the actions held with the warm-up rows,
        before the first fit) and, for the shuffled-categories ablation, ``"shuffle_rng"`` (its
        generator's ``bit_generator.state``). The arrays are copies. It is what :meth:`save`
        writes: the arrays as the npz's members, the rest in its JSON header.
        The thread limit is a setting of the live store, not state: :meth:`load_state_dict`
        keeps the live one's.

        Example:
            >>> import gymnasium as gym
            >>> env = gym.make("CartPole-v1")
            >>> a = BeliefStore(env.observation_space, env.action_space, n_categories=2, warmup=4)
            >>> a.observe(np.random.default_rng(0).normal(size=(8, 4)), np.zeros(8, np.int64))
            >>> b = BeliefStore(env.observation_space, env.action_space, n_categories=2, warmup=4)
            >>> b.load_state_dict(a.state_dict())
            >>> b.n_observed, b.prior_of(0).tolist() == a.prior_of(0).tolist()
            (8, True)
        """
        state: dict[str, Any] = {
            "config": dict(self._config),
            "featurizer": self._featurizer_kind,
            "frozen": bool(self.frozen),
        }
        state.update(_prefixed("ccf.", self.ccf.state_dict()))
        state.update(_prefixed("belief.", self.belief.state_dict()))
        held = self.ccf.pending_payload()
        if held is not None:
            state["pending_actions"] = held
        if self.outcome is not None:
            state.update(_prefixed("outcome.", self.outcome.state_dict()))
            if self._held_returns:
                state["pending_returns"] = np.concatenate(self._held_returns)
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` into this store, in place.

        The state must come from a store of the same settings (``config``, featuriser kind and
        ablation), else ``ValueError`` names what differs. Anything that does not fit raises
        ``ValueError`` and leaves the store as it was. The live store keeps its thread limit
        (:attr:`threads`), and its categoriser keeps sharing it; attached wrappers stay
        attached (their pending pairs are theirs: see their own ``state_dict``).
        """
        if not isinstance(state, Mapping):
            raise ValueError(f"a store state must be a mapping, got {type(state).__name__}")
        missing = sorted({"config", "featurizer", "frozen"} - set(state))
        if missing:
            raise ValueError(f"store state lacks {missing}")
        config = state["config"]
        if not isinstance(config, Mapping):
            raise ValueError("store state's config must be a mapping")
        differ = sorted(
            key
            for key in set(config) | set(self._config)
            if config.get(key) != self._config.get(key)
        )
        if differ:
            shown = ", ".join(
                f"{key}={config.get(key, 'none')!r} (this store: {self._config.get(key, 'none')!r})"
                for key in differ
            )
            raise ValueError(f"store state is for other settings: {shown}")
        if state["featurizer"] != self._featurizer_kind:
            raise ValueError(
                f"store state is for the {state['featurizer']!r} featurizer, "
                f"not {self._featurizer_kind!r}"
            )
        extra = self._checked_extra(state)
        backup = self.state_dict()
        try:
            self._restore(state, extra)
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            self._restore(backup, self._checked_extra(backup))
            raise ValueError(f"store state does not fit this store: {exc}") from exc

    def _checked_extra(self, state: Mapping[str, Any]) -> Any:
        """The part of a state that a store class adds to :meth:`state_dict`, checked and
        ready for :meth:`_restore` (``ValueError`` if it does not fit); nothing here."""
        return None

    def _restore(self, state: Mapping[str, Any], extra: Any) -> None:
        """Put a :meth:`state_dict` (whose settings were checked) into the live parts."""
        ccf_state = _unprefix(state, "ccf.")
        held = state.get("pending_actions")
        if ("pending" in ccf_state) != (held is not None):
            raise ValueError("the held warm-up rows and their actions disagree")
        returns = None
        if self.outcome is not None:
            returns = state.get("pending_returns")
            n_held = len(ccf_state["pending"]) if "pending" in ccf_state else 0
            if n_held and (returns is None or np.shape(returns) != (n_held,)):
                raise ValueError(
                    f"the {n_held} held warm-up rows need their returns (pending_returns)"
                )
            if returns is not None:
                returns = np.array(returns, dtype=np.float64)
                if not np.isfinite(returns).all():
                    raise ValueError("the held rows' returns hold NaN or inf")
            self.outcome.load_state_dict(_unprefix(state, "outcome."))
        self.ccf.load_state_dict(ccf_state, held)
        self.belief.load_state_dict(_unprefix(state, "belief."))
        self._held_returns = [] if returns is None or not len(returns) else [returns]
        self.frozen = bool(state["frozen"])
        self._torch_cache.clear()

    def save(
        self,
        path: str | os.PathLike[str] | BinaryIO,
        *,
        flush: bool = True,
        include_features: bool = True,
    ) -> None:
        """Write everything to one ``.npz`` (arrays + a JSON header) at a path or into a binary
        file object; no pickle.

        First the pairs still waiting in attached wrappers' batches are credited (as
        :meth:`freeze` does), so the file holds every executed pair. ``flush=False`` saves only
        what is credited: a checkpoint that saves those batches itself passes it, or they would
        count twice on resume.

        ``include_features=False`` leaves out what the categoriser holds of individual
        observations, for a file to publish: the ring of recent features (and their categories)
        and, before the first fit, the held warm-up rows with their actions (which are then not
        counted in ``n_observed``). The beliefs, centroids, counts and featuriser statistics stay.
        Such a file loads; the loaded store categorises and hands out priors exactly as the
        saved one, its :meth:`summary` radii and spreads are 0 until new observations arrive,
        and its next refit waits for ``refit_every`` newly credited observations and steps on
        those alone (a store still in its warm-up starts the warm-up again).

        Example:
            >>> import gymnasium as gym, io
            >>> from cbd_wrappers import CBDBeliefWrapper
            >>> env = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=2, warmup=8)
            >>> _ = env.reset(seed=0)
            >>> _ = env.step(0)
            >>> env.store.save(io.BytesIO())
            >>> env.store.n_observed
            1
        """
        if flush:
            self.flush()
        state = self.state_dict()
        if not include_features:
            state = _without_features(state)
        meta_keys = ("config", "featurizer", "frozen")
        meta = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "config": state["config"],
            "featurizer": state["featurizer"],
            "frozen": state["frozen"],
            # what a store class adds (an ablation's generator); nothing for CBD itself
            **{
                k: v
                for k, v in state.items()
                if k not in meta_keys and not isinstance(v, np.ndarray)
            },
            "observation_space": _space_meta(self.observation_space),
            "action_space": _space_meta(self.action_space),
        }
        arrays = {"__meta__": np.array(json.dumps(meta))}
        arrays.update({k: v for k, v in state.items() if isinstance(v, np.ndarray)})
        for name, space in (("observation", self.observation_space), ("action", self.action_space)):
            arrays.update({f"space.{name}.{k}": v for k, v in _space_arrays(space).items()})
        if hasattr(path, "write"):
            np.savez_compressed(path, **arrays)
        else:
            with open(path, "wb") as fh:
                np.savez_compressed(fh, **arrays)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str] | BinaryIO,
        observation_space: spaces.Space[Any] | None = None,
        action_space: spaces.Space[Any] | None = None,
        featurizer: FeaturizerFn | None = None,
    ) -> BeliefStore:
        """Load a store written by :meth:`save`.

        Pass the spaces to check that the file belongs to this env; a mismatch, a corrupt file or
        a file of another format raises ``ValueError``. A file that is not a belief store (empty,
        not an npz, another program's npz, a ``torch.save`` file, another zip) gets one message
        that names the file and says what it is instead; nothing is ever unpickled. A store saved
        with a custom featuriser needs the same callable again.
        """
        arrays = _read_store_arrays(path)
        name = _name(path)
        try:
            meta = json.loads(str(arrays.pop("__meta__")))
            if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                found = meta.get("format") if isinstance(meta, dict) else None
                raise _NotAStore(
                    f"{name} is not a cbd-rl belief store file: its header names the format "
                    f"{found!r}, not {FORMAT!r}"
                )
            if meta.get("version") not in _READABLE_VERSIONS:
                raise _NotAStore(
                    f"{name} is a cbd-rl belief store file of version {meta.get('version')!r}; "
                    f"this version of cbd-rl reads versions {_READABLE_VERSIONS}"
                )
            obs_space = _space_from(meta["observation_space"], arrays, "observation")
            act_space = _space_from(meta["action_space"], arrays, "action")
            config = dict(meta["config"])
        except _NotAStore:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            # json.JSONDecodeError is a ValueError
            raise ValueError(f"corrupt belief store file {name}: {exc}") from exc
        for given, stored, what in (
            (observation_space, obs_space, "observation"),
            (action_space, act_space, "action"),
        ):
            if stored is None and given is None:
                kind = meta[f"{what}_space"]["type"]
                raise ValueError(f"the file's {what} space ({kind}) must be passed to load()")
            if stored is None and type(given).__name__ != meta[f"{what}_space"]["type"]:
                raise ValueError(f"belief file was saved for a {what} space of another type")
            if stored is not None and given is not None and given != stored:
                raise ValueError(f"belief file was saved for {what} space {stored}, not {given}")
        if meta["featurizer"] == "custom" and featurizer is None:
            raise ValueError("this belief file used a custom featurizer: pass featurizer=...")
        kind = featurizer if meta["featurizer"] == "custom" else meta["featurizer"]
        store = cls(
            observation_space or obs_space,
            action_space or act_space,
            featurizer=kind,
            n_categories=config.pop("n_categories"),
            **{k: config[k] for k in ("warmup", "refit_every", "alpha0", "decay", "seed")},
            prior_var=config["prior_var"],
            var_floor=config["var_floor"],
            prior_count=config.get("prior_count", 1.0),
            ablation=config.get("ablation", "none"),
            belief_credit=config.get("belief_credit", "frequency"),
            **{k: config[k] for k in CREDIT_DEFAULTS if k in config},
        )
        # The store was built from the file's settings (a file older than prior_count lacks it).
        state: dict[str, Any] = {
            "config": store._config,
            "featurizer": store._featurizer_kind,
            "frozen": bool(meta["frozen"]),
            **{k: v for k, v in arrays.items() if not k.startswith("space.")},
            **{k: v for k, v in meta.items() if k not in _FILE_ONLY + ("featurizer", "frozen")},
        }
        try:
            store.load_state_dict(state)
        except ValueError as exc:
            raise ValueError(f"corrupt belief file {name}: {exc}") from exc
        return store


class _NotAStore(ValueError):
    """A file that is not a belief store this version reads (its message says why)."""


_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip with members; an empty zip
_NPY_MAGIC = b"\x93NUMPY"


def _read_store_arrays(path: str | os.PathLike[str] | BinaryIO) -> dict[str, np.ndarray]:
    """The arrays of a belief store file, or one ``ValueError`` that names the file and says
    what it is instead. Object arrays are refused (they would need pickle)."""
    name = _name(path)

    def foreign(why: str) -> _NotAStore:
        return _NotAStore(f"{name} is not a cbd-rl belief store file: {why}")

    is_file = hasattr(path, "read")
    try:
        if is_file:
            start = path.tell()  # type: ignore[union-attr]
            head = path.read(8)  # type: ignore[union-attr]
            path.seek(start)  # type: ignore[union-attr]
        else:
            with open(path, "rb") as fh:  # type: ignore[arg-type]
                head = fh.read(8)
    except OSError as exc:
        raise ValueError(f"cannot read belief store file {name}: {exc}") from exc
    if not head:
        raise foreign("the file is empty")
    if head.startswith(_NPY_MAGIC):
        raise foreign(
            "it holds a single numpy array (.npy), not an npz written by BeliefStore.save"
        )
    if head.startswith(b"\x80"):
        raise foreign("it is a pickle (such as an old torch.save file), which is never loaded")
    if not head.startswith(_ZIP_MAGIC):
        raise foreign("it is not an npz (zip) archive")
    try:
        with zipfile.ZipFile(path) as archive:  # type: ignore[arg-type]
            members = archive.namelist()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ValueError(
            f"{name} is not a cbd-rl belief store file, or it is corrupt or truncated: {exc}"
        ) from exc
    finally:
        if is_file:
            path.seek(start)  # type: ignore[union-attr]
    if "__meta__.npy" not in members:
        shown = ", ".join(members[:6]) + (", ..." if len(members) > 6 else "")
        if any(m == "data.pkl" or m.endswith("/data.pkl") for m in members):
            raise foreign("it is a torch.save file (a zip of pickled tensors)")
        if "policy.pth" in members and "data" in members:
            raise foreign(
                "it is a Stable-Baselines3 model archive (a CBD model's beliefs are its member "
                "cbd_beliefs.npz: load the model with its class's load())"
            )
        if members and all(m.endswith(".npy") for m in members):
            raise foreign(
                f"it is an npz of another program (no __meta__ header; its arrays: {shown})"
            )
        raise foreign(f"it is a zip archive but not an npz (members: {shown or 'none'})")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except ValueError as exc:
        if "pickle" in str(exc):  # numpy's refusal of object arrays
            raise foreign(
                "it holds object arrays, which need pickle and are never loaded"
            ) from None
        raise ValueError(f"corrupt belief store file {name}: {exc}") from exc
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(f"corrupt belief store file {name}: {exc}") from exc
    finally:
        if is_file:
            path.seek(start)  # type: ignore[union-attr]


def _name(path: Any) -> str:
    """A printable name for a path or a file object."""
    try:
        return repr(os.fspath(path))
    except TypeError:
        return repr(getattr(path, "name", type(path).__name__))


def _without_features(state: dict[str, Any]) -> dict[str, Any]:
    """A :meth:`BeliefStore.state_dict` without the observations' features (see ``save``)."""
    out = {
        key: value
        for key, value in state.items()
        if key
        not in ("ccf.ring", "ccf.ring_k", "ccf.pending", "pending_actions", "pending_returns")
    }
    held = len(state["ccf.pending"]) if "ccf.pending" in state else 0
    out["ccf.n_seen"] = np.array(int(state["ccf.n_seen"]) - held)
    out["ccf.ring_pos"], out["ccf.ring_full"] = np.array(0), np.array(False)
    out["ccf.since_refit"] = np.array(0)
    return out


def _prefixed(prefix: str, state: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``state``'s arrays, copied, under ``prefix + name``."""
    return {prefix + key: np.array(value, copy=True) for key, value in state.items()}


def _unprefix(arrays: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    return {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}


def _space_meta(space: spaces.Space[Any]) -> dict[str, Any]:
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype)}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "shape": list(space.shape), "dtype": str(space.dtype)}
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "n": np.asarray(space.n).tolist()}
    # Dict / Tuple: their parts in order (a part's arrays are prefixed by its index).
    if isinstance(space, spaces.Dict) and all(isinstance(key, str) for key in space.spaces):
        parts = [_space_meta(sub) for sub in space.spaces.values()]
        return {"type": "Dict", "keys": list(space.spaces), "spaces": parts}
    if isinstance(space, spaces.Tuple):
        return {"type": "Tuple", "spaces": [_space_meta(sub) for sub in space.spaces]}
    return {"type": type(space).__name__}


def _space_arrays(space: spaces.Space[Any]) -> dict[str, np.ndarray]:
    if isinstance(space, spaces.Box):
        return {"low": space.low, "high": space.high}
    if isinstance(space, spaces.MultiDiscrete):
        return {"nvec": space.nvec, "start": space.start}
    if isinstance(space, spaces.Dict | spaces.Tuple):
        parts = space.spaces.values() if isinstance(space, spaces.Dict) else space.spaces
        return {
            f"{i}.{key}": value
            for i, sub in enumerate(parts)
            for key, value in _space_arrays(sub).items()
        }
    return {}


def _space_from(meta: dict[str, Any], arrays: dict[str, np.ndarray], name: str) -> Any:
    return _space_at(meta, arrays, f"space.{name}.")


def _space_at(meta: dict[str, Any], arrays: dict[str, np.ndarray], prefix: str) -> Any:
    kind = meta["type"]
    if kind in ("Dict", "Tuple") and "spaces" in meta:
        parts = [_space_at(m, arrays, f"{prefix}{i}.") for i, m in enumerate(meta["spaces"])]
        if any(part is None for part in parts):
            return None
        if kind == "Dict":
            return spaces.Dict(dict(zip(meta["keys"], parts, strict=True)))
        return spaces.Tuple(parts)
    if kind == "Box":
        low, high = arrays[prefix + "low"], arrays[prefix + "high"]
        return spaces.Box(low=low, high=high, shape=tuple(meta["shape"]), dtype=meta["dtype"])
    if kind == "Discrete":
        return spaces.Discrete(int(meta["n"]), start=int(meta["start"]))
    if kind == "MultiDiscrete":
        return spaces.MultiDiscrete(
            arrays[prefix + "nvec"], dtype=meta["dtype"], start=arrays[prefix + "start"]
        )
    if kind == "MultiBinary":
        return spaces.MultiBinary(meta["n"])
    return None  # not rebuildable from the file: the caller must pass it


BeliefStore._classes["none"] = BeliefStore


def store_class(ablation: str) -> type[BeliefStore]:
    """The store class of an ablation's name (hyphens may replace the underscores);
    ``ValueError`` for another name.

    Example:
        >>> store_class("shuffled-categories").__name__
        'ShuffledCategoriesStore'
    """
    name = ablation.replace("-", "_") if isinstance(ablation, str) else ablation
    if name not in ABLATIONS or name not in BeliefStore._classes:
        choices = ", ".join(ABLATIONS)
        raise ValueError(f"ablation must be one of {choices} (hyphens allowed), got {ablation!r}")
    return BeliefStore._classes[name]
