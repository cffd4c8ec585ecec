"""CBDSAC script: the actor's blend, SAC equivalence, tiny real runs, save/load, speed."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
import tyro

from cbd_wrappers import BeliefStore
from cbd_wrappers.preference import sample_squashed

SCRIPT = Path(__file__).resolve().parents[2] / "cleanrl_cbd" / "cbd_sac_continuous.py"
_spec = importlib.util.spec_from_file_location("cbd_sac_continuous", SCRIPT)
assert _spec is not None and _spec.loader is not None
sac = importlib.util.module_from_spec(_spec)
sys.modules["cbd_sac_continuous"] = sac
_spec.loader.exec_module(sac)


def tiny_args(tmp_path: Path, **overrides: Any) -> Any:
    """A run that crosses learning_starts and makes ~200 gradient updates in a few seconds."""
    kwargs: dict[str, Any] = dict(
        env_id="InvertedPendulum-v5",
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
        beta_fraction=0.5,
        eval_episodes=1,
        cuda=False,
        seed=3,
        output_dir=str(tmp_path),
        run_name="run",
    )
    kwargs.update(overrides)
    return sac.Args(**kwargs)


def read_metrics(run_dir: str) -> list[dict[str, Any]]:
    with open(Path(run_dir) / "metrics.jsonl") as fh:
        return [json.loads(line) for line in fh]


def without_timing(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "charts/SPS"} for r in rows]


def load_model(run_dir: str) -> dict[str, dict[str, torch.Tensor]]:
    return torch.load(Path(run_dir) / "model.pt", weights_only=True)


# ---------------------------------------------------------------- the actor and its blend
# The equations themselves (eq. 7's moment blend, the squashed log-density) are tested by hand in
# tests/test_preference.py; these check how the script uses them.
def test_script_writes_no_equation_of_its_own() -> None:
    source = SCRIPT.read_text()
    assert not re.search(r"def (belief_probs|blend_[a-z_]*|squashed_log_prob)", source)


def test_get_action_is_a_tanh_squashed_blend_sample() -> None:
    torch.manual_seed(0)
    space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
    actor = sac.Actor(3, space)
    obs = torch.randn(5, 3)
    prior = (torch.full((5, 2), 0.7), torch.full((5, 2), 0.3))
    torch.manual_seed(1)
    action, log_prob, mean_action = actor.get_action(obs, prior, 0.4)
    # Redo by hand with the same noise draw.
    torch.manual_seed(1)
    mu_pi, log_sd_pi = actor(obs)
    assert bool(((log_sd_pi >= sac.LOG_STD_MIN) & (log_sd_pi <= sac.LOG_STD_MAX)).all())
    mean = 0.6 * mu_pi + 0.4 * prior[0]
    std = (0.6 * log_sd_pi.exp() ** 2 + 0.4 * prior[1]).sqrt()
    u = mean + std * torch.randn_like(mean)
    scale, bias = torch.tensor([2.0, 0.5]), torch.tensor([0.0, 0.5])
    torch.testing.assert_close(action, torch.tanh(u) * scale + bias)
    torch.testing.assert_close(mean_action, torch.tanh(mean) * scale + bias)
    normal = torch.distributions.Normal(mean, std)
    want = (normal.log_prob(u) - torch.log(scale * (1 - torch.tanh(u) ** 2))).sum(1)
    torch.testing.assert_close(log_prob[:, 0], want)
    assert space.contains(action[0].detach().numpy())


def test_beta_zero_blend_is_bit_identical_with_identical_gradients() -> None:
    """At β = 0 any belief (the store's or --no-cbd's N(0, 1)) gives SAC's sample and gradients."""
    space = gym.spaces.Box(-0.4, 0.4, shape=(6,), dtype=np.float32)
    obs = torch.randn(64, 5, generator=torch.Generator().manual_seed(0))
    no_store = sac.belief_prior(None, np.zeros(64, np.int64), 6, "cpu")
    store_like = (torch.randn(64, 6) * 3, torch.rand(64, 6) * 5 + 1e-2)
    outputs, grads = [], []
    for prior in (None, no_store, store_like):
        torch.manual_seed(0)
        actor = sac.Actor(5, space)
        if prior is None:  # SAC itself: sample the policy's own Gaussian, no blend
            out = sample_squashed(*actor(obs), actor.action_scale, actor.action_bias)
        else:
            out = actor.get_action(obs, prior, 0.0)
        (out[0].sum() + out[1].sum()).backward()
        outputs.append(out)
        grads.append([p.grad.clone() for p in actor.parameters()])
    for out, grad in zip(outputs[1:], grads[1:], strict=True):
        assert all(torch.equal(a, b) for a, b in zip(out, outputs[0], strict=True))
        assert all(torch.equal(a, b) for a, b in zip(grad, grads[0], strict=True))


