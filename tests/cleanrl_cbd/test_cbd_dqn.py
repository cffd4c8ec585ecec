"""CBDQ script: tiny runs in every mode, DQN equivalence, determinism, truncation, save/load."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from cbd_wrappers import BeliefStore
from cleanrl_cbd import cbd_dqn


def tiny_args(tmp_path: Path, **overrides: Any) -> cbd_dqn.Args:
    """Crosses learning_starts (200) and makes ~80 gradient updates in about a second."""
    kwargs: dict[str, Any] = dict(
        env_id="CartPole-v1",
        total_timesteps=600,
        learning_starts=200,
        train_frequency=50,
        gradient_steps=10,
        log_every=50,  # a record every phase
        target_network_frequency=20,
        batch_size=32,
        buffer_size=1_000,
        hidden_sizes=(32, 32),
        n_categories=4,
        cbd_warmup=100,
        cbd_refit_every=200,
        beta_start=0.2,
        beta_final=0.5,
        eval_every=300,
        eval_episodes=2,
        seed=3,
        output_dir=str(tmp_path),
        run_name="run",
        progress=False,
    )
    kwargs.update(overrides)
    return cbd_dqn.Args(**kwargs)


def records(run_dir: str | Path) -> list[dict[str, Any]]:
    with open(Path(run_dir) / "metrics.jsonl", encoding="utf-8") as fh:
        return [json.loads(line) for line in fh]


def values(run_dir: str | Path, key: str) -> list[float]:
    return [r[key] for r in records(run_dir) if key in r]


MODES: list[dict[str, Any]] = [
    {},
    {"smoothing": "softmax", "temperature_start": 1.0, "temperature_final": 0.1},
    {"smoothing": "clipped_max", "temperature_start": 0.2, "temperature_final": 0.05},
    {"smoothing": "clipped_softmax", "top_k": 2},
    {"smoothing": "bayesian", "temperature_start": 1.0},
    {"double": True},
    {"dueling": True},
    {"prior_state": "current"},
    {"explore": "belief"},
    {"num_envs": 2},
    {"num_envs": 2, "explore": "belief", "double": True, "dueling": True},
    {"cbd": False},
    {"cbd": False, "double": True, "smoothing": "softmax"},
]


@pytest.mark.parametrize("mode", MODES, ids=lambda m: ",".join(f"{k}={v}" for k, v in m.items()))
def test_tiny_run_every_mode(tmp_path: Path, mode: dict[str, Any]) -> None:
    out = cbd_dqn.main(tiny_args(tmp_path, **mode))
    assert torch.is_grad_enabled()  # main() runs under no_grad and gives autograd back
    losses = values(out["run_dir"], "losses/td_loss")
    assert out["gradient_steps"] >= 80 and len(losses) >= 8
    assert all(np.isfinite(losses))
    assert len(values(out["run_dir"], "charts/episodic_return")) > 0
    evals = [r for r in records(out["run_dir"]) if "eval/episodic_return" in r]
    assert [r["step"] for r in evals] == [300, 600] and evals[-1].get("final") is True
    assert (Path(out["run_dir"]) / "DONE").exists()
    assert (Path(out["run_dir"]) / "config.json").exists()
    assert any(p.name.startswith("events.out.tfevents") for p in Path(out["run_dir"]).iterdir())
    if mode.get("cbd", True):
        assert values(out["run_dir"], "cbd/beta")[-1] > 0.2
        assert values(out["run_dir"], "cbd/categories_used")[-1] > 1
        entropy = values(out["run_dir"], "cbd/prior_entropy")
        assert all(0.0 < h <= np.log(2) + 1e-6 for h in entropy)
    else:
        assert not values(out["run_dir"], "cbd/prior_entropy")


@pytest.mark.parametrize(
    "env_id", ["Acrobot-v1", "MountainCar-v0", "LunarLander-v3", "FrozenLake-v1"]
)
def test_other_envs(tmp_path: Path, env_id: str) -> None:
    out = cbd_dqn.main(tiny_args(tmp_path, env_id=env_id, eval_every=0, eval_episodes=1))
    assert out["gradient_steps"] > 0 and np.isfinite(out["eval/episodic_return"])


def test_cbd_with_beta_zero_is_dqn(tmp_path: Path) -> None:
    """β = 0 with smoothing max: the CBD path (store, wrapper, lookups) gives DQN's losses."""
    for extra in ({}, {"double": True}, {"dueling": True, "num_envs": 2}):
        cbd = cbd_dqn.main(
            tiny_args(tmp_path, run_name="cbd", beta_start=0.0, beta_final=0.0, **extra)
        )
        dqn = cbd_dqn.main(tiny_args(tmp_path, run_name="dqn", cbd=False, **extra))
        cbd_losses = values(cbd["run_dir"], "losses/td_loss")
        assert cbd_losses == values(dqn["run_dir"], "losses/td_loss")
        assert values(cbd["run_dir"], "eval/episodic_return") == values(
            dqn["run_dir"], "eval/episodic_return"
        )
        # ... and β > 0 does change the targets.
        on = cbd_dqn.main(tiny_args(tmp_path, run_name="on", beta_start=0.5, beta_final=0.5))
        assert values(on["run_dir"], "losses/td_loss") != cbd_losses
        for name in ("cbd", "dqn", "on"):
            for f in (tmp_path / name).iterdir():
                f.unlink()


