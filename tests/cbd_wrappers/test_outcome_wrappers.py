"""Outcome crediting and evidence fusion through the store, its pending pairs and both wrappers:
the frequency limit bit for bit, a hand-computed episode, vector envs under both autoreset
modes, cbd_info=False, freeze, save/load and every state_dict."""

from __future__ import annotations

import copy
import io
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper, CBDBeliefWrapper
from cbd_wrappers.outcome import discounted_returns
from cbd_wrappers.pair_rows import PendingPairs
from cbd_wrappers.preference import evidence_beta

STORE: dict[str, Any] = dict(n_categories=4, warmup=64, refit_every=200)
OUTCOME: dict[str, Any] = dict(belief_credit="outcome", credit_horizon=8, credit_gamma=0.9)


def cartpole_run(steps: int = 400, flush_every: int = 32, **kwargs: Any) -> CBDBeliefWrapper:
    env = CBDBeliefWrapper(gym.make("CartPole-v1"), flush_every=flush_every, **STORE, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(steps):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return env


def test_weights_of_one_are_frequency_crediting_bit_for_bit() -> None:
    """τ = inf gives every weight 1.0 and H = 1 releases each pair at once, in order: the
    beliefs, categories and evidence are frequency crediting's, bit for bit."""
    plain_env = cartpole_run()  # held: the store flushes its wrapper's batch through a weakref
    plain = plain_env.store
    same = cartpole_run(belief_credit="outcome", credit_temperature=math.inf, credit_horizon=1)
    same.store.flush()
    plain.flush()
    assert same.store.n_observed == plain.n_observed == 400
    np.testing.assert_array_equal(same.store.belief.counts, plain.belief.counts)
    np.testing.assert_array_equal(same.store.ccf.kmeans.centroids, plain.ccf.kmeans.centroids)
    k = np.arange(4)
    np.testing.assert_array_equal(same.store.evidence(k), plain.evidence(k))
    # And through the store alone, a batch with any returns.
    a = BeliefStore(plain.observation_space, plain.action_space, **STORE)
    b = BeliefStore(
        plain.observation_space,
        plain.action_space,
        **STORE,
        belief_credit="outcome",
        credit_temperature=math.inf,
    )
    obs = np.random.default_rng(1).normal(size=(300, 4)).astype(np.float32)
    actions = np.random.default_rng(2).integers(0, 2, 300)
    a.observe(obs, actions)
    b.observe(obs, actions, returns=np.random.default_rng(3).normal(size=300))
    np.testing.assert_array_equal(a.belief.counts, b.belief.counts)


class TwoSteps(gym.Env):
    """A constant observation; reward = the action; every episode ends after two steps."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        return np.zeros(1, np.float32), float(action), self.t == 2, False, {}


def test_hand_computed_episode_through_a_wrapper() -> None:
    """Actions 1 then 0, γ = 0.5, H = 2: G = (1 + 0.5·0, 0) = (1, 0). The first batch of a
    category is judged against its own mean 0.5, advantages ±0.5, their running scale
    sqrt((.5·.5·.25 + .5·.25) / (1 − .25)) = 0.5, so z = ±1 and the weights are e and 1/e."""
    env = CBDBeliefWrapper(
        TwoSteps(),
        n_categories=1,
        warmup=1,
        flush_every=1,
        belief_credit="outcome",
        credit_gamma=0.5,
        credit_horizon=2,
        credit_rate=0.5,
    )
    env.reset(seed=0)
    env.step(1)
    assert env.store.n_observed == 0  # G_0 waits for r_1
    _, _, terminated, _, info = env.step(0)
    assert terminated
    counts = env.store.belief.counts[0]
    np.testing.assert_allclose(counts, [math.exp(-1.0), math.exp(1.0)], rtol=1e-12)
    np.testing.assert_allclose(env.store.outcome.baseline(), [1.0 / 3.0])
    expected = (counts + 1.0) / (counts.sum() + 2.0)
    np.testing.assert_allclose(info["cbd"]["prior"], expected, rtol=1e-6)


def test_a_hand_reset_ends_the_episode_and_freeze_cuts_the_rest() -> None:
    env = CBDBeliefWrapper(
        TwoSteps(),
        n_categories=1,
        warmup=1,
        flush_every=8,
        belief_credit="outcome",
        credit_gamma=1.0,
        credit_horizon=50,
    )
    env.reset(seed=0)
    env.step(1)  # the episode is cut here by the reset: G = 1
    env.reset()
    env.step(1)
    env.step(1)  # terminated: G = 2, 1
    env.reset()
    env.step(0)  # waiting when the store is frozen: cut with G = 0
    env.store.freeze()
    assert env.store.n_observed == 4
    assert len(env._rows) == 0 and len(env._rows.returns) == 0
    before = env.store.state_dict()
    env.step(1)
    env.step(1)
    env.store.flush()
    after = env.store.state_dict()
    np.testing.assert_array_equal(before["belief.counts"], after["belief.counts"])


def make_vector(mode: gym.vector.AutoresetMode, **kwargs: Any) -> CBDBeliefVectorWrapper:
    envs = gym.make_vec(
        "CartPole-v1", 3, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}
    )
    return CBDBeliefVectorWrapper(envs, flush_every=16, **STORE, **kwargs)


@pytest.mark.parametrize(
    "mode", [gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP]
)
def test_vector_envs_credit_each_executed_pair_once_with_its_return(
    mode: gym.vector.AutoresetMode,
) -> None:
    """Every executed pair, and no reset step of NEXT_STEP, is credited with the H-step
    return computed from the rewards the envs gave (the reference: discounted_returns)."""
    envs = make_vector(mode, **OUTCOME)
    seen: list[Any] = []
    store = envs.store
    original = store.credit

    def spy(z: Any, actions: Any, categories: Any, returns: Any = None) -> None:
        seen.append(np.asarray(returns))
        original(z, actions, categories, returns)

    store.credit = spy  # type: ignore[method-assign]
    envs.reset(seed=0)
    envs.action_space.seed(0)
    rewards, ends, credited = [], [], []
    for _ in range(200):
        _, r, term, trunc, info = envs.step(envs.action_space.sample())
        rewards.append(r)
        ends.append(term | trunc)
        credited.append(info["cbd"]["credited"])
    store.freeze()  # cuts what waits
    credited_a = np.array(credited)
    assert store.n_observed == credited_a.sum()
    if mode == gym.vector.AutoresetMode.NEXT_STEP:
        assert not credited_a.all()  # reset steps are no pairs
    else:
        assert credited_a.all()
    got = np.sort(np.concatenate(seen))
    want = []
    for e in range(3):
        keep = credited_a[:, e]
        g, _ = discounted_returns(
            np.array(rewards)[keep, e],
            np.array(ends)[keep, e],
            np.zeros(keep.sum(), bool),
            gamma=0.9,
            horizon=8,
        )
        want.append(g)
    np.testing.assert_allclose(got, np.sort(np.concatenate(want)), rtol=1e-12)


def test_cbd_info_false_learns_the_same_beliefs() -> None:
    a = make_vector(gym.vector.AutoresetMode.NEXT_STEP, **OUTCOME)
    b = make_vector(gym.vector.AutoresetMode.NEXT_STEP, cbd_info=False, **OUTCOME)
    for envs in (a, b):
        envs.reset(seed=0)
        envs.action_space.seed(0)
        for _ in range(150):
            envs.step(envs.action_space.sample())
        envs.store.freeze()
    np.testing.assert_array_equal(a.store.belief.counts, b.store.belief.counts)
    np.testing.assert_array_equal(a.store.outcome.baseline(), b.store.outcome.baseline())


def test_save_load_and_the_file_of_a_default_store() -> None:
    env = cartpole_run(**OUTCOME)
    buffer = io.BytesIO()
    env.store.save(buffer)
    buffer.seek(0)
    loaded = BeliefStore.load(buffer)
    assert loaded.belief_credit == "outcome" and loaded.credit_horizon == 8
    np.testing.assert_array_equal(loaded.outcome.baseline(), env.store.outcome.baseline())
    np.testing.assert_array_equal(loaded.belief.counts, env.store.belief.counts)
    plain = cartpole_run().store
    assert not any(
        key.startswith(("credit", "belief_credit")) for key in plain.state_dict()["config"]
    )
    assert not any(key.startswith("outcome.") for key in plain.state_dict())


def test_state_dicts_resume_a_run_bit_for_bit() -> None:
    """Store (mid warm-up too), pending pairs and wrapper: a twin loaded mid-run goes on
    exactly as the original."""
    for steps in (30, 300):  # 30: before the first fit, returns held with the warm-up rows
        env = cartpole_run(steps=steps, **OUTCOME)
        twin = CBDBeliefWrapper(copy.deepcopy(env.env), flush_every=32, **STORE, **OUTCOME)
        twin.store.load_state_dict(env.store.state_dict())
        twin.load_state_dict(env.state_dict())
        for wrapper in (env, twin):
            wrapper.action_space.seed(5)
            for _ in range(200):
                *_, terminated, truncated, _ = wrapper.step(wrapper.action_space.sample())
                if terminated or truncated:
                    wrapper.reset()
            wrapper.store.freeze()
        np.testing.assert_array_equal(env.store.belief.counts, twin.store.belief.counts)
        np.testing.assert_array_equal(env.store.outcome.baseline(), twin.store.outcome.baseline())
    vector = make_vector(gym.vector.AutoresetMode.NEXT_STEP, **OUTCOME)
    vector.reset(seed=0)
    for _ in range(20):
        vector.step(vector.action_space.sample())
    other = make_vector(gym.vector.AutoresetMode.NEXT_STEP, **OUTCOME)
    other.load_state_dict(vector.state_dict())
    assert len(other._rows.returns) == len(vector._rows.returns) > 0


def test_pending_pairs_refuse_outcome_crediting_without_rewards() -> None:
    env = gym.make("CartPole-v1")
    store = BeliefStore(env.observation_space, env.action_space, **STORE, **OUTCOME)
    rows = PendingPairs(store, flush_every=4)
    rows.observe_one(*store.encode_one(env.reset(seed=0)[0]))
    with pytest.raises(ValueError, match="each step's rewards, terminated and"):
        rows.act_one(1)
    with pytest.raises(ValueError, match="pass returns="):
        store.observe(np.zeros((2, 4)), np.zeros(2, np.int64))
    plain = BeliefStore(env.observation_space, env.action_space, **STORE)
    with pytest.raises(ValueError, match="credits by frequency"):
        plain.observe(np.zeros((2, 4)), np.zeros(2, np.int64), returns=np.zeros(2))
    with pytest.raises(ValueError, match="credit_horizon applies to outcome crediting only"):
        BeliefStore(env.observation_space, env.action_space, credit_horizon=5)


@pytest.mark.parametrize("vector", [False, True])
def test_evidence_fusion_in_the_blend_draw_and_info(vector: bool) -> None:
    """info["cbd"]["beta"] is β_k = β·n_k/(n_k + n₀) of the step's category (β = 0 with no
    evidence), and the blended draws use it."""
    kwargs: dict[str, Any] = dict(beta=0.6, blend_actions=True, reads_executed_action=True)
    kwargs |= dict(fusion="evidence", fusion_n0=20.0, flush_every=1, **STORE)
    if vector:
        env: Any = CBDBeliefVectorWrapper(gym.make_vec("CartPole-v1", 2), **kwargs)
    else:
        env = CBDBeliefWrapper(gym.make("CartPole-v1"), **kwargs)
    _, info = env.reset(seed=0)
    assert np.all(np.asarray(info["cbd"]["beta"]) == 0.0)  # no evidence yet: b is π
    blended = 0
    for _ in range(150):
        _, _, term, trunc, info = env.step(env.action_space.sample())
        k = np.atleast_1d(info["cbd"]["category"])
        want = evidence_beta(0.6, env.store.evidence(k), 20.0)
        np.testing.assert_array_equal(np.atleast_1d(info["cbd"]["beta"]), want)
        blended += int(np.sum(info["cbd"]["blended"]))
        if not vector and (term or trunc):
            env.reset()
    assert blended > 0
    with pytest.raises(ValueError, match="fusion_n0 applies"):
        CBDBeliefWrapper(gym.make("CartPole-v1"), fusion_n0=3.0)
