"""CBDPPO: SB3's PPO acting with, and optimising, the belief-preference policy (paper §5.3).

b_θ(a|s) = (1 − β_t) π_θ(a|s) + β_t P_k(a), eq. 20, is the policy's action distribution: actions
are drawn from it, the rollout buffer stores the executed action with log b_old, and PPO's ratio
becomes b_θ / b_old. The paper writes π_θold in the denominator while also drawing actions from
b; b_old is the correct importance weight for data drawn from b, so that is what is used. The
entropy bonus is the entropy of b (the distribution that acts). Gradients flow through π_θ only.

The store, the category assignment and β are held fixed from the start of a rollout to the end of
the training on it, so b_old and b_θ use the same P_k: the rollout's pairs are credited to the
store just before the next rollout (or when ``learn`` returns / the model is saved).

Only ``Discrete`` action spaces are supported. SB3's PPO Gaussian is unsquashed and clipped in
env space, while the store's Gaussian beliefs live in the pre-tanh space of SAC; use
:class:`~cbd_wrappers.sb3.CBDSAC` for Box actions. With ``beta_final=0`` this is exactly PPO.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import CategoricalDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs
from torch.distributions import Categorical

from cbd_wrappers.sb3.common import CBDMixin

PriorFn = Callable[[PyTorchObs, th.device], th.Tensor]


def blend_log_probs(logits: th.Tensor, prior: th.Tensor, beta: float) -> th.Tensor:
    """log b for b = (1 − β)·softmax(logits) + β·prior, computed in log space (stable, (B, A))."""
    log_pi = th.log_softmax(logits, dim=-1)
    if beta <= 0.0:
        return log_pi
    log_prior = th.log(prior.to(logits.dtype))
    if beta >= 1.0:
        return log_prior.expand_as(log_pi)
    stacked = th.stack((log_pi + math.log1p(-beta), log_prior + math.log(beta)), dim=0)
    return th.logsumexp(stacked, dim=0)


class CBDActorCriticPolicy(ActorCriticPolicy):
    """PPO's actor-critic policy whose categorical distribution is the blend b.

    ``cbd_beta`` and ``cbd_prior(obs, device) -> (B, A) probabilities`` are set by CBDPPO; without
    a prior (a policy loaded on its own), or with β = 0, it is PPO's policy.
    """

    cbd_beta: float = 0.0
    cbd_prior: PriorFn | None = None

    def __init__(
        self,
        observation_space: spaces.Space[Any],
        action_space: spaces.Space[Any],
        *args: Any,
        **kwargs: Any,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise TypeError(
                f"CBDPPO supports Discrete action spaces only, got {action_space}. SB3's PPO "
                "Gaussian is unsquashed and clipped, while the belief store's Gaussians are in "
                "pre-tanh space: use CBDSAC for Box actions"
            )
        super().__init__(observation_space, action_space, *args, **kwargs)
        self._cbd_obs: PyTorchObs | None = None

    @contextmanager
    def _observing(self, obs: PyTorchObs) -> Iterator[None]:
        # SB3 builds the distribution from the latent alone; the blend also needs the observation.
        self._cbd_obs = obs
        try:
            yield
        finally:
            self._cbd_obs = None

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        dist = super()._get_action_dist_from_latent(latent_pi)
        beta, obs = self.cbd_beta, self._cbd_obs
        if beta == 0.0 or self.cbd_prior is None or obs is None:
            return dist
        assert isinstance(dist, CategoricalDistribution)
        logits = dist.distribution.logits
        prior = self.cbd_prior(obs, logits.device)
        dist.distribution = Categorical(logits=blend_log_probs(logits, prior, beta))
        return dist

    def forward(
        self, obs: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        with self._observing(obs):
            return super().forward(obs, deterministic)

    def evaluate_actions(
        self, obs: PyTorchObs, actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        with self._observing(obs):
            return super().evaluate_actions(obs, actions)

    def get_distribution(self, obs: PyTorchObs) -> Distribution:
        with self._observing(obs):
            return super().get_distribution(obs)


class CBDActorCriticCnnPolicy(CBDActorCriticPolicy):
    """:class:`CBDActorCriticPolicy` with the NatureCNN features extractor (image observations)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", NatureCNN)
        super().__init__(*args, **kwargs)


