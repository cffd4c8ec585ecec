"""What CBDDQN, CBDSAC and CBDPPO share: the CBD knobs, the belief store, β, logging, save/load.

The store is built from the algorithm's (single-env) spaces and fed with the (observation,
executed action) pairs that the algorithm collects. Observations reach the store un-normalised
(``VecNormalize`` is undone), so categories do not drift with the normaliser's statistics.
``Dict`` observations (``"MultiInputPolicy"``) reach it as SB3 keeps them, a dict of (B, ...)
arrays, which is the store's batched layout for a ``Dict`` space (see
:mod:`cbd_wrappers.features`): each key is reshaped to its subspace's shape (SB3 keeps a
``Discrete`` key as (B, 1)) and the store flattens the batch, or hands it to a custom featuriser.

Threads: ``threads`` (default 1) is torch's intra-op thread count while :meth:`CBDMixin.learn`
runs (set at its start, restored when it returns or raises; ``None`` leaves torch alone). torch's
OpenMP workers spin while they wait, so two learners with two threads each on two cores slowed
each other about 49x; one thread keeps an MLP-sized learner at speed beside another process.

Outcome crediting (``belief_credit="outcome"``) and evidence fusion (``fusion="evidence"``), the
same options as the wrappers' and the scripts': the queued pairs travel with each step's
original (un-normalised) reward, ``terminated`` and ``truncated`` (SB3's ``dones`` split by
``TimeLimit.truncated``), read by a thin tap on the env that ``collect_rollouts`` steps, and
wait in a :class:`~cbd_wrappers.outcome.PendingReturns` until their ``credit_horizon``-step
return, discounted by the algorithm's ``gamma``, is known. The pairs still waiting are not in a
saved archive (a loaded model starts with none waiting: at most ``credit_horizon`` − 1 pairs
per env are not credited). ``fusion="evidence"`` blends each row with its category's
β_k = β_t·n_k/(n_k + ``fusion_n0``) (:func:`~cbd_wrappers.preference.fuse_beta`).

Persistence: SB3's archive is written as usual (the store is excluded from SB3's pickled data),
then the store is added to the same zip as one more member, ``cbd_beliefs.npz``, written by
:meth:`cbd_wrappers.BeliefStore.save` (arrays + a JSON header, no pickle). SB3's loader ignores
members it does not know, so the archive stays a valid SB3 file.
"""

from __future__ import annotations

import io
import numbers
import os
import pathlib
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnvWrapper

from cbd_wrappers.outcome import PendingReturns
from cbd_wrappers.preference import EVIDENCE_N0, FUSIONS, fuse_beta
from cbd_wrappers.schedules import SCHEDULES, Schedule, make_schedule
from cbd_wrappers.store import CREDIT_DEFAULTS, BeliefStore

BELIEFS_MEMBER = "cbd_beliefs.npz"
# Collected pairs are handed to the store in batches: one batched ``observe`` costs about as much
# as a single-pair one, and a prior that lags by a few hundred transitions changes nothing.
FLUSH_EVERY = 256
# BeliefStore arguments that the CBD knobs already set.
_RESERVED_STORE_KWARGS = ("observation_space", "action_space", "n_categories", "decay", "seed")

PathLike = str | pathlib.Path | io.BufferedIOBase


def _check_threads(threads: Any) -> int | None:
    """``threads``: ``None`` or an integer >= 1 (torch's intra-op threads during ``learn``)."""
    if threads is None:
        return None
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 1:
        raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
    return int(threads)


def _check_unit(name: str, value: float, *, open_low: bool = False) -> float:
    value = float(value)
    ok = (0.0 < value <= 1.0) if open_low else (0.0 <= value <= 1.0)
    if not ok:
        bounds = "(0, 1]" if open_low else "[0, 1]"
        raise ValueError(f"{name} must be in {bounds}, got {value}")
    return value


class _StepTap(VecEnvWrapper):
    """The env a ``collect_rollouts`` steps, passing each step's rewards, dones and infos to
    ``hook`` (outcome crediting); everything else is the env's own."""

    def __init__(self, venv: Any, hook: Callable[[Any, Any, Any], None]) -> None:
        super().__init__(venv)
        self._hook = hook

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self._hook(rewards, dones, infos)
        return obs, rewards, dones, infos