def test_prior_is_a_constant_of_the_loss() -> None:
    torch.manual_seed(0)
    actor = sac.Actor(3, gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32))
    prior_mean = torch.ones(4, 2, requires_grad=True)
    prior_var = torch.ones(4, 2, requires_grad=True)
    action, log_prob, _ = actor.get_action(torch.randn(4, 3), (prior_mean, prior_var), 0.5)
    (action.sum() + log_prob.sum()).backward()
    assert prior_mean.grad is None and prior_var.grad is None
    assert actor.fc_mean.weight.grad is not None and actor.fc_mean.weight.grad.abs().sum() > 0
    assert actor.fc_logstd.weight.grad is not None and actor.fc_logstd.weight.grad.abs().sum() > 0


def test_no_store_prior_is_a_constant_standard_normal() -> None:
    mean, var = sac.belief_prior(None, sac.categorize(None, np.zeros((3, 4))), 2, "cpu")
    assert torch.equal(mean, torch.zeros(3, 2)) and torch.equal(var, torch.ones(3, 2))


@pytest.mark.parametrize("prior_var", [0.0, 1e-30, 1e-12])
@pytest.mark.parametrize("beta", [0.5, 1.0])
def test_tiny_belief_variance_gives_no_nan(prior_var: float, beta: float) -> None:
    torch.manual_seed(0)
    space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    actor = sac.Actor(4, space)
    obs = torch.randn(16, 4)
    prior = (torch.full((16, 3), 7.0), torch.full((16, 3), prior_var))
    action, log_prob, mean_action = actor.get_action(obs, prior, beta)
    assert torch.isfinite(log_prob).all() and torch.isfinite(action).all()
    log_prob.sum().backward()
    for p in actor.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()


# ---------------------------------------------------------------- real runs
def _assert_trained(
    result: dict[str, Any], args: Any, episodes: bool = True
) -> list[dict[str, Any]]:
    rows = read_metrics(result["run_dir"])
    loss_rows = [r for r in rows if "losses/qf1_loss" in r]
    assert result["gradient_steps"] == args.total_timesteps - args.learning_starts
    assert loss_rows and all(
        math.isfinite(r[k]) for r in loss_rows for k in r if k.startswith("losses/")
    )
    for key in ("losses/actor_loss", "losses/alpha", "charts/SPS", "cbd/beta"):
        assert key in loss_rows[0]
    assert any("charts/episodic_return" in r for r in rows) or not episodes
    assert "eval/episodic_return" in rows[-1] and math.isfinite(rows[-1]["eval/episodic_return"])
    return rows


@pytest.mark.parametrize("env_id", ["InvertedPendulum-v5", "Hopper-v5", "Humanoid-v5"])
def test_tiny_run_crosses_learning_starts_and_trains(tmp_path: Path, env_id: str) -> None:
    args = tiny_args(tmp_path, env_id=env_id, save_model=True)
    result = sac.main(args)
    rows = _assert_trained(result, args)
    cbd_rows = [r for r in rows if "cbd/categories_used" in r]
    assert cbd_rows and cbd_rows[-1]["cbd/categories_used"] >= 2
    assert math.isfinite(cbd_rows[-1]["cbd/prior_entropy"])
    assert 0.3 <= cbd_rows[0]["cbd/beta"] <= cbd_rows[-1]["cbd/beta"] <= 0.6
    # The actor left its initialisation (the first torch draws after seeding).
    env = gym.make(env_id)
    torch.manual_seed(args.seed)
    init = sac.Actor(int(np.prod(env.observation_space.shape)), env.action_space).state_dict()
    trained = load_model(result["run_dir"])["actor"]
    assert not torch.equal(init["fc1.weight"], trained["fc1.weight"])
    torch.testing.assert_close(init["action_scale"], trained["action_scale"])
    config = json.loads((Path(result["run_dir"]) / "config.json").read_text())
    assert (Path(result["run_dir"]) / "DONE").exists()  # the harness's end-of-run marker
    assert config["env_id"] == env_id and config["variant"] == "cbdsac"


