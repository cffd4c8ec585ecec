"""CBDDQN: SB3's DQN with the CBDQ target (paper §5.1, eqs. 12–13).

The max of the DQN target is replaced by an expectation over the belief-preference distribution

    y = r + γ (1 − d) Σ_a b(a|s') Q⁻(s', a),   b = (1 − β_t) q(·|s') + β_t P_k,

where q is a smoothing strategy over Q⁻(s') (Table 2) and P_k the action-frequency belief of the
category of s' (``prior_state="next"``, the default) or of s (``"current"``, the paper's
P_k(a|s_t)). b is :func:`cbd_wrappers.preference.discrete_preference`, the one place eq. 7
is written. With ``beta_final=0`` and ``smoothing="max"`` this is exactly DQN.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.dqn.policies import CnnPolicy, DQNPolicy, MlpPolicy, MultiInputPolicy
from torch.nn import functional as F

from cbd_wrappers.preference import EVIDENCE_N0, discrete_preference
from cbd_wrappers.sb3.common import CBDOffPolicyMixin
from cbd_wrappers.smoothing import SMOOTHINGS, expected_value

PRIOR_STATES = ("next", "current")


class CBDDQN(CBDOffPolicyMixin, DQN):
    """Cognitive Belief-Driven DQN. Takes every :class:`~stable_baselines3.DQN` argument, plus:

    :param n_categories: number of conceptual categories (k-means clusters of observations).
    :param beta_start: β at the start of training.
    :param beta_final: β after ``beta_fraction`` of training (0 turns the prior off).
    :param beta_fraction: fraction of ``total_timesteps`` over which β moves to ``beta_final``.
    :param beta_schedule: ``linear``, ``cosine``, ``exponential`` or ``constant``.
    :param smoothing: q over Q⁻(s'): ``max``, ``softmax``, ``clipped_max``, ``clipped_softmax``
        or ``bayesian`` (b ∝ P_k·exp(Q/τ): the prior enters as ``prior_mean = τ·log P_k``).
    :param temperature: the smoothing's temperature (τ; 1/inverse temperature).
    :param prior_state: ``next`` (P_k at s') or ``current`` (P_k at s).
    :param belief_forgetting: per-pair forgetting factor of the action counts, in (0, 1].
    :param store_kwargs: other :class:`~cbd_wrappers.BeliefStore` arguments (``warmup``,
        ``refit_every``, ``alpha0``, ``featurizer``...).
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

    ``"MultiInputPolicy"`` takes ``Dict`` observations; the store categorises SB3's dict
    batches (see :mod:`cbd_wrappers.sb3.common`).

    Example:
        >>> from cbd_wrappers.sb3 import CBDDQN
        >>> model = CBDDQN("MlpPolicy", "CartPole-v1", learning_starts=50, seed=0,
        ...                store_kwargs={"warmup": 64}).learn(200)
        >>> model.belief_store.n_observed
        200
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: DQNPolicy

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: Any,
        *,
        n_categories: int = 16,
        beta_start: float = 0.0,
        beta_final: float = 0.5,
        beta_fraction: float = 0.5,
        beta_schedule: str = "linear",
        smoothing: str = "softmax",
        temperature: float = 1.0,
        prior_state: str = "next",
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
        **kwargs: Any,
    ) -> None:
        if smoothing not in SMOOTHINGS:
            raise ValueError(f"unknown smoothing {smoothing!r}; choose one of {SMOOTHINGS}")
        if not float(temperature) > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        if smoothing == "clipped_max" and not float(temperature) <= 1.0:
            raise ValueError(f"clipped_max needs temperature in (0, 1], got {temperature}")
        if prior_state not in PRIOR_STATES:
            raise ValueError(f"prior_state must be one of {PRIOR_STATES}, got {prior_state!r}")
        self.smoothing = smoothing
        self.temperature = float(temperature)
        self.prior_state = prior_state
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
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._cbd_setup()

    def _next_value(self, next_q: th.Tensor, prior_obs: th.Tensor, beta: float) -> th.Tensor:
        """Σ_a b(a|s') Q⁻(s', a) for a batch; ``prior_obs`` picks the category of P_k."""
        prior = self._cbd_priors(prior_obs, next_q.device)
        beta_k = self._cbd_fused_beta(beta, next_q.device)  # β_t, or each row's β_k
        b = discrete_preference(next_q, prior, beta_k, self.smoothing, self.temperature)
        return expected_value(next_q, b)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        beta = self.cbd_beta
        losses = []
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # n-step buffers give a per-sample discount γ^n (shorter when the episode ended).
            discounts = batch.discounts if batch.discounts is not None else self.gamma
            with th.no_grad():
                next_q = self.q_net_target(batch.next_observations)
                prior_obs = (
                    batch.next_observations if self.prior_state == "next" else batch.observations
                )
                next_v = self._next_value(next_q, prior_obs, beta).reshape(-1, 1)
                target = batch.rewards + (1 - batch.dones) * discounts * next_v
            q_taken = th.gather(self.q_net(batch.observations), dim=1, index=batch.actions.long())
            loss = F.smooth_l1_loss(q_taken, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))
        self._cbd_record(beta)
