"""The console entry points (cbd-dqn, cbd-sac, cbd-ppo-atari), ``python -m`` and ``--help``."""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ENTRY_POINTS = {
    "cbd-dqn": "cleanrl_cbd.cbd_dqn:run_cli",
    "cbd-sac": "cleanrl_cbd.cbd_sac_continuous:run_cli",
    "cbd-ppo-atari": "cleanrl_cbd.cbd_ppo_atari:run_cli",
}
MODULES = [value.split(":")[0] for value in ENTRY_POINTS.values()]
# Markup and internal names that have no place in a user's --help.
INTERNAL = ("``", ":class:", ":func:", ":mod:", "common.", "RunArgs", "docs/", "`")


def test_entry_points_are_declared_and_resolve() -> None:
    tomllib = pytest.importorskip("tomllib")
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert declared == ENTRY_POINTS
    for value in declared.values():
        module, name = value.split(":")
        assert callable(getattr(importlib.import_module(module), name))


def test_installed_entry_points_match_the_declared_ones() -> None:
    try:
        importlib.metadata.distribution("cbd-rl")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("cbd-rl is not installed (pip install -e .)")
    installed = {
        e.name: e.value
        for e in importlib.metadata.entry_points(group="console_scripts")
        if e.name in ENTRY_POINTS
    }
    assert installed == ENTRY_POINTS, "reinstall: pip install -e . --no-deps"


@pytest.mark.parametrize("module", MODULES)
def test_python_m_help_exits_0_in_plain_words(module: str) -> None:
    command = [sys.executable, "-m", module, "--help"]
    env = {**os.environ, "COLUMNS": "200"}
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr
    head = result.stdout.split("╭")[0]  # the description, before the flags' box
    assert head.strip().startswith("usage:") and "Train CBD" in head
    for word in INTERNAL:
        assert word not in result.stdout, (module, word)


def test_console_script_runs() -> None:
    path = shutil.which("cbd-dqn")
    if path is None:
        pytest.skip("cbd-dqn is not on PATH (pip install -e .)")
    result = subprocess.run([path, "--help"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "--cbd-warmup" in result.stdout
