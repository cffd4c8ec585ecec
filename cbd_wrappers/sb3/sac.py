"""CBDSAC: SB3's SAC whose actor acts with the belief-preference Gaussian (paper §5.2).

In pre-tanh space, eqs. 15–16:

    μ_b = (1 − β_t) μ_π(s) + β_t μ_k,    σ²_b = (1 − β_t) σ²_π(s) + β_t σ²_k,

with (μ_k, σ²_k) the posterior-predictive Gaussian of the category of s
(:class:`~cbd_wrappers.BeliefStore`). The blend is
:func:`cbd_wrappers.preference.gaussian_preference` (log σ_b has that module's one floor, −20, and
no ceiling), applied in :meth:`CBDActor.get_action_dist_params`. So it governs acting, the critic
target (the actor at s'), the actor loss and α's tuning, all through ``log b``: SB3's squashed
Gaussian samples from (μ_b, σ_b), applies tanh and its log-density correction. The prior is a
constant: gradients flow through μ_π and σ_π only. With ``beta_final=0`` this is exactly SAC.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.sac.policies import Actor, SACPolicy

from cbd_wrappers.preference import EVIDENCE_N0, GAUSSIAN_BLENDS, gaussian_preference
from cbd_wrappers.sb3.common import CBDOffPolicyMixin

PriorFn = Callable[[PyTorchObs, th.device], tuple[th.Tensor, th.Tensor]]
FuseFn = Callable[[float, th.device], "float | th.Tensor"]


class CBDActor(Actor):
    """SAC's actor with the (μ, σ²) moment blend. ``cbd_beta`` and ``cbd_prior`` are set by CBDSAC.

    ``cbd_prior(obs, device)`` returns the prior ``(mean, var)`` for a batch of observations;
    without one (a policy loaded on its own), or with β = 0, the actor is SAC's.
    """

    cbd_beta: float = 0.0
    cbd_prior: PriorFn | None = None
    cbd_fuse: FuseFn | None = None  # β_t -> the rows' β (β_k), for the latest prior
    cbd_blend: str = "moment"

    def get_action_dist_params(
        self, obs: PyTorchObs
    ) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        mean, log_std, kwargs = super().get_action_dist_params(obs)
        beta = self.cbd_beta
        if beta == 0.0 or self.cbd_prior is None:
            # β = 0 is SAC's actor: no categorisation, no store lookup on the hot path.
            return mean, log_std, kwargs
        prior_mean, prior_var = self.cbd_prior(obs, mean.device)
        beta_k = beta if self.cbd_fuse is None else self.cbd_fuse(beta, mean.device)
        mean, log_std = gaussian_preference(
            mean, log_std, prior_mean, prior_var, beta_k, self.cbd_blend
        )
        return mean, log_std, kwargs


class CBDSACPolicy(SACPolicy):
    """SAC's policy (same networks, same initialisation) with a :class:`CBDActor`."""

    actor: CBDActor

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if kwargs.get("use_sde", False):
            raise ValueError(
                "CBDSAC does not support gSDE (use_sde=True): the belief blend is defined for "
                "SAC's state-dependent Gaussian"
            )
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> CBDActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return CBDActor(**actor_kwargs).to(self.device)


class CBDSACCnnPolicy(CBDSACPolicy):
    """:class:`CBDSACPolicy` with SAC's NatureCNN features extractor (image observations)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", NatureCNN)
        super().__init__(*args, **kwargs)


class CBDSACMultiInputPolicy(CBDSACPolicy):
    """:class:`CBDSACPolicy` with SAC's CombinedExtractor (``Dict`` observations)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(*args, **kwargs)


