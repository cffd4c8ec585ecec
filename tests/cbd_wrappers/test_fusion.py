"""Evidence-weighted β_k and the Gaussian precision-weighted product (preference.py, §7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cbd_wrappers.beliefs import FrequencyBelief
from cbd_wrappers.preference import (
    EVIDENCE_N0,
    LOG_STD_FLOOR,
    evidence_beta,
    fuse_beta,
    gaussian_precision_product,
    gaussian_preference,
    mixture_log_probs,
    mixture_probs,
)

# ---------------------------------------------------------------- β_k by hand


def test_evidence_beta_by_hand() -> None:
    n = np.array([0.0, 4.0, 12.0, math.inf])
    # β·n/(n + n₀) with β = 0.5, n₀ = 4: 0, 0.5·4/8 = 0.25, 0.5·12/16 = 0.375, 0.5 (n = ∞)
    assert evidence_beta(0.5, n, n0=4.0).tolist() == [0.0, 0.25, 0.375, 0.5]
    out = evidence_beta(0.5, torch.tensor(n, dtype=torch.float64), n0=4.0)
    assert isinstance(out, torch.Tensor) and out.tolist() == [0.0, 0.25, 0.375, 0.5]
    # One β per row.
    per_row = evidence_beta(np.array([1.0, 0.5]), np.array([4.0, 4.0]), n0=4.0)
    assert per_row.tolist() == [0.5, 0.25]
    # Integers become float32 tensors; the default n₀ is 10: 0.5·10/20 = 0.25.
    ints = evidence_beta(torch.tensor(0.5), torch.tensor([10]))
    assert ints.dtype == torch.float32 and ints.tolist() == [0.25] and EVIDENCE_N0 == 10.0


def test_fuse_beta_dispatch() -> None:
    beta = torch.tensor([0.2, 0.4])
    assert fuse_beta(beta) is beta  # fixed: the very object, today's path
    assert fuse_beta(0.3, np.array([1.0]), "fixed") == 0.3
    assert fuse_beta(0.5, np.array([10.0]), "evidence", n0=10.0).tolist() == [0.25]
    with pytest.raises(ValueError, match="fusion"):
        fuse_beta(0.5, np.array([1.0]), "precision")
    with pytest.raises(ValueError, match="evidence"):
        fuse_beta(0.5, None, "evidence")


def test_evidence_beta_refuses_bad_input() -> None:
    for n0 in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="n0"):
            evidence_beta(0.5, np.array([1.0]), n0=n0)
    for bad in (np.array([-1.0]), np.array([math.nan])):
        with pytest.raises(ValueError, match="evidence"):
            evidence_beta(0.5, bad)
        with pytest.raises(ValueError, match="evidence"):
            evidence_beta(0.5, torch.tensor(bad))
    with pytest.raises(ValueError, match="evidence"):
        evidence_beta(0.5, np.ones((2, 1)))
    for beta in (1.5, -0.1, np.array([0.5, 2.0]), torch.tensor([0.5, -1.0])):
        with pytest.raises(ValueError, match="beta"):
            evidence_beta(beta, np.array([1.0, 1.0]))


# ---------------------------------------------------------------- the exact ends


def _case(dtype: torch.dtype, b: int = 16, a: int = 5, d: int = 3):
    g = torch.Generator().manual_seed(0)
    pi = torch.softmax(torch.randn(b, a, generator=g, dtype=dtype), 1)
    prior = torch.softmax(torch.randn(b, a, generator=g, dtype=dtype), 1)
    mean = torch.randn(b, d, generator=g, dtype=dtype)
    log_std = 0.5 * torch.randn(b, d, generator=g, dtype=dtype)
    pm = torch.randn(b, d, generator=g, dtype=dtype)
    pv = torch.rand(b, d, generator=g, dtype=dtype) + 0.05
    return pi, prior, mean, log_std, pm, pv


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_no_evidence_gives_the_policy_exactly(dtype) -> None:
    pi, prior, mean, log_std, pm, pv = _case(dtype)
    beta_k = evidence_beta(0.7, torch.zeros(len(pi), dtype=dtype))
    assert (beta_k == 0).all()
    assert torch.equal(mixture_probs(pi, prior, beta_k), pi)
    assert torch.equal(mixture_log_probs(pi.log(), prior.log(), beta_k), pi.log())
    for blend in ("moment", "precision"):
        m, s = gaussian_preference(mean, log_std, pm, pv, beta_k, blend=blend)
        assert torch.equal(m, mean) and torch.equal(s, log_std), blend


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("beta", [0.3, 0.7, 0.123456789, 1.0])
@pytest.mark.parametrize(("evidence", "n0"), [(math.inf, 10.0), (1e30, 1.0), (3.0, 1e-300)])
def test_full_evidence_gives_todays_blend_exactly(dtype, beta, evidence, n0) -> None:
    pi, prior, mean, log_std, pm, pv = _case(dtype)
    n = torch.full((len(pi),), evidence, dtype=torch.float64)
    beta_k = evidence_beta(beta, n.to(dtype), n0=n0)
    assert (beta_k == torch.tensor(beta, dtype=dtype)).all()  # β_k = β_t bit for bit
    # Today's blend at the fixed β_t (a number: the scalar path) ...
    assert torch.equal(mixture_probs(pi, prior, beta_k), mixture_probs(pi, prior, beta))
    fixed = gaussian_preference(mean, log_std, pm, pv, beta)
    evidence_blend = gaussian_preference(mean, log_std, pm, pv, beta_k)
    assert torch.equal(fixed[0], evidence_blend[0]) and torch.equal(fixed[1], evidence_blend[1])
    # ... and, in log space, today's per-row path (its scalar path rounds log(1 − β) in float64
    # and its per-row path log1p(−β) in the tensor's dtype, as before this change).
    per_row = torch.full((len(pi),), beta, dtype=dtype)
    assert torch.equal(
        mixture_log_probs(pi.log(), prior.log(), beta_k),
        mixture_log_probs(pi.log(), prior.log(), per_row),
    )


def test_fixed_fusion_is_the_fixed_path() -> None:
    pi, prior, mean, log_std, pm, pv = _case(torch.float32)
    beta = fuse_beta(0.4, None, "fixed")
    assert torch.equal(mixture_probs(pi, prior, beta), mixture_probs(pi, prior, 0.4))
    out = gaussian_preference(mean, log_std, pm, pv, beta)
    ref = gaussian_preference(mean, log_std, pm, pv, 0.4)
    assert torch.equal(out[0], ref[0]) and torch.equal(out[1], ref[1])


def test_evidence_from_a_belief_reaches_eq_7() -> None:
    belief = FrequencyBelief(n_categories=2, n_actions=2)
    belief.update(np.array([1] * 10), np.array([0] * 10))  # category 1 has 10 pairs, 0 none
    k = np.array([0, 1])
    beta_k = evidence_beta(0.6, torch.as_tensor(belief.evidence()[k]), n0=10.0)
    pi = torch.tensor([[0.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
    prior = torch.as_tensor(belief.prior(k), dtype=torch.float64)  # (1/2, 1/2), (11/12, 1/12)
    # Row 0: β_k = 0, b = π. Row 1: β_k = 0.6·10/20 = 0.3, b = 0.7·(0, 1) + 0.3·(11/12, 1/12).
    b = mixture_probs(pi, prior, beta_k)
    np.testing.assert_allclose(b[0].numpy(), [0.0, 1.0], rtol=0, atol=0)
    np.testing.assert_allclose(b[1].numpy(), [0.3 * 11 / 12, 0.7 + 0.3 / 12], rtol=1e-7)


# ---------------------------------------------------------------- the precision product


def test_precision_product_by_hand() -> None:
    mean_pi = torch.tensor([[1.0]], dtype=torch.float64)
    log_std_pi = torch.tensor([[math.log(2.0)]], dtype=torch.float64)  # σ²_π = 4
    prior_mean = torch.tensor([[3.0]], dtype=torch.float64)
    prior_var = torch.tensor([[1.0]], dtype=torch.float64)
    # β = 0.2: 1/σ² = 0.8/4 + 0.2/1 = 0.4, σ² = 2.5; μ = 2.5·(0.8·1/4 + 0.2·3/1) = 2.0
    # (the belief holds w = 0.2·2.5 = 0.5 of the precision, where the moment blend gives β = 0.2).
    mean, log_std = gaussian_precision_product(mean_pi, log_std_pi, prior_mean, prior_var, 0.2)
    assert mean.item() == pytest.approx(2.0, rel=1e-14)
    assert math.exp(2 * log_std.item()) == pytest.approx(2.5, rel=1e-14)
    same = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, 0.2, blend="precision")
    assert torch.equal(same[0], mean) and torch.equal(same[1], log_std)
    # The moment blend: μ = 0.8 + 0.6 = 1.4, σ² = 0.8·4 + 0.2·1 = 3.4.
    moment = gaussian_preference(mean_pi, log_std_pi, prior_mean, prior_var, 0.2)
    assert moment[0].item() == pytest.approx(1.4, rel=1e-14)
    assert math.exp(2 * moment[1].item()) == pytest.approx(3.4, rel=1e-14)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_precision_product_ends_are_exact_per_row(dtype) -> None:
    _, _, mean, log_std, pm, pv = _case(dtype, b=3)
    beta = torch.tensor([0.0, 1.0, 0.5], dtype=dtype)
    m, s = gaussian_precision_product(mean, log_std, pm, pv, beta)
    assert torch.equal(m[0], mean[0]) and torch.equal(s[0], log_std[0])
    assert torch.equal(m[1], pm[1]) and torch.equal(s[1], 0.5 * torch.log(pv[1]))
    # β = 1 is what the moment blend gives there too; a number β = 0 and β = 1 likewise.
    moment = gaussian_preference(mean, log_std, pm, pv, beta)
    assert torch.equal(m[1], moment[0][1]) and torch.equal(s[1], moment[1][1])
    m0, s0 = gaussian_precision_product(mean, log_std, pm, pv, 0.0)
    assert torch.equal(m0, mean) and torch.equal(s0, log_std)
    m1, s1 = gaussian_precision_product(mean, log_std, pm, pv, 1.0)
    ref = gaussian_preference(mean, log_std, pm, pv, 1.0)
    assert torch.equal(m1, ref[0]) and torch.equal(s1, ref[1])


def test_precision_product_gradients_reach_the_policy_only_and_stay_finite() -> None:
    mean = torch.tensor([[0.3, -20.0, 5.0]], requires_grad=True)
    log_std = torch.tensor([[-20.0, 2.0, 20.0]], requires_grad=True)
    pm = torch.tensor([[1.0, 1.0, 1.0]], requires_grad=True)
    pv = torch.tensor([[0.0, 1e-30, 1e30]], requires_grad=True)  # degenerate and huge beliefs
    for beta in (0.5, torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor([0.5])):
        m, s = gaussian_precision_product(mean, log_std, pm, pv, beta)
        assert torch.isfinite(m).all() and torch.isfinite(s).all()
        assert (s >= LOG_STD_FLOOR).all()
        (m.sum() + s.sum()).backward()
        assert torch.isfinite(mean.grad).all() and torch.isfinite(log_std.grad).all()
        assert pm.grad is None and pv.grad is None
        mean.grad = log_std.grad = None


def test_unknown_blend_is_refused() -> None:
    x = torch.zeros(1, 1)
    with pytest.raises(ValueError, match="blend"):
        gaussian_preference(x, x, x, x + 1, 0.5, blend="product")


# ---------------------------------------------------------------- properties

betas = st.floats(0.0, 1.0)
counts = st.one_of(st.floats(0.0, 1e12), st.just(math.inf), st.just(0.0))


@settings(max_examples=300, deadline=None)
@given(beta=betas, n=st.lists(counts, min_size=1, max_size=8), n0=st.floats(1e-300, 1e12))
def test_evidence_beta_lies_in_zero_beta_and_grows_with_evidence(beta, n, n0) -> None:
    n = np.sort(np.array(n))
    out = evidence_beta(beta, n, n0)
    assert ((out >= 0.0) & (out <= beta)).all()
    assert (np.diff(out) >= 0).all()  # more evidence never less weight
    torch_out = evidence_beta(beta, torch.tensor(n, dtype=torch.float64), n0)
    assert np.array_equal(torch_out.numpy(), out)  # numpy and torch agree bit for bit
    f32 = evidence_beta(beta, torch.tensor(n, dtype=torch.float32), n0)
    assert ((f32 >= 0) & (f32 <= torch.tensor(beta, dtype=torch.float32))).all()


@settings(max_examples=200, deadline=None)
@given(
    b=st.integers(1, 6),
    a=st.integers(1, 5),
    beta=betas,
    n0=st.floats(1e-3, 1e3),
    seed=st.integers(0, 2**16),
)
def test_evidence_blends_are_distributions(b, a, beta, n0, seed) -> None:
    g = torch.Generator().manual_seed(seed)
    pi = torch.softmax(5 * torch.randn(b, a, generator=g, dtype=torch.float64), 1)
    prior = torch.softmax(torch.randn(b, a, generator=g, dtype=torch.float64), 1)
    n = torch.rand(b, generator=g, dtype=torch.float64) * 100
    beta_k = evidence_beta(beta, n, n0)
    out = mixture_probs(pi, prior, beta_k)
    assert (out >= 0).all() and torch.allclose(out.sum(1), torch.ones(b, dtype=torch.float64))
    log_out = mixture_log_probs(pi.log(), prior.log(), beta_k)
    assert torch.allclose(log_out.exp(), out, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(
    beta=betas,
    mu=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    log_std_pi=st.floats(-4.0, 2.0),
    var_k=st.floats(1e-3, 50.0),
)
def test_precision_product_moments(beta, mu, log_std_pi, var_k) -> None:
    def t(x: float) -> torch.Tensor:
        return torch.tensor([[x]], dtype=torch.float64)

    var_pi = math.exp(2 * log_std_pi)
    m, s = gaussian_precision_product(t(mu[0]), t(log_std_pi), t(mu[1]), t(var_k), beta)
    mean, var = m.item(), math.exp(2 * s.item())
    rel = 1e-9
    # A precision-weighted harmonic mean: between the two variances ...
    assert min(var_pi, var_k) * (1 - rel) <= var <= max(var_pi, var_k) * (1 + rel)
    # ... and never wider than the moment blend's arithmetic mean.
    assert var <= ((1 - beta) * var_pi + beta * var_k) * (1 + rel)
    # At β = ½ it is twice the full product's variance: at most twice the smaller one.
    if beta == 0.5:
        assert var <= 2 * min(var_pi, var_k) * (1 + rel)
    # The mean lies between the two means, nearer the more precise.
    lo, hi = min(mu), max(mu)
    assert lo - 1e-9 <= mean <= hi + 1e-9
    expected = var * ((1 - beta) * mu[0] / var_pi + beta * mu[1] / var_k)
    assert mean == pytest.approx(expected, rel=1e-9, abs=1e-9)
