"""One knob, one name, in every script: the store's flags, --env-kwargs, --eval-only /
--load-model and --cbd-ablation; old names as hidden, noted aliases; a bare --resume with the
stored flags; plain progress lines and one summary line."""

from __future__ import annotations

import dataclasses
import json
import re
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
import tyro

from cleanrl_cbd import cbd_dqn, cbd_ppo_atari, cbd_sac_continuous
from cleanrl_cbd.utils import cli
from cleanrl_cbd.utils.checkpoint import Checkpointer, config_of

MODULES = {
    "cbd_dqn": cbd_dqn,
    "cbd_sac_continuous": cbd_sac_continuous,
    "cbd_ppo_atari": cbd_ppo_atari,
}
SHARED = ("n_categories", "cbd_warmup", "cbd_refit_every", "cbd_decay", "cbd_ablation")
SHARED += ("cbd_flush_every",)
SHARED += ("env_kwargs", "eval_only", "load_model", "log_progress_every", "resume")
# Every store default, as it was before the flags were renamed: no number may change.
DEFAULTS = {
    "cbd_dqn": dict(n_categories=16, cbd_warmup=1_000, cbd_refit_every=10_000, cbd_decay=1.0)
    | dict(cbd_alpha0=1.0, cbd_ablation="none", cbd_flush_every=256),
    "cbd_sac_continuous": dict(n_categories=16, cbd_warmup=1_000, cbd_refit_every=10_000)
    | dict(cbd_decay=0.9999, cbd_var_floor=1e-2, cbd_prior_var=1.0, cbd_flush_every=256),
    "cbd_ppo_atari": dict(n_categories=16, cbd_warmup=4_096, cbd_refit_every=50_000)
    | dict(cbd_decay=1.0, cbd_alpha0=1.0, cbd_ablation="none", cbd_flush_every=1),
}
# A light env per script, so that the checks make its env quickly.
LIGHT = {"cbd_dqn": "CartPole-v1", "cbd_sac_continuous": "InvertedPendulum-v5"}
LIGHT["cbd_ppo_atari"] = "ALE/Breakout-v5"


def parsed(monkeypatch: pytest.MonkeyPatch, script: str, flags: list[str]) -> Any:
    """The args that ``script``'s entry point hands its ``main`` for ``flags``."""
    module = MODULES[script]
    called: list[Any] = []
    monkeypatch.setattr(module, "main", called.append)
    monkeypatch.setattr(sys, "argv", [script, *flags])
    module.run_cli()
    assert len(called) == 1
    return called[0]


@pytest.mark.parametrize("script", list(MODULES))
def test_every_script_has_the_shared_flags_with_unchanged_defaults(script: str) -> None:
    args = MODULES[script].Args()
    names = {f.name for f in dataclasses.fields(args)}
    assert set(SHARED) <= names
    assert {k: getattr(args, k) for k in DEFAULTS[script]} == DEFAULTS[script]


OLD_NAMES = {
    "cbd_sac_continuous": {
        "--belief-warmup": ("200", "cbd_warmup", 200),
        "--belief-refit-every": ("300", "cbd_refit_every", 300),
        "--belief-forgetting": ("0.99", "cbd_decay", 0.99),
        "--belief-var-floor": ("0.05", "cbd_var_floor", 0.05),
        "--belief-flush-every": ("8", "cbd_flush_every", 8),
    },
    "cbd_ppo_atari": {
        "--warmup": ("64", "cbd_warmup", 64),
        "--refit-every": ("128", "cbd_refit_every", 128),
        "--decay": ("0.5", "cbd_decay", 0.5),
        "--alpha0": ("2", "cbd_alpha0", 2.0),
    },
}


@pytest.mark.parametrize("script", list(OLD_NAMES))
def test_old_flag_names_still_parse_with_a_note_and_stay_hidden(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
) -> None:
    flags = ["--env-id", LIGHT[script], "--output-dir", str(tmp_path)]
    for old, (value, _, _) in OLD_NAMES[script].items():
        flags += [old, value]
    args = parsed(monkeypatch, script, flags)
    for old, (_, field, want) in OLD_NAMES[script].items():
        assert getattr(args, field) == want, old
    notes = capsys.readouterr().err.splitlines()
    assert len(notes) == len(OLD_NAMES[script])
    for note, (old, (_, field, _)) in zip(notes, OLD_NAMES[script].items(), strict=True):
        assert (
            note == f"note: {old} is deprecated and goes in the next release; use {cli.flag(field)}"
        )
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        tyro.cli(MODULES[script].Args, args=["--help"])
    help_text = capsys.readouterr().out
    for old in OLD_NAMES[script]:
        assert not re.search(rf"(?<![\w-]){re.escape(old)}\b", help_text), old
    assert all(cli.flag(field) in help_text for _, field, _ in OLD_NAMES[script].values())


NON_DEFAULT = {
    "cbd_dqn": dict(gamma=0.9, hidden_sizes=(32, 32), cbd_warmup=200, n_categories=4),
    "cbd_sac_continuous": dict(env_id="InvertedPendulum-v5", tau=0.01, cbd_decay=0.99),
    "cbd_ppo_atari": dict(num_envs=2, num_steps=32, cbd_warmup=64, cbd_alpha0=0.5),
}


