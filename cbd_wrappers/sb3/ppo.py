"""CBDPPO: SB3's PPO acting with, and optimising, the belief-preference policy (paper §5.3).

b_θ(a|s) = (1 − β_t) π_θ(a|s) + β_t P_k(a), eq. 20, is the policy's action distribution: actions
are drawn from it, the rollout buffer stores the executed action with log b_old, and PPO's ratio
becomes b_θ / b_old. The paper writes π_θold in the denominator while also drawing actions from
b; b_old is the correct importance weight for data drawn from b, so that is what is used. log b is
:func:`cbd_wrappers.preference.mixture_log_probs`. Gradients flow through π_θ only.

The entropy bonus is the entropy of π_θ, not of b: the reason is in the module docstring of
:mod:`cbd_wrappers.preference` (the bonus stays PPO's at every β). β = 0 is PPO either way.

Each rollout step keeps the prior P_k it acted with (:class:`CBDRolloutBuffer`), and training
scores that step with exactly that prior. A fresh lookup at train time would not be the same
under ``VecNormalize``: the stored observations were normalised with statistics that have moved
since, so un-normalising them again can put them in another category, and the ratio would not be
1 before the first gradient step. For the same reason the store is fed at acting time, with the
observation un-normalised by the statistics that normalised it. The store and β stay fixed for a
rollout: its pairs are credited just before the next rollout (or when ``learn`` returns / the
model is saved).

Only ``Discrete`` action spaces are supported. SB3's PPO Gaussian is unsquashed and clipped in
env space, while the store's Gaussian beliefs live in the pre-tanh space of SAC; use
:class:`~cbd_wrappers.sb3.CBDSAC` for Box actions. With ``beta_final=0`` this is exactly PPO.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator
from contextlib import contextmanager
from functools import partial
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.distributions import CategoricalDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.vec_env import VecNormalize
from torch.distributions import Categorical

from cbd_wrappers.preference import EVIDENCE_N0, mixture_log_probs
from cbd_wrappers.sb3.common import CBDMixin

PriorFn = Callable[[PyTorchObs, th.device], th.Tensor]
ActFn = Callable[[th.Tensor, "th.Tensor | None"], None]
FuseFn = Callable[[float, th.device], "float | th.Tensor"]


class PreferenceDistribution(CategoricalDistribution):
    """SB3's categorical distribution over b (eq. 20), built from π_θ's one and the prior P_k.

    Sampling, the mode and ``log_prob`` are b's. ``entropy()`` is π_θ's, the one PPO.train
    regularises (see :mod:`cbd_wrappers.preference`); ``pi`` is π_θ itself.

    Example:
        >>> import torch as th
        >>> pi = CategoricalDistribution(2).proba_distribution(th.tensor([[0.0, 0.0]]))
        >>> b = PreferenceDistribution(pi, th.tensor([[1.0, 0.0]]), 0.5)
        >>> b.distribution.probs.round(decimals=4).tolist(), round(b.entropy().item(), 4)
        ([[0.75, 0.25]], 0.6931)

    The entropy is π's (uniform: log 2), not b's.
    """

    def __init__(
        self, pi: CategoricalDistribution, prior: th.Tensor, beta: float | th.Tensor
    ) -> None:
        super().__init__(pi.action_dim)
        self.pi = pi.distribution
        logits = self.pi.logits
        log_b = mixture_log_probs(th.log_softmax(logits, -1), prior.to(logits.dtype).log(), beta)
        self.distribution = Categorical(logits=log_b)

    def entropy(self) -> th.Tensor:
        return self.pi.entropy()


class CBDActorCriticPolicy(ActorCriticPolicy):
    """PPO's actor-critic policy whose categorical distribution is the blend b.

    ``cbd_beta`` and ``cbd_prior(obs, device) -> (B, A) probabilities`` are set by CBDPPO; without
    a prior (a policy loaded on its own), or with β = 0, it is PPO's policy. ``cbd_on_act``, set
    by CBDPPO while it collects a rollout, is told the actions and the prior of every ``forward``
    (the rollout's acting call; ``predict`` does not go through it).
    """

    cbd_beta: float = 0.0
    cbd_prior: PriorFn | None = None
    cbd_on_act: ActFn | None = None
    cbd_fuse: FuseFn | None = None  # β_t -> the rows' β (β_k), for the latest prior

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
        self._cbd_obs_prior: th.Tensor | None = None
        self._cbd_obs_beta: float | th.Tensor = 0.0
        self.cbd_last_beta: float | th.Tensor = 0.0  # the β of the latest prior, kept

    @contextmanager
    def _preferring(self, obs: PyTorchObs) -> Iterator[th.Tensor | None]:
        # SB3 builds the distribution from the latent alone; b also needs the P_k of ``obs``.
        prior_fn = self.cbd_prior if self.cbd_beta != 0.0 else None
        self._cbd_obs_prior = None if prior_fn is None else prior_fn(obs, self.device)
        beta: float | th.Tensor = self.cbd_beta
        if self._cbd_obs_prior is not None and self.cbd_fuse is not None:
            beta = self.cbd_fuse(beta, self.device)
        self._cbd_obs_beta = self.cbd_last_beta = beta
        try:
            yield self._cbd_obs_prior
        finally:
            self._cbd_obs_prior = None

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        dist = super()._get_action_dist_from_latent(latent_pi)
        if self._cbd_obs_prior is None:
            return dist
        assert isinstance(dist, CategoricalDistribution)
        return PreferenceDistribution(dist, self._cbd_obs_prior, self._cbd_obs_beta)

    def forward(
        self, obs: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        with self._preferring(obs) as prior:
            actions, values, log_prob = super().forward(obs, deterministic)
        if self.cbd_on_act is not None:
            self.cbd_on_act(actions, prior)
        return actions, values, log_prob

    def evaluate_actions(
        self, obs: PyTorchObs, actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """Values, log b_θ(a|s) and the entropy of π_θ (see :class:`PreferenceDistribution`)."""
        with self._preferring(obs):
            return super().evaluate_actions(obs, actions)

    def get_distribution(self, obs: PyTorchObs) -> Distribution:
        with self._preferring(obs):
            return super().get_distribution(obs)


class CBDPriorColumn:
    """What CBDPPO's rollout buffers add to SB3's: per step, the prior P_k the step acted with.

    CBDPPO stages each acting call's prior with :meth:`stage_prior`, and ``add`` stores it beside
    the step. At train time :meth:`prior_of` hands the policy the stored priors of the minibatch
    being scored, so b_θ(a|s) uses the same P_k as the stored log b_old. Mixed in before SB3's
    :class:`RolloutBuffer` (:class:`CBDRolloutBuffer`) or :class:`DictRolloutBuffer`
    (:class:`CBDDictRolloutBuffer`).
    """

    action_space: spaces.Space[Any]
    buffer_size: int
    n_envs: int
    pos: int
    generator_ready: bool
    swap_and_flatten: Callable[[np.ndarray], np.ndarray]
    to_torch: Callable[..., th.Tensor]

    def reset(self) -> None:
        super().reset()  # type: ignore[misc]
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        self.priors = np.zeros((self.buffer_size, self.n_envs, n_actions), dtype=np.float32)
        # The β_k of each step (evidence fusion; unused with a fixed β).
        self.betas = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self._staged: np.ndarray | None = None
        self._staged_beta: np.ndarray | None = None
        self._sampled: tuple[Any, th.Tensor] | None = None  # (observations, priors)
        self._sampled_beta: th.Tensor | None = None

    def stage_prior(self, prior: th.Tensor | None, beta: Any = None) -> None:
        """The (n_envs, A) prior of the step that the next ``add`` stores (None: β = 0), and
        with evidence fusion its (n_envs,) β_k."""
        self._staged = None if prior is None else prior.detach().cpu().numpy()
        self._staged_beta = None
        if isinstance(beta, th.Tensor):
            self._staged_beta = beta.detach().cpu().numpy()

    def add(self, *args: Any, **kwargs: Any) -> None:
        if self._staged is not None:
            self.priors[self.pos] = self._staged
            self._staged = None
        if self._staged_beta is not None:
            self.betas[self.pos] = self._staged_beta
            self._staged_beta = None
        super().add(*args, **kwargs)  # type: ignore[misc]

    def get(self, batch_size: int | None = None) -> Generator[Any, None, None]:
        if not self.generator_ready:
            # Flattened like SB3 flattens its own arrays, so a minibatch's indices fit both.
            self.priors = self.swap_and_flatten(self.priors)
            self.betas = self.swap_and_flatten(self.betas)
        yield from super().get(batch_size)  # type: ignore[misc]

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> Any:
        samples = super()._get_samples(batch_inds, env)  # type: ignore[misc]
        self._sampled = (samples.observations, self.to_torch(self.priors[batch_inds]))
        self._sampled_beta = self.to_torch(self.betas[batch_inds]).reshape(-1)
        return samples

    def beta_of(self, beta: float, device: th.device | str = "cpu") -> th.Tensor:
        """The stored β_k of the latest minibatch (evidence fusion's ratio uses them)."""
        if self._sampled_beta is None:
            raise RuntimeError("CBDRolloutBuffer.beta_of answers after a minibatch is sampled")
        return self._sampled_beta.to(device)

    def prior_of(self, obs: PyTorchObs, device: th.device | str = "cpu") -> th.Tensor:
        """The stored priors of the latest minibatch; ``obs`` must be that minibatch's."""
        if self._sampled is None or obs is not self._sampled[0]:
            raise RuntimeError(
                "CBDRolloutBuffer.prior_of answers for the observations of its latest minibatch "
                "only (PPO.train's evaluate_actions call)"
            )
        return self._sampled[1].to(device)


class CBDRolloutBuffer(CBDPriorColumn, RolloutBuffer):
    """SB3's rollout buffer with the prior of every step (:class:`CBDPriorColumn`)."""


class CBDDictRolloutBuffer(CBDPriorColumn, DictRolloutBuffer):
    """SB3's rollout buffer for ``Dict`` observations with the prior of every step."""


class CBDActorCriticCnnPolicy(CBDActorCriticPolicy):
    """:class:`CBDActorCriticPolicy` with the NatureCNN features extractor (image observations)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", NatureCNN)
        super().__init__(*args, **kwargs)


class CBDMultiInputActorCriticPolicy(CBDActorCriticPolicy):
    """:class:`CBDActorCriticPolicy` with the CombinedExtractor (``Dict`` observations)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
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

    ``"MultiInputPolicy"`` (:class:`CBDMultiInputActorCriticPolicy`) takes ``Dict``
    observations, with a :class:`CBDDictRolloutBuffer`.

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
        "MultiInputPolicy": CBDMultiInputActorCriticPolicy,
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
        if not isinstance(self.action_space, spaces.Discrete):
            raise TypeError(
                f"CBDPPO supports Discrete action spaces only, got {self.action_space}; "
                "use CBDSAC for Box actions"
            )
        dict_obs = isinstance(self.observation_space, spaces.Dict)
        buffer_class = self.rollout_buffer_class
        sb3_default = DictRolloutBuffer if dict_obs else RolloutBuffer
        if buffer_class is None or buffer_class is sb3_default:
            # SB3's default (also what archives saved before CBDRolloutBuffer existed name).
            buffer_class = CBDDictRolloutBuffer if dict_obs else CBDRolloutBuffer
            self.rollout_buffer_class = buffer_class
        wanted = CBDDictRolloutBuffer if dict_obs else CBDRolloutBuffer
        if not issubclass(buffer_class, wanted):
            raise TypeError(
                f"CBDPPO needs a {wanted.__name__} (or a subclass) as rollout_buffer_class "
                f"for {type(self.observation_space).__name__} observations, got "
                f"{buffer_class.__name__}"
            )
        super()._setup_model()
        if not isinstance(self.policy, CBDActorCriticPolicy):
            raise TypeError(
                "CBDPPO needs a CBDActorCriticPolicy (or a subclass), got "
                f"{type(self.policy).__name__}"
            )
        self._cbd_setup()

    def _cbd_attach(self) -> None:
        super()._cbd_attach()
        self.policy.cbd_prior = self._cbd_priors
        self.policy.cbd_beta = self.cbd_beta
        self.policy.cbd_fuse = None if self.fusion == "fixed" else self._cbd_fused_beta

    def _cbd_acted(
        self, buffer: CBDPriorColumn, actions: th.Tensor, prior: th.Tensor | None
    ) -> None:
        """One acting step of a rollout: queue (s, a) for the store, stage P_k for the buffer."""
        # ``_last_obs`` is what the policy just acted on, and VecNormalize has not stepped since:
        # un-normalising it now inverts exactly the statistics that normalised it.
        self._cbd_queue(self._cbd_raw_obs(self._last_obs), actions.cpu().numpy().reshape(-1))
        buffer.stage_prior(prior, self.policy.cbd_last_beta)

    def collect_rollouts(
        self, env: Any, callback: Any, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        assert isinstance(rollout_buffer, CBDPriorColumn)
        # The previous rollout's pairs are credited now: the store stays fixed for this rollout.
        self._cbd_flush()
        self.policy.cbd_beta = self.cbd_beta  # β too stays fixed for the rollout and its training
        self.policy.cbd_on_act = partial(self._cbd_acted, rollout_buffer)
        try:
            tapped = self._cbd_tapped(env)  # outcome crediting reads each step's rewards
            return super().collect_rollouts(tapped, callback, rollout_buffer, n_rollout_steps)
        finally:
            self.policy.cbd_on_act = None

    def train(self) -> None:
        # Each minibatch is scored with the priors its steps acted with, not a fresh lookup.
        buffer = self.rollout_buffer
        assert isinstance(buffer, CBDPriorColumn)
        self.policy.cbd_prior = buffer.prior_of
        fuse = self.policy.cbd_fuse
        if fuse is not None:  # and with the β_k they acted with (evidence fusion)
            self.policy.cbd_fuse = buffer.beta_of
        try:
            super().train()
        finally:
            self.policy.cbd_prior = self._cbd_priors
            self.policy.cbd_fuse = fuse
        self._cbd_record(self.policy.cbd_beta)
