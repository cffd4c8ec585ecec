"""Results as data (benchmarks/reporting/results_data.py): publishing a suite's run folders as
curves.csv.gz and manifest.json, and the report rebuilt from those two files alone."""

from __future__ import annotations

import csv
import gzip
import hashlib
import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from benchmarks import report, suites
from benchmarks.reporting import builder, results_data
from benchmarks.run_folders import RunResult
from benchmarks.suites import EnvSpec, Suite, Variant
from cbd_wrappers import BeliefStore
from tests.benchmarks.test_benchmarks import write_fake_run


def add_run_files(run_dir: Path, seed: int, provenance: bool) -> None:
    """What the runner and the scripts write beside metrics.jsonl."""
    (run_dir / "config.json").write_text(json.dumps({"seed": seed, "torch": "2.5.1+cpu"}))
    command = {"command": ["python", "a.py", "--seed", str(seed)], "cwd": "/tree"}
    (run_dir / "command.json").write_text(json.dumps(command))
    (run_dir / "DONE").write_text(json.dumps({"global_step": 300, "charts/SPS": 99.5}))
    (run_dir / "stdout.log").write_text("done\n")
    if provenance:
        record = {"code": "abc123", "cpu_model": "Test CPU", "nproc": 2, "torch": "2.5.1+cpu"}
        (run_dir / "provenance.json").write_text(json.dumps(record))


def save_store(path: Path, seed: int) -> None:
    env = gym.make("CartPole-v1")
    store = BeliefStore(env.observation_space, env.action_space, n_categories=3, warmup=20)
    obs = np.random.default_rng(seed).normal(size=(40, 4)).astype(np.float32)
    store.observe(obs, (obs[:, 0] > 0).astype(np.int64))
    store.save(path)


