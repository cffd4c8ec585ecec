"""Smoothed Bellman operator (§4.1, Table 2): distributions q(a|s') over actions from Q-values.

Each strategy maps ``q_values`` of shape (B, A) to probabilities of shape (B, A) whose rows sum
to 1. They are stable for any finite input (the max is subtracted; ties and ±1e6 are fine). As
the temperature goes to 0 (inverse temperature to ∞) softmax tends to the greedy one-hot
distribution.

Lemma 4.2 (the smoothed operator converges to Q*) needs ``max_a b(a|s') -> 1`` for the whole
belief-preference distribution b = (1 − β) q + β P_k (eq. 7), not for q alone: the temperature
→ 0 *and* β → 0. With a limit β* > 0, CBDQ's target Σ_a b(a|s') Q(s', a) backs up the mixed
policy (1 − β*)·greedy + β*·P_k; its fixed point is that policy's Q, which lies below Q* wherever
P_k puts mass on a suboptimal action. ``tests/test_lemma.py`` checks both cases on tabular MDPs.
"""

from __future__ import annotations

import torch

SMOOTHINGS = ("max", "softmax", "clipped_max", "clipped_softmax", "bayesian")


def greedy(q_values: torch.Tensor) -> torch.Tensor:
    """The max of the classical Bellman operator as a one-hot distribution (ties: first index).

    Example:
        >>> greedy(torch.tensor([[1.0, 3.0, 3.0]])).tolist()
        [[0.0, 1.0, 0.0]]
    """
    idx = q_values.argmax(dim=-1, keepdim=True)
    return torch.zeros_like(q_values).scatter_(-1, idx, 1.0)


def softmax(q_values: torch.Tensor, tau: float = 1.0) -> torch.Tensor:
    """Table 2 "Softmax": ``e^{Q/τ} / Σ_b e^{Q_b/τ}`` (τ = 1 is the paper's form).

    Example:
        >>> softmax(torch.tensor([[0.0, 0.0]])).tolist()
        [[0.5, 0.5]]
    """
    if not tau > 0:
        raise ValueError(f"softmax temperature must be > 0, got {tau}")
    return torch.softmax(q_values / tau, dim=-1)


def clipped_max(q_values: torch.Tensor, tau: float = 0.1) -> torch.Tensor:
    """Table 2 "Clipped Max": ``1-τ`` on the argmax, ``τ/(A-1)`` on every other action.

    Example:
        >>> clipped_max(torch.tensor([[1.0, 2.0, 0.0]], dtype=torch.float64), tau=0.2).tolist()
        [[0.1, 0.8, 0.1]]
    """
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"clipped_max tau must be in [0, 1], got {tau}")
    n_actions = q_values.shape[-1]
    if n_actions == 1:
        return torch.ones_like(q_values)
    probs = torch.full_like(q_values, tau / (n_actions - 1))
    return probs.scatter_(-1, q_values.argmax(dim=-1, keepdim=True), 1.0 - tau)


def clipped_softmax(q_values: torch.Tensor, k: int = 2, inv_temp: float = 1.0) -> torch.Tensor:
    """Table 2 "Clipped Softmax": a softmax with inverse temperature β over the top-k set I.

    Example:
        >>> clipped_softmax(torch.tensor([[0.0, 5.0, 5.0]]), k=2).tolist()
        [[0.0, 0.5, 0.5]]
    """
    if k < 1:
        raise ValueError(f"clipped_softmax needs k >= 1, got {k}")
    if not inv_temp >= 0:
        raise ValueError(f"inverse temperature must be >= 0, got {inv_temp}")
    k = min(int(k), q_values.shape[-1])
    top, idx = q_values.topk(k, dim=-1)
    return torch.zeros_like(q_values).scatter_(-1, idx, torch.softmax(top * inv_temp, dim=-1))


def bayesian(
    q_values: torch.Tensor,
    prior_mean: torch.Tensor | float = 0.0,
    prior_var: torch.Tensor | float = 1.0,
    reward_sum: torch.Tensor | float = 0.0,
    n: torch.Tensor | float = 0.0,
    obs_var: torch.Tensor | float = 1.0,
    inv_temp: float = 1.0,
) -> torch.Tensor:
    """Table 2 "Bayesian Inference": a softmax over Q shifted by a posterior mean per action.

    The posterior over each action's mean reward, from a ``N(prior_mean, prior_var)`` prior and
    ``n`` rewards summing to ``reward_sum`` with noise ``obs_var``, is
    ``σ²_post = (1/σ²_prior + n/σ²_obs)^-1`` and
    ``μ_post = σ²_post (μ_prior/σ²_prior + Σ r_i/σ²_obs)``. (Table 2 prints σ²_prior under the
    sum; dimensional consistency and eq. 10 require σ²_obs there.) Then
    ``Q_adjusted = Q + μ_post`` and ``b = softmax(inv_temp · Q_adjusted)``. With ``n = 0`` the
    shift is ``prior_mean``, Table 2's first line. All arguments broadcast against (B, A).

    Example:
        >>> bayesian(torch.tensor([[0.0, 0.0]]), prior_mean=torch.tensor([0.0, 1.0]),
        ...          inv_temp=0.0).tolist()
        [[0.5, 0.5]]
    """
    q = q_values
    t = lambda v: torch.as_tensor(v, dtype=q.dtype, device=q.device)
    post_var = 1.0 / (1.0 / t(prior_var) + t(n) / t(obs_var))
    post_mean = post_var * (t(prior_mean) / t(prior_var) + t(reward_sum) / t(obs_var))
    return torch.softmax((q + post_mean) * inv_temp, dim=-1)


def smooth(
    name: str,
    q_values: torch.Tensor,
    temperature: float = 1.0,
    top_k: int = 2,
    prior_mean: torch.Tensor | float = 0.0,
) -> torch.Tensor:
    """Dispatch by name, with one temperature knob for every strategy.

    ``temperature`` is τ for ``softmax`` and ``clipped_max``, and 1/β for ``clipped_softmax`` and
    ``bayesian``.

    Example:
        >>> smooth("max", torch.tensor([[0.0, 1.0]])).tolist()
        [[0.0, 1.0]]
    """
    if name == "max":
        return greedy(q_values)
    if name == "softmax":
        return softmax(q_values, temperature)
    if name == "clipped_max":
        return clipped_max(q_values, temperature)
    if name in ("clipped_softmax", "bayesian"):
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        if name == "clipped_softmax":
            return clipped_softmax(q_values, top_k, 1.0 / temperature)
        return bayesian(q_values, prior_mean=prior_mean, inv_temp=1.0 / temperature)
    raise ValueError(f"unknown smoothing {name!r}; choose one of {SMOOTHINGS}")


def expected_value(q_values: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:
    """Σ_a probs(a) Q(a): the smoothed replacement for ``max_a Q``. (B, A) -> (B,)."""
    return (probs * q_values).sum(dim=-1)
