"""Tests of cleanrl_cbd/cbd_ppo_atari.py: tiny real Atari runs, the equations by hand, PPO ≡ β=0."""

from __future__ import annotations

import importlib
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from cbd_wrappers import BeliefStore
from cbd_wrappers.preference import mixture_log_probs

ppo = importlib.import_module("cleanrl_cbd.cbd_ppo_atari")

PAPER_GAMES = [
    "AirRaid",
    "Alien",
    "Amidar",
    "Asteroids",
    "Breakout",
    "Centipede",
    "FishingDerby",
    "Zaxxon",
]


def tiny_args(tmp_path: Path, name: str, **overrides: Any) -> Any:
    """Two envs x 16 steps x 2 iterations on Breakout: two full PPO updates in a few seconds."""
    base = ppo.Args(
        env_id="ALE/Breakout-v5",
        seed=3,
        cuda=False,
        threads=1,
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
        output_dir=str(tmp_path),
        run_name=name,
    )
    return replace(base, **overrides)


def read_metrics(run_dir: str | Path) -> list[dict[str, float]]:
    lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def learning_records(run_dir: str | Path) -> list[dict[str, float]]:
    """Everything that depends on learning, without wall-clock keys."""
    out = []
    for row in read_metrics(run_dir):
        kept = {
            k: v for k, v in row.items() if k == "step" or k.split("/")[0] in ("losses", "eval")
        }
        kept.update({k: v for k, v in row.items() if k.startswith("charts/episodic")})
        if len(kept) > 1:
            out.append(kept)
    return out


def params(agent: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in agent.state_dict().items()}


# --------------------------------------------------------------------------- equations by hand
def log_b(pi: list[list[float]], prior: list[list[float]], beta: Any) -> torch.Tensor:
    """Eq. 20 as the script computes it: log_softmax of the logits, then the log-space mixture."""
    logits = torch.log(torch.tensor(pi, dtype=torch.float64))
    return mixture_log_probs(
        torch.log_softmax(logits, -1), torch.log(torch.tensor(prior, dtype=torch.float64)), beta
    )


def test_eq20_by_hand() -> None:
    # π = (0.5, 0.25, 0.25), P_k = (0.1, 0.2, 0.7), β = 0.4:
    # b = 0.6 π + 0.4 P = (0.30 + 0.04, 0.15 + 0.08, 0.15 + 0.28) = (0.34, 0.23, 0.43).
    pi, prior = [[0.5, 0.25, 0.25]], [[0.1, 0.2, 0.7]]
    expected = [math.log(0.34), math.log(0.23), math.log(0.43)]
    assert log_b(pi, prior, 0.4)[0].tolist() == pytest.approx(expected, abs=1e-12)
    # β = 0 is exactly PPO's log π.
    log_pi = torch.log_softmax(torch.log(torch.tensor(pi, dtype=torch.float64)), -1)
    assert torch.equal(log_b(pi, prior, 0.0), log_pi)
    # A per-sample β (as stored in the rollout) acts row by row.
    two = log_b(pi * 2, prior * 2, torch.tensor([0.4, 0.0], dtype=torch.float64))
    assert two[0].tolist() == pytest.approx(expected, abs=1e-12)
    assert two[1].tolist() == pytest.approx([math.log(0.5), math.log(0.25), math.log(0.25)])


def test_script_defines_no_eq7_of_its_own() -> None:
    source = Path(ppo.__file__).read_text()
    for name in ("def belief_probs", "def blend_", "def squashed_log_prob", "logaddexp"):
        assert name not in source


def test_ratio_and_clipped_surrogate_by_hand() -> None:
    # Collection: π_old = (0.5, 0.25, 0.25), P = (0.1, 0.2, 0.7), β = 0.4
    # -> b_old = (0.34, 0.23, 0.43).
    # After an update π_θ = (0.2, 0.3, 0.5) -> b_θ = 0.6 π_θ + 0.4 P = (0.16, 0.26, 0.58).
    prior = [[0.1, 0.2, 0.7]] * 2
    old = log_b([[0.5, 0.25, 0.25]] * 2, prior, 0.4)
    new = log_b([[0.2, 0.3, 0.5]] * 2, prior, 0.4)
    actions = torch.tensor([2, 0])
    old_lp = old.gather(1, actions[:, None]).squeeze(1)
    new_lp = new.gather(1, actions[:, None]).squeeze(1)
    adv = torch.tensor([1.0, 2.0], dtype=torch.float64)
    loss, ratio = ppo.clipped_surrogate(new_lp - old_lp, adv, clip=0.1)
    # ratio = b_θ/b_old: 0.58/0.43 = 1.348837..., 0.16/0.34 = 0.470588...
    assert ratio.tolist() == pytest.approx([0.58 / 0.43, 0.16 / 0.34], abs=1e-12)
    # min(r A, clip(r) A): sample 1 -> min(1.3488, 1.1) = 1.1;
    # sample 2 -> min(0.9412, 1.8) = 0.9412.
    assert loss.item() == pytest.approx(-(1.1 + 2 * 0.16 / 0.34) / 2, abs=1e-12)
    # The paper's π_θold denominator would give 0.58/0.25 = 2.32 for sample 1: not 1 at θ = θold.
    assert not math.isclose(ratio[0].item(), 0.58 / 0.25)


