"""Gymnasium wrappers that feed a :class:`BeliefStore` and expose its priors in ``info["cbd"]``."""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from cbd_wrappers.features import take_rows
from cbd_wrappers.pair_rows import PendingPairs
from cbd_wrappers.preference import EVIDENCE_N0, FUSIONS, evidence_beta
from cbd_wrappers.schedules import ConstantSchedule, Schedule, as_schedule
from cbd_wrappers.store import BeliefStore

_SEED_SALT = 0xCBD

BetaLike = float | Schedule | Callable[[int], float]

BLEND_WARNING = (
    "{name}(blend_actions=True) replaces the agent's action by a draw from the category prior on "
    "a fraction beta of the steps, so a learner that stores the action it chose (SB3's PPO, DQN "
    "and SAC, and most off-the-shelf learners) trains on actions that did not run. The learner "
    'must train on info["cbd"]["action"], the executed action: pass reads_executed_action=True '
    "if it does. SB3 users: use cbd_wrappers.sb3.CBDDQN / CBDSAC / CBDPPO, which blend inside "
    "the algorithm; or turn blending off (blend_actions=False). To evaluate through a blending "
    "wrapper: with cbd_wrappers.evaluation_mode(env): evaluate_policy(model, env)."
)


def _make_rng(seed: int | None) -> np.random.Generator:
    # Salted so the wrapper's draws are independent of the env's own generator for the same seed.
    return np.random.default_rng(
        None if seed is None else np.random.SeedSequence([seed, _SEED_SALT])
    )


def _check_cbd_info(
    cbd_info: bool, report: bool | None, blend_actions: bool, store: BeliefStore
) -> bool:
    """The wrappers' ``cbd_info`` flag (``report``: its deprecated name), refused where
    per-step categories are needed."""
    if report is not None:
        warnings.warn(
            "report= is deprecated and will be removed in the next release: pass cbd_info= "
            "(the same flag: whether reset and step add info['cbd'])",
            DeprecationWarning,
            stacklevel=3,
        )
        cbd_info = report
    if cbd_info:
        return True
    if blend_actions:
        raise ValueError(
            "blend_actions=True draws from each step's category: it needs cbd_info=True"
        )
    if not store.array_observations:
        raise ValueError(
            "cbd_info=False holds observations in an array until they are credited: it needs "
            "an array observation space, not a Dict or Tuple space or a custom featurizer's"
        )
    return False


class _DeprecatedReport:
    """The wrappers' ``report`` attribute: ``cbd_info``'s deprecated name."""

    cbd_info: bool

    @property
    def report(self) -> bool:
        warnings.warn("report is deprecated: read cbd_info", DeprecationWarning, stacklevel=2)
        return self.cbd_info

    @report.setter
    def report(self, value: bool) -> None:
        warnings.warn("report is deprecated: set cbd_info", DeprecationWarning, stacklevel=2)
        self.cbd_info = bool(value)


def _check_beta(beta: Any) -> BetaLike:
    """The wrappers' ``beta``: a number in [0, 1], a :class:`Schedule` that stays in [0, 1], or
    a callable ``step -> β`` (its value at step 0 must be in [0, 1]); ``ValueError`` otherwise."""
    if isinstance(beta, Schedule):
        for end in (beta.start, beta.end):  # monotone: every value lies between the two
            if not 0.0 <= float(end) <= 1.0:
                raise ValueError(
                    f"beta must stay in [0, 1]: the schedule goes from {beta.start} to {beta.end}"
                )
        return beta
    if isinstance(beta, numbers.Real) and not isinstance(beta, bool):
        value = float(beta)
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise ValueError(f"beta must be a number in [0, 1], got {beta!r}")
        return value
    if callable(beta):
        first = beta(0)
        if (
            isinstance(first, bool)
            or not isinstance(first, numbers.Real)
            or not 0.0 <= float(first) <= 1.0
        ):
            raise ValueError(
                f"beta must be a schedule (a callable step -> beta in [0, 1]); beta(0) is {first!r}"
            )
        return beta
    raise ValueError(
        f"beta must be a number in [0, 1] or a schedule (a callable step -> beta), got {beta!r}"
    )


