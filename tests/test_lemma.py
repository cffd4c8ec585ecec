"""Lemma 4.2 and Lemma B.1 on a small random tabular MDP."""

from __future__ import annotations

import numpy as np
import torch

from cbd_wrappers import expected_value, softmax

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