def test_gae_by_hand() -> None:
    # γ = 0.9, λ = 0.8; transition 1 ends an episode (e.g. a lost life): no bootstrap across it.
    rewards = torch.tensor([[1.0], [0.0], [2.0]], dtype=torch.float64)
    values = torch.tensor([[0.5], [0.4], [0.3]], dtype=torch.float64)
    ends = torch.tensor([[0.0], [1.0], [0.0]], dtype=torch.float64)
    next_value = torch.tensor([0.2], dtype=torch.float64)
    adv, ret = ppo.compute_gae(rewards, values, ends, next_value, 0.9, 0.8)
    # t=2: δ = 2 + 0.9·0.2 − 0.3 = 1.88; t=1: δ = 0 − 0.4 = −0.4 (ended);
    # t=0: δ = 1 + 0.9·0.4 − 0.5 = 0.86, A = 0.86 + 0.9·0.8·(−0.4) = 0.572.
    assert adv[:, 0].tolist() == pytest.approx([0.572, -0.4, 1.88], abs=1e-12)
    assert ret[:, 0].tolist() == pytest.approx([1.072, 0.0, 2.18], abs=1e-12)


def test_truncation_bootstrap_by_hand() -> None:
    # Four envs: 0 terminated, 1 truncated (time limit), 2 lost a life (terminal for learning),
    # 3 truncated on a terminal step. Only env 1 is bootstrapped, with V(final_obs) = 5.
    terminal = np.array([True, False, True, True])
    trunc = np.array([False, True, False, True])
    final_obs = np.empty(4, dtype=object)
    final_obs[1] = np.full((2, 2), 5, dtype=np.uint8)
    final_obs[3] = np.full((2, 2), 9, dtype=np.uint8)
    seen = []

    def value_fn(frames: np.ndarray) -> np.ndarray:
        seen.append(frames.copy())
        return frames.reshape(len(frames), -1).mean(axis=1)

    bootstrap = ppo.truncation_bootstrap(terminal, trunc, final_obs, value_fn)
    assert bootstrap.tolist() == [0.0, 5.0, 0.0, 0.0] and bootstrap.dtype == np.float32
    assert len(seen) == 1 and seen[0].shape == (1, 2, 2)  # one batched value call
    none = np.zeros(4, dtype=bool)
    assert ppo.truncation_bootstrap(none, none, None, None).tolist() == [0.0] * 4


# --------------------------------------------------------------------------- real runs
def test_tiny_breakout_run_does_two_updates(tmp_path: Path) -> None:
    args = tiny_args(tmp_path, "tiny", save_model=True)
    torch.manual_seed(args.seed)
    initial = params(ppo.Agent(4))
    out = ppo.main(args)
    assert out["global_step"] == 64
    rows = read_metrics(out["run_dir"])
    updates = [r for r in rows if "losses/policy_loss" in r]
    assert len(updates) == 2
    for r in updates:
        assert all(
            math.isfinite(r[k]) for k in r if k.startswith("losses/") and "variance" not in k
        )
        assert 0.3 <= r["cbd/beta"] <= 0.6
        assert r["charts/SPS"] > 0
    assert updates[-1]["cbd/fitted"] == 1.0 and updates[-1]["cbd/categories_used"] >= 1
    assert updates[-1]["cbd/prior_entropy"] < math.log(4) + 1e-9
    assert any("eval/episodic_return" in r for r in rows)
    assert any(k.startswith("perf/") for r in rows for k in r)
    final = params(out["agent"])
    assert any(not torch.equal(initial[k], final[k]) for k in initial)
    config = json.loads((Path(out["run_dir"]) / "config.json").read_text())
    assert (Path(out["run_dir"]) / "DONE").exists()  # the harness's end-of-run marker
    assert config["variant"] == "cbdppo" and config["batch_size"] == 32
    assert out["store"].n_observed == 64