class CategoryPriors:
    """Observations as the network sees them -> the store's prior of their category, as tensors.

    ``raw_obs`` turns a batch (tensor or array, possibly ``VecNormalize``-d) into the
    un-normalised numpy batch that :meth:`BeliefStore.categorize` expects. The categories of the
    latest lookup are kept for logging.

    Example:
        >>> import numpy as np
        >>> from gymnasium import spaces
        >>> from cbd_wrappers import BeliefStore
        >>> store = BeliefStore(spaces.Box(-1, 1, (2,)), spaces.Discrete(3), n_categories=2)
        >>> priors = CategoryPriors(store, np.asarray)
        >>> priors(np.zeros((4, 2), np.float32)).shape  # uniform before the first fit
        torch.Size([4, 3])
    """

    def __init__(self, store: BeliefStore, raw_obs: Callable[[Any], np.ndarray]) -> None:
        self.store = store
        self.raw_obs = raw_obs
        self.last_categories: np.ndarray | None = None

    def categories(self, obs: Any) -> np.ndarray:
        k = self.store.categorize(self.raw_obs(obs))
        self.last_categories = k
        return k

    def __call__(self, obs: Any, device: th.device | str = "cpu") -> Any:
        """Discrete: (B, A) probabilities; Box: ``(mean, var)`` (B, D) each, pre-tanh space."""
        return self.store.prior_torch(self.categories(obs), device)

    def fused_beta(
        self, beta: float, fusion: str, n0: float, device: th.device | str = "cpu"
    ) -> float | th.Tensor:
        """eq. 7's β for the rows of the latest lookup: β itself (``fusion="fixed"``), or each
        row's β_k = β·n_k/(n_k + n₀) (``"evidence"``, a (B,) tensor)."""
        if fusion == "fixed" or self.last_categories is None:
            return beta
        evidence = self.store.evidence_torch(self.last_categories, device)
        return fuse_beta(beta, evidence, fusion, n0)


