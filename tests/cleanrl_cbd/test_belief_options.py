"""Outcome crediting (``--belief-credit outcome``) and evidence fusion (``--fusion evidence``,
cbd_sac's ``--gaussian-blend precision``) in the three scripts: tiny real runs that cross
``learning_starts`` and train, determinism, a killed-and-resumed run bit for bit, and the exact
ends of β_k through the scripts' own blend functions."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from cbd_wrappers import BeliefStore
from cbd_wrappers.preference import discrete_preference
from cleanrl_cbd import cbd_dqn, cbd_ppo_atari, cbd_sac_continuous
from tests.cleanrl_cbd.test_checkpoint import (
    DQN,
    assert_bit_identical,
    kill_resume_compare,
    model_tensors,
    records,
)

OPTIONS: dict[str, Any] = dict(belief_credit="outcome", credit_horizon=20, fusion="evidence")


def metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def learning(run_dir: str | Path) -> list[dict[str, Any]]:
    """The records without wall-clock values."""
    return [
        {k: v for k, v in r.items() if "SPS" not in k and not k.startswith("perf/")}
        for r in metrics(run_dir)
    ]


def dqn_args(tmp_path: Path, name: str, **overrides: Any) -> cbd_dqn.Args:
    base = cbd_dqn.Args(
        total_timesteps=600,
        learning_starts=200,
        train_frequency=50,
        gradient_steps=10,
        log_every=50,
        target_network_frequency=20,
        batch_size=32,
        buffer_size=1_000,
        hidden_sizes=(32, 32),
        n_categories=4,
        cbd_warmup=100,
        cbd_refit_every=200,
        cbd_flush_every=32,
        beta_start=0.3,
        explore="belief",
        eval_every=0,
        eval_episodes=1,
        progress=False,
        output_dir=str(tmp_path),
        run_name=name,
        **OPTIONS,
    )
    return replace(base, **overrides)


def test_cbd_dqn_with_both_options_trains_and_is_deterministic(tmp_path: Path) -> None:
    first = cbd_dqn.main(dqn_args(tmp_path, "a"))
    second = cbd_dqn.main(dqn_args(tmp_path, "b"))
    assert first["gradient_steps"] > 0
    losses = [r["losses/td_loss"] for r in metrics(first["run_dir"]) if "losses/td_loss" in r]
    assert losses and all(math.isfinite(x) for x in losses)
    store = first["store"]
    assert store.belief_credit == "outcome" and store.fitted
    # Weighted counts: not one per pair, as frequency crediting would give.
    assert store.belief.counts.sum() != store.n_observed
    assert learning(first["run_dir"]) == learning(second["run_dir"])
    a, b = first["agent"].state_dict(), second["agent"].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    np.testing.assert_array_equal(store.belief.counts, second["store"].belief.counts)
    config = json.loads((Path(first["run_dir"]) / "config.json").read_text())
    assert config["belief_credit"] == "outcome" and config["fusion"] == "evidence"


def test_cbd_dqn_default_options_leave_the_store_file_as_it_was(tmp_path: Path) -> None:
    out = cbd_dqn.main(
        dqn_args(tmp_path, "plain", belief_credit="frequency", credit_horizon=100, fusion="fixed")
    )
    store = out["store"]
    assert store.outcome is None and "belief_credit" not in store.state_dict()["config"]


def test_cbd_sac_with_both_options_and_the_precision_blend_trains(tmp_path: Path) -> None:
    args = cbd_sac_continuous.Args(
        env_id="Pendulum-v1",
        total_timesteps=300,
        learning_starts=100,
        batch_size=32,
        buffer_size=1_000,
        n_categories=4,
        cbd_warmup=50,
        cbd_refit_every=100,
        cbd_flush_every=16,
        beta_start=0.3,
        beta_final=0.6,
        eval_episodes=1,
        cuda=False,
        seed=3,
        progress=False,
        gaussian_blend="precision",
        save_model=True,
        output_dir=str(tmp_path),
        run_name="sac",
        **OPTIONS,
    )
    out = cbd_sac_continuous.main(args)
    assert out["gradient_steps"] > 0
    rows = [r for r in metrics(out["run_dir"]) if "losses/actor_loss" in r]
    assert rows and all(math.isfinite(r["losses/actor_loss"]) for r in rows)
    assert out["agent"].blend == "precision"
    assert out["store"].belief_credit == "outcome"
    # Every pair was credited by the end (those still waiting for a return, cut).
    assert out["store"].n_observed == 300
    meta = torch.load(Path(out["run_dir"]) / "model.pt", weights_only=True)["meta"]
    assert meta["gaussian_blend"] == "precision" and meta["fusion"] == "evidence"


def test_cbd_ppo_with_both_options_trains(tmp_path: Path) -> None:
    args = cbd_ppo_atari.Args(
        env_id="ALE/Breakout-v5",
        seed=3,
        cuda=False,
        num_envs=2,
        num_steps=16,
        total_timesteps=64,
        num_minibatches=2,
        update_epochs=2,
        n_categories=4,
        cbd_warmup=16,
        cbd_refit_every=32,
        beta_start=0.3,
        beta_final=0.6,
        eval_episodes=1,
        eval_max_steps=30,
        progress=False,
        output_dir=str(tmp_path),
        run_name="ppo",
        **OPTIONS,
    )
    out = cbd_ppo_atari.main(args)
    updates = [r for r in metrics(out["run_dir"]) if "losses/policy_loss" in r]
    assert len(updates) == 2 and all(math.isfinite(r["losses/policy_loss"]) for r in updates)
    # β_k ≤ β_t: the stored β of the ratio is the fused one.
    assert all(0.0 <= r["cbd/beta"] <= 0.6 for r in updates)


def test_cbd_dqn_with_outcome_crediting_killed_and_resumed_is_bit_identical(
    tmp_path: Path,
) -> None:
    flags = [*DQN, "--belief-credit", "outcome", "--credit-horizon", "50"]
    flags += ["--fusion", "evidence", "--cbd-flush-every", "64"]
    straight, resumed = kill_resume_compare(tmp_path, "cbd_dqn", flags)
    assert_bit_identical(model_tensors(straight / "model.pt"), model_tensors(resumed / "model.pt"))
    assert records(straight) == records(resumed)
    a = np.load(straight / "beliefs.npz", allow_pickle=False)
    b = np.load(resumed / "beliefs.npz", allow_pickle=False)
    assert "outcome.mean" in a.files
    assert a.files == b.files and all(
        np.array_equal(a[k], b[k]) for k in a.files if k != "__meta__"
    )


# ---------------------------------------------------------------- the exact ends of β_k


def fitted_store(discrete: bool) -> BeliefStore:
    env = gym.make("CartPole-v1" if discrete else "Pendulum-v1")
    store = BeliefStore(env.observation_space, env.action_space, n_categories=2, warmup=8)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(40, *env.observation_space.shape)).astype(np.float32)
    actions = rng.integers(0, 2, 40) if discrete else rng.uniform(-1, 1, (40, 1)).astype(np.float32)
    store.observe(obs, actions)
    return store


def test_beta_k_ends_through_cbd_dqn_target() -> None:
    """β_k = 0 (no evidence) is the β = 0 target; full evidence is today's fixed-β target."""
    store = fitted_store(discrete=True)
    k = np.array([0, 1, 0, 1])
    q = torch.randn(4, 2, generator=torch.Generator().manual_seed(0))
    prior = store.prior_torch(k)
    fixed = discrete_preference(q, prior, 0.4, "softmax", 0.5)
    tiny = replace(cbd_dqn.Args(), fusion="evidence", fusion_n0=1e-30)
    full = cbd_dqn.belief_beta(tiny, store, 0.4, k, torch.device("cpu"))
    assert isinstance(full, torch.Tensor) and full.tolist() == [torch.tensor(0.4).item()] * 4
    assert torch.equal(discrete_preference(q, prior, full, "softmax", 0.5), fixed)
    empty = BeliefStore(store.observation_space, store.action_space, n_categories=2, warmup=8)
    none = cbd_dqn.belief_beta(replace(tiny, fusion_n0=10.0), empty, 0.4, k, torch.device("cpu"))
    assert none.tolist() == [0.0] * 4
    zero = discrete_preference(q, prior, none, "softmax", 0.5)
    assert torch.equal(zero, discrete_preference(q, prior, 0.0, "softmax", 0.5))
    # Hand values: n_k = evidence of each row's category, β_k = 0.4·n_k/(n_k + 10).
    n = store.evidence(k)
    half = cbd_dqn.belief_beta(replace(tiny, fusion_n0=10.0), store, 0.4, k, torch.device("cpu"))
    np.testing.assert_allclose(half.numpy(), 0.4 * n / (n + 10.0), rtol=1e-6)


def test_beta_k_ends_through_cbd_sac_actor_both_blends() -> None:
    store = fitted_store(discrete=False)
    empty = BeliefStore(store.observation_space, store.action_space, n_categories=2, warmup=8)
    k = np.array([0, 1, 1])
    obs = torch.randn(3, 3, generator=torch.Generator().manual_seed(1))
    for blend in ("moment", "precision"):
        torch.manual_seed(0)
        actor = cbd_sac_continuous.Actor(3, gym.make("Pendulum-v1").action_space, blend)
        prior = store.prior_torch(k)
        full = cbd_sac_continuous.belief_beta(store, k, 0.3, "evidence", 1e-30, "cpu")
        zero = cbd_sac_continuous.belief_beta(empty, k, 0.3, "evidence", 10.0, "cpu")
        assert zero.tolist() == [0.0] * 3
        for beta, same in ((full, 0.3), (zero, 0.0)):
            torch.manual_seed(5)
            got = actor.get_action(obs, prior, beta)
            torch.manual_seed(5)
            want = actor.get_action(obs, prior, same)
            assert all(torch.equal(a, b) for a, b in zip(got, want, strict=True)), blend
