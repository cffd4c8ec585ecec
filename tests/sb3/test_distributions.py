"""The blended distributions are valid and match the equations (check_env-style checks)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.distributions import CategoricalDistribution
from stable_baselines3.common.env_util import make_vec_env

from cbd_wrappers.sb3 import CBDDQN, CBDPPO, CBDSAC
from cbd_wrappers.sb3.ppo import PreferenceDistribution
from cbd_wrappers.smoothing import SMOOTHINGS, smooth

CBD = {"n_categories": 4, "beta_start": 0.4, "beta_final": 0.4, "store_kwargs": {"warmup": 64}}
BETA = 0.4


def sample_obs(env_id: str, n: int = 32) -> np.ndarray:
    env = make_vec_env(env_id, n_envs=1, seed=11)
    space = env.observation_space
    space.seed(11)
    return np.stack([space.sample() for _ in range(n)]).astype(np.float32)


@pytest.fixture(scope="module")
def ppo() -> CBDPPO:
    return CBDPPO(
        "MlpPolicy",
        "CartPole-v1",
        n_steps=128,
        batch_size=64,
        n_epochs=1,
        seed=0,
        policy_kwargs={"net_arch": [16]},
        **CBD,
    ).learn(256)


@pytest.fixture(scope="module")
def sac() -> CBDSAC:
    return CBDSAC(
        "MlpPolicy",
        "Pendulum-v1",
        learning_starts=64,
        batch_size=32,
        seed=0,
        policy_kwargs={"net_arch": [16]},
        **CBD,
    ).learn(160)


def test_ppo_blend_is_a_distribution_and_matches_eq20(ppo: CBDPPO) -> None:
    obs = th.as_tensor(sample_obs("CartPole-v1"))
    policy = ppo.policy
    assert ppo.belief_store.fitted and policy.cbd_beta == pytest.approx(BETA)
    probs = policy.get_distribution(obs).distribution.probs
    assert th.allclose(probs.sum(-1), th.ones(len(obs)), atol=1e-6)
    assert (probs > 0).all()
    # Eq. 20 by hand: the network's own softmax mixed with the category prior.
    with th.no_grad():
        features = policy.extract_features(obs)
        features = features[0] if isinstance(features, tuple) else features
        latent = policy.mlp_extractor.forward_actor(features)
        pi = th.softmax(policy.action_net(latent), -1)
    prior = th.as_tensor(ppo.belief_store.prior(ppo.belief_store.categorize(obs.numpy())))
    assert th.allclose(probs, (1 - BETA) * pi + BETA * prior, atol=1e-6)
    actions = th.arange(2).repeat(16)
    values, log_prob, entropy = policy.evaluate_actions(obs, actions)
    assert th.isfinite(log_prob).all() and th.isfinite(entropy).all() and (entropy > 0).all()
    assert th.allclose(log_prob.exp(), probs.gather(1, actions[:, None])[:, 0], atol=1e-6)
    # The actions the rollout stores are scored with the same b (ratio 1 before any update).
    a, _, lp = policy(obs)
    _, lp_again, _ = policy.evaluate_actions(obs, a)
    assert th.allclose(lp, lp_again)


def test_ppo_gradients_flow_through_pi_only(ppo: CBDPPO) -> None:
    obs = th.as_tensor(sample_obs("CartPole-v1", 8))
    _, log_prob, _ = ppo.policy.evaluate_actions(obs, th.zeros(8, dtype=th.long))
    log_prob.sum().backward()
    grad = ppo.policy.action_net.weight.grad
    assert grad is not None and th.isfinite(grad).all() and grad.abs().sum() > 0
    ppo.policy.zero_grad()


@settings(max_examples=60, deadline=None)
@given(
    logits=st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3),
    raw_prior=st.lists(st.floats(1e-3, 1.0), min_size=3, max_size=3),
    beta=st.floats(0.0, 1.0),
)
def test_ppo_distribution_is_b_and_its_entropy_is_pis(
    logits: list[float], raw_prior: list[float], beta: float
) -> None:
    prior = th.tensor([raw_prior], dtype=th.float64)
    prior = prior / prior.sum()
    pi = CategoricalDistribution(3).proba_distribution(th.tensor([logits], dtype=th.float64))
    b = PreferenceDistribution(pi, prior, beta)
    assert th.isfinite(b.distribution.logits).all()
    assert th.allclose(b.distribution.probs.sum(-1), th.ones(1, dtype=th.float64))
    expected = (1 - beta) * pi.distribution.probs + beta * prior
    assert th.allclose(b.distribution.probs, expected, atol=1e-9)
    # The entropy bonus regularises π_θ, not b (cbd_wrappers.preference explains why).
    assert th.equal(b.entropy(), pi.entropy())


def test_ppo_evaluate_actions_returns_pis_entropy(ppo: CBDPPO) -> None:
    obs = th.as_tensor(sample_obs("CartPole-v1", 8))
    policy = ppo.policy
    assert policy.cbd_beta > 0
    _, _, entropy = policy.evaluate_actions(obs, th.zeros(8, dtype=th.long))
    beta = policy.cbd_beta
    policy.cbd_beta = 0.0
    try:
        _, _, pi_entropy = policy.evaluate_actions(obs, th.zeros(8, dtype=th.long))
        pi_probs = policy.get_distribution(obs).distribution.probs
    finally:
        policy.cbd_beta = beta
    assert entropy is not None and th.equal(entropy, pi_entropy)
    b_probs = policy.get_distribution(obs).distribution.probs
    b_entropy = -(b_probs * b_probs.log()).sum(-1)
    assert not th.allclose(entropy, b_entropy), "b's entropy would be a different bonus"
    assert not th.allclose(pi_probs, b_probs)


def test_sac_blend_matches_eqs_15_16(sac: CBDSAC) -> None:
    obs = th.as_tensor(sample_obs("Pendulum-v1"))
    actor = sac.actor
    assert sac.belief_store.fitted and actor.cbd_beta == pytest.approx(BETA)
    mean_b, log_std_b, _ = actor.get_action_dist_params(obs)
    beta, prior_fn = actor.cbd_beta, actor.cbd_prior
    actor.cbd_beta = 0.0
    try:
        mean_pi, log_std_pi, _ = actor.get_action_dist_params(obs)
    finally:
        actor.cbd_beta = beta
    mu_k, var_k = (
        th.as_tensor(x) for x in sac.belief_store.prior(sac.belief_store.categorize(obs.numpy()))
    )
    assert prior_fn is not None
    assert th.allclose(mean_b, (1 - BETA) * mean_pi + BETA * mu_k, atol=1e-6)
    var_b = (1 - BETA) * th.exp(2 * log_std_pi) + BETA * var_k
    assert th.allclose(th.exp(2 * log_std_b), var_b, rtol=1e-5)
    assert th.isfinite(log_std_b).all() and (log_std_b.exp() > 0).all()


def test_sac_log_prob_finite_actions_bounded_gradients_through_actor(sac: CBDSAC) -> None:
    obs = th.as_tensor(sample_obs("Pendulum-v1"))
    actions, log_prob = sac.actor.action_log_prob(obs)
    assert th.isfinite(log_prob).all()
    assert (actions.abs() <= 1).all()  # squashed; the env gets them rescaled to [-2, 2]
    log_prob.sum().backward()
    for name in ("mu", "log_std"):
        grad = getattr(sac.actor, name).weight.grad
        assert grad is not None and th.isfinite(grad).all() and grad.abs().sum() > 0
    sac.actor.zero_grad()
    env_actions, _ = sac.predict(obs.numpy(), deterministic=True)
    assert (np.abs(env_actions) <= 2.0).all()


@pytest.mark.parametrize("smoothing", SMOOTHINGS)
def test_dqn_target_is_an_expectation_over_b(smoothing: str) -> None:
    model = CBDDQN(
        "MlpPolicy",
        "CartPole-v1",
        learning_starts=50,
        policy_kwargs={"net_arch": [16]},
        smoothing=smoothing,
        temperature=0.5,
        seed=0,
        **CBD,
    ).learn(120)
    obs = th.as_tensor(sample_obs("CartPole-v1"))
    with th.no_grad():
        q = model.q_net_target(obs)
        got = model._next_value(q, obs, BETA)
    prior = th.as_tensor(model.belief_store.prior(model.belief_store.categorize(obs.numpy())))
    kwargs: dict[str, Any] = {}
    if smoothing == "bayesian":
        kwargs["prior_mean"] = 0.5 * prior.log()
    q_dist = smooth(smoothing, q, 0.5, **kwargs)
    b = (1 - BETA) * q_dist + BETA * prior
    assert th.allclose(b.sum(-1), th.ones(len(obs)), atol=1e-6) and (b >= 0).all()
    assert th.allclose(got, (b * q).sum(-1), atol=1e-5)
    if smoothing == "bayesian":
        # b ∝ P_k · exp(Q/τ) before the β-mixture.
        expected = prior * th.exp((q - q.max(-1, keepdim=True).values) / 0.5)
        assert th.allclose(q_dist, expected / expected.sum(-1, keepdim=True), atol=1e-5)
