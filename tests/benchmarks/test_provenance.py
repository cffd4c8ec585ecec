"""Every suite run records what it ran on: the commit, the machine, the versions and the command
as a user would type it in the repository (``benchmarks/core/provenance.py``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

from benchmarks.core import provenance as prov
from benchmarks.core.paths import REPO_ROOT
from benchmarks.execute import Job, run_job


def test_the_runner_writes_provenance_into_each_run_folder(tmp_path: Path) -> None:
    finish = "import sys, pathlib; pathlib.Path(sys.argv[-1], 'DONE').write_text('done')"
    run_dir = tmp_path / "run"
    script = os.path.join(REPO_ROOT, "cleanrl_cbd", "cbd_dqn.py")
    command = (sys.executable, "-c", finish, script, "--seed", "1000", str(run_dir))
    job = Job(SimpleNamespace(rel_dir="run"), str(run_dir), command)  # type: ignore[arg-type]
    assert run_job(job)["status"] == "ok"
    record = json.loads((run_dir / "provenance.json").read_text())
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True
    ).stdout.strip()
    assert record["code"] in (head, head + "+dirty")
    # The interpreter is "python", paths inside the checkout are relative to it, others stay.
    assert record["command"].startswith("python -c ")
    assert " cleanrl_cbd/cbd_dqn.py --seed 1000 " in record["command"]
    assert record["command"].endswith(str(run_dir))
    for key in ("cpu_model", "nproc", "python", "torch", "gymnasium", "numpy", "date"):
        assert record[key], key
    assert record["nproc"] >= 1


def test_the_script_imports_the_checkout_the_runner_records(tmp_path: Path) -> None:
    """A run from another checkout (a worktree of a fixed commit) must import that checkout's
    code, whatever an editable install points at."""
    checkout = tmp_path / "checkout"
    (checkout / "cbd_wrappers").mkdir(parents=True)
    (checkout / "cbd_wrappers" / "__init__.py").write_text("")
    # A script file, as the suites run them: its own folder, not the working directory, is
    # first on its sys.path.
    script = tmp_path / "bin" / "report.py"
    script.parent.mkdir()
    script.write_text(
        "import sys, pathlib, cbd_wrappers\n"
        "pathlib.Path(sys.argv[-1], 'imported').write_text(cbd_wrappers.__file__)\n"
        "pathlib.Path(sys.argv[-1], 'DONE').write_text('done')\n"
    )
    run_dir = tmp_path / "run"
    command = (sys.executable, str(script), str(run_dir))
    job = Job(SimpleNamespace(rel_dir="run"), str(run_dir), command)  # type: ignore[arg-type]
    assert run_job(job, cwd=str(checkout))["status"] == "ok"
    imported = Path((run_dir / "imported").read_text())
    assert imported == checkout / "cbd_wrappers" / "__init__.py"


def test_code_version_excludes_what_runs_write(tmp_path: Path) -> None:
    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)
        return done.stdout.decode().strip()

    assert prov.code_version(str(tmp_path)) == "unknown"
    git("init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    results = tmp_path / "benchmarks" / "results"
    results.mkdir(parents=True)
    (results / "REPORT.md").write_text("a")
    git("add", ".")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-q", "-m", "c")
    head = git("rev-parse", "HEAD")
    (results / "REPORT.md").write_text("b")
    assert prov.code_version(str(tmp_path)) == head
    (tmp_path / "code.py").write_text("x = 2\n")
    assert prov.code_version(str(tmp_path)) == head + "+dirty"


def test_relative_command_keeps_flags_and_outside_paths() -> None:
    inside = os.path.join(REPO_ROOT, "benchmarks", "runs", "x")
    line = prov.relative_command([sys.executable, "-m", "m", f"--output-dir={inside}", "/tmp/y"])
    assert line == "python -m m --output-dir=benchmarks/runs/x /tmp/y"


def test_published_report_runs_are_never_run_again(tmp_path: Path, capsys) -> None:
    """A clone has fair-mujoco's data but not its run folders: the runner must not start its
    reported seeds again (PROTOCOL.md: a reported seed is run once)."""
    from benchmarks import run
    from benchmarks.reporting import results_data

    assert len(results_data.published_runs("fair-mujoco")) == 60
    empty = tmp_path / "runs"
    assert run.main(["--suite", "fair-mujoco", "--runs-dir", str(empty), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "60 runs, 60 already done" in out and "cbd_sac_continuous.py" not in out
    # A suite reported before the data format existed publishes nothing, so nothing is skipped.
    assert results_data.published_runs("classic") == set()
    # A suite filled in over sessions: what its committed manifest holds, and no more.
    manifest = results_data.read_manifest(
        os.path.join(REPO_ROOT, "benchmarks/results/paper-classic")
    )
    done = {(r["env"], r["variant"], r["seed"]) for r in manifest["runs"] if r["done"]}
    assert results_data.published_runs("paper-classic") == done and done
