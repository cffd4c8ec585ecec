"""Outcome crediting: H-step returns, per-category baselines, weights and weighted beliefs.

Values are worked out by hand in the comments; γ = 0.5 keeps every sum exact in binary.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbd_wrappers.beliefs import FrequencyBelief, GaussianBelief
from cbd_wrappers.outcome import OutcomeCredit, PendingReturns, discounted_returns

F, T = False, True


def push(p: PendingReturns, r, term=None, trunc=None, **kw):
    n = p.n_envs
    term = np.zeros(n, bool) if term is None else np.array(term)
    trunc = np.zeros(n, bool) if trunc is None else np.array(trunc)
    return p.push(np.array(r, dtype=float), term, trunc, **kw)


# ---------------------------------------------------------------- return-to-go by hand


def test_horizon_cut_and_episode_cut_by_hand() -> None:
    p = PendingReturns(n_envs=1, horizon=3, gamma=0.5)
    # r = 1, 2, 4, 8, 16; the episode terminates at the 5th step.
    assert len(push(p, [1.0]).returns) == 0  # G0 = 1 so far
    assert len(push(p, [2.0]).returns) == 0  # G0 = 1 + 0.5·2 = 2, G1 = 2
    out = push(p, [4.0])  # G0 = 2 + 0.25·4 = 3 has its H = 3 rewards
    assert out.returns.tolist() == [3.0] and out.lengths.tolist() == [3]
    assert out.cut.tolist() == [False]
    out = push(p, [8.0])  # G1 = 2 + 0.5·4 + 0.25·8 = 6
    assert out.returns.tolist() == [6.0]
    assert p.pending.tolist() == [2]  # G2 = 4 + 0.5·8 = 8, G3 = 8
    out = push(p, [16.0], term=[T])
    # G2 = 8 + 0.25·16 = 12 (3 rewards), G3 = 8 + 0.5·16 = 16 (2), G4 = 16 (1): ended, exact.
    assert out.returns.tolist() == [12.0, 16.0, 16.0]
    assert out.lengths.tolist() == [3, 2, 1]
    assert out.cut.tolist() == [False, False, False]
    assert len(p) == 0
    # The block function gives the same five returns.
    G, h = discounted_returns(
        np.array([1.0, 2.0, 4.0, 8.0, 16.0]), np.array([F, F, F, F, T]), np.zeros(5, bool), 0.5, 3
    )
    assert G.tolist() == [3.0, 6.0, 12.0, 16.0, 16.0] and h.tolist() == [3, 3, 3, 2, 1]


def test_truncation_cuts_the_return_and_says_so() -> None:
    p = PendingReturns(n_envs=1, horizon=3, gamma=0.5)
    push(p, [1.0])
    push(p, [2.0])
    out = push(p, [4.0], trunc=[T])
    # G0 = 1 + 1 + 1 = 3 is complete (H rewards): not cut. G1 = 2 + 0.5·4 = 4 and G2 = 4 are cut.
    assert out.returns.tolist() == [3.0, 4.0, 4.0]
    assert out.cut.tolist() == [False, True, True]
    # terminated and truncated together: termination wins, the return is exact.
    push(p, [1.0])
    out = push(p, [2.0], term=[T], trunc=[T])
    assert out.returns.tolist() == [2.0, 2.0] and out.cut.tolist() == [False, False]


def test_gamma_ends_and_horizon_one() -> None:
    p = PendingReturns(n_envs=1, horizon=1, gamma=0.9)
    assert push(p, [5.0]).returns.tolist() == [5.0]  # H = 1: the reward itself, at once
    p = PendingReturns(n_envs=1, horizon=4, gamma=0.0)
    for r in (1.0, 2.0, 3.0):
        push(p, [r])
    assert push(p, [4.0]).returns.tolist() == [1.0]  # γ = 0: 1 + 0·2 + 0·3 + 0·4
    p = PendingReturns(n_envs=1, horizon=2, gamma=1.0)
    push(p, [1.0])
    assert push(p, [2.0]).returns.tolist() == [3.0]  # γ = 1: 1 + 2


def test_envs_are_independent_and_inactive_steps_add_nothing() -> None:
    # NEXT_STEP autoreset: env 0 ends at step 2; step 3 is its reset step (no pair, reward 0).
    p = PendingReturns(n_envs=2, horizon=3, gamma=0.5)
    k = {"k": np.array([10, 20])}
    push(p, [1.0, 1.0], payload=k)
    out = push(p, [2.0, 2.0], term=[T, F], payload={"k": np.array([11, 21])})
    assert out.envs.tolist() == [0, 0] and out.returns.tolist() == [2.0, 2.0]
    assert out.payload["k"].tolist() == [10, 11]
    out = push(p, [99.0, 4.0], active=[F, T], payload={"k": np.array([-1, 22])})
    # env 1: G0 = 1 + 0.5·2 + 0.25·4 = 3; env 0 untouched (the 99 is ignored).
    assert out.envs.tolist() == [1] and out.returns.tolist() == [3.0]
    assert out.payload["k"].tolist() == [20]
    assert p.pending.tolist() == [0, 2]
    out = push(p, [8.0, 8.0], term=[F, T], payload={"k": np.array([12, 23])})
    # env 1 ends: G1 = 2 + 0.5·4 + 0.25·8 = 6, G2 = 4 + 4 = 8, G3 = 8, oldest first.
    assert out.envs.tolist() == [1, 1, 1] and out.returns.tolist() == [6.0, 8.0, 8.0]
    assert out.payload["k"].tolist() == [21, 22, 23]
    assert p.pending.tolist() == [1, 0]  # env 0's new episode: one pair (r = 8)


def test_release_order_is_by_env_then_oldest_first() -> None:
    p = PendingReturns(n_envs=3, horizon=4, gamma=1.0)
    push(p, [1.0, 10.0, 100.0], payload={"t": np.array([0, 0, 0])})
    out = push(p, [1.0, 10.0, 100.0], term=[T, F, T], payload={"t": np.array([1, 1, 1])})
    assert out.envs.tolist() == [0, 0, 2, 2]
    assert out.returns.tolist() == [2.0, 1.0, 200.0, 100.0]
    assert out.payload["t"].tolist() == [0, 1, 0, 1]


def test_cut_releases_what_is_pending() -> None:
    p = PendingReturns(n_envs=2, horizon=4, gamma=0.5)
    push(p, [1.0, 2.0])
    push(p, [2.0, 4.0])
    out = p.cut([1])  # G = 2 + 0.5·4 = 4, then 4
    assert out.envs.tolist() == [1, 1] and out.returns.tolist() == [4.0, 4.0]
    assert out.cut.tolist() == [True, True] and out.lengths.tolist() == [2, 1]
    assert p.pending.tolist() == [2, 0]
    out = p.cut(np.array([True, False]))
    assert out.returns.tolist() == [2.0, 2.0] and len(p) == 0
    assert len(p.cut().returns) == 0
    with pytest.raises(ValueError, match="envs"):
        p.cut([2])
    with pytest.raises(ValueError, match="envs"):
        p.cut(np.array([0.5]))


def test_block_returns_by_hand_for_two_envs() -> None:
    r = np.array([[1.0, 1.0], [2.0, 2.0], [4.0, 4.0]])
    term = np.array([[F, F], [F, T], [F, F]])
    trunc = np.array([[T, F], [F, F], [F, F]])
    G, h = discounted_returns(r, term, trunc, gamma=0.5, horizon=2)
    # env 0 truncated at t=0: 1 | 2 + 0.5·4 = 4 | 4.   env 1: 1 + 0.5·2 = 2 | 2 (ended) | 4.
    assert G.tolist() == [[1.0, 2.0], [4.0, 2.0], [4.0, 4.0]]
    assert h.tolist() == [[1, 2], [2, 1], [1, 1]]


# ---------------------------------------------------------------- streaming = block, bounded


@settings(max_examples=150, deadline=None)
@given(
    horizon=st.integers(1, 6),
    gamma=st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0]),
    n_envs=st.integers(1, 3),
    data=st.data(),
)
def test_streaming_returns_equal_the_block_returns(horizon, gamma, n_envs, data) -> None:
    t = data.draw(st.integers(1, 25))
    rewards = np.array(
        data.draw(st.lists(st.floats(-10, 10), min_size=t * n_envs, max_size=t * n_envs))
    ).reshape(t, n_envs)
    ends = st.lists(st.booleans(), min_size=t * n_envs, max_size=t * n_envs)
    term = np.array(data.draw(ends)).reshape(t, n_envs)
    trunc = np.array(data.draw(ends)).reshape(t, n_envs)
    G, h = discounted_returns(rewards, term, trunc, gamma, horizon)
    p = PendingReturns(n_envs, horizon, gamma)
    seen = np.zeros((t, n_envs), bool)
    for step in range(t):
        out = p.push(
            rewards[step],
            term[step],
            trunc[step],
            payload={"t": np.full(n_envs, step), "e": np.arange(n_envs)},
        )
        assert (p.pending <= horizon - 1).all()  # bounded memory
        assert (out.payload["e"] == out.envs).all()
        steps = out.payload["t"]
        assert not seen[steps, out.envs].any()
        seen[steps, out.envs] = True
        # Exact equality: the same additions in the same order.
        assert (out.returns == G[steps, out.envs]).all()
        assert (out.lengths == h[steps, out.envs]).all()
        ended = (term | trunc)[steps + out.lengths - 1, out.envs]
        expect_cut = (
            trunc[steps + out.lengths - 1, out.envs] & ~term[steps + out.lengths - 1, out.envs]
        )
        assert ((out.lengths == horizon) | ended).all()
        assert (out.cut == (expect_cut & (out.lengths < horizon))).all()
    out = p.cut()
    steps = out.payload["t"]
    assert not seen[steps, out.envs].any()
    seen[steps, out.envs] = True
    assert seen.all()  # every pair released exactly once
    assert (out.returns == G[steps, out.envs]).all()  # the block's end cuts them the same way


# ---------------------------------------------------------------- state and bad input


def test_pending_state_round_trip_continues_identically() -> None:
    rng = np.random.default_rng(0)
    a = PendingReturns(n_envs=2, horizon=4, gamma=0.9)
    for _ in range(6):
        a.push(rng.normal(size=2), rng.random(2) < 0.2, np.zeros(2, bool), payload={"k": [1, 2]})
    b = PendingReturns(n_envs=2, horizon=4, gamma=0.9)
    b.load_state_dict({k: v.copy() for k, v in a.state_dict().items()})
    for _ in range(6):
        r, d = rng.normal(size=2), rng.random(2) < 0.2
        out_a = a.push(r, d, np.zeros(2, bool), payload={"k": [3, 4]})
        out_b = b.push(r, d, np.zeros(2, bool), payload={"k": [3, 4]})
        assert out_a.returns.tolist() == out_b.returns.tolist()
        assert out_a.payload["k"].tolist() == out_b.payload["k"].tolist()
    with pytest.raises(ValueError, match="horizon"):
        PendingReturns(n_envs=2, horizon=5, gamma=0.9).load_state_dict(a.state_dict())
    bad = a.state_dict()
    bad["returns"][0, 0] = np.nan
    before = b.state_dict()
    with pytest.raises(ValueError, match="NaN"):
        b.load_state_dict(bad)
    bad = a.state_dict()
    bad["count"][0] = 4
    with pytest.raises(ValueError, match="count"):
        b.load_state_dict(bad)
    with pytest.raises(ValueError, match="incomplete"):
        b.load_state_dict({"config": before["config"]})
    after = b.state_dict()
    assert all(np.array_equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([np.nan], [F], [F]), "finite"),
        (([1.0, 2.0], [F], [F]), "shape"),
        (([1.0], [2], [F]), "booleans"),
        (([1.0], [F], [F, F]), "shape"),
    ],
)
def test_bad_push_leaves_the_state_unchanged(args, match) -> None:
    p = PendingReturns(n_envs=1, horizon=3, gamma=0.5)
    push(p, [1.0], payload={"k": np.array([1])})
    before = p.state_dict()
    with pytest.raises(ValueError, match=match):
        p.push(*(np.array(a) for a in args), payload={"k": np.array([1])})
    with pytest.raises(ValueError, match="payload"):
        push(p, [1.0], payload={"k": np.array([1.5])})  # float into the int ring
    with pytest.raises(ValueError, match="payload"):
        push(p, [1.0], payload={"other": np.array([1])})
    with pytest.raises(ValueError, match="payload"):
        push(p, [1.0], payload={"k": np.array([1, 2])})
    after = p.state_dict()
    assert all(np.array_equal(before[k], after[k]) for k in before)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="gamma"):
        PendingReturns(1, 3, gamma=1.5)
    with pytest.raises(ValueError, match="gamma"):
        discounted_returns(np.zeros(2), np.zeros(2, bool), np.zeros(2, bool), gamma=-0.1)
    with pytest.raises(ValueError, match="horizon"):
        PendingReturns(1, 0)
    with pytest.raises(TypeError, match="horizon"):
        PendingReturns(1, 2.5)
    with pytest.raises(TypeError, match="horizon"):
        PendingReturns(1, True)
    with pytest.raises(ValueError, match="n_envs"):
        PendingReturns(0)
    with pytest.raises(ValueError, match="rate"):
        OutcomeCredit(2, rate=0.0)
    with pytest.raises(ValueError, match="temperature"):
        OutcomeCredit(2, temperature=0.0)
    with pytest.raises(ValueError, match="temperature"):
        OutcomeCredit(2, temperature=math.nan)
    with pytest.raises(ValueError, match="w_min"):
        OutcomeCredit(2, w_min=1.5)
    with pytest.raises(ValueError, match="w_max"):
        OutcomeCredit(2, w_max=0.5)
    with pytest.raises(ValueError, match="w_max"):
        OutcomeCredit(2, w_max=math.inf)


# ---------------------------------------------------------------- baseline and weights by hand


def test_baseline_update_and_weights_by_hand() -> None:
    c = OutcomeCredit(n_categories=2, rate=0.5, temperature=2.0, normalize=False)
    # First return of category 0: judged against itself, w = exp(0) = 1. EMA m = 0.5·4 = 2,
    # power (1 − α)^1 = 0.5, bias-corrected m̂ = 2 / (1 − 0.5) = 4.
    assert c.credit(np.array([0]), np.array([4.0])).tolist() == [1.0]
    assert c.baseline()[0] == 4.0 and math.isnan(c.baseline()[1])
    # Category 1 is new (its own mean 2: w = 1); category 0: A = 6 − 4 = 2, w = exp(2/τ) = e.
    w = c.credit(np.array([1, 0]), np.array([2.0, 6.0]))
    assert w[0] == 1.0 and w[1] == pytest.approx(math.e, rel=1e-15)
    # m0 = 0.5·2 + 0.5·6 = 4, power 0.25: m̂0 = 4 / 0.75; m1 = 0.5·2 = 1, power 0.5: m̂1 = 2.
    assert c.baseline().tolist() == pytest.approx([4.0 / 0.75, 2.0], rel=1e-15)
    # weights() changes nothing.
    before = c.state_dict()
    assert c.weights(np.array([0]), np.array([100.0])).tolist() == [20.0]  # exp(48) clipped
    assert all(np.array_equal(before[k], c.state_dict()[k]) for k in before)


def test_a_batch_moves_the_baseline_as_its_pairs_one_at_a_time() -> None:
    batch = OutcomeCredit(n_categories=2, rate=0.5, normalize=False)
    single = OutcomeCredit(n_categories=2, rate=0.5, normalize=False)
    k, g = np.array([0, 1, 0, 0, 1]), np.array([1.0, 5.0, 2.0, 3.0, 7.0])
    batch.credit(k, g)
    for ki, gi in zip(k, g, strict=True):
        single.credit(np.array([ki]), np.array([gi]))
    # m̂0 = (0.125·1 + 0.25·2 + 0.5·3) / 0.875 = 2.125 / 0.875; m̂1 = (0.25·5 + 0.5·7) / 0.75.
    np.testing.assert_allclose(batch.baseline(), [2.125 / 0.875, 4.75 / 0.75], rtol=1e-15)
    np.testing.assert_allclose(single.baseline(), batch.baseline(), rtol=1e-15)


def test_normalised_weight_by_hand() -> None:
    c = OutcomeCredit(n_categories=1, rate=0.5, temperature=1.0)
    # First return: A = 0, the scale's EMA is 0: w = 1.
    assert c.credit(np.array([0]), np.array([4.0])).tolist() == [1.0]
    assert c.scale() == 0.0
    # A = 6 − 4 = 2; s² = (0.25·0² + 0.5·2²) / (1 − 0.25) = 8/3; z = 2 / √(8/3) = √1.5.
    w = c.credit(np.array([0]), np.array([6.0]))
    assert c.scale() == pytest.approx(math.sqrt(8.0 / 3.0), rel=1e-15)
    assert w[0] == pytest.approx(math.exp(math.sqrt(1.5)), rel=1e-14)


def test_weights_are_clipped() -> None:
    c = OutcomeCredit(
        n_categories=1, rate=1.0, temperature=1.0, w_min=0.1, w_max=5.0, normalize=False
    )
    c.credit(np.array([0]), np.array([0.0]))  # rate 1: the baseline is the last return, 0
    w = c.weights(np.array([0, 0, 0, 0]), np.array([-10.0, -1.0, 1.0, 10.0]))
    # exp(−10) → 0.1, exp(−1), exp(1), exp(10) → 5
    np.testing.assert_allclose(w, [0.1, math.exp(-1.0), math.exp(1.0), 5.0], rtol=1e-15)


def test_bad_credit_input_leaves_the_state_unchanged() -> None:
    c = OutcomeCredit(n_categories=2)
    c.credit(np.array([0, 1]), np.array([1.0, 2.0]))
    before = c.state_dict()
    for k, g, match in [
        (np.array([0, 2]), np.array([1.0, 1.0]), "categories"),
        (np.array([0.0]), np.array([1.0]), "categories"),
        (np.array([0, 1]), np.array([1.0, np.inf]), "finite"),
        (np.array([0, 1]), np.array([1.0]), "shape"),
    ]:
        with pytest.raises(ValueError, match=match):
            c.credit(k, g)
    with pytest.raises(ValueError, match="shapes"):
        c.load_state_dict({**before, "mean": np.zeros(3)})
    with pytest.raises(ValueError, match="powers"):
        c.load_state_dict({**before, "power": np.array([0.5, 1.5])})
    with pytest.raises(ValueError, match="NaN"):
        c.load_state_dict({**before, "scale": np.array([np.nan, 0.5])})
    after = c.state_dict()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    fresh = OutcomeCredit(n_categories=2)
    fresh.load_state_dict(before)
    assert np.array_equal(fresh.weights([0], [3.0]), c.weights([0], [3.0]))


# ---------------------------------------------------------------- weighted beliefs by hand


def test_weighted_frequency_belief_by_hand() -> None:
    b = FrequencyBelief(n_categories=2, n_actions=3, alpha0=1.0)
    b.update(np.array([0, 0, 1]), np.array([0, 2, 1]), weights=np.array([2.0, 0.5, 4.0]))
    # counts: row 0 = (2, 0, 0.5), row 1 = (0, 4, 0); + α₀ = 1 each.
    # P_0 = (3, 1, 1.5) / 5.5, P_1 = (1, 5, 1) / 7.
    np.testing.assert_allclose(b.table()[0], np.array([3, 1, 1.5]) / 5.5, rtol=1e-6)
    np.testing.assert_allclose(b.table()[1], np.array([1, 5, 1]) / 7, rtol=1e-6)
    assert b.evidence().tolist() == [2.5, 4.0]
    assert b.prior_pseudocount == 3.0
    # Forgetting still applies per pair: decay 0.5 over a batch of 3 weighs the pairs by
    # (0.25, 0.5, 1): row 0 = (2·0.25, 0, 0.5·0.5) = (0.5, 0, 0.25), row 1 = (0, 4, 0).
    d = FrequencyBelief(n_categories=2, n_actions=3, decay=0.5)
    d.update(np.array([0, 0, 1]), np.array([0, 2, 1]), weights=np.array([2.0, 0.5, 4.0]))
    assert d.counts.tolist() == [[0.5, 0.0, 0.25], [0.0, 4.0, 0.0]]
    one = FrequencyBelief(n_categories=1, n_actions=2)
    one.update(np.array([0]), np.array([1]), weights=np.array([0.25]))
    assert one.counts.tolist() == [[0.0, 0.25]]


def test_weighted_gaussian_posterior_by_hand() -> None:
    b = GaussianBelief(n_categories=1, action_dim=1, prior_var=1.0, var_floor=1e-3)
    b.update(np.array([0, 0]), np.array([[1.0], [3.0]]), weights=np.array([1.0, 3.0]))
    # n = 4, Σwa = 1 + 9 = 10, Σwa² = 1 + 27 = 28; weighted mean 2.5;
    # M2 = 28 − 10·2.5 = 3 (= 1·1.5² + 3·0.5²); s² = (ν₀σ₀² + M2)/(ν₀ + n) = (1 + 3)/5 = 0.8.
    assert b.within_variance()[0, 0] == pytest.approx(0.8, rel=1e-15)
    # Eq. 11: 1/σ² = 1/1 + 4/0.8 = 6. Eq. 10: μ = (1/6)(0/1 + 10/0.8) = 12.5/6.
    mean, var = b.posterior()
    assert var[0, 0] == pytest.approx(1 / 6, rel=1e-15)
    assert mean[0, 0] == pytest.approx(12.5 / 6, rel=1e-15)
    pm, pv = b.prior(np.array([0]))
    assert float(pm[0, 0]) == pytest.approx(12.5 / 6, rel=1e-6)
    assert float(pv[0, 0]) == pytest.approx(1 / 6 + 0.8, rel=1e-6)
    assert b.evidence().tolist() == [4.0] and b.prior_pseudocount == 1.0
    # A weight of 3 is the pair seen three times.
    r = GaussianBelief(n_categories=1, action_dim=1, prior_var=1.0, var_floor=1e-3)
    r.update(np.array([0, 0, 0, 0]), np.array([[1.0], [3.0], [3.0], [3.0]]))
    np.testing.assert_allclose(r.posterior(), b.posterior(), rtol=1e-15)
    one = GaussianBelief(n_categories=2, action_dim=1)
    one.update(np.array([1]), np.array([[2.0]]), weights=np.array([0.5]))
    assert (one.n.tolist(), one.sum.tolist(), one.sum_sq.tolist()) == (
        [0.0, 0.5],
        [[0.0], [1.0]],
        [[0.0], [2.0]],
    )


@pytest.mark.parametrize("make", [lambda: FrequencyBelief(2, 3), lambda: GaussianBelief(2, 2)])
def test_bad_weights_leave_the_belief_unchanged(make) -> None:
    b = make()
    discrete = isinstance(b, FrequencyBelief)
    actions = np.array([0, 1]) if discrete else np.zeros((2, 2))
    b.update(np.array([0, 1]), actions)
    before = {k: v.copy() for k, v in b.state_dict().items()}
    table = b.table()
    for w, match in [
        ([1.0, -0.5], ">= 0"),
        ([1.0, np.nan], "finite"),
        ([np.inf, 1.0], "finite"),
        ([1.0], "shape"),
        ([[1.0, 1.0]], "shape"),
    ]:
        with pytest.raises(ValueError, match=match):
            b.update(np.array([0, 1]), actions, weights=np.array(w))
    assert all(np.array_equal(before[k], v) for k, v in b.state_dict().items())
    assert b.table() is table  # the cache was not invalidated either


# ---------------------------------------------------------------- properties


pair_batches = st.integers(1, 12).flatmap(
    lambda n: st.tuples(
        st.lists(st.integers(0, 2), min_size=n, max_size=n),
        st.lists(st.integers(0, 3), min_size=n, max_size=n),
        st.lists(st.floats(-3, 3), min_size=n, max_size=n),
        st.lists(st.floats(0, 50), min_size=n, max_size=n),
    )
)


@settings(max_examples=100, deadline=None)
@given(batches=st.lists(pair_batches, min_size=1, max_size=4), decay=st.sampled_from([1.0, 0.9]))
def test_weights_of_one_are_frequency_crediting_bit_for_bit(batches, decay) -> None:
    freq, weighted = FrequencyBelief(3, 4, decay=decay), FrequencyBelief(3, 4, decay=decay)
    gauss, gauss_w = GaussianBelief(3, 1, decay=decay), GaussianBelief(3, 1, decay=decay)
    for k, a, x, _ in batches:
        k, a, x = np.array(k), np.array(a), np.array(x)[:, None]
        freq.update(k, a)
        weighted.update(k, a, weights=np.ones(len(k)))
        gauss.update(k, x)
        gauss_w.update(k, x, weights=np.ones(len(k)))
    assert np.array_equal(freq.counts, weighted.counts)
    assert np.array_equal(freq.table(), weighted.table())
    for key, value in gauss.state_dict().items():
        assert np.array_equal(value, gauss_w.state_dict()[key])
    assert all(np.array_equal(u, v) for u, v in zip(gauss.table(), gauss_w.table(), strict=True))


@settings(max_examples=100, deadline=None)
@given(batches=st.lists(pair_batches, min_size=1, max_size=4), decay=st.sampled_from([1.0, 0.8]))
def test_weighted_beliefs_stay_distributions(batches, decay) -> None:
    freq, gauss = FrequencyBelief(3, 4, decay=decay), GaussianBelief(3, 1, decay=decay)
    for k, a, x, w in batches:
        freq.update(np.array(k), np.array(a), weights=np.array(w))
        gauss.update(np.array(k), np.array(x)[:, None], weights=np.array(w))
    table = freq.table()
    assert (table > 0).all() and np.allclose(table.sum(axis=1), 1.0, atol=1e-6)
    mean, var = gauss.table()
    assert np.isfinite(mean).all() and (var >= gauss.var_floor * (1 - 1e-6)).all()
    assert (freq.evidence() >= 0).all() and (gauss.evidence() >= 0).all()


@settings(max_examples=100, deadline=None)
@given(
    batches=st.lists(pair_batches, min_size=1, max_size=4),
    normalize=st.booleans(),
    rate=st.sampled_from([0.01, 0.5, 1.0]),
)
def test_outcome_weights_are_bounded_and_infinite_temperature_is_frequency(
    batches, normalize, rate
) -> None:
    credit = OutcomeCredit(
        3, rate=rate, temperature=0.5, w_min=0.05, w_max=8.0, normalize=normalize
    )
    flat = OutcomeCredit(3, rate=rate, temperature=math.inf, normalize=normalize)
    freq, outcome = FrequencyBelief(3, 4), FrequencyBelief(3, 4)
    for k, a, g, _ in batches:
        k, a, g = np.array(k), np.array(a), 100.0 * np.array(g)
        w = credit.credit(k, g)
        assert ((w >= 0.05) & (w <= 8.0)).all()
        ones = flat.credit(k, g)
        assert (ones == 1.0).all()
        freq.update(k, a)
        outcome.update(k, a, weights=ones)
    assert np.array_equal(freq.counts, outcome.counts)
    assert np.isfinite(credit.baseline()[credit.state_dict()["power"] < 1]).all()


@settings(max_examples=100, deadline=None)
@given(
    pairs=st.lists(st.tuples(st.integers(0, 2), st.floats(-1e3, 1e3)), min_size=1, max_size=30),
    normalize=st.booleans(),
    rate=st.sampled_from([0.01, 0.3, 1.0]),
)
def test_one_pair_path_is_the_batch_path_bit_for_bit(pairs, normalize, rate) -> None:
    fast = OutcomeCredit(3, rate=rate, normalize=normalize)
    slow = OutcomeCredit(3, rate=rate, normalize=normalize)
    for k, g in pairs:
        k, g = np.array([k]), np.array([g])
        w_fast = fast.credit(k, g)
        w_slow, slow._state = slow._step_many(k, g)  # the batch code, for a batch of one
        assert np.array_equal(w_fast, w_slow)
        for key, value in fast.state_dict().items():
            assert np.array_equal(value, slow.state_dict()[key]), key


@settings(max_examples=150, deadline=None)
@given(
    horizon=st.integers(1, 5),
    gamma=st.sampled_from([0.0, 0.5, 0.9, 1.0]),
    n_envs=st.integers(1, 3),
    data=st.data(),
)
def test_blocks_release_what_steps_release_bit_for_bit(horizon, gamma, n_envs, data) -> None:
    t = data.draw(st.integers(1, 24))
    size = t * n_envs
    floats = st.lists(st.floats(-10, 10), min_size=size, max_size=size)
    bools = st.lists(st.booleans(), min_size=size, max_size=size)
    rewards = np.array(data.draw(floats)).reshape(t, n_envs)
    term = np.array(data.draw(bools)).reshape(t, n_envs)
    trunc = np.array(data.draw(bools)).reshape(t, n_envs)
    active = ~np.array(data.draw(bools)).reshape(t, n_envs) | (np.arange(t) == 0)[:, None]
    stamp = np.broadcast_to(np.arange(t)[:, None], (t, n_envs))
    cuts = sorted(set(data.draw(st.lists(st.integers(1, t), max_size=5))) | {t})

    def collect(out, into):
        for e, step, g, h, c in zip(
            out.envs, out.payload["t"], out.returns, out.lengths, out.cut, strict=True
        ):
            assert (e, step) not in into
            into[(int(e), int(step))] = (g, h, c)

    steps, blocks = {}, {}
    a, b = PendingReturns(n_envs, horizon, gamma), PendingReturns(n_envs, horizon, gamma)
    for i in range(t):
        out = a.push(rewards[i], term[i], trunc[i], active[i], payload={"t": stamp[i]})
        collect(out, steps)
    start = 0
    for stop in cuts:
        sl = slice(start, stop)
        if stop - start == 1 and data.draw(st.booleans()):  # mixing the two calls
            out = b.push(
                rewards[start],
                term[start],
                trunc[start],
                active[start],
                payload={"t": stamp[start]},
            )
        else:
            out = b.push_block(
                rewards[sl], term[sl], trunc[sl], active[sl], payload={"t": stamp[sl]}
            )
        assert (b.pending <= horizon - 1).all()
        collect(out, blocks)
        start = stop
    assert a.pending.tolist() == b.pending.tolist()
    collect(a.cut(), steps)
    collect(b.cut(), blocks)
    assert (
        steps.keys()
        == blocks.keys()
        == {(e, i) for i in range(t) for e in range(n_envs) if active[i, e]}
    )
    for key, (g, h, c) in steps.items():
        assert blocks[key] == (g, h, c), key  # exact: the same additions in the same order


def test_block_input_is_validated_before_anything_changes() -> None:
    p = PendingReturns(n_envs=2, horizon=3, gamma=0.5)
    push(p, [1.0, 1.0], payload={"k": np.array([1, 2])})
    before = p.state_dict()
    z = np.zeros((2, 2), bool)
    for args, kw, match in [
        ((np.ones((2, 3)), z, z), {}, "shape"),
        ((np.full((2, 2), np.nan), z, z), {}, "finite"),
        ((np.ones((2, 2)), np.zeros((2, 3), bool), z), {}, "shape"),
        ((np.ones((2, 2)), z, z), {"active": np.ones(2, bool)}, "active"),
        ((np.ones((2, 2)), z, z), {"payload": {"k": np.ones((2, 2))}}, "payload"),
        ((np.ones((2, 2)), z, z), {}, "payload"),
    ]:
        kw.setdefault("payload", None)
        with pytest.raises(ValueError, match=match):
            p.push_block(*args, **kw)
    after = p.state_dict()
    assert all(np.array_equal(before[k], after[k]) for k in before)
