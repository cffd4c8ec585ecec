"""Property tests: every prior and every smoothing output is a distribution; β stays in [0, 1]."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cbd_wrappers import (
    CosineSchedule,
    ExponentialSchedule,
    FrequencyBelief,
    GaussianBelief,
    LinearSchedule,
    smooth,
)

finite_q = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
q_matrices = st.integers(1, 6).flatmap(
    lambda a: arrays(
        np.float64,
        st.tuples(st.integers(1, 5), st.just(a)),
        elements=st.one_of(finite_q, st.sampled_from([0.0, 1e6, -1e6, 1.0])),
    )
)
temperatures = st.floats(min_value=1e-3, max_value=1e3)


@settings(max_examples=200, deadline=None)
@given(q=q_matrices, temperature=temperatures, top_k=st.integers(1, 6))
def test_smoothing_outputs_are_distributions(q, temperature, top_k):
    for dtype in (torch.float32, torch.float64):
        qt = torch.as_tensor(q, dtype=dtype)
        for name in ("max", "softmax", "clipped_max", "clipped_softmax", "bayesian"):
            tau = min(temperature, 1.0) if name == "clipped_max" else temperature
            p = smooth(name, qt, temperature=tau, top_k=top_k)
            assert p.shape == qt.shape
            assert torch.isfinite(p).all(), name
            assert (p >= 0).all(), name
            torch.testing.assert_close(p.sum(-1), torch.ones(len(q), dtype=dtype))


@settings(max_examples=100, deadline=None)
@given(
    n_actions=st.integers(1, 8),
    alpha0=st.floats(1e-4, 10.0),
    decay=st.floats(0.5, 1.0),
    data=st.data(),
)
def test_frequency_priors_are_distributions(n_actions, alpha0, decay, data):
    b = FrequencyBelief(3, n_actions, alpha0=alpha0, decay=decay)
    n = data.draw(st.integers(0, 50))
    cats = np.array(data.draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)), dtype=np.int64)
    acts = np.array(
        data.draw(st.lists(st.integers(0, n_actions - 1), min_size=n, max_size=n)), dtype=np.int64
    )
    b.update(cats, acts)
    p = b.prior(np.arange(3))
    assert (p > 0).all()
    np.testing.assert_allclose(p.sum(axis=1), 1.0, rtol=1e-5)


@settings(max_examples=100, deadline=None)
@given(
    actions=arrays(
        np.float64, st.tuples(st.integers(1, 30), st.just(2)), elements=st.floats(-8.0, 8.0)
    ),
    decay=st.floats(0.5, 1.0),
)
def test_gaussian_priors_have_variance_above_the_floor(actions, decay):
    b = GaussianBelief(2, 2, var_floor=1e-2, decay=decay)
    b.update(np.zeros(len(actions), dtype=np.int64), actions)
    mean, var = b.prior(np.array([0, 1]))
    assert np.isfinite(mean).all() and np.isfinite(var).all()
    assert (var >= 1e-2 * (1 - 1e-6)).all()


@settings(max_examples=200, deadline=None)
@given(
    start=st.floats(0.0, 1.0),
    end=st.floats(0.0, 1.0),
    duration=st.floats(1.0, 1e7),
    step=st.floats(0.0, 1e9),
)
def test_beta_stays_in_unit_interval(start, end, duration, step):
    for schedule in (
        LinearSchedule(start, end, duration=duration),
        CosineSchedule(start, end, duration=duration),
        ExponentialSchedule(start, end, time_constant=duration),
    ):
        assert 0.0 <= schedule(step) <= 1.0
