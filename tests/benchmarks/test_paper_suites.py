"""The replication suites (benchmarks/PROTOCOL.md, "Replication at the paper's settings"): every
run's command parses in its own script, with the paper's Table 4 settings where the amendment
puts them."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest
import tyro

from benchmarks.suites import get_suite

ROOT = Path(__file__).resolve().parents[2]


def script_module(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(Path(path).stem, ROOT / path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def parsed(run) -> object:
    module = script_module(run.variant.script)
    argv = run.command("python", "/tmp/out")[2:]
    return tyro.cli(module.Args, args=argv)


@pytest.mark.parametrize("suite", ["paper-classic", "paper-mujoco"])
def test_every_run_parses_on_fresh_seeds_and_nothing_is_tuned(suite: str) -> None:
    s = get_suite(suite)
    assert s.seeds == (2000, 2001, 2002, 2003, 2004) and not s.tuned
    seen = set()
    for run in s.runs():
        if (run.variant.name, run.env.env_id) in seen:
            continue
        seen.add((run.variant.name, run.env.env_id))
        args = parsed(run)
        assert args.seed == run.seed and args.total_timesteps == run.env.total_timesteps
        assert args.threads == 1
    assert len(s.runs()) == len(s.envs) * len(s.variants) * 5


def test_q_variants_share_table_4_and_differ_only_in_their_identity() -> None:
    suite = get_suite("paper-classic")
    run = {r.variant.name: r for r in suite.runs() if r.env.env_id == "CartPole-v1"}
    q = {name: parsed(r) for name, r in run.items() if name != "PPO"}
    for args in q.values():
        assert args.learning_rate == 2.5e-4 and args.buffer_size == 500_000
        assert args.batch_size == 64 and args.hidden_sizes == (256, 256) and args.gamma == 0.99
        assert (args.start_e, args.end_e) == (1.0, 0.01)
        assert args.exploration_fraction * args.total_timesteps == 50_000
        assert (args.train_frequency, args.gradient_steps) == (1, 1)
        assert (args.target_network_frequency, args.tau) == (50, 1.0)
        assert args.learning_starts == 1_000 and args.num_envs == 1
        assert args.eval_every == 25_000 and args.eval_episodes == 10
    assert q["CBDQ"].cbd and q["CBDQ"].n_categories == 16
    assert q["CBDQ one category"].cbd and q["CBDQ one category"].n_categories == 1
    assert not q["DQN"].cbd and q["Double DQN"].double and q["Dueling DQN"].dueling
    ppo = parsed(run["PPO"])
    assert ppo.algo == "ppo" and not ppo.cbd and ppo.num_envs == 10
    assert ppo.learning_rate == 2.5e-4 and ppo.ppo_n_steps == 128 and ppo.ppo_normalize


def test_sac_variants_run_the_script_defaults() -> None:
    suite = get_suite("paper-mujoco")
    run = {r.variant.name: r for r in suite.runs() if r.env.env_id == "Reacher-v5"}
    default = script_module("cleanrl_cbd/cbd_sac_continuous.py").Args()
    for name, r in run.items():
        args = parsed(r)
        assert args.eval_every == 10_000 and args.eval_episodes == 5
        assert args.learning_starts == default.learning_starts, name
        assert args.batch_size == default.batch_size and args.beta_final == default.beta_final
    assert parsed(run["CBDSAC one category"]).n_categories == 1
    assert not parsed(run["SAC"]).cbd