def test_beta_final_zero_is_exactly_sac(tmp_path: Path) -> None:
    """CBD on with β ≡ 0 (the store learns, categorises, and is looked up) equals --no-cbd."""
    common = dict(beta_start=0.0, save_model=True, eval_episodes=2)
    baseline = sac.main(tiny_args(tmp_path, cbd=False, run_name="sac", **common))
    cbd_zero = sac.main(tiny_args(tmp_path, beta_final=0.0, run_name="cbd0", **common))
    a, b = read_metrics(baseline["run_dir"]), read_metrics(cbd_zero["run_dir"])
    cbd_keys = {"cbd/prior_entropy", "cbd/categories_used"}
    assert any("cbd/categories_used" in r and r["cbd/categories_used"] >= 2 for r in b)
    b = [{k: v for k, v in r.items() if k not in cbd_keys} for r in b]
    assert without_timing(a) == without_timing(b)
    assert sum("losses/actor_loss" in r for r in a) >= 2
    assert baseline["eval_returns"] == cbd_zero["eval_returns"]
    ma, mb = load_model(baseline["run_dir"]), load_model(cbd_zero["run_dir"])
    assert ma.keys() == mb.keys() and ma["meta"] == mb["meta"]  # β = 0 in both
    for net in ma.keys() - {"meta"}:
        for name, tensor in ma[net].items():
            assert torch.equal(tensor, mb[net][name]), (net, name)
    assert not (Path(baseline["run_dir"]) / "beliefs.npz").exists()
    assert (Path(cbd_zero["run_dir"]) / "beliefs.npz").exists()


def test_same_seed_same_numbers_and_blend_changes_them(tmp_path: Path) -> None:
    first = sac.main(tiny_args(tmp_path, run_name="a", save_model=True))
    second = sac.main(tiny_args(tmp_path, run_name="b", save_model=True))
    rows = without_timing(read_metrics(first["run_dir"]))
    assert rows == without_timing(read_metrics(second["run_dir"]))
    ma, mb = load_model(first["run_dir"]), load_model(second["run_dir"])
    assert all(torch.equal(ma["actor"][k], mb["actor"][k]) for k in ma["actor"])
    baseline = sac.main(tiny_args(tmp_path, run_name="sac", cbd=False))
    losses = lambda rs: [r["losses/qf1_loss"] for r in rs if "losses/qf1_loss" in r]
    assert losses(rows) != losses(read_metrics(baseline["run_dir"]))


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    args = tiny_args(tmp_path, env_id="Hopper-v5", save_model=True, eval_episodes=1, eval_every=100)
    result = sac.main(args)
    run_dir = Path(result["run_dir"])
    evals = [r["step"] for r in read_metrics(str(run_dir)) if "eval/episodic_return" in r]
    assert evals == [100, 200, 300]
    model = torch.load(run_dir / "model.pt", weights_only=True)
    assert set(model) == {"actor", "qf1", "qf2", "qf1_target", "qf2_target", "log_alpha", "meta"}
    assert model["meta"] == {"env_id": "Hopper-v5", "env_kwargs": {}, "beta": result["beta"]}
    env = gym.make(args.env_id)
    store = BeliefStore.load(run_dir / "beliefs.npz", env.observation_space, env.action_space)
    assert store.n_observed == args.total_timesteps and store.fitted
    actor = sac.Actor(int(np.prod(env.observation_space.shape)), env.action_space)
    actor.load_state_dict(model["actor"])
    qf = sac.SoftQNetwork(actor.fc1.in_features, actor.fc_mean.out_features)
    qf.load_state_dict(model["qf1"])
    # The loaded actor and beliefs replay the run's final deterministic evaluation exactly.
    eval_envs = sac.make_eval_envs(args.env_id, 1)
    replay = sac.evaluate(actor, store, eval_envs, args.seed + 100_000, result["beta"])
    assert replay == result["eval_returns"]


