"""Gymnasium wrappers that feed a :class:`BeliefStore` and expose its priors in ``info["cbd"]``."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from cbd_wrappers.schedules import ConstantSchedule, Schedule, as_schedule
from cbd_wrappers.store import BeliefStore

_SEED_SALT = 0xCBD


def _make_rng(seed: int | None) -> np.random.Generator:
    # Salted so the wrapper's draws are independent of the env's own generator for the same seed.
    return np.random.default_rng(
        None if seed is None else np.random.SeedSequence([seed, _SEED_SALT])
    )


class _PendingPairs:
    """Executed (observation, action) pairs waiting to be credited in one batched ``observe``.

    Crediting pairs one at a time costs a dozen small numpy calls per step; batching them makes
    the wrapper's cost per step a categorisation and a lookup. The beliefs lag by at most
    ``flush_every`` pairs, which is harmless for learning; :meth:`flush` credits them now.
    """

    def __init__(self, store: BeliefStore, flush_every: int, batched: bool) -> None:
        if int(flush_every) < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.store = store
        self.flush_every = int(flush_every)
        self.batched = batched  # rows of batches (vector envs) or single pairs
        self._obs: list[Any] = []
        self._actions: list[Any] = []
        self._obs_rows: np.ndarray | None = None  # single pairs go into preallocated rows
        self._action_rows: np.ndarray | None = None
        self._n = 0

    def add(self, obs: Any, actions: Any) -> None:
        """Add one pair, or a batch of rows when ``batched`` (already validated)."""
        if self.batched:
            self._obs.append(obs)
            self._actions.append(actions)
            self._n += len(actions)
        else:
            if self._obs_rows is None:
                obs, action = np.asarray(obs), np.asarray(actions)
                self._obs_rows = np.empty((self.flush_every, *obs.shape), obs.dtype)
                self._action_rows = np.empty((self.flush_every, *action.shape), action.dtype)
            assert self._action_rows is not None
            self._obs_rows[self._n] = obs
            self._action_rows[self._n] = actions
            self._n += 1
        if self._n >= self.flush_every:
            self.flush()

    def add_one(self, obs: Any, action: Any) -> None:
        """The single-env fast path of :meth:`add` (``batched=False``)."""
        n = self._n
        rows = self._obs_rows
        if rows is None:
            self.add(obs, action)
            return
        rows[n] = obs
        self._action_rows[n] = action  # type: ignore[index]
        self._n = n + 1
        if n + 1 >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        if not self._n:
            return
        n, self._n = self._n, 0
        if not self.batched:
            assert self._obs_rows is not None and self._action_rows is not None
            self.store.observe(self._obs_rows[:n], self._action_rows[:n])
            return
        obs, actions = self._obs, self._actions
        self._obs, self._actions = [], []
        if len(obs) == 1:
            self.store.observe(obs[0], actions[0])
        else:
            self.store.observe(np.concatenate(obs), np.concatenate(actions))

    def __len__(self) -> int:
        return self._n


class CBDBeliefWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Categorise each observation, learn beliefs from executed actions, report priors.

    * ``reset`` and ``step`` add ``info["cbd"] = {"category", "prior", "beta", "action",
      "blended"}``; ``prior`` is the (A,) probabilities or a ``(mean, var)`` pair in pre-squash
      space.
    * ``step(a)`` credits (previous observation, executed action) to the store, unless the store
      is frozen. Pairs are credited in batches of ``flush_every`` (1 credits each at once); call
      :meth:`flush` before reading counts or saving mid-run (``close`` flushes too). β follows
      ``beta`` (a number or a :class:`Schedule`) over the wrapper's learning steps.
    * ``blend_actions=True`` does policy shaping: with probability β the agent's action is
      replaced by a draw from the current category's prior. For discrete actions this samples
      exactly from ``b = (1-β)π + βP_k``. ``info["cbd"]["action"]`` is what was executed: train
      on that.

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
        beta: float | Schedule = 0.0,
        blend_actions: bool = False,
        seed: int | None = None,
        flush_every: int = 256,
        **store_kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            store=store,
            beta=beta,
            blend_actions=blend_actions,
            seed=seed,
            flush_every=flush_every,
            **store_kwargs,
        )
        gym.Wrapper.__init__(self, env)
        if store is not None and store_kwargs:
            raise TypeError(f"pass either a store or store options, not both: {list(store_kwargs)}")
        self.store = store or BeliefStore(env.observation_space, env.action_space, **store_kwargs)
        self.beta_schedule = as_schedule(beta)
        # A constant β is read once instead of on every step.
        self._constant_beta = (
            float(self.beta_schedule.end)
            if isinstance(self.beta_schedule, ConstantSchedule)
            else None
        )
        self.blend_actions = bool(blend_actions)
        self.num_steps = 0
        self._rng = _make_rng(seed)
        self._obs: Any = None
        self._category = 0
        self._pending = _PendingPairs(self.store, flush_every, batched=False)

    @property
    def beta(self) -> float:
        if self._constant_beta is not None:
            return self._constant_beta
        return self.beta_schedule(self.num_steps)

    def flush(self) -> None:
        """Credit the pairs still waiting in the batch to the store now."""
        self._pending.flush()

    def close(self) -> None:
        self.flush()
        super().close()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = _make_rng(seed)
        self._remember(obs)
        info = dict(info)
        info["cbd"] = {
            "category": self._category,
            "prior": self.store.prior_of(self._category),
            "beta": self.beta,
            "action": None,
            "blended": False,
        }
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        blended, executed = False, action
        if self.blend_actions:
            beta = self.beta
            if beta > 0.0 and self._rng.random() < beta:
                executed = self.store.sample(np.array([self._category]), self._rng)[0]
                blended = True
        store = self.store
        # Validate before the env moves, so a bad action leaves env and store as they were.
        store.check_action(executed)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        if not store.frozen:
            self._pending.add_one(self._obs, executed)
            self.num_steps += 1
        self._obs = obs  # copied into the pending rows, so an env reusing its buffer is fine
        category = self._category = store.categorize_one(obs)
        info["cbd"] = {
            "category": category,
            "prior": store._prior_row(category),
            "beta": self.beta,
            "action": executed,
            "blended": blended,
        }
        return obs, reward, terminated, truncated, info

    def _remember(self, obs: Any) -> None:
        self._obs = obs  # copied into the pending rows, so an env reusing its buffer is fine
        self._category = self.store.categorize_one(obs)


class CBDBeliefVectorWrapper(VectorWrapper):
    """:class:`CBDBeliefWrapper` for a ``gymnasium.vector.VectorEnv``, in one batched call a step.

    * Autoreset: under ``NEXT_STEP`` the action sent on an env's reset step is ignored by the env
      and is not credited; under ``SAME_STEP`` and ``DISABLED`` every action is executed and
      credited.
    * ``info["cbd"]`` follows Gymnasium's vector layout: arrays with one row per env, each with a
      ``_key`` mask, and ``info["_cbd"]``. ``action`` holds the executed actions and
      ``credited`` says which were fed to the store.
    * Pairs are credited in batches of at least ``flush_every`` (see :meth:`flush`).
    * β advances by the number of credited env steps, like CleanRL's ``global_step``.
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
        beta: float | Schedule = 0.0,
        blend_actions: bool = False,
        seed: int | None = None,
        flush_every: int = 256,
        **store_kwargs: Any,
    ) -> None:
        super().__init__(env)
        if store is not None and store_kwargs:
            raise TypeError(f"pass either a store or store options, not both: {list(store_kwargs)}")
        self.store = store or BeliefStore(
            env.single_observation_space, env.single_action_space, **store_kwargs
        )
        self.beta_schedule = as_schedule(beta)
        self.blend_actions = bool(blend_actions)
        self.autoreset_mode = AutoresetMode(
            env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        )
        self.num_steps = 0
        self._rng = _make_rng(seed)
        self._pending = _PendingPairs(self.store, flush_every, batched=True)
        self._obs: np.ndarray | None = None
        self._categories = np.zeros(self.num_envs, dtype=np.int64)
        self._resetting = np.zeros(self.num_envs, dtype=bool)
        self._all = np.ones(self.num_envs, dtype=bool)
        self._none = np.zeros(self.num_envs, dtype=bool)
        self._masks = {
            f"_{key}": self._all
            for key in ("category", "prior", "beta", "action", "blended", "credited")
        }

    @property
    def beta(self) -> float:
        return self.beta_schedule(self.num_steps)

    def flush(self) -> None:
        """Credit the pairs still waiting in the batch to the store now."""
        self._pending.flush()

    def close(self, **kwargs: Any) -> None:
        self.flush()
        super().close(**kwargs)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = _make_rng(seed if isinstance(seed, int) else int(seed[0]))
        mask = None if options is None else options.get("reset_mask")
        if mask is None or self._obs is None:
            self._obs = np.array(obs, copy=True)
            self._resetting[:] = False
        else:
            mask = np.asarray(mask, dtype=bool)
            self._obs[mask] = obs[mask]
            self._resetting[mask] = False
        self._categories = self.store.categorize(self._obs)
        space = self.single_action_space
        no_action = np.zeros((self.num_envs, *space.shape), space.dtype)
        info = dict(info)
        self._add_cbd_info(info, no_action, self._none, self._none)
        return obs, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        executed = np.array(actions, copy=True)
        blended = self._none
        beta = self.beta
        if self.blend_actions and beta > 0.0:
            blended = (self._rng.random(self.num_envs) < beta) & ~self._resetting
            if blended.any():
                executed[blended] = self.store.sample(self._categories[blended], self._rng)
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        credited = ~self._resetting if next_step else self._all
        # Validate before the envs move, so a bad action leaves envs and store as they were.
        self.store.check_actions(executed, self.num_envs)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        n_credited = int(credited.sum())
        if not self.store.frozen and n_credited:
            if n_credited == self.num_envs:
                self._pending.add(self._obs, executed)
            else:
                self._pending.add(self._obs[credited], executed[credited])
            self.num_steps += n_credited
        if next_step:
            self._resetting = np.logical_or(terminated, truncated)
        self._obs = np.array(obs, copy=True)
        self._categories = self.store.categorize(self._obs)
        self._add_cbd_info(info, executed, blended, credited)
        return obs, reward, terminated, truncated, info

    def _add_cbd_info(
        self, info: dict[str, Any], executed: np.ndarray, blended: np.ndarray, credited: np.ndarray
    ) -> None:
        info["cbd"] = {
            "category": self._categories,
            "prior": self.store.prior(self._categories),
            "beta": np.full(self.num_envs, self.beta),
            "action": executed,
            "blended": blended,
            "credited": credited,
            **self._masks,
        }
        info["_cbd"] = self._all
