"""Each equation against values computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cbd_wrappers import (
    ConstantSchedule,
    CosineSchedule,
    ExponentialSchedule,
    FrequencyBelief,
    GaussianBelief,
    LinearSchedule,
    bayesian,
    clipped_max,
    clipped_softmax,
    gaussian_posterior,
    greedy,
    make_schedule,
    smooth,
    softmax,
)


# ---------------------------------------------------------------- Prop. 4.6
def test_frequency_prior_with_dirichlet_smoothing():
    b = FrequencyBelief(n_categories=2, n_actions=3, alpha0=0.5)
    # category 0 sees actions 0, 1, 1, 1; category 1 sees nothing.
    b.update(np.array([0, 0, 0, 0]), np.array([0, 1, 1, 1]))
    p = b.prior(np.array([0, 1]))
    # (f + α0) / (Σf + A α0) = (1.5, 3.5, 0.5) / 5.5 ; unseen category: uniform 1/3.
    np.testing.assert_allclose(p[0], [1.5 / 5.5, 3.5 / 5.5, 0.5 / 5.5], rtol=1e-6)
    np.testing.assert_allclose(p[1], [1 / 3, 1 / 3, 1 / 3], rtol=1e-6)
    assert p.dtype == np.float32


def test_frequency_forgetting_matches_hand_value_and_is_batch_invariant():
    b = FrequencyBelief(1, 2, alpha0=1.0, decay=0.5)
    b.update(np.array([0, 0]), np.array([0, 1]))  # counts: a0 = 0.5, a1 = 1
    b.update(np.array([0]), np.array([1]))  # counts: a0 = 0.25, a1 = 1.5
    np.testing.assert_allclose(b.counts[0], [0.25, 1.5])
    np.testing.assert_allclose(b.prior(np.array([0]))[0], [1.25 / 3.75, 2.5 / 3.75], rtol=1e-6)
    one_by_one = FrequencyBelief(1, 2, alpha0=1.0, decay=0.5)
    for a in (0, 1, 1):
        one_by_one.update(np.array([0]), np.array([a]))
    np.testing.assert_allclose(one_by_one.counts, b.counts)


def test_frequency_rejects_bad_hyperparameters():
    with pytest.raises(ValueError, match="alpha0"):
        FrequencyBelief(1, 2, alpha0=0.0)
    with pytest.raises(ValueError, match="decay"):
        FrequencyBelief(1, 2, decay=1.5)


# ---------------------------------------------------------------- eqs. 10–11
def test_gaussian_posterior_single_round_is_eqs_10_11():
    # μ = (σp² μo + σo² μp)/(σp² + σo²) = (2·3 + 1·1)/3 ; σ² = σp² σo² / (σp² + σo²) = 2/3
    mu, var = gaussian_posterior(prior_mean=1.0, prior_var=2.0, obs_mean=3.0, obs_var=1.0)
    assert float(mu) == pytest.approx(7 / 3)
    assert float(var) == pytest.approx(2 / 3)


def test_gaussian_posterior_with_n_observations_is_table_2_row():
    # σ² = (1/σp² + n/σo²)^-1 = 1/(0.5 + 4); μ = σ² (μp/σp² + n x̄/σo²) = (0.5 + 12)/4.5
    mu, var = gaussian_posterior(1.0, 2.0, obs_mean=3.0, obs_var=1.0, n=4)
    assert float(var) == pytest.approx(1 / 4.5)
    assert float(mu) == pytest.approx(12.5 / 4.5)


def test_gaussian_belief_posterior_predictive_by_hand():
    b = GaussianBelief(
        n_categories=2, action_dim=2, prior_mean=0.0, prior_var=4.0, var_floor=1e-3, prior_count=1
    )
    # category 1 sees three 2-D actions
    acts = np.array([[1.0, -2.0], [2.0, -2.0], [3.0, -2.0]])
    b.update(np.array([1, 1, 1]), acts)
    mean, var = b.prior(np.array([0, 1]))
    # within-category variance, shrunk to the prior by one pseudo-action of variance 4:
    # dim 0: M2 = 2, s² = (4 + 2)/(1 + 3) = 1.5 ; dim 1: M2 = 0, s² = 4/4 = 1
    # posterior over the mean: var = 1/(1/4 + 3/s²), mean = var·(Σa/s²)
    post_var0, post_var1 = 1 / (0.25 + 3 / 1.5), 1 / (0.25 + 3 / 1.0)
    post_mean0, post_mean1 = post_var0 * (6.0 / 1.5), post_var1 * (-6.0 / 1.0)
    np.testing.assert_allclose(mean[1], [post_mean0, post_mean1], rtol=1e-5)
    np.testing.assert_allclose(var[1], [post_var0 + 1.5, post_var1 + 1.0], rtol=1e-5)
    # an unseen category keeps the base prior: N(0, 4) plus the prior spread 4 -> predictive 8
    np.testing.assert_allclose(mean[0], [0.0, 0.0])
    np.testing.assert_allclose(var[0], [8.0, 8.0], rtol=1e-6)


def test_gaussian_forgetting_bounds_the_evidence():
    b = GaussianBelief(1, 1, prior_var=1.0, var_floor=1e-2, decay=0.9)
    for _ in range(50):
        b.update(np.zeros(100, dtype=np.int64), np.full((100, 1), 0.5))
    # effective n = Σ 0.9^i < 1/(1-0.9) = 10, so the posterior variance stays >= s²/10
    assert b.n[0] < 10.0 + 1e-9
    _, post_var = b.posterior()
    assert post_var[0, 0] >= 1e-2 / 10.0 * 0.99


# ---------------------------------------------------------------- Table 2
Q = torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)


def test_softmax_by_hand():
    e = [math.exp(1.0), math.exp(2.0), math.exp(4.0)]
    np.testing.assert_allclose(softmax(Q)[0].numpy(), [x / sum(e) for x in e])
    e2 = [math.exp(0.5), math.exp(1.0), math.exp(2.0)]
    np.testing.assert_allclose(softmax(Q, tau=2.0)[0].numpy(), [x / sum(e2) for x in e2])


def test_clipped_max_by_hand():
    np.testing.assert_allclose(clipped_max(Q, tau=0.3)[0].numpy(), [0.15, 0.15, 0.7])


def test_clipped_softmax_by_hand():
    # the top-2 set I = {1, 2}: e^{βQ} / Σ_I with β = 0.5
    p = clipped_softmax(Q, k=2, inv_temp=0.5)[0].numpy()
    z = math.exp(1.0) + math.exp(2.0)
    np.testing.assert_allclose(p, [0.0, math.exp(1.0) / z, math.exp(2.0) / z])


def test_bayesian_by_hand():
    # posterior of action means: prior N(0, 1), two rewards summing to 2 with noise 1
    # σ² = 1/(1 + 2) ; μ = σ²(0 + 2/1) = 2/3 for action 0 ; action 1, 2: n = 0 -> μ = prior 0
    n = torch.tensor([[2.0, 0.0, 0.0]], dtype=torch.float64)
    rsum = torch.tensor([[2.0, 0.0, 0.0]], dtype=torch.float64)
    p = bayesian(Q, prior_mean=0.0, prior_var=1.0, reward_sum=rsum, n=n, obs_var=1.0)
    adj = [1.0 + 2 / 3, 2.0, 4.0]
    e = [math.exp(x) for x in adj]
    np.testing.assert_allclose(p[0].numpy(), [x / sum(e) for x in e])
    # with no rewards the shift is the prior mean itself (Table 2's Q + μ_prior)
    mu = torch.tensor([[0.0, math.log(2.0), 0.0]], dtype=torch.float64)
    p = bayesian(Q, prior_mean=mu)[0].numpy()
    e = [math.exp(1.0), 2 * math.exp(2.0), math.exp(4.0)]
    np.testing.assert_allclose(p, [x / sum(e) for x in e])


def test_smooth_dispatch_and_greedy():
    np.testing.assert_array_equal(greedy(Q)[0].numpy(), [0, 0, 1])
    np.testing.assert_array_equal(smooth("max", Q).numpy(), greedy(Q).numpy())
    np.testing.assert_allclose(smooth("softmax", Q, 2.0).numpy(), softmax(Q, 2.0).numpy())
    np.testing.assert_allclose(
        smooth("clipped_softmax", Q, temperature=2.0, top_k=2).numpy(),
        clipped_softmax(Q, 2, 0.5).numpy(),
    )
    with pytest.raises(ValueError, match="unknown smoothing"):
        smooth("argmax", Q)
    with pytest.raises(ValueError, match="temperature"):
        softmax(Q, tau=0.0)


def test_low_temperature_tends_to_greedy():
    for tau in (1.0, 0.1, 0.01):
        p = softmax(Q, tau)[0, 2].item()
        assert p >= softmax(Q, 1.0)[0, 2].item()
    assert softmax(Q, 1e-3)[0, 2].item() == pytest.approx(1.0)


# ---------------------------------------------------------------- schedules (Thm. 4.5)
@pytest.mark.parametrize(
    "schedule",
    [
        LinearSchedule(0.0, 0.8, duration=100),
        LinearSchedule(1.0, 0.05, duration=100),
        CosineSchedule(0.1, 0.9, duration=100),
        ExponentialSchedule(0.0, 0.5, time_constant=20),
        ConstantSchedule(0.3),
    ],
)
def test_schedules_are_monotone_with_the_right_limit(schedule):
    values = np.array([schedule(t) for t in range(0, 2_000, 7)])
    diffs = np.diff(values)
    assert (diffs >= -1e-12).all() or (diffs <= 1e-12).all()
    assert schedule(10**9) == pytest.approx(schedule.limit, abs=1e-9)
    assert schedule(0) == pytest.approx(schedule.start)


def test_schedule_hand_values_and_errors():
    assert LinearSchedule(0.0, 1.0, duration=10)(2.5) == pytest.approx(0.25)
    assert CosineSchedule(0.0, 1.0, duration=10)(5) == pytest.approx(0.5)
    assert ExponentialSchedule(1.0, 0.0, time_constant=2)(2) == pytest.approx(math.exp(-1))
    assert make_schedule("exponential", 0.0, 1.0, 100)(20) == pytest.approx(1 - math.exp(-1))
    with pytest.raises(ValueError, match="duration"):
        LinearSchedule(0.0, 1.0, duration=0)
    with pytest.raises(ValueError, match="finite"):
        LinearSchedule(float("nan"), 1.0, duration=1)
    with pytest.raises(ValueError, match="unknown schedule"):
        make_schedule("step", 0, 1, 10)