@pytest.mark.parametrize("script", list(MODULES))
def test_bare_resume_continues_with_the_stored_flags(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, script: str
) -> None:
    module = MODULES[script]
    original = module.Args(**NON_DEFAULT[script], checkpoint_every=100, total_timesteps=1_000)
    module.check_args(original)  # CBDPPO's derived sizes, as a run stores them
    run = tmp_path / "run"
    Checkpointer(str(run), original, script, every=100).save(100, {"net": torch.nn.Linear(2, 1)})
    args = parsed(monkeypatch, script, ["--resume", str(run)])
    assert config_of(args) == config_of(dataclasses.replace(original, resume=str(run)))
    # A flag given beside --resume is one of the run's own: it must match.
    key, value = next(iter(NON_DEFAULT[script].items()))
    same = list(map(str, value)) if isinstance(value, tuple) else [str(value)]
    args = parsed(monkeypatch, script, ["--resume", str(run), cli.flag(key), *same])
    assert getattr(args, key) == value


@pytest.mark.parametrize(
    ("script", "old", "field", "value"),
    [
        ("cbd_ppo_atari", "warmup", "cbd_warmup", 64),
        ("cbd_sac_continuous", "belief_warmup", "cbd_warmup", 200),
    ],
)
def test_a_checkpoint_with_the_old_names_resumes(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    script: str,
    old: str,
    field: str,
    value: int,
) -> None:
    """A checkpoint written before the rename (old names, none of the new flags) resumes."""
    module = MODULES[script]
    args = module.Args(env_id=LIGHT[script], checkpoint_every=100, **{field: value})
    module.check_args(args)
    config = config_of(args)
    config[old] = config.pop(field)
    for new_flag in ("env_kwargs", "eval_only", "load_model", "log_progress_every", "cbd_ablation"):
        config.pop(new_flag, None)
    run = tmp_path / "run"
    Checkpointer(str(run), config, script, every=100).save(100, {"net": torch.nn.Linear(2, 1)})
    resumed = parsed(monkeypatch, script, ["--resume", str(run)])
    assert getattr(resumed, field) == value and resumed.env_id == LIGHT[script]


def summary_and_progress(out: str, run: str, total: int, every: int) -> None:
    lines = out.splitlines()
    assert re.fullmatch(rf"{run}: eval/episodic_return=-?\d+\.\d\d SPS=\d+", lines[-1]), lines[-1]
    steps = [
        int(m.group(1))
        for m in map(re.compile(r"step (\d+)/(\d+)  SPS \d+  return ").match, lines)
        if m
    ]
    assert steps and steps == list(range(every, total + 1, every))[-len(steps) :]
    assert all(f"/{total}  SPS" in line for line in lines if line.startswith("step "))


def test_dqn_progress_lines_and_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = cbd_dqn.Args(
        total_timesteps=600,
        learning_starts=200,
        train_frequency=50,
        gradient_steps=5,
        batch_size=32,
        buffer_size=1_000,
        hidden_sizes=(32, 32),
        n_categories=4,
        cbd_warmup=100,
        eval_every=0,
        eval_episodes=1,
        output_dir=str(tmp_path),
        run_name="dqn",
        log_progress_every=200,
    )
    cbd_dqn.main(args)
    summary_and_progress(capsys.readouterr().out, "dqn", 600, 200)


def test_sac_eval_only_replays_the_final_evaluation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The file names its env, so --eval-only needs no --env-id; the saved actor, beliefs and
    final β give the training run's final evaluation exactly. Progress lines and the summary
    come with the training run."""
    args = cbd_sac_continuous.Args(
        env_id="InvertedPendulum-v5",
        total_timesteps=300,
        learning_starts=100,
        batch_size=32,
        buffer_size=1_000,
        n_categories=4,
        cbd_warmup=50,
        beta_start=0.3,
        eval_episodes=1,
        seed=3,
        cuda=False,
        output_dir=str(tmp_path),
        run_name="sac",
        save_model=True,
        log_progress_every=100,
    )
    result = cbd_sac_continuous.main(args)
    summary_and_progress(capsys.readouterr().out, "sac", 300, 100)
    model = tmp_path / "sac" / "model.pt"
    flags = ["--eval-only", "--load-model", str(model), "--eval-episodes", "1", "--seed", "3"]
    monkeypatch.setattr(sys, "argv", ["cbd-sac", *flags, "--output-dir", str(tmp_path / "ev")])
    cbd_sac_continuous.run_cli()
    out = capsys.readouterr().out
    assert f"evaluating {model} on InvertedPendulum-v5 from the model file" in out
    (report,) = (tmp_path / "ev").glob("*/eval.json")
    assert json.loads(report.read_text())["returns"] == result["eval_returns"]


def test_ppo_eval_only_replays_the_final_evaluation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    args = cbd_ppo_atari.Args(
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
        output_dir=str(tmp_path),
        run_name="ppo",
        save_model=True,
        log_progress_every=32,
    )
    result = cbd_ppo_atari.main(args)
    summary_and_progress(capsys.readouterr().out, "ppo", 64, 32)
    model = tmp_path / "ppo" / "model.pt"
    flags = ["--eval-only", "--load-model", str(model), "--eval-episodes", "1", "--seed", "3"]
    flags += ["--eval-max-steps", "30", "--output-dir", str(tmp_path / "ev")]
    monkeypatch.setattr(sys, "argv", ["cbd-ppo-atari", *flags])
    cbd_ppo_atari.run_cli()
    assert f"evaluating {model} on ALE/Breakout-v5 from the model file" in capsys.readouterr().out
    (report,) = (tmp_path / "ev").glob("*/eval.json")
    assert json.loads(report.read_text())["eval/episodic_return"] == result["eval/episodic_return"]
