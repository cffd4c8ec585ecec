"""The command line refuses bad input in one line: ``error: <problem and fix>`` on stderr, exit
status 2, and nothing written (no run folder; a resumed folder unchanged).

Most cases run in-process through each script's ``run_cli`` (its console entry point) with its
``main`` replaced; one per script runs as a real subprocess. tests/test_cli_bad_inputs.py has
the store's, the spaces' and the run flags' cases."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from cleanrl_cbd import cbd_dqn, cbd_ppo_atari, cbd_sac_continuous
from cleanrl_cbd.utils.checkpoint import Checkpointer

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = {
    "cbd_dqn": cbd_dqn,
    "cbd_sac_continuous": cbd_sac_continuous,
    "cbd_ppo_atari": cbd_ppo_atari,
}


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (to show that nothing was written)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def refuse(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
    flags: list[str],
    out: Path,
) -> str:
    """Run ``script``'s entry point with ``flags``: it must exit 2 with one stderr line and write
    nothing under ``out``; returns the line."""
    module = SCRIPTS[script]
    before = snapshot(out)
    monkeypatch.setattr(sys, "argv", [f"{script}.py", *flags])
    called: list[object] = []
    monkeypatch.setattr(module, "main", called.append)
    with pytest.raises(SystemExit) as exc:
        module.run_cli()
    assert exc.value.code == 2 and not called
    err = capsys.readouterr().err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert snapshot(out) == before
    return err.rstrip("\n")


def fake_checkpoint(run_dir: Path, script: str, args: object) -> Path:
    """A small valid checkpoint of ``script`` made with ``args``' config."""
    Checkpointer(str(run_dir), args, script, every=10).save(10, {"net": torch.nn.Linear(2, 1)})
    return run_dir


@pytest.mark.parametrize(
    ("flags", "pattern"),
    [
        (["--env-id", "Nope-v0"], r"error: unknown --env-id 'Nope-v0': Environment `Nope` .*"),
        (
            ["--env-id", "Pendulum-v1"],
            r"error: cbd_dqn needs a Discrete action space, Pendulum-v1 has Box: "
            r"use cbd_sac_continuous\.py",
        ),
        (["--total-timesteps", "0"], r"error: --total-timesteps must be >= 1, got 0"),
        (["--batch-size", "-3"], r"error: --batch-size must be >= 1, got -3"),
        (["--train-frequency", "0"], r"error: --train-frequency must be >= 1, got 0"),
        (["--beta-final", "1.5"], r"error: --beta-final must be in \[0, 1\], got 1\.5"),
        (["--beta-start", "-0.1"], r"error: --beta-start must be in \[0, 1\], got -0\.1"),
        (["--checkpoint-every", "-1"], r"error: --checkpoint-every must be >= 0, got -1"),
        (["--eval-only"], r"error: --eval-only needs --load-model PATH"),
    ],
)
def test_dqn_bad_flags(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    flags: list[str],
    pattern: str,
) -> None:
    out = tmp_path / "runs"
    line = refuse(monkeypatch, capsys, "cbd_dqn", [*flags, "--output-dir", str(out)], out)
    assert re.fullmatch(pattern, line), line
    assert not out.exists()


@pytest.mark.parametrize(
    ("script", "flags", "pattern"),
    [
        (
            "cbd_sac_continuous",
            ["--env-id", "CartPole-v1"],
            r"error: cbd_sac_continuous needs a Box action space, CartPole-v1 has Discrete: "
            r"use cbd_dqn\.py",
        ),
        ("cbd_sac_continuous", ["--batch-size", "0"], r"error: --batch-size must be >= 1, got 0"),
        ("cbd_sac_continuous", ["--beta-final", "2"], r"error: --beta-final must be in .*got 2\.0"),
        ("cbd_sac_continuous", ["--env-id", "Nope-v0"], r"error: unknown --env-id 'Nope-v0': .*"),
        ("cbd_ppo_atari", ["--num-envs", "0"], r"error: --num-envs must be >= 1, got 0"),
        ("cbd_ppo_atari", ["--env-id", "ALE/Nope-v5"], r"error: unknown --env-id 'ALE/Nope-v5'.*"),
        (
            "cbd_ppo_atari",
            ["--env-id", "CartPole-v1"],
            r"error: --env-id must be an Atari id \(ALE/<Game>-v5\), got 'CartPole-v1'",
        ),
    ],
)
def test_sac_and_ppo_bad_flags(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    script: str,
    flags: list[str],
    pattern: str,
) -> None:
    out = tmp_path / "runs"
    line = refuse(monkeypatch, capsys, script, [*flags, "--output-dir", str(out)], out)
    assert re.fullmatch(pattern, line), line
    assert not out.exists()