def _generator_from(state: Any) -> np.random.Generator:
    """A generator in the ``bit_generator.state`` ``state``; ``ValueError`` if it is not one."""
    if not isinstance(state, Mapping):
        raise ValueError(f"a generator state must be a mapping, got {type(state).__name__}")
    rng = np.random.default_rng()
    try:
        rng.bit_generator.state = dict(state)
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"not a generator state: {exc}") from exc
    return rng


def _count(state: Mapping[str, Any], key: str) -> int:
    value = state.get(key)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"wrapper state's {key} must be an integer >= 0, got {value!r}")
    return int(value)


def _wrapper_state(state: Any, keys: tuple[str, ...]) -> Mapping[str, Any]:
    if not isinstance(state, Mapping):
        raise ValueError(f"a wrapper state must be a mapping, got {type(state).__name__}")
    missing = sorted(set(keys) - set(state))
    if missing:
        raise ValueError(f"wrapper state lacks {missing}")
    return state


def _check_fusion(fusion: Any, n0: Any) -> tuple[str, float]:
    """The wrappers' ``fusion`` and ``fusion_n0``; ``ValueError`` for others."""
    if fusion not in FUSIONS:
        raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
    if isinstance(n0, bool) or not isinstance(n0, numbers.Real) or not 0 < float(n0) < math.inf:
        raise ValueError(f"fusion_n0 must be a finite number > 0, got {n0!r}")
    if fusion == "fixed" and float(n0) != EVIDENCE_N0:
        raise ValueError('fusion_n0 applies to fusion="evidence" only')
    return str(fusion), float(n0)


def _warn_blending(wrapper: Any, reads_executed_action: bool) -> None:
    """The warning of a blending wrapper whose learner may not read the executed action."""
    if wrapper.blend_actions and not reads_executed_action:
        warnings.warn(BLEND_WARNING.format(name=type(wrapper).__name__), UserWarning, stacklevel=3)