@pytest.mark.parametrize("smoothing", ["softmax", "clipped_max", "clipped_softmax", "bayesian"])
def test_beta_zero_is_the_baseline_for_every_smoothing_but_bayesian(
    tmp_path: Path, smoothing: str
) -> None:
    """β = 0 removes P_k from b, but bayesian's q ∝ P_k·exp(Q/τ) uses P_k whatever β is."""
    temps = {"temperature_start": 0.2, "temperature_final": 0.05}
    cbd = cbd_dqn.main(
        tiny_args(
            tmp_path, run_name="cbd", smoothing=smoothing, beta_start=0.0, beta_final=0.0, **temps
        )
    )
    dqn = cbd_dqn.main(tiny_args(tmp_path, run_name="dqn", smoothing=smoothing, cbd=False, **temps))
    cbd_losses, dqn_losses = (
        values(cbd["run_dir"], "losses/td_loss"),
        values(dqn["run_dir"], "losses/td_loss"),
    )
    if smoothing == "bayesian":
        # Once the categories are fitted, P_k is not uniform and enters q: the losses part.
        fitted = [used > 0 for used in values(cbd["run_dir"], "cbd/categories_used")]
        first = fitted.index(True)
        assert first < len(fitted) - 2 and cbd_losses[first] != dqn_losses[first]
    else:
        assert cbd_losses == dqn_losses