def test_ppo_equivalence_beta_zero_is_exactly_ppo(tmp_path: Path) -> None:
    """--no-cbd (no store at all) and the CBD path with β ≡ 0 give bit-identical learning."""
    plain = ppo.main(tiny_args(tmp_path, "ppo", cbd=False))
    zero = ppo.main(tiny_args(tmp_path, "beta0", beta_start=0.0, beta_final=0.0))
    assert zero["store"] is not None and zero["store"].fitted  # the CBD machinery did run
    assert learning_records(plain["run_dir"]) == learning_records(zero["run_dir"])
    a, b = params(plain["agent"]), params(zero["agent"])
    assert all(torch.equal(a[k], b[k]) for k in a)
    # And β > 0 really changes the run, so the comparison above is not vacuous.
    cbd = ppo.main(tiny_args(tmp_path, "cbd"))
    c = params(cbd["agent"])
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_determinism_same_seed_same_numbers(tmp_path: Path) -> None:
    first = ppo.main(tiny_args(tmp_path, "d1"))
    second = ppo.main(tiny_args(tmp_path, "d2"))
    assert learning_records(first["run_dir"]) == learning_records(second["run_dir"])
    a, b = params(first["agent"]), params(second["agent"])
    assert all(torch.equal(a[k], b[k]) for k in a)
    np.testing.assert_array_equal(first["store"].belief.counts, second["store"].belief.counts)


def test_save_and_load(tmp_path: Path) -> None:
    out = ppo.main(tiny_args(tmp_path, "saved", save_model=True))
    run_dir = Path(out["run_dir"])
    state = torch.load(run_dir / "model.pt", weights_only=True)
    agent = ppo.Agent(4)
    agent.load_state_dict(state["agent"])
    for k, v in out["agent"].state_dict().items():
        assert torch.equal(agent.state_dict()[k], v)
    trained = out["store"]
    store = BeliefStore.load(
        run_dir / "beliefs.npz", trained.observation_space, trained.action_space
    )
    np.testing.assert_array_equal(store.belief.table(), trained.belief.table())
    frames = np.random.default_rng(0).integers(0, 256, size=(5, 4, 84, 84), dtype=np.uint8)
    np.testing.assert_array_equal(store.categorize(frames), trained.categorize(frames))
    # The reloaded pair acts exactly as the trained one in an (ε-greedy, seeded) evaluation.
    args = tiny_args(tmp_path, "eval")
    ppo.check_args(args)
    envs = ppo.make_vector_env(args, 1, max_steps=20)
    try:
        before = ppo.evaluate(out["agent"], trained, 0.6, envs, seed=7, epsilon=0.05)
        after = ppo.evaluate(agent, store, 0.6, envs, seed=7, epsilon=0.05)
    finally:
        envs.close()
    assert before == after


def test_truncation_is_bootstrapped_path(tmp_path: Path) -> None:
    """Episodes cut by a time limit run through the final_obs bootstrap and are all logged."""
    out = ppo.main(tiny_args(tmp_path, "trunc", max_episode_steps=8, eval_episodes=0))
    episodes = [r for r in read_metrics(out["run_dir"]) if "charts/episodic_length" in r]
    # 2 envs x 32 steps, every episode truncated at 8 steps (or ended earlier): >= 8 episodes,
    # including pairs that finish on the same step.
    assert len(episodes) >= 8
    assert {r["step"] for r in episodes if r["charts/episodic_length"] == 8}
    steps = [r["step"] for r in episodes]
    assert len(steps) > len(set(steps))  # same-step finishes are not dropped


def test_ratio_is_one_before_the_first_update(tmp_path: Path) -> None:
    """One epoch of one minibatch: its losses are computed before any step, so b_θ = b_old.

    The k-means fit happens in the middle of the rollout (warmup 16 of 32 observations), so
    recomputing P_k at update time instead of using the stored rows would break this.
    """
    args = tiny_args(tmp_path, "ratio", total_timesteps=32, num_minibatches=1, update_epochs=1)
    out = ppo.main(args)
    (update,) = [r for r in read_metrics(out["run_dir"]) if "losses/approx_kl" in r]
    assert out["store"].fitted and update["cbd/beta"] > 0
    assert abs(update["losses/old_approx_kl"]) < 1e-5 and update["losses/clipfrac"] == 0.0


class CountSteps(gym.vector.VectorWrapper):
    def __init__(self, env: gym.vector.VectorEnv) -> None:
        super().__init__(env)
        self.steps = 0

    def step(self, actions: Any) -> Any:
        self.steps += 1
        return super().step(actions)


