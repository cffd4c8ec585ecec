"""What is committed under benchmarks/results: no file over a megabyte and no raw run folder;
the published data of fair-mujoco and of the paper suites give their committed runs.csv,
REPORT.md and CLAIMS.md."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from benchmarks import report, suites
from benchmarks.core.paths import REPO_ROOT
from benchmarks.reporting import builder, results_data

MAX_RESULT_BYTES = 1_000_000


def tracked(prefix: str) -> list[tuple[str, int]]:
    """(path, bytes) of each file git tracks under ``prefix``, as committed in the index."""
    if not os.path.exists(os.path.join(REPO_ROOT, ".git")):
        pytest.skip("not a git checkout")
    listing = subprocess.run(
        ["git", "ls-files", "-s", "-z", "--", prefix],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    entries = [line.split("\t", 1) for line in listing.split("\0") if line]
    blobs = [(path, meta.split()[1]) for meta, path in entries]
    sizes = subprocess.run(
        ["git", "cat-file", "--batch-check=%(objectsize)"],
        cwd=REPO_ROOT,
        input="".join(f"{blob}\n" for _, blob in blobs),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return [(path, int(size)) for (path, _), size in zip(blobs, sizes, strict=True)]


def test_no_committed_result_file_is_over_a_megabyte() -> None:
    files = tracked("benchmarks/results")
    assert files, "no tracked results"
    large = [(path, size) for path, size in files if size > MAX_RESULT_BYTES]
    assert not large, f"over {MAX_RESULT_BYTES:,} bytes: {large}"
    # Run folders stay out of git: their data is published as curves.csv.gz + manifest.json.
    raw = [path for path, _ in files if os.path.basename(path) == "metrics.jsonl"]
    assert not raw, raw[:5]


FAIR_MUJOCO = os.path.join(REPO_ROOT, "benchmarks", "results", "fair-mujoco")


def test_fair_mujocos_data_gives_its_runs_csv(tmp_path: Path) -> None:
    """The committed data holds the committed per-run numbers to the last digit."""
    suite = suites.SUITES["fair-mujoco"]
    manifest, results = results_data.read_published(FAIR_MUJOCO)
    assert manifest["suite"] == "fair-mujoco" and len(results) == 60
    results = results_data.merge(results, [], suite)
    builder.write_csv(results, suite, str(tmp_path / "runs.csv"))
    assert (tmp_path / "runs.csv").read_bytes() == Path(FAIR_MUJOCO, "runs.csv").read_bytes()
    for entry in manifest["runs"]:
        assert entry["n_eval"] == 5 and entry["done"] is True
        assert set(entry["files"]) >= {"metrics.jsonl", "config.json", "command.json", "DONE"}
        assert entry["provenance"]["source"] == "not recorded"


@pytest.mark.slow
def test_fair_mujocos_report_is_what_its_data_gives(tmp_path: Path) -> None:
    """REPORT.md as committed, rebuilt from the committed data alone (10,000 resamples per CI:
    minutes on two cores)."""
    args = ["--suite", "fair-mujoco", "--from-data", "--data", FAIR_MUJOCO]
    notes = os.path.join(FAIR_MUJOCO, "notes.md")
    assert report.main([*args, "--out", str(tmp_path), "--notes", notes]) == 0
    for name in ("REPORT.md", "runs.csv"):
        assert (tmp_path / name).read_bytes() == Path(FAIR_MUJOCO, name).read_bytes(), name
    committed = sorted(p.name for p in Path(FAIR_MUJOCO).glob("*.png"))
    assert sorted(p.name for p in tmp_path.glob("*.png")) == committed


PAPER_CLASSIC = os.path.join(REPO_ROOT, "benchmarks", "results", "paper-classic")


@pytest.mark.slow
def test_paper_classics_report_is_what_its_data_gives(tmp_path: Path) -> None:
    """The replication's classic report, as committed, rebuilt from its published data alone."""
    args = ["--suite", "paper-classic", "--from-data", "--data", PAPER_CLASSIC]
    notes = os.path.join(PAPER_CLASSIC, "notes.md")
    assert report.main([*args, "--out", str(tmp_path), "--notes", notes]) == 0
    for name in ("REPORT.md", "runs.csv"):
        assert (tmp_path / name).read_bytes() == Path(PAPER_CLASSIC, name).read_bytes(), name


@pytest.mark.slow
def test_claims_md_is_what_the_paper_suites_data_gives(tmp_path: Path) -> None:
    """CLAIMS.md, as committed, rebuilt from the paper suites' published data alone."""
    out = tmp_path / "CLAIMS.md"
    # No run folders (paper-mujoco has no published data yet, so --from-data would refuse it).
    no_runs = str(tmp_path / "no-runs")
    assert report.main(["--claims", "--runs-dir", no_runs, "--out", str(out)]) == 0
    committed = Path(REPO_ROOT, "benchmarks", "results", "paper", "CLAIMS.md")
    assert out.read_bytes() == committed.read_bytes()
