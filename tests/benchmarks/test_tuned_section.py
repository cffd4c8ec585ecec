"""The fair reports' tuning section (benchmarks/reporting/tuned_section.py) on exported
configurations."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import pytest

from benchmarks import suites
from benchmarks.reporting import builder
from benchmarks.reporting.tuned_section import own_knobs, tuned_section
from tests.benchmarks.test_benchmarks import write_fake_run

FLAGS = {
    "CBDQ": {"learning-rate": 0.0005, "hidden-sizes": [64, 64], "n-categories": 8},
    "DQN": {"learning-rate": 0.001, "hidden-sizes": [128, 128], "anneal-lr": True},
    "Double DQN": {"learning-rate": 0.002, "hidden-sizes": [256, 256]},
    "Expected SARSA": {"learning-rate": 0.003, "temperature-start": 0.2},
}


def export(root: Path, env_id: str, variant: str, best: float) -> None:
    path = suites.tuned_path(env_id, variant, str(root))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    data = {"flags": FLAGS[variant], "meets_protocol": True, "complete_trials": 16}
    data |= {"seeds": [100, 101, 102], "total_timesteps": 100_000, "best_value": best}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh)


def test_own_knobs_are_the_variant_searched_on_top_of_the_shared_space() -> None:
    assert own_knobs("DQN") == own_knobs("Double DQN") == own_knobs("SAC") == []
    assert own_knobs("Expected SARSA") == ["temperature_start"]
    # The softmax temperature is asked for only when smoothing is softmax: still listed.
    assert own_knobs("CBDQ")[-1] == "temperature_start"
    assert own_knobs("CBDSAC") == ["beta_final", "beta_fraction", "n_categories"]


def test_section_lists_each_configuration_and_its_command(tmp_path: Path) -> None:
    suite = suites.SUITES["fair-classic"]
    for i, variant in enumerate(FLAGS):
        export(tmp_path, "CartPole-v1", variant, 100.0 + i)
    text = "\n".join(tuned_section(suite, ["CartPole-v1"], str(tmp_path)))
    assert "CBDQ (beta_final, beta_fraction, n_categories, smoothing, temperature_start)" in text
    assert "Expected SARSA (temperature_start)" in text
    assert "| CBDQ | own study | 16 | 100, 101, 102 | 100,000 | 100.00 |" in text
    assert "learning-rate 0.0005, hidden-sizes 64×64, n-categories 8 |" in text
    assert "| DQN | own study | 16 | 100, 101, 102 | 100,000 | 101.00 |" in text
    assert "anneal-lr True |" in text
    assert "| CBDQ one category | CBDQ's configuration | – | – | – | – | n-categories 1 |" in text
    assert "| CBDQ uniform prior | CBDQ's configuration | – | – | – | – | " in text
    assert "--cbd-ablation uniform-prior |" in text
    commands = [line for line in text.splitlines() if line.startswith("python ")]
    assert len(commands) == len(suite.variants)
    one_category = next(c for c in commands if "cbdq-one-category" in c)
    assert "--seed SEED --output-dir benchmarks/runs/fair-classic/CartPole-v1/" in one_category
    assert "--run-name seedSEED" in one_category
    assert "--n-categories 1 " in one_category and "--n-categories 8" not in one_category
    assert "--learning-rate 0.0005 --hidden-sizes 64 64" in one_category


def test_commands_write_where_the_suite_keeps_its_runs(tmp_path: Path) -> None:
    # fair-mujoco's runs_dir is benchmarks/results, not the default benchmarks/runs.
    suite = replace(suites.SUITES["fair-classic"], runs_dir="benchmarks/results")
    for i, variant in enumerate(FLAGS):
        export(tmp_path, "CartPole-v1", variant, 100.0 + i)
    text = "\n".join(tuned_section(suite, ["CartPole-v1"], str(tmp_path)))
    commands = [line for line in text.splitlines() if line.startswith("python ")]
    assert len(commands) == len(suite.variants)
    for command in commands:
        assert "--output-dir benchmarks/results/fair-classic/CartPole-v1/" in command
        assert "benchmarks/runs" not in command


def test_a_missing_configuration_is_named(tmp_path: Path) -> None:
    export(tmp_path, "CartPole-v1", "CBDQ", 1.0)
    text = "\n".join(tuned_section(suites.SUITES["fair-classic"], ["CartPole-v1"], str(tmp_path)))
    assert "| DQN | missing: no tuned configuration of DQN on CartPole-v1" in text
    assert "| CBDQ | own study |" in text


def test_tuned_report_gives_no_cbd_overhead_ratio(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fair = suites.SUITES["fair-classic"]
    env = replace(fair.envs[0], total_timesteps=300)
    suite = replace(fair, name="fair-fake", envs=(env,), seeds=(1000, 1001))
    monkeypatch.setitem(suites.SUITES, "fair-fake", suite)
    for variant in FLAGS:
        export(tmp_path / "tuned", env.env_id, variant, 1.0)
    for r in suite.runs():
        write_fake_run(tmp_path / "runs" / r.rel_dir, [1.0 + r.seed, 2.0, 3.0], 100.0)
    out = tmp_path / "out"
    builder.build_report(
        suite, str(tmp_path / "runs"), str(out), 200, tuned_dir=str(tmp_path / "tuned")
    )
    text = (out / "REPORT.md").read_text()
    assert "SPS ratio (same settings" not in text
    assert "these SPS compare different workloads" in text
    assert "## Tuned configurations" in text and "| Double DQN | own study |" in text