def test_output_dir_under_a_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "sub"
    line = refuse(monkeypatch, capsys, "cbd_dqn", ["--output-dir", str(out)], tmp_path)
    expected = (
        f"error: cannot create the run folder under {str(out)!r}: {str(blocker)!r} is a file, "
        "not a folder (choose another --output-dir)"
    )
    assert line == expected


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_output_dir_read_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        out = locked / "runs"
        line = refuse(monkeypatch, capsys, "cbd_dqn", ["--output-dir", str(out)], tmp_path)
    finally:
        locked.chmod(0o700)
    assert re.fullmatch(r"error: cannot create the run folder under .* is not writable .*", line)


def resume_line(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    run_dir: Path,
    extra: tuple[str, ...] = (),
) -> str:
    return refuse(monkeypatch, capsys, "cbd_dqn", ["--resume", str(run_dir), *extra], run_dir)


def test_resume_missing_and_without_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "missing"
    line = resume_line(monkeypatch, capsys, missing)
    assert line == f"error: --resume {str(missing)!r}: no such folder"
    assert not missing.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    line = resume_line(monkeypatch, capsys, empty)
    assert line == (
        f"error: --resume {str(empty)!r} has no checkpoint (checkpoint.json): "
        "start runs with --checkpoint-every N to resume them"
    )


def test_resume_of_another_scripts_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run = fake_checkpoint(tmp_path / "sac", "cbd_sac_continuous", cbd_sac_continuous.Args())
    line = resume_line(monkeypatch, capsys, run)
    expected = f"error: --resume {str(run)!r} is a checkpoint of cbd_sac_continuous, not of cbd_dqn"
    assert line == expected


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_resume_of_a_corrupt_checkpoint(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    damage: str,
) -> None:
    run = fake_checkpoint(tmp_path / "dqn", "cbd_dqn", cbd_dqn.Args())
    target = next((run / "checkpoints").rglob("tensors.pt"))
    data = target.read_bytes()
    if damage == "truncate":
        target.write_bytes(data[:100])
    else:
        target.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    line = resume_line(monkeypatch, capsys, run)
    assert line == (
        f"error: --resume {str(run)!r}: checkpoint file tensors.pt is corrupt or truncated "
        "(SHA-256 mismatch)"
    )


def test_resume_of_a_truncated_manifest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run = fake_checkpoint(tmp_path / "dqn", "cbd_dqn", cbd_dqn.Args())
    manifest = run / "checkpoint.json"
    manifest.write_bytes(manifest.read_bytes()[:50])
    line = resume_line(monkeypatch, capsys, run)
    assert re.fullmatch(
        rf"error: --resume {re.escape(repr(str(run)))}: corrupt checkpoint\.json .*", line
    )


def test_resume_with_other_flags_names_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run = fake_checkpoint(tmp_path / "dqn", "cbd_dqn", cbd_dqn.Args())
    line = resume_line(monkeypatch, capsys, run, ("--seed", "7", "--gamma", "0.9", "--no-progress"))
    assert line == (
        f"error: --resume {str(run)!r}: --gamma, --seed differ from the checkpoint's flags; "
        "pass the flags the run was started with"
    )
    (run / "DONE").write_text("{}\n")
    line = resume_line(monkeypatch, capsys, run)
    assert line == f"error: --resume {str(run)!r} has finished (DONE): nothing to resume"


@pytest.mark.parametrize("kind", ["random bytes", "another script's model"])
def test_load_model_that_is_not_ours(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    kind: str,
) -> None:
    model = tmp_path / "model.pt"
    if kind == "random bytes":
        model.write_bytes(np.random.default_rng(0).bytes(4096))
    else:
        torch.save({"agent": torch.nn.Linear(2, 2).state_dict()}, model)  # a CBDPPO model.pt
    flags = ["--eval-only", "--load-model", str(model), "--output-dir", str(tmp_path / "runs")]
    line = refuse(monkeypatch, capsys, "cbd_dqn", flags, tmp_path)
    prefix = re.escape(f"error: --load-model {str(model)!r} is not a cbd_dqn model.pt")
    detail = r" \(missing q_network\)" if kind != "random bytes" else r" \(.+\)"
    assert re.fullmatch(prefix + detail, line), line


def run_cli(script: str, flags: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(ROOT / "cleanrl_cbd" / f"{script}.py"), *flags]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=120)


CASES: list[tuple[str, list[str], Callable[[str], bool]]] = [
    ("cbd_dqn", ["--env-id", "Pendulum-v1"], lambda e: "needs a Discrete action space" in e),
    ("cbd_sac_continuous", ["--env-id", "CartPole-v1"], lambda e: "needs a Box action" in e),
    ("cbd_ppo_atari", ["--num-envs", "0"], lambda e: "--num-envs must be >= 1" in e),
]


@pytest.mark.parametrize(("script", "flags", "check"), CASES)
def test_scripts_exit_2_in_one_line(
    tmp_path: Path, script: str, flags: list[str], check: Callable[[str], bool]
) -> None:
    result = run_cli(script, [*flags, "--output-dir", str(tmp_path / "runs")], tmp_path)
    assert result.returncode == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and check(lines[0]), result.stderr
    assert list(tmp_path.iterdir()) == []
