"""Every bad value is refused before anything is written: one line on stderr naming the flag,
exit status 2, no run folder. The store's flags follow the store's own rules
(``BeliefStore.check_settings``) under the same names in every script; the spaces an env has
are checked before the run folder exists; a missing optional package names its extra.

In-process through each script's ``run_cli`` with its ``main`` replaced (nothing may reach it),
and one real subprocess per script."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import torch

from cleanrl_cbd import cbd_dqn, cbd_ppo_atari, cbd_sac_continuous

ROOT = Path(__file__).resolve().parents[2]
MODULES = {
    "cbd_dqn": cbd_dqn,
    "cbd_sac_continuous": cbd_sac_continuous,
    "cbd_ppo_atari": cbd_ppo_atari,
}
SCRIPTS = list(MODULES)


def refuse(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
    flags: list[str],
    out: Path,
) -> str:
    """``script``'s entry point with ``flags`` (and ``--output-dir out`` unless given) exits 2
    with one stderr line, never calls ``main`` and leaves ``out`` absent; returns the line."""
    module = MODULES[script]
    if "--output-dir" not in flags:
        flags = [*flags, "--output-dir", str(out)]
    called: list[object] = []
    monkeypatch.setattr(module, "main", called.append)
    monkeypatch.setattr(sys, "argv", [f"{script}.py", *flags])
    with pytest.raises(SystemExit) as exc:
        module.run_cli()
    captured = capsys.readouterr()
    assert exc.value.code == 2 and not called
    assert captured.err.endswith("\n") and captured.err.count("\n") == 1, captured.err
    assert not out.exists()
    return captured.err.rstrip("\n")


# The store's flags: the same names and the same rules in every script.
STORE_CASES = [
    (["--cbd-warmup", "10"], r"--cbd-warmup must be >= --n-categories \(16\) .*, got 10"),
    (["--n-categories", "5000"], r"--cbd-warmup must be >= --n-categories \(5000\) .*"),
    (["--n-categories", "0"], r"--n-categories must be >= 1, got 0"),
    (["--cbd-decay", "2"], r"--cbd-decay must be in \(0, 1\], got 2\.0"),
    (["--cbd-decay", "0"], r"--cbd-decay must be in \(0, 1\], got 0\.0"),
    (["--cbd-refit-every", "0"], r"--cbd-refit-every must be >= 1, got 0"),
]
DISCRETE_STORE_CASES = [
    (["--cbd-alpha0", "-1"], r"--cbd-alpha0 must be finite and > 0 .*got -1\.0"),
    (["--cbd-alpha0", "0"], r"--cbd-alpha0 must be finite and > 0 .*got 0\.0"),
]
GAUSSIAN_STORE_CASES = [
    (["--cbd-var-floor", "0"], r"--cbd-var-floor must be finite and > 0, got 0\.0"),
    (["--cbd-prior-var", "-1"], r"--cbd-prior-var must be finite and > 0, got -1\.0"),
    (
        ["--cbd-alpha0", "1"],
        r"--cbd-alpha0 does not apply to cbd_sac_continuous: .*--cbd-prior-var.*",
    ),
]
# Outcome crediting and evidence fusion: the same flags and rules in every script; a knob
# without its option is refused, not ignored.
BELIEF_CASES = [
    (
        ["--credit-horizon", "10"],
        r"--credit-horizon applies to outcome crediting only: set --belief-credit to outcome.*",
    ),
    (["--credit-temperature", "inf"], r"--credit-temperature applies to outcome crediting only.*"),
    (["--credit-rate", "0.1"], r"--credit-rate applies to outcome crediting only.*"),
    (["--credit-max-weight", "5"], r"--credit-max-weight applies to outcome crediting only.*"),
    (
        ["--belief-credit", "outcome", "--credit-horizon", "0"],
        r"--credit-horizon must be >= 1, got 0",
    ),
    (
        ["--belief-credit", "outcome", "--credit-rate", "0"],
        r"--credit-rate must be in \(0, 1\], got 0\.0",
    ),
    (
        ["--belief-credit", "outcome", "--credit-temperature", "0"],
        r"--credit-temperature must be > 0 \(inf: every weight 1\), got 0\.0",
    ),
    (
        ["--belief-credit", "outcome", "--credit-max-weight", "0.5"],
        r"--credit-max-weight must be finite and >= 1 .*got 0\.5",
    ),
    (
        ["--belief-credit", "outcome", "--gamma", "1.5"],
        r"--gamma must be in \[0, 1\], got 1\.5",
    ),
    (
        ["--fusion-n0", "5"],
        r"--fusion-n0 applies to evidence fusion only: add --fusion evidence, or leave .*",
    ),
    (["--fusion", "evidence", "--fusion-n0", "0"], r"--fusion-n0 must be a finite number > 0.*"),
    (["--fusion", "evidence", "--fusion-n0", "inf"], r"--fusion-n0 must be a finite number > 0.*"),
]
# Flags every script has.
RUN_CASES = [
    (["--seed", "-1"], r"--seed must be in \[0, 2\*\*31\), got -1"),
    (["--total-timesteps", "-1"], r"--total-timesteps must be >= 1, got -1"),
    (["--total-timesteps", "0"], r"--total-timesteps must be >= 1, got 0"),
    (["--log-progress-every", "-5"], r"--log-progress-every must be >= 0, got -5"),
    (["--env-kwargs", "[1]"], r"--env-kwargs must be a JSON object, got list"),
    (["--eval-only"], r"--eval-only needs --load-model PATH"),
    (["--load-model", "x.pt"], r"--load-model is read by --eval-only only .*"),
]
CASES = [
    *[(script, flags, pattern) for script in SCRIPTS for flags, pattern in STORE_CASES + RUN_CASES],
    *[(script, flags, pattern) for script in SCRIPTS for flags, pattern in BELIEF_CASES],
    *[
        (
            s,
            ["--gaussian-blend", "precision"],
            r"--gaussian-blend does not apply to .*: .*only cbd_sac_continuous fuses two Gaussians",
        )
        for s in ("cbd_dqn", "cbd_ppo_atari")
    ],
    *[(s, f, p) for s in ("cbd_dqn", "cbd_ppo_atari") for f, p in DISCRETE_STORE_CASES],
    *[("cbd_sac_continuous", f, p) for f, p in GAUSSIAN_STORE_CASES],
    ("cbd_dqn", ["--tau", "0"], r"--tau must be in \(0, 1\], got 0\.0"),
    ("cbd_sac_continuous", ["--tau", "0"], r"--tau must be in \(0, 1\], got 0\.0"),
    ("cbd_sac_continuous", ["--tau", "1.5"], r"--tau must be in \(0, 1\], got 1\.5"),
    ("cbd_sac_continuous", ["--q-lr", "0"], r"--q-lr must be > 0, got 0\.0"),
    ("cbd_ppo_atari", ["--clip-coef", "0"], r"--clip-coef must be > 0, got 0\.0"),
    ("cbd_ppo_atari", ["--target-kl", "-1"], r"--target-kl must be > 0, got -1\.0"),
    # The observation and action spaces, before the run folder exists.
    (
        "cbd_dqn",
        ["--env-id", "Blackjack-v1"],
        r"cbd_dqn needs Box or Discrete observations, Blackjack-v1 has Tuple\(.*\): flatten .*",
    ),
    (
        "cbd_dqn",
        ["--env-id", "ALE/Pong-v5"],
        r"cbd_dqn does not run Atari: use cbd_ppo_atari\.py for ALE/Pong-v5",
    ),
    (
        "cbd_sac_continuous",
        ["--env-id", "CarRacing-v3"],
        r"cbd_sac_continuous needs vector \(1-D Box\) observations, CarRacing-v3 has "
        r"Box\(0, 255, \(96, 96, 3\), uint8\): cbd_dqn\.py takes images .*",
    ),
    (
        "cbd_sac_continuous",
        ["--env-id", "Pendulum-v1", "--env-kwargs", '{"nope": 1}'],
        r"cannot make Pendulum-v1 \(check --env-kwargs\): .*nope.*",
    ),
]


@pytest.mark.parametrize(("script", "flags", "pattern"), CASES)
def test_bad_value_is_one_line_and_no_folder(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
    flags: list[str],
    pattern: str,
) -> None:
    line = refuse(monkeypatch, capsys, script, flags, tmp_path / "runs")
    assert re.fullmatch("error: " + pattern, line), line


@pytest.mark.parametrize("script", SCRIPTS)
def test_an_output_dir_that_refuses_folders(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
) -> None:
    """/proc takes no new folder, whatever its mode bits say (and whoever runs the test)."""
    if not Path("/proc/self").exists():
        pytest.skip("needs Linux's /proc")
    flags = ["--output-dir", "/proc/x"]
    line = refuse(monkeypatch, capsys, script, flags, Path("/proc/x"))
    assert re.fullmatch(
        r"error: cannot create the run folder under '/proc/x': .*--output-dir\)", line
    )


@pytest.mark.parametrize("script", SCRIPTS)
def test_track_without_wandb_names_the_extra(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
) -> None:
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb raises ImportError
    line = refuse(monkeypatch, capsys, script, ["--track"], tmp_path / "runs")
    assert line == 'error: --track needs wandb: pip install "cbd-rl[wandb]"'


MODEL_KEYS = {"cbd_dqn": "q_network", "cbd_sac_continuous": "actor", "cbd_ppo_atari": "agent"}
OTHER_ENV = {
    "cbd_dqn": ("Acrobot-v1", "CartPole-v1"),
    "cbd_sac_continuous": ("Hopper-v5", "InvertedPendulum-v5"),
    "cbd_ppo_atari": ("ALE/Pong-v5", "ALE/Breakout-v5"),
}


@pytest.mark.parametrize("script", SCRIPTS)
def test_eval_only_with_a_model_of_another_env(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
) -> None:
    """An explicit --env-id that differs from the model file's is an error; without --env-id
    the file's env is the one evaluated."""
    trained_on, given = OTHER_ENV[script]
    model = tmp_path / "model.pt"
    torch.save({MODEL_KEYS[script]: {}, "meta": {"env_id": trained_on}}, model)
    flags = ["--eval-only", "--load-model", str(model), "--env-id", given]
    line = refuse(monkeypatch, capsys, script, flags, tmp_path / "runs")
    expected = (
        f"error: --env-id {given} differs from the env of --load-model {str(model)!r} "
        f"({trained_on}): leave --env-id out to evaluate on {trained_on}"
    )
    assert line == expected
    module = MODULES[script]
    called: list[object] = []
    monkeypatch.setattr(module, "main", called.append)
    monkeypatch.setattr(sys, "argv", [script, *flags[:3], "--output-dir", str(tmp_path / "r")])
    module.run_cli()
    assert [args.env_id for args in called] == [trained_on]