@pytest.fixture
def rich_suite(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Suite, Path]:
    """Runs that reach every section of the report: stability statistics, timings, an
    ablation, belief heatmaps, tied scores, a run without SPS and one not finished."""
    suite = Suite(
        name="rich",
        envs=(EnvSpec("CartPole-v1", 300), EnvSpec("Acrobot-v1", 300)),
        variants=(
            Variant("CBD", "a.py", tuned_from="CBD"),
            Variant("Base", "a.py", ("--no-cbd",), tuned_from="Base"),
            Variant("CBD one", "a.py", tuned_from="CBD"),
        ),
        seeds=(0, 1, 2, 3, 4),
        cbd="CBD",
        description="Every section.",
        stability_stats=True,
    )
    monkeypatch.setitem(suites.SUITES, "rich", suite)
    runs = tmp_path / "runs"
    rng = np.random.default_rng(3)
    for r in suite.runs():
        level = {"CBD": 10.0, "Base": 4.0, "CBD one": 10.0}[r.variant.name]
        evals = [float(v) for v in level + rng.normal(size=3)]
        if r.env.env_id == "Acrobot-v1":
            evals[-1] = 500.0 if r.seed < 3 else 123.0  # ties across variants
        returns = rng.normal(size=5).tolist()
        episodes = list(zip([20, 90, 150, 250, 300], returns, strict=True))
        perf = ({"env": 1.0 + r.seed, "update": 0.1 / 3, "eval": 0.5},)
        write_fake_run(runs / r.rel_dir, evals, 100.0 + r.seed, episodes=episodes, perf=perf)
        add_run_files(runs / r.rel_dir, r.seed, provenance=r.seed % 2 == 0)
        if r.variant.name == "CBD":
            save_store(runs / r.rel_dir / "beliefs.npz", r.seed)
    # A run without any SPS record: its SPS is missing, not zero.
    lines = (runs / "rich/CartPole-v1/base/seed3/metrics.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    for record in records:
        record.pop("charts/SPS", None)
    text = "\n".join(json.dumps(x) for x in records) + "\n"
    (runs / "rich/CartPole-v1/base/seed3/metrics.jsonl").write_text(text)
    # Not finished: neither published nor reported.
    (runs / "rich/Acrobot-v1/base/seed4/DONE").unlink()
    lines = (runs / "rich/Acrobot-v1/base/seed4/metrics.jsonl").read_text().splitlines()
    text = "\n".join(line for line in lines if '"final"' not in line) + "\n"
    (runs / "rich/Acrobot-v1/base/seed4/metrics.jsonl").write_text(text)
    return suite, runs


def test_the_report_from_the_data_is_the_report_from_the_runs(
    tmp_path: Path, rich_suite: tuple[Suite, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    suite, runs = rich_suite
    from_runs = tmp_path / "from-runs"
    args = ["--suite", "rich", "--reps", "50", "--notes", str(tmp_path / "notes.md")]
    (tmp_path / "notes.md").write_text("## Notes\n\nBy hand.\n")
    assert report.main([*args, "--runs-dir", str(runs), "--out", str(from_runs)]) == 0
    assert "29 runs from the run folders" in capsys.readouterr().out
    assert (from_runs / "curves.csv.gz").exists() and (from_runs / "manifest.json").exists()

    # With the folders still there, --from-data reads only the data.
    forced = tmp_path / "forced"
    data = ["--data", str(from_runs)]
    forced_args = [*args, "--runs-dir", str(runs), "--out", str(forced), "--from-data", *data]
    assert report.main(forced_args) == 0
    assert "29 runs from the data" in capsys.readouterr().out
    # Without the folders, the data is read without asking.
    shutil.rmtree(runs)
    rebuilt = tmp_path / "rebuilt"
    shutil.copytree(from_runs, rebuilt)
    for name in ("REPORT.md", "runs.csv"):
        (rebuilt / name).unlink()
    for png in rebuilt.glob("*.png"):
        png.unlink()
    assert report.main([*args, "--runs-dir", str(runs), "--out", str(rebuilt)]) == 0
    assert "29 runs from the data" in capsys.readouterr().out

    text = (from_runs / "REPORT.md").read_text()
    for section in (
        "## Early returns",
        "## Where the time goes",
        "## Do categories matter?",
        "## Mann–Whitney tests, Holm-adjusted",
        "beliefs_CartPole-v1.png",
        "By hand.",
    ):
        assert section in text, section
    pngs = sorted(p.name for p in from_runs.glob("*.png"))
    assert "beliefs_CartPole-v1.png" in pngs and "training_Acrobot-v1.png" in pngs
    for out in (forced, rebuilt):
        for name in ("REPORT.md", "runs.csv"):
            assert (out / name).read_bytes() == (from_runs / name).read_bytes(), (out, name)
        assert sorted(p.name for p in out.glob("*.png")) == pngs
        assert all((out / name).stat().st_size > 1000 for name in pngs)
    # The data-built report wrote no data of its own.
    assert not (forced / "manifest.json").exists()


def test_the_manifest_says_what_each_run_is(tmp_path: Path, rich_suite: tuple[Suite, Path]) -> None:
    suite, runs = rich_suite
    found = results_data.collect(suite, str(runs), describe=True)
    manifest = results_data.publish(found, suite.name, str(tmp_path), report_machine="here")
    assert manifest == json.loads((tmp_path / "manifest.json").read_text())
    assert (manifest["format"], manifest["version"]) == ("cbd-rl-results", 1)
    assert manifest["suite"] == "rich" and manifest["report_machine"] == "here"
    assert len(manifest["runs"]) == 29  # Acrobot Base seed 4 never finished
    by_key = {(e["env"], e["variant"], e["seed"]): e for e in manifest["runs"]}
    entry = by_key["CartPole-v1", "CBD", 0]
    assert entry["config"] == {"seed": 0, "torch": "2.5.1+cpu"}
    assert entry["command"]["command"] == ["python", "a.py", "--seed", "0"]
    assert entry["done"] is True and entry["done_summary"] == {  # runlog's DONE schema
        "global_step": 300,
        "eval/episodic_return": None,
        "charts/SPS": 99.5,
    }
    assert entry["sps"] == 100.0 and entry["perf"] == {"env": 1.0, "update": 0.1 / 3, "eval": 0.5}
    assert entry["provenance"]["source"] == "provenance.json"
    assert entry["provenance"]["code"] == "abc123"
    metrics = runs / "rich/CartPole-v1/cbd/seed0/metrics.jsonl"
    assert entry["files"]["metrics.jsonl"] == {
        "sha256": hashlib.sha256(metrics.read_bytes()).hexdigest(),
        "bytes": metrics.stat().st_size,
    }
    assert sorted(entry["files"]) == [
        "DONE",
        "beliefs.npz",
        "command.json",
        "config.json",
        "metrics.jsonl",
        "provenance.json",
        "stdout.log",
    ]
    assert entry["beliefs"]["kind"] == "frequency"
    assert sum(c["count"] for c in entry["beliefs"]["categories"]) == 40
    # An older run, without provenance.json: what its folder holds, and nothing made up.
    old = by_key["CartPole-v1", "Base", 1]["provenance"]
    assert old["source"] == "not recorded" and old["machine"] == "not recorded"
    assert old["code"] == "not recorded" and old["versions"] == {"torch": "2.5.1+cpu"}
    assert by_key["CartPole-v1", "Base", 1]["beliefs"] is None
    # A store this code cannot read is said so, and gives no figure rather than no report.
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a store")
    unreadable = results_data.belief_summary(str(broken))
    assert unreadable["kind"] == "unreadable" and "broken.npz" in unreadable["error"]
    assert by_key["CartPole-v1", "Base", 3]["sps"] is None  # no SPS logged

    with gzip.open(tmp_path / "curves.csv.gz", "rt", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["env", "variant", "seed", "kind", "step", "return"]
    assert manifest["curves"]["rows"] == len(rows) - 1 == 29 * (3 + 5)
    first = [row for row in rows[1:] if row[:3] == ["CartPole-v1", "CBD", "0"]]
    assert [row[3] for row in first] == ["eval"] * 3 + ["train"] * 5
    assert [int(row[4]) for row in first[:3]] == [100, 200, 300]
    # The suite's order: env by env, then seed by seed, every variant of a seed together.
    order = [tuple(row[:3]) for row in rows[1:]]
    assert list(dict.fromkeys(order))[:4] == [
        ("CartPole-v1", "CBD", "0"),
        ("CartPole-v1", "Base", "0"),
        ("CartPole-v1", "CBD one", "0"),
        ("CartPole-v1", "CBD", "1"),
    ]
    # Every float reads back as itself.
    values = [float(row[5]) for row in first[:3]]
    assert values == [float(r) for r in found[0].eval_returns]


def test_publishing_is_deterministic(tmp_path: Path, rich_suite: tuple[Suite, Path]) -> None:
    suite, runs = rich_suite
    found = results_data.collect(suite, str(runs), describe=True)
    results_data.publish(found, suite.name, str(tmp_path / "a"), report_machine="m")
    results_data.publish(found, suite.name, str(tmp_path / "b"), report_machine="m")
    for name in ("curves.csv.gz", "manifest.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    packed = (tmp_path / "a" / "curves.csv.gz").read_bytes()
    assert packed[4:8] == b"\0\0\0\0"  # gzip's MTIME field
    assert packed[3] & 0x08 == 0  # no file name stored


def test_read_published_checks_the_data(tmp_path: Path, rich_suite: tuple[Suite, Path]) -> None:
    suite, runs = rich_suite
    found = results_data.collect(suite, str(runs), describe=True)
    results_data.publish(found, suite.name, str(tmp_path), report_machine="m")
    manifest, back = results_data.read_published(str(tmp_path))
    for a, b in zip(found, back, strict=True):
        assert a.key == b.key
        assert a.sps == b.sps or (np.isnan(a.sps) and np.isnan(b.sps))
        assert np.array_equal(a.eval_returns, b.eval_returns)
        assert np.array_equal(a.train_steps, b.train_steps)
        assert a.perf == b.perf and a.command == b.command and a.done == b.done
        assert results_data.shown_dir(a.run_dir) == results_data.shown_dir(b.run_dir)
    with gzip.open(tmp_path / "curves.csv.gz", "rt", encoding="utf-8") as fh:
        text = fh.read()
    with gzip.open(tmp_path / "curves.csv.gz", "wt", encoding="utf-8") as fh:
        fh.write(text.replace(",eval,100,", ",eval,101,", 1))
    with pytest.raises(results_data.PublishedDataError, match="SHA-256"):
        results_data.read_published(str(tmp_path))
    manifest["version"] = 99
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(results_data.PublishedDataError, match="version 99"):
        results_data.read_published(str(tmp_path))


def test_folders_add_to_published_runs_and_may_not_change_them(
    tmp_path: Path, rich_suite: tuple[Suite, Path]
) -> None:
    suite, runs = rich_suite
    found = results_data.collect(suite, str(runs), describe=True)
    out = tmp_path / "out"
    # Published on one machine: the CartPole runs only.
    results_data.publish([r for r in found if r.env_id == "CartPole-v1"], "rich", str(out), "m")
    # Here only the Acrobot folders exist: the report holds both.
    shutil.rmtree(runs / "rich/CartPole-v1")
    results, _, source = builder.gather(suite, str(runs), str(out), str(out))
    assert source == "runs" and [r.key for r in results] == [r.key for r in found]
    assert json.loads((out / "manifest.json").read_text())["runs"][-1]["env"] == "Acrobot-v1"
    # A published run's metrics may not change under the same name.
    with open(runs / "rich/Acrobot-v1/cbd/seed0/metrics.jsonl", "a", encoding="utf-8") as fh:
        fh.write('{"step": 301, "charts/episodic_return": 1.0}\n')
    with pytest.raises(results_data.PublishedDataError, match="a reported seed is run once"):
        builder.gather(suite, str(runs), str(out), str(out))
    # And the data of one suite does not stand in for another's.
    other = suites.Suite("other", suite.envs, suite.variants, suite.seeds, cbd="CBD")
    with pytest.raises(results_data.PublishedDataError, match="not 'other'"):
        builder.gather(other, str(tmp_path / "none"), str(out), str(out))


def test_from_data_without_data_is_a_clear_error(
    tmp_path: Path, rich_suite: tuple[Suite, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--suite", "rich", "--reps", "20", "--out", str(tmp_path / "x"), "--from-data"]
    assert report.main(args) == 1
    assert "--from-data: no manifest.json in" in capsys.readouterr().err


def test_the_machine_line_comes_from_the_runs_provenance() -> None:
    def run(source: str, cpu: str = "CPU A") -> RunResult:
        prov = {"source": source, "nproc": 2, "cpu_model": cpu, "torch": "2.5"}
        return RunResult(
            "E", "V", 0, "", np.zeros(0), np.zeros(0), 1.0, True, record={"provenance": prov}
        )

    recorded = [run("provenance.json"), run("provenance.json", "CPU B"), run("provenance.json")]
    assert builder.machine_line(recorded, "here") == (
        "as each run records it: 2 cores (CPU A), torch 2.5 (2 runs); "
        "2 cores (CPU B), torch 2.5 (1 run)"
    )
    assert builder.machine_line([*recorded, run("not recorded")], "here") == "here"
