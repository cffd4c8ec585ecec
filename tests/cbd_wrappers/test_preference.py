"""Eq. 7 (the belief-preference distribution b) against hand-computed values and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cbd_wrappers.preference import (
    LOG_STD_FLOOR,
    categorical_entropy,
    discrete_preference,
    gaussian_preference,
    log_tanh_jacobian,
    mixture_log_probs,
    mixture_probs,
    sample_categorical,
    sample_squashed,
    squashed_log_prob,
)

# ---------------------------------------------------------------- hand-computed values


def test_mixture_probs_by_hand() -> None:
    pi = torch.tensor([[0.7, 0.2, 0.1]], dtype=torch.float64)
    prior = torch.tensor([[0.1, 0.3, 0.6]], dtype=torch.float64)
    # 0.75·(0.7, 0.2, 0.1) + 0.25·(0.1, 0.3, 0.6) = (0.55, 0.225, 0.225)
    out = mixture_probs(pi, prior, 0.25)
    np.testing.assert_allclose(out.numpy(), [[0.55, 0.225, 0.225]], rtol=1e-12)


def test_mixture_per_row_beta_by_hand() -> None:
    pi = torch.tensor([[1.0, 0.0], [1.0, 0.0]], dtype=torch.float64)
    prior = torch.tensor([[0.5, 0.5], [0.5, 0.5]], dtype=torch.float64)
    out = mixture_probs(pi, prior, torch.tensor([0.0, 0.5], dtype=torch.float64))
    np.testing.assert_allclose(out.numpy(), [[1.0, 0.0], [0.75, 0.25]])
    log_out = mixture_log_probs(pi.log(), prior.log(), torch.tensor([0.0, 0.5]))
    np.testing.assert_allclose(log_out.exp().numpy(), [[1.0, 0.0], [0.75, 0.25]])


def test_discrete_preference_max_and_bayesian_by_hand() -> None:
    q = torch.tensor([[1.0, 3.0, 2.0]], dtype=torch.float64)
    prior = torch.tensor([[0.5, 0.25, 0.25]], dtype=torch.float64)
    # max: q is one-hot on action 1; b = 0.6·(0, 1, 0) + 0.4·prior = (0.2, 0.7, 0.1)
    out = discrete_preference(q, prior, 0.4, "max")
    np.testing.assert_allclose(out.numpy(), [[0.2, 0.7, 0.1]], rtol=1e-12)
    # bayesian at τ = 1 and β = 0: q ∝ P_k(a)·e^{Q(a)} = (0.5e, 0.25e³, 0.25e²)
    w = np.array([0.5 * math.e, 0.25 * math.e**3, 0.25 * math.e**2])
    out = discrete_preference(q, prior, 0.0, "bayesian", temperature=1.0)
    np.testing.assert_allclose(out.numpy(), [w / w.sum()], rtol=1e-12)
    # No store: the bayesian prior is uniform, i.e. a plain softmax.
    out = discrete_preference(q, None, 0.3, "bayesian", temperature=1.0)
    np.testing.assert_allclose(out.numpy(), torch.softmax(q, 1).numpy(), rtol=1e-12)


def test_sample_categorical_by_hand() -> None:
    probs = torch.tensor([[0.2, 0.3, 0.5]] * 4)
    u = torch.tensor([0.0, 0.19, 0.2, 0.999])
    assert sample_categorical(probs, u).tolist() == [0, 0, 1, 2]
    # unnormalised rows are scaled by their total
    assert sample_categorical(torch.tensor([[2.0, 2.0]]), torch.tensor([0.6])).tolist() == [1]


def test_sample_categorical_frequencies() -> None:
    probs = torch.tensor([[0.1, 0.6, 0.3]]).expand(200_000, 3)
    u = torch.from_numpy(np.random.default_rng(0).random(200_000))
    counts = np.bincount(sample_categorical(probs, u).numpy(), minlength=3) / 200_000
    np.testing.assert_allclose(counts, [0.1, 0.6, 0.3], atol=0.005)


def test_categorical_entropy_by_hand() -> None:
    log_p = torch.log(torch.tensor([[0.5, 0.25, 0.25], [1.0, 0.0, 0.0]], dtype=torch.float64))
    # 0.5 ln 2 + 2·0.25 ln 4 = 1.5 ln 2; a one-hot row has 0 (0·log 0 = 0, no NaN).
    np.testing.assert_allclose(categorical_entropy(log_p).numpy(), [1.5 * math.log(2), 0.0])


def test_gaussian_preference_by_hand() -> None:
    mean_pi = torch.tensor([[1.0, -1.0]], dtype=torch.float64)
    log_std_pi = torch.log(torch.tensor([[2.0, 0.5]], dtype=torch.float64))
    prior_mean = torch.tensor([[3.0, 0.0]], dtype=torch.float64)
    prior_var = torch.tensor([[1.0, 0.75]], dtype=torch.float64)
    mean, log_std = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, 0.25)
    # μ = 0.75·(1, −1) + 0.25·(3, 0) = (1.5, −0.75)
    # σ² = 0.75·(4, 0.25) + 0.25·(1, 0.75) = (3.25, 0.375)
    np.testing.assert_allclose(mean.numpy(), [[1.5, -0.75]], rtol=1e-12)
    np.testing.assert_allclose(torch.exp(2 * log_std).numpy(), [[3.25, 0.375]], rtol=1e-12)


def test_gaussian_preference_gradients_reach_the_policy_only() -> None:
    mean_pi = torch.tensor([[0.5]], requires_grad=True)
    log_std_pi = torch.tensor([[0.0]], requires_grad=True)
    prior_mean = torch.tensor([[1.0]], requires_grad=True)
    prior_var = torch.tensor([[2.0]], requires_grad=True)
    mean, log_std = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, 0.5)
    (mean + log_std).sum().backward()
    assert prior_mean.grad is None and prior_var.grad is None
    # dμ/dμ_π = 1 − β; d log σ_b / d log σ_π = (1 − β)σ²_π / σ²_b = 0.5 / 1.5
    assert mean_pi.grad is not None and log_std_pi.grad is not None
    np.testing.assert_allclose(mean_pi.grad.item(), 0.5)
    np.testing.assert_allclose(log_std_pi.grad.item(), 1 / 3, rtol=1e-6)


def test_degenerate_belief_is_floored_without_nan() -> None:
    mean_pi = torch.zeros(1, 1, requires_grad=True)
    log_std_pi = torch.zeros(1, 1, requires_grad=True)
    _, log_std = gaussian_preference(mean_pi, log_std_pi, torch.zeros(1, 1), torch.zeros(1, 1), 1.0)
    assert log_std.item() == LOG_STD_FLOOR
    log_std.sum().backward()
    assert log_std_pi.grad is not None and torch.isfinite(log_std_pi.grad).all()


def test_squashed_log_prob_by_hand() -> None:
    u = torch.tensor([[0.5]], dtype=torch.float64)
    mean = torch.tensor([[0.0]], dtype=torch.float64)
    log_std = torch.tensor([[math.log(2.0)]], dtype=torch.float64)
    scale = 3.0
    # log N(0.5; 0, 4) − log(3·(1 − tanh²0.5))
    log_normal = -0.5 * (0.25 / 4) - math.log(2.0) - 0.5 * math.log(2 * math.pi)
    expected = log_normal - math.log(scale * (1 - math.tanh(0.5) ** 2))
    assert squashed_log_prob(u, mean, log_std, scale).item() == pytest.approx(expected, rel=1e-12)


def test_log_tanh_jacobian_is_exact_where_the_epsilon_form_is_biased() -> None:
    u = torch.tensor([0.0, 1.0, 10.0, -30.0], dtype=torch.float64)
    exact = torch.log(1 - torch.tanh(u[:2]) ** 2)
    np.testing.assert_allclose(log_tanh_jacobian(u[:2]).numpy(), exact.numpy(), rtol=1e-12)
    # 1 − tanh²(10) = 4e^{−20}/(1 + e^{−20})²: log = log 4 − 20 − 2 log1p(e^{−20})
    expected = math.log(4) - 20 - 2 * math.log1p(math.exp(-20))
    assert log_tanh_jacobian(u)[2].item() == pytest.approx(expected, abs=1e-12)
    assert torch.isfinite(log_tanh_jacobian(u)).all()


def test_sample_squashed_matches_its_log_prob_and_bounds() -> None:
    torch.manual_seed(0)
    mean, log_std = torch.randn(5, 3), torch.randn(5, 3) * 0.3
    noise = torch.randn(5, 3)
    scale, bias = torch.tensor([1.0, 2.0, 0.5]), torch.tensor([0.0, 1.0, -1.0])
    action, log_prob, mean_action = sample_squashed(mean, log_std, scale, bias, noise)
    u = mean + log_std.exp() * noise
    torch.testing.assert_close(action, torch.tanh(u) * scale + bias)
    torch.testing.assert_close(log_prob, squashed_log_prob(u, mean, log_std, scale))
    torch.testing.assert_close(mean_action, torch.tanh(mean) * scale + bias)
    assert bool(((action >= bias - scale) & (action <= bias + scale)).all())


def test_squashed_density_integrates_to_one() -> None:
    # 1-D: ∫ b(a) da over (−2, 2) for scale 2, by the trapezoid rule on a fine grid.
    a = torch.linspace(-2 + 1e-9, 2 - 1e-9, 400_001, dtype=torch.float64)[:, None]
    u = torch.atanh(a / 2)
    mean = torch.full_like(u, 0.3)
    log_std = torch.full_like(u, math.log(0.8))
    density = squashed_log_prob(u, mean, log_std, 2.0).exp().squeeze(1)
    assert torch.trapezoid(density, a.squeeze(1)).item() == pytest.approx(1.0, abs=1e-4)


def test_bad_beta_is_refused() -> None:
    pi = torch.tensor([[0.5, 0.5]])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        mixture_probs(pi, pi, 1.5)
    with pytest.raises(ValueError, match="one value per row"):
        mixture_probs(pi, pi, torch.tensor([0.1, 0.2]))


# ---------------------------------------------------------------- properties (hypothesis)

batch_sizes = st.integers(1, 6)
n_actions = st.integers(1, 7)


@st.composite
def distributions(draw: st.DrawFn) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    b, a = draw(batch_sizes), draw(n_actions)
    weights = st.floats(1e-6, 1.0, allow_nan=False)
    pi = torch.from_numpy(draw(arrays(np.float64, (b, a), elements=weights)))
    prior = torch.from_numpy(draw(arrays(np.float64, (b, a), elements=weights)))
    beta = torch.from_numpy(draw(arrays(np.float64, (b,), elements=st.floats(0.0, 1.0))))
    return pi / pi.sum(1, keepdim=True), prior / prior.sum(1, keepdim=True), beta


@settings(max_examples=200, deadline=None)
@given(distributions())
def test_rows_sum_to_one(case: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> None:
    pi, prior, beta = case
    out = mixture_probs(pi, prior, beta)
    assert bool((out >= 0).all())
    np.testing.assert_allclose(out.sum(1).numpy(), 1.0, rtol=1e-12)


@settings(max_examples=200, deadline=None)
@given(distributions())
def test_beta_ends_are_exact(case: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> None:
    pi, prior, _ = case
    assert torch.equal(mixture_probs(pi, prior, 0.0), pi)
    assert torch.equal(mixture_probs(pi, prior, 1.0), prior)
    assert torch.equal(mixture_log_probs(pi.log(), prior.log(), 0.0), pi.log())
    assert torch.equal(mixture_log_probs(pi.log(), prior.log(), 1.0), prior.log())


@settings(max_examples=200, deadline=None)
@given(distributions())
def test_log_space_is_log_of_probability_space(
    case: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
) -> None:
    pi, prior, beta = case
    log_out = mixture_log_probs(pi.log(), prior.log(), beta)
    np.testing.assert_allclose(
        log_out.numpy(), mixture_probs(pi, prior, beta).log().numpy(), rtol=1e-9, atol=1e-12
    )


@settings(max_examples=100, deadline=None)
@given(batch_sizes, st.integers(1, 4), st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_gaussian_blend_moments_and_exact_ends(b: int, d: int, beta: float, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    mean_pi = torch.randn(b, d, generator=g, dtype=torch.float64)
    log_std_pi = torch.randn(b, d, generator=g, dtype=torch.float64).clamp(-5, 2)
    prior_mean = torch.randn(b, d, generator=g, dtype=torch.float64)
    prior_var = torch.rand(b, d, generator=g, dtype=torch.float64) + 1e-2
    mean, log_std = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, beta)
    var_pi = torch.exp(2 * log_std_pi)
    torch.testing.assert_close(mean, (1 - beta) * mean_pi + beta * prior_mean)
    torch.testing.assert_close(torch.exp(2 * log_std), (1 - beta) * var_pi + beta * prior_var)
    m0, s0 = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, 0.0)
    assert torch.equal(m0, mean_pi) and torch.equal(s0, log_std_pi)
    m1, s1 = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, 1.0)
    assert torch.equal(m1, prior_mean)
    assert torch.equal(s1, 0.5 * torch.log(prior_var))


@settings(max_examples=100, deadline=None)
@given(distributions())
def test_entropy_is_bounded(case: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> None:
    pi, prior, beta = case
    h = categorical_entropy(mixture_log_probs(pi.log(), prior.log(), beta))
    assert bool((h >= -1e-12).all()) and bool((h <= math.log(pi.shape[1]) + 1e-9).all())


def test_gaussian_blend_per_row_beta_is_exact_at_both_ends() -> None:
    g = torch.Generator().manual_seed(3)
    mean_pi, log_std_pi = torch.randn(6, 3, generator=g), torch.randn(6, 3, generator=g)
    prior_mean, prior_var = torch.randn(6, 3, generator=g), torch.rand(6, 3, generator=g) + 0.1
    beta = torch.tensor([0.0, 1.0, 0.5, 0.0, 1.0, 0.25])
    mean, log_std = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, beta)
    zero, one = beta == 0, beta == 1
    assert torch.equal(mean[zero], mean_pi[zero]) and torch.equal(log_std[zero], log_std_pi[zero])
    assert torch.equal(mean[one], prior_mean[one])
    assert torch.equal(log_std[one], 0.5 * torch.log(prior_var[one]))
    # the middle rows by hand: μ = (1 − β)μ_π + βμ_k, σ² = (1 − β)σ²_π + βσ²_k
    b = beta[2:3, None]
    var = (1 - b) * torch.exp(2 * log_std_pi[2:3]) + b * prior_var[2:3]
    torch.testing.assert_close(mean[2:3], (1 - b) * mean_pi[2:3] + b * prior_mean[2:3])
    torch.testing.assert_close(log_std[2:3], 0.5 * torch.log(var))