def test_missing_packages_name_their_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    monkeypatch.setitem(sys.modules, "ale_py", None)
    line = refuse(monkeypatch, capsys, "cbd_ppo_atari", [], out)
    assert line == 'error: an Atari env needs ale_py: pip install "cbd-rl[atari]"'
    monkeypatch.delitem(sys.modules, "ale_py")
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    line = refuse(monkeypatch, capsys, "cbd_dqn", [], out)
    assert (
        line == 'error: the run\'s TensorBoard log needs tensorboard: pip install "cbd-rl[scripts]"'
    )
    monkeypatch.delitem(sys.modules, "tensorboard")

    def no_mujoco(*args: object, **kwargs: object) -> None:
        raise gym.error.DependencyNotInstalled(
            'MuJoCo is not installed, run `pip install "gymnasium[mujoco]"`'
        )

    monkeypatch.setattr(gym, "make", no_mujoco)
    line = refuse(monkeypatch, capsys, "cbd_sac_continuous", ["--env-id", "Hopper-v5"], out)
    assert line == 'error: Hopper-v5 needs mujoco: pip install "cbd-rl[mujoco]"'


def test_missing_tyro_names_the_scripts_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "tyro", None)
    monkeypatch.setattr(sys, "argv", ["cbd_dqn.py"])
    with pytest.raises(SystemExit) as exc:
        cbd_dqn.run_cli()
    assert exc.value.code == 2
    assert capsys.readouterr().err == (
        'error: cbd_dqn needs tyro to read its flags: pip install "cbd-rl[scripts]"\n'
    )


SUBPROCESS_CASES = [
    ("cbd_dqn", ["--cbd-warmup", "10"], r"error: --cbd-warmup must be >= --n-categories .*"),
    (
        "cbd_sac_continuous",
        ["--env-id", "CarRacing-v3"],
        r"error: cbd_sac_continuous needs vector \(1-D Box\) observations, CarRacing-v3 .*",
    ),
    # An old flag name: the note waits until the flags pass, so the error stays one line.
    ("cbd_ppo_atari", ["--warmup", "10"], r"error: --cbd-warmup must be >= --n-categories .*"),
]


@pytest.mark.parametrize(("script", "flags", "pattern"), SUBPROCESS_CASES)
def test_scripts_refuse_in_one_line_as_subprocesses(
    tmp_path: Path, script: str, flags: list[str], pattern: str
) -> None:
    cmd = [sys.executable, str(ROOT / "cleanrl_cbd" / f"{script}.py"), *flags]
    cmd += ["--output-dir", str(tmp_path / "runs")]
    result = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and re.fullmatch(pattern, lines[0]), result.stderr
    assert list(tmp_path.iterdir()) == []
