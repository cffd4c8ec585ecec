"""Lemma 4.2 and Lemma B.1 on small tabular MDPs, for the smoothing alone and for CBDQ's b."""

from __future__ import annotations

import numpy as np
import torch

from cbd_wrappers import expected_value, softmax
from cbd_wrappers.preference import discrete_preference

GAMMA = 0.9


def random_mdp(seed: int = 0, n_states: int = 6, n_actions: int = 3):
    rng = np.random.default_rng(seed)
    transitions = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))  # (S, A, S')
    rewards = rng.uniform(0.0, 1.0, size=(n_states, n_actions))
    return torch.tensor(transitions), torch.tensor(rewards)


def value_iteration(p: torch.Tensor, r: torch.Tensor, iters: int = 2_000) -> torch.Tensor:
    q = torch.zeros_like(r)
    for _ in range(iters):
        q = r + GAMMA * p @ q.max(dim=1).values
    return q


def smoothed_backup(p: torch.Tensor, r: torch.Tensor, q: torch.Tensor, tau: float):
    v = expected_value(q, softmax(q, tau))  # Σ_a q(a|s') Q(s', a)
    return r + GAMMA * p @ v


def test_growing_inverse_temperature_converges_to_q_star():
    p, r = random_mdp()
    q_star = value_iteration(p, r)
    q = torch.zeros_like(r)
    errors = []
    for t in range(1, 600):
        q = smoothed_backup(p, r, q, tau=1.0 / t)  # inverse temperature t -> ∞ (eq. 5)
        errors.append((q - q_star).abs().max().item())
    assert errors[-1] < 1e-4
    assert errors[-1] < errors[50] < errors[0]


def test_fixed_temperature_settles_at_or_below_q_star():
    p, r = random_mdp(seed=3)
    q_star = value_iteration(p, r)
    q = torch.zeros_like(r)
    for _ in range(600):
        q_next = smoothed_backup(p, r, q, tau=0.5)
        assert (q_next <= q_star + 1e-9).all()  # Jensen (Lemma B.1): Σ q Q <= max Q
        q = q_next
    settled = smoothed_backup(p, r, q, tau=0.5)
    assert (settled - q).abs().max() < 1e-8  # a fixed point
    assert (q_star - q).max() > 1e-3  # strictly below: a fixed temperature is not greedy


# CBDQ's operator: (T Q)(s, a) = r(s, a) + γ Σ_s' p(s'|s, a) Σ_a' b(a'|s') Q(s', a'), with
# b = (1 − β) q + β P_k from cbd_wrappers.preference (the functions cbd_dqn.py calls). Each state
# is its own category here, so P_k is one row per state.


def cbd_backup(p, r, q, prior, beta, smoothing="max", temperature=1.0):
    b = discrete_preference(q, prior, beta, smoothing, temperature)
    return r + GAMMA * p @ expected_value(q, b)


def beliefs(seed: int, n_states: int = 6, n_actions: int = 3) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.tensor(rng.dirichlet(np.ones(n_actions), size=n_states))


def policy_q(p, r, policy):
    """Q^π by solving (I − γ P_π) Q = r exactly, with P_π[(s,a),(s',a')] = p(s'|s,a) π(a'|s')."""
    n_states, n_actions = r.shape
    p_pi = (p[:, :, :, None] * policy[None, None, :, :]).reshape(n_states * n_actions, -1)
    eye = torch.eye(n_states * n_actions, dtype=r.dtype)
    return torch.linalg.solve(eye - GAMMA * p_pi, r.reshape(-1)).reshape(n_states, n_actions)


def test_beta_and_temperature_to_zero_give_the_bellman_optimality_operator():
    """Lemma 4.2's condition max_a b → 1 holds when both β → 0 and the temperature → 0."""
    p, r = random_mdp(seed=1)
    prior = beliefs(1)
    q = torch.tensor(np.random.default_rng(2).normal(size=r.shape))
    optimal = r + GAMMA * p @ q.max(dim=1).values
    gaps = [
        (cbd_backup(p, r, q, prior, beta=x, smoothing="softmax", temperature=x) - optimal)
        .abs()
        .max()
        for x in (0.5, 0.1, 0.01, 1e-4)
    ]
    assert all(a > b for a, b in zip(gaps, gaps[1:], strict=False)) and gaps[-1] < 1e-3
    # Iterated with β_t = τ_t = 1/t the operator converges to Q*.
    q_star = value_iteration(p, r)
    q = torch.zeros_like(r)
    for t in range(1, 800):
        q = cbd_backup(p, r, q, prior, beta=1.0 / t, smoothing="softmax", temperature=1.0 / t)
    assert (q - q_star).abs().max() < 0.05


def test_positive_beta_star_converges_to_the_mixed_policy_q_below_q_star():
    """β* > 0 (greedy q): the fixed point is Q of (1 − β*)·greedy + β*·P_k, strictly below Q*."""
    p, r = random_mdp(seed=4)
    prior, beta = beliefs(4), 0.3
    q = torch.zeros_like(r)
    for _ in range(1_000):
        q = cbd_backup(p, r, q, prior, beta)
    assert (cbd_backup(p, r, q, prior, beta) - q).abs().max() < 1e-10  # a fixed point
    greedy = torch.nn.functional.one_hot(q.argmax(dim=1), r.shape[1]).to(r.dtype)
    mixed = (1 - beta) * greedy + beta * prior
    torch.testing.assert_close(q, policy_q(p, r, mixed), rtol=0, atol=1e-9)
    q_star = value_iteration(p, r)
    assert (q <= q_star + 1e-9).all() and (q_star - q).max() > 0.05


def test_one_state_mdp_by_hand():
    """One state, rewards (1, 0), P_k = (½, ½): V = (1 − β/2)/(1 − γ) against V* = 1/(1 − γ)."""
    p = torch.ones(1, 2, 1, dtype=torch.float64)
    r = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    prior = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    for beta in (0.0, 0.2, 0.6):
        q = torch.zeros_like(r)
        for _ in range(800):
            q = cbd_backup(p, r, q, prior, beta)
        v = (1 - beta / 2) / (1 - GAMMA)
        torch.testing.assert_close(q, r + GAMMA * v, rtol=0, atol=1e-9)
    torch.testing.assert_close(value_iteration(p, r), r + GAMMA / (1 - GAMMA), rtol=0, atol=1e-9)