class CBDMixin:
    """CBD state and plumbing, mixed in before the SB3 algorithm class (``CBDDQN(CBDMixin, DQN)``).

    Subclasses call :meth:`_cbd_configure` before ``super().__init__`` (SB3 builds the model inside
    its constructor) and :meth:`_cbd_setup` at the end of ``_setup_model``.
    """

    belief_store: BeliefStore
    n_categories: int
    beta_start: float
    beta_final: float
    beta_fraction: float
    beta_schedule: str
    belief_forgetting: float
    store_kwargs: dict[str, Any]
    # Archives saved before the argument existed load with the default.
    threads: int | None = 1
    belief_credit: str = "frequency"
    credit_settings: dict[str, Any] = {}  # noqa: RUF012 (replaced per instance, never mutated)
    fusion: str = "fixed"
    fusion_n0: float = EVIDENCE_N0
    gamma: float
    n_envs: int

    # These come from the SB3 algorithm the mixin is combined with.
    observation_space: spaces.Space[Any]
    action_space: spaces.Space[Any]
    seed: int | None
    _current_progress_remaining: float
    _vec_normalize_env: Any
    logger: Any

    # ------------------------------------------------------------------ set-up
    def _cbd_configure(
        self,
        n_categories: int,
        beta_start: float,
        beta_final: float,
        beta_fraction: float,
        beta_schedule: str,
        belief_forgetting: float,
        store_kwargs: dict[str, Any] | None,
        threads: int | None = 1,
        belief_credit: str = "frequency",
        credit_horizon: int = 100,
        credit_temperature: float = 1.0,
        credit_rate: float = 0.01,
        credit_max_weight: float = 20.0,
        fusion: str = "fixed",
        fusion_n0: float = EVIDENCE_N0,
    ) -> None:
        self.threads = _check_threads(threads)
        credit = {
            "credit_horizon": credit_horizon,
            "credit_temperature": credit_temperature,
            "credit_rate": credit_rate,
            "credit_max_weight": credit_max_weight,
        }
        BeliefStore.check_settings(  # the store's own rules for its crediting settings
            n_categories=1,
            warmup=1,
            refit_every=1,
            alpha0=1.0,
            decay=1.0,
            belief_credit=belief_credit,
            **credit,
        )
        self.belief_credit = belief_credit
        self.credit_settings = credit if belief_credit == "outcome" else {}
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
        if not 0.0 < float(fusion_n0) < float("inf"):
            raise ValueError(f"fusion_n0 must be a finite number > 0, got {fusion_n0!r}")
        if fusion == "fixed" and float(fusion_n0) != EVIDENCE_N0:
            raise ValueError('fusion_n0 applies to fusion="evidence" only')
        self.fusion = fusion
        self.fusion_n0 = float(fusion_n0)
        if int(n_categories) != n_categories or int(n_categories) < 1:
            raise ValueError(f"n_categories must be a positive integer, got {n_categories}")
        self.n_categories = int(n_categories)
        self.beta_start = _check_unit("beta_start", beta_start)
        self.beta_final = _check_unit("beta_final", beta_final)
        self.beta_fraction = _check_unit("beta_fraction", beta_fraction, open_low=True)
        if beta_schedule not in SCHEDULES:
            raise ValueError(f"unknown beta_schedule {beta_schedule!r}; choose one of {SCHEDULES}")
        self.beta_schedule = beta_schedule
        self.belief_forgetting = _check_unit("belief_forgetting", belief_forgetting, open_low=True)
        store_kwargs = dict(store_kwargs or {})
        clash = sorted(set(store_kwargs) & set(_RESERVED_STORE_KWARGS))
        if clash:
            raise ValueError(
                f"store_kwargs may not set {clash}: use the n_categories / belief_forgetting "
                "arguments (the store's seed is the algorithm's seed)"
            )
        self.store_kwargs = store_kwargs
        self._cbd_pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._cbd_pending_count = 0
        self._cbd_steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._cbd_returns: PendingReturns | None = None

    def _cbd_setup(self) -> None:
        """Build a fresh store from the env's spaces (called from ``_setup_model``)."""
        self.belief_store = BeliefStore(
            self.observation_space,
            self.action_space,
            n_categories=self.n_categories,
            decay=self.belief_forgetting,
            seed=0 if self.seed is None else int(self.seed),
            **self.store_kwargs,
            **self._cbd_credit_kwargs(),
        )
        self._cbd_pending, self._cbd_pending_count = [], 0
        self._cbd_steps = []
        self._cbd_returns = None
        if self.belief_store.outcome is not None:
            store = self.belief_store
            self._cbd_returns = PendingReturns(
                self.n_envs, store.credit_horizon, store.credit_gamma
            )
        self._cbd_attach()

    def _cbd_credit_kwargs(self) -> dict[str, Any]:
        """The store's crediting settings (outcome crediting discounts with ``gamma``)."""
        if self.belief_credit != "outcome":
            return {}
        defaults = {k: v for k, v in CREDIT_DEFAULTS.items() if k != "credit_gamma"}
        settings = {**defaults, **self.credit_settings}
        return {"belief_credit": "outcome", "credit_gamma": float(self.gamma), **settings}

    def _cbd_fused_beta(self, beta: float, device: th.device | str = "cpu") -> float | th.Tensor:
        """β (or the rows' β_k) for the prior the latest lookup handed out."""
        return self._cbd_priors.fused_beta(beta, self.fusion, self.fusion_n0, device)

    def _cbd_tapped(self, env: Any) -> Any:
        """``env`` as ``collect_rollouts`` should step it: tapped for its rewards with outcome
        crediting, itself otherwise."""
        return env if self._cbd_returns is None else _StepTap(env, self._cbd_stepped)

    def _cbd_stepped(self, rewards: Any, dones: Any, infos: list[dict[str, Any]]) -> None:
        """One env step's original rewards and episode ends, for outcome crediting."""
        if self._vec_normalize_env is not None:
            rewards = self._vec_normalize_env.get_original_reward()
        done = np.asarray(dones, dtype=bool).reshape(-1)
        timeout = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos])
        truncated = done & timeout
        reward = np.array(rewards, dtype=np.float64).reshape(-1)
        self._cbd_steps.append((reward, done & ~truncated, truncated))

    def _cbd_attach(self) -> None:
        """(Re)connect the store to whatever uses it; subclasses also wire it into the policy."""
        self._cbd_priors = CategoryPriors(self.belief_store, self._cbd_raw_obs)

    def _excluded_save_params(self) -> list[str]:
        # The store travels as its own npz member; the rest is rebuilt from the knobs.
        return [
            *super()._excluded_save_params(),  # type: ignore[misc]
            "belief_store",
            "_cbd_priors",
            "_cbd_pending",
            "_cbd_pending_count",
            "_cbd_steps",
            "_cbd_returns",
        ]

    # ------------------------------------------------------------------ β
    @property
    def beta_schedule_fn(self) -> Schedule:
        """β as a function of training progress in [0, 1] (like SB3's exploration schedule)."""
        return make_schedule(
            self.beta_schedule, self.beta_start, self.beta_final, self.beta_fraction
        )

    @property
    def cbd_beta(self) -> float:
        """β_t at the current point of training."""
        progress = min(max(1.0 - float(self._current_progress_remaining), 0.0), 1.0)
        return self.beta_schedule_fn(progress)

    # ------------------------------------------------------------------ observations
    def _cbd_raw_obs(self, obs: Any) -> Any:
        """A batch as the network sees it -> the un-normalised batch in the store's layout."""
        if isinstance(obs, dict):
            x: Any = {key: _to_numpy(value) for key, value in obs.items()}
        else:
            x = _to_numpy(obs)
        if self._vec_normalize_env is not None:
            x = self._vec_normalize_env.unnormalize_obs(x)
        return self._cbd_shaped(x)

    def _cbd_shaped(self, obs: Any) -> Any:
        """Each array reshaped to its space's shape: SB3 keeps a Discrete observation (or Dict
        key) as (B, 1), the store wants the space's own shape."""
        space = self.observation_space
        if isinstance(space, spaces.Dict) and isinstance(obs, dict):
            # A key the space lacks is passed on as it is: the store names it.
            shapes = {key: sub.shape for key, sub in space.spaces.items()}
            return {key: _reshaped(np.asarray(v), shapes.get(key)) for key, v in obs.items()}
        return _reshaped(np.asarray(obs), space.shape)

    # ------------------------------------------------------------------ feeding the store
    def _cbd_queue(self, obs: Any, actions: Any) -> None:
        """Queue un-normalised observations with the actions executed in them."""
        obs = self._cbd_shaped(obs)
        if isinstance(obs, dict):
            copied: Any = {key: np.array(value) for key, value in obs.items()}
            n = len(next(iter(copied.values())))
        else:
            copied = np.array(obs)
            n = len(copied)
        self._cbd_pending.append((copied, np.array(actions)))
        self._cbd_pending_count += n

    def _cbd_flush(self) -> None:
        """Credit every queued (observation, executed action) pair to the store (with outcome
        crediting: those whose return is known; the others wait)."""
        if self._cbd_returns is not None:
            self._cbd_flush_outcome()
            return
        if not self._cbd_pending:
            return
        first = self._cbd_pending[0][0]
        if isinstance(first, dict):
            obs: Any = {
                key: np.concatenate([o[key] for o, _ in self._cbd_pending], axis=0) for key in first
            }
        else:
            obs = np.concatenate([o for o, _ in self._cbd_pending], axis=0)
        act = np.concatenate([a for _, a in self._cbd_pending], axis=0)
        self._cbd_pending = []
        self._cbd_pending_count = 0
        self.belief_store.observe(obs, act)

    def _cbd_flush_outcome(self) -> None:
        """The queued steps into the pending returns in one ``push_block``; credit what it
        releases. A step without its reward (a callback stopped ``collect_rollouts`` between
        the two) is dropped."""
        assert self._cbd_returns is not None
        steps = min(len(self._cbd_pending), len(self._cbd_steps))
        pending = self._cbd_pending[:steps]
        rewards = self._cbd_steps[:steps]
        self._cbd_pending = []
        self._cbd_steps = []
        self._cbd_pending_count = 0
        if not steps:
            return
        payload: dict[str, np.ndarray] = {"a": np.stack([a for _, a in pending])}
        first = pending[0][0]
        keys = list(first) if isinstance(first, dict) else None
        if keys is None:
            payload["obs"] = np.stack([o for o, _ in pending])
        else:
            for key in keys:
                payload[f"obs.{key}"] = np.stack([o[key] for o, _ in pending])
        block = [np.stack([step[i] for step in rewards]) for i in range(3)]
        out = self._cbd_returns.push_block(*block, payload=payload)
        if not len(out.returns):
            return
        obs = out.payload["obs"] if keys is None else {k: out.payload[f"obs.{k}"] for k in keys}
        self.belief_store.observe(obs, out.payload["a"], returns=out.returns)

    # ------------------------------------------------------------------ logging
    def _cbd_record(self, beta: float) -> None:
        """Log β, the categories in use and the entropy of the latest looked-up priors."""
        self.logger.record("cbd/beta", beta)
        self.logger.record("cbd/categories_used", self.belief_store.categories_used)
        categories = self._cbd_priors.last_categories
        if categories is not None and len(categories):
            entropy = float(self.belief_store.prior_entropy(categories).mean())
            self.logger.record("cbd/prior_entropy", entropy)

    # ------------------------------------------------------------------ learn / save / load
    def learn(self, *args: Any, **kwargs: Any) -> Any:
        """SB3's ``learn`` with torch on ``threads`` intra-op threads (restored afterwards)."""
        previous = th.get_num_threads()
        threads = self.threads
        if threads is not None and threads != previous:
            th.set_num_threads(threads)
        try:
            return super().learn(*args, **kwargs)  # type: ignore[misc]
        finally:
            try:
                # Pairs collected since the last flush are not lost when training stops.
                self._cbd_flush()
            finally:
                if threads is not None and th.get_num_threads() != previous:
                    th.set_num_threads(previous)

    def save(
        self,
        path: PathLike,
        exclude: Any = None,
        include: Any = None,
    ) -> None:
        """SB3's ``save``, plus the belief store as the archive member ``cbd_beliefs.npz``."""
        self._cbd_flush()
        super().save(path, exclude=exclude, include=include)  # type: ignore[misc]
        with tempfile.TemporaryDirectory() as tmp:
            tmp_file = os.path.join(tmp, BELIEFS_MEMBER)
            self.belief_store.save(tmp_file)
            with open(tmp_file, "rb") as fh:
                payload = fh.read()
        if isinstance(path, str | os.PathLike):
            target = pathlib.Path(path)
            if target.suffix == "":
                target = pathlib.Path(f"{target}.zip")  # where SB3 wrote it
            with zipfile.ZipFile(target, mode="a") as archive:
                archive.writestr(BELIEFS_MEMBER, payload)
            return
        try:
            path.seek(0)
            with zipfile.ZipFile(path, mode="a") as archive:  # type: ignore[arg-type]
                archive.writestr(BELIEFS_MEMBER, payload)
        except (OSError, io.UnsupportedOperation, zipfile.BadZipFile) as exc:
            raise TypeError(
                "saving a CBD model to a file object needs a readable, seekable one (e.g. "
                f"io.BytesIO or open(path, 'w+b')) to add the belief store: {exc}"
            ) from exc

    @classmethod
    def load(
        cls,
        path: PathLike,
        env: Any = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> Any:
        """SB3's ``load``, then the belief store from the archive's ``cbd_beliefs.npz``."""
        model = super().load(  # type: ignore[misc]
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )
        payload = _read_member(path, BELIEFS_MEMBER)
        if payload is None:
            warnings.warn(
                f"{path!r} has no {BELIEFS_MEMBER} (saved by plain SB3?): starting from an empty "
                "belief store",
                stacklevel=2,
            )
            return model
        featurizer = model.store_kwargs.get("featurizer")
        source = io.BytesIO(payload)
        source.name = BELIEFS_MEMBER  # what BeliefStore.load's messages call it
        try:
            model.belief_store = BeliefStore.load(
                source,
                observation_space=model.observation_space,
                action_space=model.action_space,
                featurizer=featurizer if callable(featurizer) else None,
            )
        except ValueError as exc:
            raise ValueError(f"{path!r}: {exc}") from exc
        model._cbd_attach()
        return model


def _to_numpy(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, th.Tensor) else np.asarray(x)


def _reshaped(x: np.ndarray, shape: tuple[int, ...] | None) -> np.ndarray:
    return x if shape is None else x.reshape(len(x), *shape)


def _read_member(path: PathLike, member: str) -> bytes | None:
    if isinstance(path, str | os.PathLike):
        source = pathlib.Path(path)
        if not source.exists() and pathlib.Path(f"{source}.zip").exists():
            source = pathlib.Path(f"{source}.zip")  # SB3's loader tries the same
        handle: Any = source
    else:
        path.seek(0)
        handle = path
    try:
        with zipfile.ZipFile(handle) as archive:
            if member not in archive.namelist():
                return None
            return archive.read(member)
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{path!r} is not a model archive: {exc}") from exc


class CBDOffPolicyMixin(CBDMixin):
    """Feeding for replay-buffer algorithms: queue each executed pair in ``_store_transition``."""

    policy: Any
    _last_obs: Any
    _last_original_obs: Any

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The observation the action was taken in, before SB3 moves on to ``new_obs``.
        obs = self._last_obs if self._vec_normalize_env is None else self._last_original_obs
        if isinstance(self.action_space, spaces.Box):
            # The buffer holds the action rescaled to [-1, 1]; the env got ``unscale_action`` of
            # it, and the store's action space is the env's Box.
            executed = self.policy.unscale_action(buffer_action)
        else:
            executed = np.asarray(buffer_action).reshape(-1)
        self._cbd_queue(obs, executed)
        super()._store_transition(  # type: ignore[misc]
            replay_buffer, buffer_action, new_obs, reward, dones, infos
        )

    def collect_rollouts(self, env: Any, *args: Any, **kwargs: Any) -> Any:
        rollout = super().collect_rollouts(self._cbd_tapped(env), *args, **kwargs)  # type: ignore[misc]
        if self._cbd_pending_count >= FLUSH_EVERY:
            self._cbd_flush()
        return rollout