def never_fire_agent() -> Any:
    """An agent whose argmax is NOOP in every state: greedily it never starts a Breakout game."""
    agent = ppo.Agent(4)
    with torch.no_grad():
        agent.actor.weight.zero_()
        agent.actor.bias.copy_(torch.tensor([5.0, -5.0, -5.0, -5.0]))
    return agent


def test_eval_of_a_never_fire_policy_terminates(tmp_path: Path) -> None:
    """Defect 10: a greedy evaluation of an agent that never presses FIRE plays Breakout until
    the step cap; ε-greedy (ε = 0.05) presses FIRE by chance and the episode ends by losing."""
    args = tiny_args(tmp_path, "eval")
    ppo.check_args(args)
    agent, cap = never_fire_agent(), 4_000  # seeds 3-8 end in 324-859 steps
    envs = CountSteps(ppo.make_vector_env(args, 1, max_steps=cap))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # batch-1 convolutions: more threads only contend on 2 cores
    try:
        # ε = 0 (the old protocol) would run to the cap: shown on a short cap to keep this fast.
        short = CountSteps(ppo.make_vector_env(args, 1, max_steps=200))
        assert ppo.evaluate(agent, None, 0.0, short, seed=3, epsilon=0.0) == [0.0]
        assert short.steps == 200
        short.close()
        ppo.evaluate(agent, None, 0.0, envs, seed=3, epsilon=args.eval_epsilon)
        assert envs.steps < cap  # terminated (all lives lost), not truncated
    finally:
        envs.close()
        torch.set_num_threads(threads)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"env_id": "CartPole-v1"}, "Atari id"),
        ({"num_envs": 0}, "--num-envs"),
        ({"num_minibatches": 3}, "divisible"),
        ({"total_timesteps": 10}, "at least one batch"),
        ({"beta_final": 1.5}, "--beta-final"),
        ({"beta_fraction": 0.0}, "--beta-fraction"),
        ({"max_episode_steps": 0}, "--max-episode-steps"),
        ({"eval_epsilon": 1.5}, "--eval-epsilon"),
        ({"eval_max_steps": 0}, "--eval-max-steps"),
    ],
)
def test_bad_input_errors(tmp_path: Path, overrides: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ppo.check_args(tiny_args(tmp_path, "bad", **overrides))


# --------------------------------------------------------------------------- the paper's games
def smoke(tmp_path: Path, game: str) -> None:
    args = tiny_args(
        tmp_path,
        game,
        env_id=f"ALE/{game}-v5",
        num_envs=1,
        num_steps=16,
        total_timesteps=32,
        cbd_warmup=8,
        eval_max_steps=10,
    )
    out = ppo.main(args)
    updates = [r for r in read_metrics(out["run_dir"]) if "losses/policy_loss" in r]
    assert len(updates) == 2 and all(math.isfinite(r["losses/value_loss"]) for r in updates)


@pytest.mark.parametrize("game", PAPER_GAMES)
def test_smoke_paper_games(tmp_path: Path, game: str) -> None:
    """Each of the paper's 8 games builds, acts, categorises and does two updates (~1.5 s)."""
    smoke(tmp_path, game)


@pytest.mark.skipif(
    importlib.util.find_spec("moviepy") is None, reason="video capture needs moviepy"
)
def test_capture_video(tmp_path: Path) -> None:
    out = ppo.main(tiny_args(tmp_path, "video", capture_video=True))
    assert list(Path(out["run_dir"]).rglob("*.mp4"))


def test_each_rollout_observation_is_featurised_once(tmp_path: Path, monkeypatch) -> None:
    """The category that gives the prior is the one credited: one pass through the featuriser per
    rollout step (evaluation and the update's own lookups come on top), none at the credit."""
    from cbd_wrappers.features import PixelFeaturizer

    calls = {"rows": 0}
    pre = PixelFeaturizer.pre

    def counting(self, obs):
        calls["rows"] += len(obs)
        return pre(self, obs)

    monkeypatch.setattr(PixelFeaturizer, "pre", counting)
    monkeypatch.setattr(
        BeliefStore, "observe", lambda *a, **k: pytest.fail("rollouts credit through credit()")
    )
    out = ppo.main(tiny_args(tmp_path, "once", eval_episodes=0))
    assert out["store"].n_observed == 64
    # 64 rollout rows, plus the bootstrap value's prior of the last observations per iteration
    assert calls["rows"] <= 64 + 2 * 2, calls