class CBDPPO(CBDMixin, PPO):
    """Cognitive Belief-Driven PPO. Takes every :class:`~stable_baselines3.PPO` argument, plus:

    :param n_categories: number of conceptual categories.
    :param beta_start: β at the start of training.
    :param beta_final: β after ``beta_fraction`` of training (0 is plain PPO).
    :param beta_fraction: fraction of ``total_timesteps`` over which β moves to ``beta_final``.
    :param beta_schedule: ``linear``, ``cosine``, ``exponential`` or ``constant``.
    :param belief_forgetting: per-pair forgetting factor of the action counts, in (0, 1].
    :param store_kwargs: other :class:`~cbd_wrappers.BeliefStore` arguments.

    Example:
        >>> from cbd_wrappers.sb3 import CBDPPO
        >>> model = CBDPPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=32, seed=0,
        ...                store_kwargs={"warmup": 64}).learn(128)
        >>> model.belief_store.n_observed
        128
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": CBDActorCriticPolicy,
        "CnnPolicy": CBDActorCriticCnnPolicy,
    }
    policy: CBDActorCriticPolicy

    def __init__(
        self,
        policy: str | type[CBDActorCriticPolicy],
        env: Any,
        *,
        n_categories: int = 16,
        beta_start: float = 0.0,
        beta_final: float = 0.5,
        beta_fraction: float = 0.5,
        beta_schedule: str = "linear",
        belief_forgetting: float = 1.0,
        store_kwargs: dict[str, Any] | None = None,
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
        )
        self._cbd_rollout_unseen = False
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        if not isinstance(self.action_space, spaces.Discrete):
            raise TypeError(
                f"CBDPPO supports Discrete action spaces only, got {self.action_space}; "
                "use CBDSAC for Box actions"
            )
        super()._setup_model()
        if not isinstance(self.policy, CBDActorCriticPolicy):
            raise TypeError(
                "CBDPPO needs a CBDActorCriticPolicy (or a subclass), got "
                f"{type(self.policy).__name__}"
            )
        self._cbd_setup()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_cbd_rollout_unseen"]

    def _cbd_attach(self) -> None:
        super()._cbd_attach()
        self.policy.cbd_prior = self._cbd_lookup
        self.policy.cbd_beta = self.cbd_beta

    def _cbd_flush(self) -> None:
        """Credit the last rollout's (observation, executed action) pairs to the store."""
        if getattr(self, "_cbd_rollout_unseen", False):
            self._cbd_rollout_unseen = False
            buf = self.rollout_buffer
            # After ``train`` the buffer is flattened (generator_ready); before, it is (T, N, ...).
            n = len(buf.observations) if buf.generator_ready else buf.pos
            obs = np.asarray(buf.observations[:n])
            obs = obs.reshape(-1, *obs.shape[1 if buf.generator_ready else 2 :])
            if self._vec_normalize_env is not None:
                obs = self._vec_normalize_env.unnormalize_obs(obs)
            actions = np.asarray(buf.actions[:n]).reshape(-1).astype(np.int64)
            self._cbd_queue(obs, actions)
        super()._cbd_flush()

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> bool:
        self._cbd_flush()
        # β, like the store, stays fixed for this rollout and the training on it.
        self.policy.cbd_beta = self.cbd_beta
        self._cbd_rollout_unseen = True
        return super().collect_rollouts(*args, **kwargs)

    def train(self) -> None:
        super().train()
        self.logger.record("cbd/beta", self.policy.cbd_beta)
        self.logger.record("cbd/categories_used", self.belief_store.categories_used)
        k = self._cbd_lookup.last_categories
        if k is not None and len(k):
            self.logger.record(
                "cbd/prior_entropy", float(self.belief_store.prior_entropy(k).mean())
            )