def test_help_says_which_smoothing_breaks_the_beta_zero_equivalence(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import tyro

    monkeypatch.setenv("COLUMNS", "400")
    with pytest.raises(SystemExit):
        tyro.cli(cbd_dqn.Args, args=["--help"])
    text = " ".join(capsys.readouterr().out.replace("│", " ").split())
    cbd_help = text[text.index("--cbd, --no-cbd") : text.index("--n-categories")]
    assert "β = 0" in cbd_help and "bayesian" in cbd_help
    assert "except ``bayesian``" in " ".join((cbd_dqn.__doc__ or "").split())


@pytest.mark.parametrize(
    "mode",
    [{"cbd": False}, {"beta_start": 0.0, "beta_final": 0.0}],
    ids=["no-cbd", "beta-zero"],
)
def test_explore_belief_without_beliefs_is_plain_epsilon_greedy(
    tmp_path: Path, mode: dict[str, Any]
) -> None:
    """With no store, or β = 0, eq. 7's exploratory policy is the uniform one: the same run."""
    always = {"start_e": 1.0, "end_e": 1.0, **mode}  # every action is exploratory
    belief = cbd_dqn.main(tiny_args(tmp_path, run_name="belief", explore="belief", **always))
    uniform = cbd_dqn.main(tiny_args(tmp_path, run_name="uniform", explore="uniform", **always))
    for key in ("charts/episodic_return", "losses/td_loss"):
        assert values(belief["run_dir"], key) == values(uniform["run_dir"], key)
    assert len(set(values(uniform["run_dir"], "charts/episodic_length"))) > 3  # really random


def test_explore_belief_draws_from_the_prior_at_beta_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """β = 1 and ε = 1: every action is a draw from P_k(·|s_t), the wrapper's reported prior."""
    drawn: list[tuple[np.ndarray, np.ndarray]] = []
    original = cbd_dqn.sample_categorical

    def recording(probs: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
        out = original(probs, uniform)
        drawn.append((probs.numpy().copy(), out.numpy().copy()))
        return out

    monkeypatch.setattr(cbd_dqn, "sample_categorical", recording)
    cbd_dqn.main(
        tiny_args(
            tmp_path,
            explore="belief",
            start_e=1.0,
            end_e=1.0,
            beta_start=1.0,
            beta_final=1.0,
            beta_schedule="constant",
        )
    )
    probs = np.concatenate([p for p, _ in drawn])
    assert np.allclose(probs.sum(axis=1), 1.0)
    assert np.abs(probs - 0.5).max() > 0.05  # the fitted beliefs, not the uniform policy


class StartThreeEnv(gym.Env):
    """Actions are Discrete(2, start=3): 3 and 4 (rewarded). Any other action is an error."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2, start=3)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action: int):
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r} for {self.action_space}")
        self.t += 1
        obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return obs, float(action == 4), False, self.t >= 10, {}


@pytest.mark.parametrize("mode", [{}, {"cbd": False}, {"explore": "belief"}])
def test_discrete_actions_with_a_start_offset(tmp_path: Path, mode: dict[str, Any]) -> None:
    """Training, evaluation and --eval-only all send actions in start..start+n-1."""
    gym.register("CbdTestStartThree-v0", entry_point=StartThreeEnv)
    try:
        out = cbd_dqn.main(
            tiny_args(tmp_path, env_id="CbdTestStartThree-v0", save_model=True, **mode)
        )
        # The greedy agent has learnt index 1 (action 4, rewarded); an offset dropped in
        # evaluation would send 0 or 1, which the env rejects.
        assert values(out["run_dir"], "eval/episodic_return")[-1] == 10.0
        model = str(Path(out["run_dir"]) / "model.pt")
        again = cbd_dqn.main(
            tiny_args(
                tmp_path,
                env_id="CbdTestStartThree-v0",
                run_name="ev",
                eval_only=True,
                load_model=model,
            )
        )
        assert again["eval/episodic_return"] == pytest.approx(out["eval/episodic_return"])
    finally:
        gym.registry.pop("CbdTestStartThree-v0")


def test_determinism(tmp_path: Path) -> None:
    a = cbd_dqn.main(tiny_args(tmp_path, run_name="a", explore="belief"))
    b = cbd_dqn.main(tiny_args(tmp_path, run_name="b", explore="belief"))
    for key in ("losses/td_loss", "charts/episodic_return", "eval/episodic_return", "cbd/beta"):
        assert values(a["run_dir"], key) == values(b["run_dir"], key)
    c = cbd_dqn.main(tiny_args(tmp_path, run_name="c", explore="belief", seed=4))
    assert values(a["run_dir"], "losses/td_loss") != values(c["run_dir"], "losses/td_loss")


class CountEnv(gym.Env):
    """obs = the step count; never terminates, so every episode end is a truncation."""

    observation_space = gym.spaces.Box(0.0, 100.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action: int):
        self.t += 1
        return np.array([float(self.t)], np.float32), 1.0, False, False, {}


def test_truncation_is_bootstrapped_with_the_true_final_obs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gym.register("CbdTestCount-v0", entry_point=CountEnv, max_episode_steps=5)
    added: list[tuple[np.ndarray, ...]] = []

    class Recording(cbd_dqn.ReplayBuffer):
        def add(self, obs, next_obs, actions, rewards, terminated):  # type: ignore[override]
            added.append((obs.copy(), next_obs.copy(), np.array(terminated)))
            super().add(obs, next_obs, actions, rewards, terminated)

    monkeypatch.setattr(cbd_dqn, "ReplayBuffer", Recording)
    try:
        cbd_dqn.main(tiny_args(tmp_path, env_id="CbdTestCount-v0", num_envs=2, eval_episodes=1))
    finally:
        gym.registry.pop("CbdTestCount-v0")
    obs = np.concatenate([a[0] for a in added])[:, 0]
    next_obs = np.concatenate([a[1] for a in added])[:, 0]
    terminated = np.concatenate([a[2] for a in added])
    np.testing.assert_array_equal(next_obs, obs + 1)  # the final obs 5, never the reset obs 0
    assert (next_obs == 5).sum() > 50 and not terminated.any()


def test_replay_buffer_wraps_with_many_envs(rng: np.random.Generator) -> None:
    rb = cbd_dqn.ReplayBuffer(5, gym.spaces.Box(-1, 1, (2,), np.float32))
    for t in range(4):
        rb.add(
            np.full((2, 2), t),
            np.full((2, 2), t + 1),
            np.array([0, 1]),
            np.ones(2),
            np.array([False, True]),
        )
    assert len(rb) == 5 and rb.full
    assert sorted(rb.obs[:, 0].tolist()) == [
        1,
        2,
        2,
        3,
        3,
    ]  # 8 rows into 5 slots: the oldest 3 are gone
    assert rb.sample_idx(100, rng).max() < 5


def test_save_load_evaluate(tmp_path: Path) -> None:
    out = cbd_dqn.main(tiny_args(tmp_path, save_model=True, dueling=True, eval_episodes=3))
    run_dir = Path(out["run_dir"])
    checkpoint = torch.load(run_dir / "model.pt", weights_only=True)
    assert {"q_network", "target_network", "meta"} <= set(checkpoint)
    env = gym.make("CartPole-v1")
    store = BeliefStore.load(run_dir / "beliefs.npz", env.observation_space, env.action_space)
    assert store.n_observed == 600 and len(store.summary()) == 4
    # The saved network reproduces the final evaluation (same eval seeds).
    summary = cbd_dqn.main(
        tiny_args(
            tmp_path,
            run_name="ev",
            eval_only=True,
            load_model=str(run_dir / "model.pt"),
            eval_episodes=3,
        )
    )
    assert summary["eval/episodic_return"] == pytest.approx(out["eval/episodic_return"])
    assert (tmp_path / "ev" / "eval.json").exists()


def test_no_cbd_builds_no_store(tmp_path: Path) -> None:
    out = cbd_dqn.main(tiny_args(tmp_path, cbd=False, save_model=True))
    assert (Path(out["run_dir"]) / "model.pt").exists()
    assert not (Path(out["run_dir"]) / "beliefs.npz").exists()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"num_envs": 0}, "--num-envs"),
        ({"beta_final": 1.5}, "--beta-final"),
        ({"beta_fraction": 0.0}, "--beta-fraction"),
        ({"smoothing": "softmax", "temperature_start": 0.0}, "temperature"),
        ({"smoothing": "clipped_max", "temperature_start": 2.0}, "clipped_max"),
        ({"eval_only": True}, "--load-model"),
        ({"batch_size": 10, "buffer_size": 5}, "--batch-size"),
        ({"learning_rate": -1.0}, "--learning-rate"),
    ],
)
def test_bad_flags(tmp_path: Path, overrides: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        cbd_dqn.main(tiny_args(tmp_path, **overrides))


def test_bad_env_and_model(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="Discrete action space"):
        cbd_dqn.main(tiny_args(tmp_path, env_id="Pendulum-v1"))
    bogus = tmp_path / "bogus.pt"
    torch.save({"weights": torch.zeros(1)}, bogus)
    with pytest.raises(ValueError, match="not a cbd_dqn model.pt"):
        cbd_dqn.main(tiny_args(tmp_path, eval_only=True, load_model=str(bogus)))


def test_cli_rejects_unknown_smoothing() -> None:
    import tyro

    with pytest.raises(SystemExit):
        tyro.cli(cbd_dqn.Args, args=["--smoothing", "median"])


HAS_MOVIEPY = importlib.util.find_spec("moviepy") is not None


@pytest.mark.skipif(not HAS_MOVIEPY, reason="video capture needs moviepy (gymnasium[other])")
def test_capture_video(tmp_path: Path) -> None:
    out = cbd_dqn.main(tiny_args(tmp_path, capture_video=True))
    assert list((Path(out["run_dir"]) / "videos").glob("*.mp4"))


def test_capture_video_without_moviepy_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Checked before the run folder exists, with the extra that installs it."""
    monkeypatch.setitem(sys.modules, "moviepy", None)
    with pytest.raises(ImportError, match=r'--capture-video needs moviepy: .*"cbd-rl\[scripts\]"'):
        cbd_dqn.main(tiny_args(tmp_path, capture_video=True))
    assert not (tmp_path / "run").exists()