def test_two_envs_and_truncation_bootstrap(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Pendulum-v1 never terminates and is truncated at 200 steps: the stored next observation at
    # the truncation is the true last one (final_obs), not the reset observation.
    args = tiny_args(
        tmp_path, env_id="Pendulum-v1", num_envs=2, total_timesteps=500, learning_starts=100
    )
    buffers: list[Any] = []

    class RecordedBuffer(sac.ReplayBuffer):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            buffers.append(self)

    monkeypatch.setattr(sac, "ReplayBuffer", RecordedBuffer)
    result = sac.main(args)
    assert result["global_step"] == 500 and result["gradient_steps"] == 200
    rows = read_metrics(result["run_dir"])
    episodes = [r for r in rows if "charts/episodic_return" in r]
    assert [r["step"] for r in episodes] == [400, 400]  # both envs' episodes, same step
    assert all(r["charts/episodic_length"] == 200 for r in episodes)
    (rb,) = buffers
    assert rb.size == 500 and not rb.terminations[:500].any()
    obs, next_obs = rb.obs[:500].reshape(250, 2, 3), rb.next_obs[:500].reshape(250, 2, 3)
    continuing = np.ones(249, dtype=bool)
    continuing[199] = False  # step 200 of each env's episode
    np.testing.assert_array_equal(next_obs[:-1][continuing], obs[1:][continuing])
    assert not np.allclose(next_obs[199], obs[200])
    # The last observation still obeys Pendulum's obs = (cos θ, sin θ, θ̇) structure.
    np.testing.assert_allclose(np.hypot(next_obs[199, :, 0], next_obs[199, :, 1]), 1.0, rtol=1e-5)


def test_tiny_belief_variance_run_stays_finite(tmp_path: Path) -> None:
    args = tiny_args(tmp_path, cbd_var_floor=1e-12, beta_start=1.0, beta_final=1.0)
    result = sac.main(args)
    _assert_trained(result, args)


def test_one_categorisation_per_step_and_per_batch(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The script reuses the wrapper's category of the current observation, and categorises a
    replay batch's next observations at each update and its observations when the actor trains."""
    calls: list[int] = []
    categorize = BeliefStore.categorize

    def counting(self: BeliefStore, obs: Any) -> np.ndarray:
        calls.append(len(obs))
        return categorize(self, obs)

    monkeypatch.setattr(BeliefStore, "categorize", counting)
    args = tiny_args(tmp_path, eval_episodes=0)
    result = sac.main(args)
    batch_calls = [n for n in calls if n == args.batch_size]
    actor_updates = (result["gradient_steps"] + 1) // args.policy_frequency
    assert len(batch_calls) == result["gradient_steps"] + actor_updates
    # What is left is the wrapper's own work: at most one call per reset and per step.
    assert len(calls) - len(batch_calls) <= args.total_timesteps + 1


def test_prior_state_current_trains(tmp_path: Path) -> None:
    args = tiny_args(tmp_path, prior_state="current")
    _assert_trained(sac.main(args), args)


def test_bad_input_gives_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="Box"):
        sac.main(tiny_args(tmp_path, env_id="CartPole-v1"))
    assert not (tmp_path / "run").exists()  # nothing written for a bad env
    with pytest.raises(ValueError, match="beta-final"):
        sac.main(tiny_args(tmp_path, beta_final=1.5))
    with pytest.raises(ValueError, match="num-envs"):
        sac.main(tiny_args(tmp_path, num_envs=0))


def test_cli_flags() -> None:
    args = tyro.cli(
        sac.Args,
        args=[
            "--no-cbd",
            "--beta-final",
            "0",
            "--n-categories",
            "8",
            "--cbd-decay",
            "0.99",
            "--beta-start",
            "0.1",
            "--beta-fraction",
            "0.25",
            "--num-envs",
            "2",
        ],
    )
    assert not args.cbd and args.beta_final == 0.0 and args.n_categories == 8
    assert args.cbd_decay == 0.99 and args.num_envs == 2
    default = tyro.cli(sac.Args, args=[])
    assert default.env_id == "Humanoid-v5" and default.total_timesteps == 1_000_000
    assert default.learning_starts == 5_000 and default.batch_size == 256
    assert default.policy_lr == 3e-4 and default.q_lr == 1e-3 and default.policy_frequency == 2


ALL_ENVS = [
    "Ant-v5",
    "HumanoidStandup-v5",
    "Reacher-v5",
    "HalfCheetah-v5",
    "Walker2d-v5",
    "Pusher-v5",
    "InvertedDoublePendulum-v5",
    "BipedalWalker-v3",
    "Pendulum-v1",
]
LONG_EPISODES = {"HalfCheetah-v5", "HumanoidStandup-v5"}


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ALL_ENVS)
def test_every_paper_env_trains(tmp_path: Path, env_id: str) -> None:
    args = tiny_args(tmp_path, env_id=env_id, total_timesteps=200, learning_starts=100)
    # HalfCheetah and HumanoidStandup episodes last 1000 steps: no training episode ends here.
    _assert_trained(sac.main(args), args, episodes=env_id not in LONG_EPISODES)


@pytest.mark.skipif(
    importlib.util.find_spec("moviepy") is None, reason="video capture needs moviepy"
)
def test_capture_video(tmp_path: Path) -> None:
    # A fresh process: MuJoCo picks its GL back end when it is first imported.
    script = Path(sac.__file__)
    cmd = [sys.executable, str(script), "--env-id", "InvertedPendulum-v5", "--capture-video"]
    cmd += ["--total-timesteps", "300", "--learning-starts", "100", "--batch-size", "32"]
    cmd += ["--buffer-size", "1000", "--eval-episodes", "1", "--output-dir", str(tmp_path)]
    cmd += ["--run-name", "video", "--cbd-warmup", "50"]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MUJOCO_GL")}
    # The timeout guards against a hang only: on loaded cores the run has taken over 240 s.
    subprocess.run(cmd, check=True, env=env, capture_output=True, timeout=900)
    assert list((tmp_path / "video" / "videos").glob("*.mp4"))