class CBDBeliefWrapper(_DeprecatedReport, gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Categorise each observation, learn beliefs from executed actions, report priors.

    * ``reset`` and ``step`` add ``info["cbd"] = {"category", "prior", "beta", "action",
      "blended"}``; ``prior`` is the (A,) probabilities or a ``(mean, var)`` pair in pre-squash
      space.
    * ``step(a)`` credits (previous observation, executed action) to the store, unless the store
      is frozen, under the category that was reported for that observation. Pairs are credited
      in batches of ``flush_every`` (1 credits each at once); call :meth:`flush` before reading
      counts or saving mid-run (``close`` and ``store.freeze()`` flush too). β
      follows ``beta`` (a number in [0, 1], a :class:`Schedule`, or a callable ``step -> β``)
      over the wrapper's learning steps.
    * ``blend_actions=True`` does policy shaping: with probability β the agent's action is
      replaced by a draw from the current category's prior. For discrete actions this samples
      exactly from ``b = (1-β)π + βP_k``. ``info["cbd"]["action"]`` is what was executed: the
      learner must train on that. An off-the-shelf learner (SB3's PPO, DQN, SAC...) stores the
      action it chose instead, so the wrapper warns (``UserWarning``) unless
      ``reads_executed_action=True`` says the learner reads ``info["cbd"]["action"]``. SB3 users
      want :mod:`cbd_wrappers.sb3` (``CBDDQN``, ``CBDSAC``, ``CBDPPO``) instead.
    * Evaluate through a blending wrapper with
      ``with evaluation_mode(env): evaluate_policy(model, env)``
      (:func:`cbd_wrappers.evaluation_mode`): the store is frozen and blending is off for the
      block, then both are restored, so the score is the policy's own and the evaluation
      episodes teach the store nothing.
    * Observations may come from any space the store featurises: ``Box``, ``Discrete``,
      ``MultiDiscrete``, ``MultiBinary``, and ``Dict`` / ``Tuple`` of those out of the box, or
      any space with a custom ``featurizer``, which receives a batch of one in the space's
      batched layout (see :mod:`cbd_wrappers.features`).
    * ``cbd_info=False``, for a learner that needs the beliefs only (it looks up priors itself):
      no ``info["cbd"]``, and the observations wait uncategorised in the batch, to be validated
      and categorised in one call when their pairs are credited. The store learns the same
      categories and beliefs; a bad observation raises at that credit instead of at its step.
      Array observations only, and no ``blend_actions`` (it needs each step's category).
    * ``fusion="evidence"`` (default ``"fixed"``, eq. 7's β_t): the β of each step is its
      category's β_k = β_t·n_k/(n_k + ``fusion_n0``)
      (:func:`~cbd_wrappers.preference.evidence_beta`, n_k = ``store.evidence``), both in the
      ``blend_actions`` draw and in ``info["cbd"]["beta"]``. Gaussian beliefs' precision-weighted
      product (``gaussian_preference(..., blend="precision")``) is a learner's blend of two
      densities, π's and P_k's: a wrapper only ever draws from the mixture, so it has none.
    * Outcome crediting (a store with ``belief_credit="outcome"``): the step's reward,
      ``terminated`` and ``truncated`` go with each pair, which is credited once its
      ``credit_horizon``-step return is known or its episode ends (see :class:`PendingPairs`);
      a ``reset`` in the middle of an episode ends it there.

    The store is the public attribute ``store``. It is built from the env's spaces (with
    ``store_kwargs``) when none is passed, and may be shared by several wrappers and a learner.

    Example:
        >>> import gymnasium as gym
        >>> env = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=4, warmup=32)
        >>> obs, info = env.reset(seed=0)
        >>> sorted(info["cbd"])
        ['action', 'beta', 'blended', 'category', 'prior']
        >>> for _ in range(40):
        ...     obs, r, term, trunc, info = env.step(env.action_space.sample())
        ...     if term or trunc:
        ...         obs, info = env.reset()
        >>> env.flush()
        >>> env.store.n_observed
        40
    """

    def __init__(
        self,
        env: gym.Env,
        store: BeliefStore | None = None,
        beta: BetaLike = 0.0,
        blend_actions: bool = False,
        seed: int | None = None,
        flush_every: int = 256,
        cbd_info: bool = True,
        *,
        reads_executed_action: bool = False,
        fusion: str = "fixed",
        fusion_n0: float = EVIDENCE_N0,
        report: bool | None = None,
        **store_kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            store=store,
            beta=beta,
            blend_actions=blend_actions,
            seed=seed,
            flush_every=flush_every,
            cbd_info=cbd_info if report is None else report,
            reads_executed_action=reads_executed_action,
            fusion=fusion,
            fusion_n0=fusion_n0,
            **store_kwargs,
        )
        gym.Wrapper.__init__(self, env)
        if store is not None and store_kwargs:
            raise TypeError(f"pass either a store or store options, not both: {list(store_kwargs)}")
        beta = _check_beta(beta)
        self.fusion, self.fusion_n0 = _check_fusion(fusion, fusion_n0)
        self.store = store or BeliefStore(env.observation_space, env.action_space, **store_kwargs)
        self.beta_schedule = beta if callable(beta) else as_schedule(beta)
        # A constant β is read once instead of on every step.
        self._constant_beta = (
            float(self.beta_schedule.end)
            if isinstance(self.beta_schedule, ConstantSchedule)
            else None
        )
        self.blend_actions = bool(blend_actions)
        self.num_steps = 0
        self._rng = _make_rng(seed)
        self._has_obs = False
        self._category = 0
        self.cbd_info = _check_cbd_info(cbd_info, report, self.blend_actions, self.store)
        self._rows = PendingPairs(self.store, flush_every, raw=not self.cbd_info)
        self.reads_executed_action = bool(reads_executed_action)
        _warn_blending(self, self.reads_executed_action)

    @property
    def beta(self) -> float:
        if self._constant_beta is not None:
            return self._constant_beta
        return self.beta_schedule(self.num_steps)

    def flush(self) -> None:
        """Credit the pairs still waiting in the batch to the store now."""
        self._rows.flush()

    def close(self) -> None:
        self.flush()
        super().close()

    def _beta_at(self, beta: float, category: int) -> float:
        """The β of a step in ``category``: β_t itself, or its evidence-fused β_k."""
        if self.fusion == "fixed":
            return beta
        evidence = self.store.evidence(np.array([category]))
        return float(evidence_beta(beta, evidence, self.fusion_n0)[0])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = _make_rng(seed)
        if self._has_obs:  # an episode in progress ends here (outcome crediting)
            self._rows.end_episode()
        if not self.cbd_info:
            self._rows.put_raw(obs, batched=False)
            self._has_obs = True
            return obs, info
        self._category = self._categorize(obs)
        self._has_obs = True
        info = dict(info)
        info["cbd"] = {
            "category": self._category,
            "prior": self.store.prior_of(self._category),
            "beta": self._beta_at(self.beta, self._category),
            "action": None,
            "blended": False,
        }
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if not self._has_obs:
            raise gym.error.ResetNeeded("call reset() before step()")
        blended, executed = False, action
        if self.blend_actions:
            beta = self._beta_at(self.beta, self._category)
            if beta > 0.0 and self._rng.random() < beta:
                executed = self.store.sample(np.array([self._category]), self._rng)[0]
                blended = True
        store = self.store
        # Validated once, here, before the env moves: a bad action leaves env and store as they
        # were, and the credit later trusts it.
        store.check_action(executed)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        rows = self._rows
        if not store.frozen:
            # completes the pair of the previous observation (the reward etc.: outcome crediting)
            rows.act_one(executed, reward, terminated, truncated)
            self.num_steps += 1
        if not self.cbd_info:
            self._rows.put_raw(obs, batched=False)
            return obs, reward, terminated, truncated, info
        z, category = store.encode_one(obs)
        rows.observe_one(z, category)
        if category < 0:  # not categorised yet: reported as 0
            category = 0
        self._category = category
        beta = self._constant_beta
        if beta is None:
            beta = self.beta_schedule(self.num_steps)
        info["cbd"] = {
            "category": category,
            "prior": store._prior_row(category),
            "beta": beta if self.fusion == "fixed" else self._beta_at(beta, category),
            "action": executed,
            "blended": blended,
        }
        return obs, reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint needs to resume this wrapper bit for bit, as numpy arrays and JSON
        values: the step counter, the generator's ``bit_generator.state``, the current
        observation's category and the pairs waiting to be credited (``"pending"``, see
        :meth:`PendingPairs.state_dict`). Not the store, which may be shared: save it with
        :meth:`BeliefStore.state_dict`, and the env's own state with the env.

        Example:
            >>> import gymnasium as gym
            >>> env = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=2, warmup=8, seed=0)
            >>> _ = env.reset(seed=0)
            >>> _ = env.step(0)
            >>> twin = CBDBeliefWrapper(gym.make("CartPole-v1"), store=env.store, seed=1)
            >>> twin.load_state_dict(env.state_dict())
            >>> twin.num_steps, len(twin._rows)
            (1, 1)
        """
        return {
            "num_steps": self.num_steps,
            "rng": self._rng.bit_generator.state,
            "has_obs": self._has_obs,
            "category": self._category,
            "pending": self._rows.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; ``ValueError`` (and nothing changed) if it does not fit."""
        state = _wrapper_state(state, ("num_steps", "rng", "has_obs", "category", "pending"))
        num_steps = _count(state, "num_steps")
        category = _count(state, "category")
        if category >= self.store.n_categories:
            raise ValueError(f"wrapper state's category {category} is out of range")
        rng = _generator_from(state["rng"])
        self._rows.load_state_dict(state["pending"])  # validates before it changes anything
        self.num_steps, self._rng, self._category = num_steps, rng, category
        self._has_obs = bool(state["has_obs"])

    def _categorize(self, obs: Any) -> int:
        """Validate and categorise ``obs`` once; its row waits in the batch for its action."""
        z, category = self.store.encode_one(obs)
        self._rows.observe_one(z, category)
        return category if category > 0 else 0


class CBDBeliefVectorWrapper(_DeprecatedReport, VectorWrapper):
    """:class:`CBDBeliefWrapper` for a ``gymnasium.vector.VectorEnv``, in one batched call a step.

    * Autoreset: under ``NEXT_STEP`` the action sent on an env's reset step is ignored by the env
      and is not credited; under ``SAME_STEP`` and ``DISABLED`` every action is executed and
      credited.
    * ``info["cbd"]`` follows Gymnasium's vector layout: arrays with one row per env, each with
      its own ``_key`` mask array, and ``info["_cbd"]``. ``category`` (N,); ``prior`` (N, A) for
      discrete actions, or ``prior_mean`` and ``prior_var``, each (N, D) in pre-squash space, for
      Box actions; ``beta`` (N,); ``action`` holds the executed actions; ``blended`` and
      ``credited`` (N,) say which were drawn from the prior and which were fed to the store.
    * ``cbd_info=False``: no ``info["cbd"]``; the observations are validated and categorised in
      one batch when their pairs are credited (see :class:`CBDBeliefWrapper`).
    * ``blend_actions=True`` warns unless ``reads_executed_action=True``, and
      ``with evaluation_mode(env): evaluate_policy(model, env)`` evaluates the policy's own
      actions with a frozen store, as for :class:`CBDBeliefWrapper`.
    * ``Dict`` / ``Tuple`` observations arrive as the vector env batches them (a dict / tuple of
      (N, ...) arrays), and a custom ``featurizer`` receives exactly that batch.
    * Pairs are credited in batches of at least ``flush_every`` (see :meth:`flush`).
    * β advances by the number of credited env steps, like CleanRL's ``global_step``.
    * ``fusion="evidence"``: each env's β is its category's β_k (in the ``blend_actions`` draw
      and in ``info["cbd"]["beta"]``), as for :class:`CBDBeliefWrapper`; so is outcome
      crediting, where a reset step of ``NEXT_STEP`` is no pair and its reward is no one's.
    * The store lives in this (main) process, so ``AsyncVectorEnv`` works as well as
      ``SyncVectorEnv``.

    Example:
        >>> import gymnasium as gym
        >>> envs = CBDBeliefVectorWrapper(gym.make_vec("CartPole-v1", num_envs=4),
        ...                               n_categories=4, warmup=16, flush_every=1)
        >>> obs, info = envs.reset(seed=0)
        >>> obs, r, term, trunc, info = envs.step(envs.action_space.sample())
        >>> info["cbd"]["category"].shape, envs.store.n_observed
        ((4,), 4)
    """

    def __init__(
        self,
        env: VectorEnv,
        store: BeliefStore | None = None,
        beta: BetaLike = 0.0,
        blend_actions: bool = False,
        seed: int | None = None,
        flush_every: int = 256,
        cbd_info: bool = True,
        *,
        reads_executed_action: bool = False,
        fusion: str = "fixed",
        fusion_n0: float = EVIDENCE_N0,
        report: bool | None = None,
        **store_kwargs: Any,
    ) -> None:
        super().__init__(env)
        if store is not None and store_kwargs:
            raise TypeError(f"pass either a store or store options, not both: {list(store_kwargs)}")
        beta = _check_beta(beta)
        self.fusion, self.fusion_n0 = _check_fusion(fusion, fusion_n0)
        self.store = store or BeliefStore(
            env.single_observation_space, env.single_action_space, **store_kwargs
        )
        self.beta_schedule = beta if callable(beta) else as_schedule(beta)
        self.blend_actions = bool(blend_actions)
        self.autoreset_mode = AutoresetMode(
            env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        )
        self.num_steps = 0
        self._rng = _make_rng(seed)
        self.cbd_info = _check_cbd_info(cbd_info, report, self.blend_actions, self.store)
        self._rows = PendingPairs(
            self.store, flush_every, width=self.num_envs, raw=not self.cbd_info
        )
        self._has_obs = False
        self._categories = np.zeros(self.num_envs, dtype=np.int64)
        self._resetting = np.zeros(self.num_envs, dtype=bool)
        # A constant β is read once instead of on every step.
        self._constant_beta = (
            float(self.beta_schedule.end)
            if isinstance(self.beta_schedule, ConstantSchedule)
            else None
        )
        self._next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        # Templates whose .copy() makes the fresh per-step arrays: a copy costs a fraction of
        # np.ones / np.zeros, which are Python functions around an empty and a fill.
        self._all_true = np.ones(self.num_envs, dtype=bool)
        self._all_false = np.zeros(self.num_envs, dtype=bool)
        # One env (the scripts' SyncVectorEnv of one) takes the single-env wrapper's one-row
        # path: the same checks and numbers as the batch of one, without the batch bookkeeping.
        self._one = self.num_envs == 1
        self._one_obs_shape = (1, *self.store._obs_shape)
        self.reads_executed_action = bool(reads_executed_action)
        _warn_blending(self, self.reads_executed_action)

    @property
    def beta(self) -> float:
        if self._constant_beta is not None:
            return self._constant_beta
        return self.beta_schedule(self.num_steps)

    def flush(self) -> None:
        """Credit the pairs still waiting in the batch to the store now."""
        self._rows.flush()

    def close(self, **kwargs: Any) -> None:
        self.flush()
        super().close(**kwargs)

    def _betas(self, beta: float, categories: np.ndarray) -> np.ndarray:
        """(N,) β of each env's step: β_t, or each category's evidence-fused β_k."""
        if self.fusion == "fixed":
            # np.full(N, beta) without np.full's Python layer (the same dtype: that of beta).
            return np.array([beta]) if self._one else np.full(self.num_envs, beta)
        evidence = self.store.evidence(categories)
        return np.asarray(evidence_beta(beta, evidence, self.fusion_n0))

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = _make_rng(seed if isinstance(seed, int) else int(seed[0]))
        mask = None if options is None else options.get("reset_mask")
        if self._has_obs:  # episodes in progress end here (outcome crediting)
            self._rows.end_episode(None if mask is None else np.flatnonzero(mask))
        if not self.cbd_info:
            if mask is None or not self._has_obs:
                self._rows.put_raw(obs, batched=True)
                self._resetting[:] = False
            else:
                mask = np.asarray(mask, dtype=bool)
                self.store._check_layout(obs)
                self._rows.observe_raw(np.asarray(obs)[mask], rows=np.flatnonzero(mask))
                self._resetting[mask] = False
            self._has_obs = True
            return obs, info
        if mask is None or not self._has_obs:
            self._rows.observe(*self.store.encode(obs))
            self._resetting[:] = False
        else:
            mask = np.asarray(mask, dtype=bool)
            part = (
                obs[mask]
                if type(obs) is np.ndarray
                else take_rows(self.single_observation_space, obs, mask)
            )
            self._rows.observe(*self.store.encode(part), rows=np.flatnonzero(mask))
            self._resetting[mask] = False
        self._has_obs = True
        self._categories = self._rows.current_categories()
        space = self.single_action_space
        no_action = np.zeros((self.num_envs, *space.shape), space.dtype)
        info = dict(info)
        none = np.zeros(self.num_envs, dtype=bool)
        self._add_cbd_info(info, no_action, none, none.copy())
        return obs, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        if not self._has_obs:
            raise gym.error.ResetNeeded("call reset() before step()")
        if not self.cbd_info:
            return self._step_unreported(actions)
        n_envs = self.num_envs
        executed = np.array(actions, copy=True)
        blended = self._all_false.copy()
        beta = self.beta
        if self.blend_actions and beta > 0.0:
            betas = beta if self.fusion == "fixed" else self._betas(beta, self._categories)
            blended = (self._rng.random(n_envs) < betas) & ~self._resetting
            if blended.any():
                executed[blended] = self.store.sample(self._categories[blended], self._rng)
        credited = ~self._resetting if self._next_step else self._all_true.copy()
        obs, reward, terminated, truncated, info = self._check_step_credit(
            executed, credited if self._next_step else None
        )
        store, rows = self.store, self._rows
        if (
            self._one
            and type(obs) is np.ndarray
            and obs.shape == self._one_obs_shape
            and obs.dtype.kind == "f"
        ):  # encode_one of the row is encode of the batch of one, bit for bit (test_one_row)
            z, category = store.encode_one(obs[0])
            rows.observe_one(z, category)
            self._categories = np.array([category if category > 0 else 0], dtype=np.int64)
        else:
            rows.observe(*store.encode(obs))
            self._categories = rows.current_categories()
        self._add_cbd_info(info, executed, blended, credited)
        return obs, reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint needs to resume this wrapper bit for bit (see
        :meth:`CBDBeliefWrapper.state_dict`): the step counter, the generator's state, each
        env's current category and whether it is resetting (``NEXT_STEP``), and the pending
        pairs. Not the store, nor the envs.

        Example:
            >>> import gymnasium as gym
            >>> envs = CBDBeliefVectorWrapper(gym.make_vec("CartPole-v1", num_envs=2),
            ...                               n_categories=2, warmup=8)
            >>> _ = envs.reset(seed=0)
            >>> _ = envs.step(np.array([0, 1]))
            >>> sorted(envs.state_dict())
            ['categories', 'has_obs', 'num_steps', 'pending', 'resetting', 'rng']
        """
        return {
            "num_steps": self.num_steps,
            "rng": self._rng.bit_generator.state,
            "has_obs": self._has_obs,
            "categories": self._categories.copy(),
            "resetting": self._resetting.copy(),
            "pending": self._rows.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; ``ValueError`` (and nothing changed) if it does not fit."""
        keys = ("num_steps", "rng", "has_obs", "categories", "resetting", "pending")
        state = _wrapper_state(state, keys)
        num_steps = _count(state, "num_steps")
        categories = np.asarray(state["categories"])
        resetting = np.asarray(state["resetting"])
        n = self.num_envs
        if categories.shape != (n,) or categories.dtype.kind not in "iu":
            raise ValueError(f"wrapper state's categories must be ({n},) integers")
        if ((categories < 0) | (categories >= self.store.n_categories)).any():
            raise ValueError("wrapper state's categories are out of range")
        if resetting.shape != (n,) or resetting.dtype != bool:
            raise ValueError(f"wrapper state's resetting must be ({n},) booleans")
        rng = _generator_from(state["rng"])
        self._rows.load_state_dict(state["pending"])  # validates before it changes anything
        self.num_steps, self._rng = num_steps, rng
        self._categories = categories.astype(np.int64)
        self._resetting = resetting.copy()
        self._has_obs = bool(state["has_obs"])

    def _step_unreported(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """``step`` with ``cbd_info=False``: the same checks and credit, then the observations wait
        in the rows, with no categorisation or info until the credit."""
        executed = actions if type(actions) is np.ndarray else np.asarray(actions)
        credited = ~self._resetting if self._next_step else None
        obs, reward, terminated, truncated, info = self._check_step_credit(executed, credited)
        self._rows.put_raw(obs, batched=True)
        return obs, reward, terminated, truncated, info

    def _check_step_credit(self, executed: np.ndarray, credited: np.ndarray | None) -> Any:
        """Validate the actions, step the envs, and complete the rows of the envs whose actions
        were executed (``credited``; ``None``: all of them). Returns the envs' step."""
        store, rows, n_envs = self.store, self._rows, self.num_envs
        # Validated once, here, before the envs move: a bad action leaves envs and store as they
        # were, and the credit later trusts it. One env: check_action accepts exactly what the
        # batch check accepts, and hands anything it cannot vouch for to it.
        if self._one:
            store.check_action(executed, batch_of_one=True)
        else:
            store.check_actions(executed, n_envs)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        if not store.frozen:
            if self._one:
                if credited is None or credited[0]:
                    # act() of the batch of one, without its bookkeeping
                    rows.act_one(executed[0], reward[0], terminated[0], truncated[0])
                    self.num_steps += 1
            else:
                n_credited = n_envs if credited is None else int(credited.sum())
                if n_credited:
                    mask = None if n_credited == n_envs else credited
                    rows.act(executed, mask, reward, terminated, truncated)
                    self.num_steps += n_credited
        if self._next_step:
            self._resetting = np.logical_or(terminated, truncated)
        return obs, reward, terminated, truncated, info

    def _add_cbd_info(
        self, info: dict[str, Any], executed: np.ndarray, blended: np.ndarray, credited: np.ndarray
    ) -> None:
        """Gymnasium's vector layout: one row per env in every array, each key with its own
        ``_key`` mask array (no two keys share an array, so a consumer may edit one in place)."""
        categories = self._categories
        store = self.store
        # A gather (fresh arrays); the categories are the store's own, in range: not checked.
        prior = store._prior_unchecked(categories)
        betas = self._betas(self.beta, categories)
        ones = self._all_true
        # Written out as literals (the keys in their documented order, then their masks): the
        # dict is built every step, and a loop over its keys costs more than the arrays.
        if store.discrete:
            info["cbd"] = {
                "category": categories.copy(),
                "prior": prior,
                "beta": betas,
                "action": executed,
                "blended": blended,
                "credited": credited,
                "_category": ones.copy(),
                "_prior": ones.copy(),
                "_beta": ones.copy(),
                "_action": ones.copy(),
                "_blended": ones.copy(),
                "_credited": ones.copy(),
            }
        else:
            info["cbd"] = {
                "category": categories.copy(),
                "prior_mean": prior[0],
                "prior_var": prior[1],
                "beta": betas,
                "action": executed,
                "blended": blended,
                "credited": credited,
                "_category": ones.copy(),
                "_prior_mean": ones.copy(),
                "_prior_var": ones.copy(),
                "_beta": ones.copy(),
                "_action": ones.copy(),
                "_blended": ones.copy(),
                "_credited": ones.copy(),
            }
        info["_cbd"] = ones.copy()
