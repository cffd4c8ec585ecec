"""benchmarks/overhead.py --against: the same-process A/B machinery runs (no timing asserted)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import overhead

REPO = Path(__file__).resolve().parents[2]


def _in_git_checkout() -> bool:
    if shutil.which("git") is None:
        return False
    probe = subprocess.run(
        ["git", "rev-parse", "--verify", "HEAD:cbd_wrappers/__init__.py"],
        cwd=REPO,
        capture_output=True,
        check=False,
    )
    return probe.returncode == 0


pytestmark = pytest.mark.skipif(not _in_git_checkout(), reason="needs git and a checkout")


def test_package_at_imports_a_renamed_copy_and_cleans_up():
    import cbd_wrappers

    with overhead.package_at("HEAD") as old:
        assert old.__name__ == "cbd_wrappers_at_HEAD"
        assert old is not cbd_wrappers and old.CBDBeliefWrapper is not cbd_wrappers.CBDBeliefWrapper
        # its modules import each other under the new name, never this tree's
        assert old.wrappers.BeliefStore is old.store.BeliefStore
        assert old.store.BeliefStore is not cbd_wrappers.BeliefStore
        folder = Path(old.__file__).parent
    assert not folder.exists()
    assert not [m for m in sys.modules if m.startswith("cbd_wrappers_at_HEAD")]


def test_wrapper_ab_gives_a_cost_for_each_version():
    with overhead.package_at("HEAD") as old:
        versions = {"this": overhead.CBDBeliefWrapper, "HEAD": old.CBDBeliefWrapper}
        raw, costs = overhead.wrapper_ab(
            overhead.InstantEnv, versions, chunks=3, steps=20, warmup_steps=1_100
        )
    assert raw[0] > 0 and raw[1] >= raw[0]
    assert set(costs) == {"this", "HEAD"}
    for fastest, median in costs.values():
        assert fastest == fastest and median == median  # finite numbers, no timing asserted


def test_against_prints_the_table(capsys: pytest.CaptureFixture[str]):
    overhead.main(
        ["--against", "HEAD", "--chunks", "2", "--chunk-steps", "10", "--envs", "instant"]
    )
    out = capsys.readouterr().out
    assert "this tree against HEAD" in out
    assert "| instant |" in out


def test_throughput_times_raw_wrapped_and_unreported() -> None:
    for num_envs in (1, 3):
        rates = overhead.throughput("CartPole-v1", num_envs, 300, 1)
        assert len(rates) == 3 and min(rates) > 0
