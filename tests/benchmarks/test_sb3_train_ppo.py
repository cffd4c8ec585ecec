"""benchmarks/sb3_train.py --algo ppo: SB3's PPO at the paper's Table 4 settings, logged like the
scripts, with observation and reward normalisation that evaluation reads but does not update."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")


def load_script() -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "sb3_train.py"
    spec = importlib.util.spec_from_file_location("sb3_train", path)
    assert spec is not None and spec.loader is not None
    script = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = script  # dataclasses look their module up there
    spec.loader.exec_module(script)
    return script


def test_ppo_defaults_are_the_papers_table_4() -> None:
    args = load_script().Args(algo="ppo", cbd=False)
    assert (args.ppo_n_steps, args.ppo_n_epochs, args.ppo_n_minibatches) == (128, 4, 4)
    assert (args.ppo_clip_range, args.ppo_gae_lambda, args.ppo_vf_coef) == (0.2, 0.95, 0.25)
    assert (args.ppo_ent_coef, args.ppo_max_grad_norm, args.ppo_normalize) == (0.0, 0.5, True)


def test_ppo_run_writes_what_the_harness_reads(tmp_path: Path) -> None:
    script = load_script()
    args = script.Args(
        algo="ppo",
        cbd=False,
        num_envs=2,
        ppo_n_steps=64,
        learning_rate=2.5e-4,
        total_timesteps=512,
        eval_every=256,
        eval_episodes=2,
        output_dir=str(tmp_path),
        run_name="r",
        save_model=True,
    )
    out = script.main(args)
    run = tmp_path / "r"
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in records if "eval/episodic_return" in r]
    assert (
        len(evals) == 3
        and evals[-1]["final"]
        and evals[-1]["eval/episodic_return"] == out["final_eval"]
    )
    # Raw CartPole returns are whole numbers, so a mean of two is a multiple of 1/2; normalised
    # rewards would not be.
    assert all((2 * float(r["eval/episodic_return"])).is_integer() for r in evals)
    assert json.loads((run / "config.json").read_text())["variant"] == "ppo"
    stats = np.load(run / "vecnormalize.npz")
    assert stats["mean"].shape == (4,) and float(stats["count"]) > 500
    assert (run / "DONE").exists() and (run / "model.zip").exists()


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"cbd": True}, "--no-cbd"),
        ({"num_envs": 3, "ppo_n_steps": 5}, "divide"),
        ({"ppo_n_minibatches": 0}, ">= 1"),
    ],
)
def test_ppo_bad_settings_raise_before_anything_is_written(
    changes: dict, match: str, tmp_path: Path
) -> None:
    script = load_script()
    settings = {"algo": "ppo", "cbd": False, "output_dir": str(tmp_path), **changes}
    with pytest.raises(ValueError, match=match):
        script.main(script.Args(**settings))
    assert not any(tmp_path.iterdir())