class CBDSAC(CBDOffPolicyMixin, SAC):
    """Cognitive Belief-Driven SAC. Takes every :class:`~stable_baselines3.SAC` argument, plus:

    :param n_categories: number of conceptual categories.
    :param beta_start: β at the start of training.
    :param beta_final: β after ``beta_fraction`` of training (0 is plain SAC).
    :param beta_fraction: fraction of ``total_timesteps`` over which β moves to ``beta_final``.
    :param beta_schedule: ``linear``, ``cosine``, ``exponential`` or ``constant``.
    :param belief_forgetting: forgetting factor of the Gaussian beliefs, in (0, 1].
    :param store_kwargs: other :class:`~cbd_wrappers.BeliefStore` arguments.
    :param threads: torch's intra-op threads while ``learn`` runs (default 1; set at its start,
        restored when it returns or raises; ``None`` leaves torch alone). torch's OpenMP workers
        spin while they wait: two 2-thread learners on 2 cores slowed each other about 49x, and
        one thread keeps an MLP-sized learner at speed beside another process. The store's own
        BLAS threads are ``store_kwargs["threads"]``.
    :param belief_credit: ``"frequency"`` (Prop. 4.6) counts each executed pair once;
        ``"outcome"`` weighs it by its ``credit_horizon``-step return (discounted by ``gamma``)
        against its category's running baseline (:mod:`cbd_wrappers.outcome`), with
        ``credit_temperature``, ``credit_rate`` and ``credit_max_weight``.
    :param fusion: ``"fixed"`` blends with β_t (eq. 7); ``"evidence"`` with each category's
        β_k = β_t·n_k/(n_k + ``fusion_n0``).
    :param gaussian_blend: ``"moment"`` (eqs. 15-16) or ``"precision"``, the
        precision-weighted product of π and the belief (§7).

    The prior is looked up at the category of the state the actor is evaluated in (s for acting
    and the actor loss, s' for the critic target). gSDE is not supported.
    ``"MultiInputPolicy"`` (:class:`CBDSACMultiInputPolicy`) takes ``Dict`` observations.

    Example:
        >>> from cbd_wrappers.sb3 import CBDSAC
        >>> model = CBDSAC("MlpPolicy", "Pendulum-v1", learning_starts=50, seed=0,
        ...                policy_kwargs={"net_arch": [16]}, store_kwargs={"warmup": 64})
        >>> model = model.learn(100)
        >>> model.belief_store.fitted
        True
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": CBDSACPolicy,
        "CnnPolicy": CBDSACCnnPolicy,
        "MultiInputPolicy": CBDSACMultiInputPolicy,
    }
    policy: CBDSACPolicy
    actor: CBDActor

    def __init__(
        self,
        policy: str | type[CBDSACPolicy],
        env: Any,
        *,
        n_categories: int = 16,
        beta_start: float = 0.0,
        beta_final: float = 0.5,
        beta_fraction: float = 0.5,
        beta_schedule: str = "linear",
        belief_forgetting: float = 1.0,
        store_kwargs: dict[str, Any] | None = None,
        threads: int | None = 1,
        belief_credit: str = "frequency",
        credit_horizon: int = 100,
        credit_temperature: float = 1.0,
        credit_rate: float = 0.01,
        credit_max_weight: float = 20.0,
        fusion: str = "fixed",
        fusion_n0: float = EVIDENCE_N0,
        gaussian_blend: str = "moment",
        **kwargs: Any,
    ) -> None:
        self._cbd_configure(
            n_categories,
            beta_start,
            beta_final,
            beta_fraction,
            beta_schedule,
            belief_forgetting,
            store_kwargs,
            threads,
            belief_credit,
            credit_horizon,
            credit_temperature,
            credit_rate,
            credit_max_weight,
            fusion,
            fusion_n0,
        )
        if gaussian_blend not in GAUSSIAN_BLENDS:
            raise ValueError(
                f"gaussian_blend must be one of {GAUSSIAN_BLENDS}, got {gaussian_blend!r}"
            )
        self.gaussian_blend = gaussian_blend
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.policy.actor, CBDActor):
            raise TypeError(
                f"CBDSAC needs a policy whose actor is a CBDActor (e.g. CBDSACPolicy), got "
                f"{type(self.policy).__name__}"
            )
        self._cbd_setup()

    def _cbd_attach(self) -> None:
        super()._cbd_attach()
        self.policy.actor.cbd_prior = self._cbd_priors
        self.policy.actor.cbd_beta = self.cbd_beta
        self.policy.actor.cbd_fuse = None if self.fusion == "fixed" else self._cbd_fused_beta
        self.policy.actor.cbd_blend = getattr(self, "gaussian_blend", "moment")

    def _on_step(self) -> None:
        super()._on_step()
        # β follows training progress for acting too, not only at gradient steps.
        self.policy.actor.cbd_beta = self.cbd_beta

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.actor.cbd_beta = self.cbd_beta
        super().train(gradient_steps, batch_size)
        self._cbd_record(self.policy.actor.cbd_beta)
