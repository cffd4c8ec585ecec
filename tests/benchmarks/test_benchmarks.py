"""Benchmark harness: suite declarations, the restartable runner, and the report on fake runs."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from benchmarks import execute, report, run, run_folders, suites
from benchmarks.core import stats
from benchmarks.reporting import builder, plots
from benchmarks.suites import EnvSpec, Suite, Variant
from cbd_wrappers import BeliefStore


def test_classic_suite_is_declared_as_data() -> None:
    suite = suites.SUITES["classic"]
    assert [e.env_id for e in suite.envs] == ["CartPole-v1", "Acrobot-v1", "LunarLander-v3"]
    assert [e.total_timesteps for e in suite.envs] == [100_000, 100_000, 300_000]
    assert suite.seeds == (0, 1, 2, 3, 4)
    assert suite.baselines == ("DQN", "Double DQN", "Dueling DQN")
    runs = suite.runs()
    assert len(runs) == 60 and len({r.rel_dir for r in runs}) == 60
    assert [r.variant.name for r in runs[:4]] == ["CBDQ", "DQN", "Double DQN", "Dueling DQN"]
    cmd = runs[-1].command("python", "/x")
    assert cmd[:2] == ["python", "cleanrl_cbd/cbd_dqn.py"]
    assert cmd[cmd.index("--total-timesteps") + 1] == "300000"
    # Only the variant flags differ between the variants of one cell.
    cells = [r for r in runs if r.env.env_id == "CartPole-v1" and r.seed == 0]
    commands = [r.command("python", "/x") for r in cells]
    commons = [c[: -len(r.variant.args)] for c, r in zip(commands, cells, strict=True)]
    assert all(c == commons[0] for c in commons)
    assert all(tuple(s.seeds) >= (100,) for n, s in suites.SUITES.items() if "tune" in n)


def test_suite_validation() -> None:
    with pytest.raises(ValueError, match="cbd variant"):
        Suite("x", (EnvSpec("CartPole-v1", 10),), (Variant("A", "s.py"),), (0,), cbd="B")
    with pytest.raises(KeyError, match="unknown suite"):
        suites.get_suite("nope")


TINY = (
    "--learning-starts=100",
    "--train-frequency=50",
    "--gradient-steps=5",
    "--batch-size=16",
    "--buffer-size=500",
    "--hidden-sizes",
    "16",
    "16",
    "--n-categories=3",
    "--cbd-warmup=50",
    "--eval-every=0",
    "--eval-episodes=1",
    "--no-progress",
)


@pytest.fixture
def tiny_suite(monkeypatch: pytest.MonkeyPatch) -> Suite:
    suite = Suite(
        name="tiny",
        envs=(EnvSpec("CartPole-v1", 300),),
        variants=(
            Variant("CBDQ", suites.DQN_SCRIPT, ("--cbd", "--beta-final=0.3")),
            Variant("DQN", suites.DQN_SCRIPT, ("--no-cbd",)),
        ),
        seeds=(0, 1),
        cbd="CBDQ",
        common_args=(*TINY, "--save-model"),
    )
    monkeypatch.setitem(suites.SUITES, "tiny", suite)
    return suite


def test_runner_runs_and_resumes(tmp_path: Path, tiny_suite: Suite) -> None:
    runs_dir = tmp_path / "runs"
    assert run.main(["--suite", "tiny", "--runs-dir", str(runs_dir), "--jobs", "2"]) == 0
    dirs = [runs_dir / r.rel_dir for r in tiny_suite.runs()]
    assert all((d / "DONE").exists() and (d / "metrics.jsonl").exists() for d in dirs)
    assert (dirs[0] / "beliefs.npz").exists() and json.loads((dirs[0] / "command.json").read_text())
    # A finished run is skipped; a partial one (no DONE) is run again from scratch.
    stamp = (dirs[0] / "DONE").stat().st_mtime_ns
    (dirs[1] / "DONE").unlink()
    with open(dirs[1] / "metrics.jsonl", "a", encoding="utf-8") as fh:
        fh.write('{"step": 1, "torn')
    assert run.main(["--suite", "tiny", "--runs-dir", str(runs_dir), "--jobs", "1"]) == 0
    assert (dirs[0] / "DONE").stat().st_mtime_ns == stamp
    assert (dirs[1] / "DONE").exists()
    assert all(json.loads(line) for line in (dirs[1] / "metrics.jsonl").read_text().splitlines())
    # The report reads the real runs.
    out = builder.build_report(tiny_suite, str(runs_dir), str(tmp_path / "out"), reps=50)
    assert out["n_runs"] == 4 and "CartPole-v1" in out["sps_ratio"]


def test_runner_filters_dry_run_and_failures(
    tmp_path: Path, tiny_suite: Suite, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run.main(["--suite", "tiny", "--runs-dir", str(tmp_path), "--dry-run"]) == 0
    assert capsys.readouterr().out.count("cbd_dqn.py") == 4
    jobs = execute.plan("tiny", str(tmp_path), variants=("DQN",), seeds=(1,))
    assert len(jobs) == 1 and "--no-cbd" in jobs[0].command
    with pytest.raises(SystemExit):
        run.main(["--suite", "tiny", "--runs-dir", str(tmp_path), "--seed", "99"])
    bad = ("--beta-final=7",)
    assert (
        run.main(
            [
                "--suite",
                "tiny",
                "--runs-dir",
                str(tmp_path),
                "--variant",
                "CBDQ",
                "--seed",
                "0",
                *[f"--extra={x}" for x in bad],
            ]
        )
        == 1
    )
    assert "beta-final" in (tmp_path / "tiny/CartPole-v1/cbdq/seed0/stdout.log").read_text()


def test_a_suites_runs_dir_is_where_run_writes_and_report_reads(
    tmp_path: Path,
    tiny_suite: Suite,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert suites.SUITES["fair-mujoco"].runs_dir == "benchmarks/runs"
    assert suites.SUITES["fair-classic"].runs_dir == "benchmarks/runs"
    kept = tmp_path / "kept"
    monkeypatch.setitem(suites.SUITES, "tiny", dataclasses.replace(tiny_suite, runs_dir=str(kept)))
    assert run.main(["--suite", "tiny", "--dry-run"]) == 0
    assert capsys.readouterr().out.count(f"--output-dir {kept}/tiny/CartPole-v1/") == 4
    for r in tiny_suite.runs():
        write_fake_run(kept / r.rel_dir, [1.0, 2.0, 3.0, 4.0, 5.0], 100.0)
    assert run.main(["--suite", "tiny"]) == 0  # every run is done: nothing runs
    assert "4 runs, 4 already done" in capsys.readouterr().out
    assert report.main(["--suite", "tiny", "--out", str(tmp_path / "out"), "--reps", "50"]) == 0
    assert capsys.readouterr().out.startswith("4 runs")
    # --runs-dir still wins over the suite's.
    assert (
        report.main(
            [
                "--suite",
                "tiny",
                "--runs-dir",
                str(tmp_path / "none"),
                "--reps",
                "50",
                "--out",
                str(tmp_path / "out2"),
            ]
        )
        == 0
    )
    assert capsys.readouterr().out.startswith("0 runs")


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed")
def test_ray_backend_missing_is_a_clear_error(tmp_path: Path, tiny_suite: Suite) -> None:
    with pytest.raises(SystemExit, match="pip install"):
        run.main(["--suite", "tiny", "--runs-dir", str(tmp_path), "--backend", "ray"])


def write_fake_run(
    run_dir: Path,
    evals: list[float],
    sps: float,
    every: int = 100,
    episodes: list[tuple[int, float]] | None = None,
    perf: tuple[dict[str, float], ...] = (),
) -> None:
    """A finished run: training episodes as (step, return), evals, then ``perf/*`` records."""
    run_dir.mkdir(parents=True)
    lines: list[dict] = [
        {"step": step, "charts/episodic_return": ret} for step, ret in (episodes or [(5, 1.0)])
    ]
    for i, value in enumerate(evals, 1):
        lines.append({"step": i * every, "eval/episodic_return": value, "charts/SPS": sps})
    lines[-1]["final"] = True
    last = len(evals) * every
    lines += [{"step": last, **{f"perf/{k}_s": v for k, v in p.items()}} for p in perf]
    (run_dir / "metrics.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    (run_dir / "DONE").write_text("{}\n")


def test_report_on_fake_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    suite = Suite(
        name="fake",
        envs=(EnvSpec("CartPole-v1", 300), EnvSpec("Acrobot-v1", 300)),
        variants=(Variant("CBD", "a.py"), Variant("Base", "a.py", ("--no-cbd",))),
        seeds=(0, 1, 2, 3, 4),
        cbd="CBD",
        description="fake",
    )
    monkeypatch.setitem(suites.SUITES, "fake", suite)
    runs_dir = tmp_path / "runs"
    finals = {"CBD": [10.0, 20.0, 30.0, 40.0, 1000.0], "Base": [1.0, 2.0, 3.0, 4.0, 5.0]}
    for r in suite.runs():
        final = finals[r.variant.name][r.seed]
        sps = 900.0 if r.variant.name == "CBD" else 1000.0
        write_fake_run(runs_dir / r.rel_dir, [final / 2, final / 2, final], sps)
    # A run without DONE is not counted.
    (runs_dir / "fake/Acrobot-v1/base/seed4/DONE").unlink()
    (runs_dir / "fake/Acrobot-v1/base/seed4/metrics.jsonl").write_text(
        '{"step": 100, "eval/episodic_return": 3.0}\n'
    )
    env = gym.make("CartPole-v1")
    store = BeliefStore(env.observation_space, env.action_space, n_categories=3, warmup=20)
    obs = np.random.default_rng(0).normal(size=(40, 4)).astype(np.float32)
    store.observe(obs, (obs[:, 0] > 0).astype(np.int64))
    store.save(runs_dir / "fake/CartPole-v1/cbd/seed0/beliefs.npz")

    out_dir = tmp_path / "out"
    summary = builder.build_report(
        suite,
        str(runs_dir),
        str(out_dir),
        reps=200,
        commands=("python -m benchmarks.run --suite fake",),
    )
    cart = summary["table"]["CartPole-v1"]
    assert cart["CBD"]["final"] == pytest.approx(30.0)  # IQM of 5: mean of the middle three
    assert cart["Base"]["final"] == pytest.approx(3.0)
    lo, hi = cart["CBD"]["final_ci"]
    assert lo <= 30.0 <= hi
    # AUC: curve held at the first eval back to 0, trapezoids, divided by the last step.
    assert cart["Base"]["auc"] == pytest.approx(3.0 * (50 + 50 + 75) / 300)
    p, (plo, phi), n = summary["poi"]["Base"]["final"]["CartPole-v1"]
    assert n == (5, 5)
    assert p == pytest.approx(1.0) and plo <= p <= phi
    assert summary["table"]["Acrobot-v1"]["Base"]["n"] == 4
    assert summary["sps_ratio"]["CartPole-v1"] == pytest.approx(0.9)

    text = (out_dir / "REPORT.md").read_text()
    # Neither optional section: the suite does not ask for one and no run logs perf/* keys.
    assert "## Early returns" not in text and "## Where the time goes" not in text
    assert summary["stability"] is None and summary["perf"] == {}
    for needle in (
        "IQM",
        "30.0",
        "Seeds: 0, 1, 2, 3, 4",
        "python -m benchmarks.run --suite fake",
        "CPU cores",
        "Verdict",
        "CBD against Base: final: better (P(improvement) 1.00",
        "0.90",
    ):
        assert needle in text, needle
    with open(out_dir / "runs.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 19 and {"final_eval_return", "auc_eval_return", "sps"} <= set(rows[0])
    assert list(rows[0]) == [
        "env",
        "variant",
        "seed",
        "budget",
        "final_eval_return",
        "auc_eval_return",
        "sps",
        "n_evals",
        "run_dir",
    ]
    for name in ("curves_CartPole-v1.png", "curves_Acrobot-v1.png", "beliefs_CartPole-v1.png"):
        assert (out_dir / name).stat().st_size > 1000


def stability_episodes(variant: str, seed: int) -> list[tuple[int, float]]:
    """Training episodes with hand-checkable windows for a budget of 300 steps.

    Early window: steps <= 100 (the episode at 100 counts); late window: steps > 200 (the one
    at 200 does not). CBD: early AUC 2 + seed, late returns 4, 6, 8 shifted by the seed.
    Base: early AUC 0; late returns 0 and 10, none at all for seed 2.
    """
    if variant == "CBD":
        early = [(50, 1.0 + seed), (100, 3.0 + seed)]
        late = [(250, 4.0 + seed), (275, 6.0 + seed), (300, 8.0 + seed)]
    else:
        early = [(50, 0.0), (100, 0.0)]
        late = [] if seed == 2 else [(250, 0.0), (300, 10.0)]
    return [*early, (150, 100.0), (200, 1000.0), *late]


def test_report_stability_and_perf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    suite = Suite(
        "stab",
        (EnvSpec("CartPole-v1", 300),),
        (Variant("CBD", "a.py"), Variant("Base", "a.py")),
        (0, 1, 2),
        cbd="CBD",
        stability_stats=True,
        stability_claim="The claim under test.",
    )
    monkeypatch.setitem(suites.SUITES, "stab", suite)
    env_seconds = {"CBD": [1.0, 2.0, 10.0], "Base": [4.0, 4.0, 4.0]}
    update_seconds = {"CBD": 2.0, "Base": 12.0}
    for r in suite.runs():
        name = r.variant.name
        perf = {
            "env": env_seconds[name][r.seed],
            "update": update_seconds[name],
            "eval": 5.0,
        }
        write_fake_run(
            tmp_path / "runs" / r.rel_dir,
            [1.0, 2.0, 3.0],
            100.0,
            episodes=stability_episodes(name, r.seed),
            # Only the last perf record counts.
            perf=({"env": 999.0, "update": 999.0}, perf),
        )
    out_dir = tmp_path / "out"
    summary = builder.build_report(suite, str(tmp_path / "runs"), str(out_dir), reps=200)
    assert (out_dir / "training_CartPole-v1.png").exists()  # stability suites plot episodes

    # One run by hand: CBD seed 0.
    run0 = run_folders.load_run(
        str(tmp_path / "runs" / "stab/CartPole-v1/cbd/seed0"), "CartPole-v1", "CBD", 0
    )
    assert run0 is not None
    assert run0.early_auc(300) == pytest.approx((1.0 + 3.0) / 2)
    assert run0.late_mean(300) == pytest.approx(6.0)
    assert run0.late_std(300) == pytest.approx(2.0)  # sqrt(((-2)^2 + 0 + 2^2) / (3 - 1))
    assert run0.perf == {"env": 1.0, "update": 2.0, "eval": 5.0}

    stab = summary["stability"]["table"]["CartPole-v1"]
    assert stab["CBD"]["early_auc"]["value"] == pytest.approx(3.0)  # IQM of 2, 3, 4
    assert stab["CBD"]["late_std"]["value"] == pytest.approx(2.0)
    assert stab["CBD"]["late_mean_seed_std"]["value"] == pytest.approx(1.0)  # std of 6, 7, 8
    lo, hi = stab["CBD"]["late_mean_seed_std"]["ci"]
    assert 0.0 <= lo <= 1.0 <= hi
    # Base seed 2 has no late episodes: NaN, left out of the late statistics.
    assert stab["Base"]["early_auc"]["n"] == 3
    assert stab["Base"]["late_std"]["n"] == 2 and stab["Base"]["late_std"]["runs"] == 3
    assert stab["Base"]["late_std"]["value"] == pytest.approx(math.sqrt(50.0))
    assert stab["Base"]["late_mean_seed_std"]["value"] == pytest.approx(0.0)
    poi = summary["stability"]["poi"]["Base"]["CartPole-v1"]
    assert poi["value"] == pytest.approx(1.0) and poi["n"] == (3, 3)

    perf = summary["perf"]["CartPole-v1"]
    assert perf["CBD"]["median"] == {"env": 2.0, "update": 2.0, "eval": 5.0}
    assert perf["CBD"]["share"] == {"env": pytest.approx(50.0), "update": pytest.approx(50.0)}
    assert perf["Base"]["share"]["update"] == pytest.approx(75.0)

    text = (out_dir / "REPORT.md").read_text()
    for needle in (
        "## Early returns and late-stage spread (training episodes)",
        "the first and the last 1/3 of the budget",
        "early ≤ 100, late > 200 steps",
        "lower is steadier",
        "- The claim under test. Read the spread next to the late mean",
        "3.0 (n=3; no CI: n < 5)",
        "(n=2 of 3; no CI: n < 5)",
        "1.00 (n=3 vs 3; no CI: n < 5)",
        "## Where the time goes (median seconds per run)",
        "| Variant | n | env | update | train | eval |",
        "| CBD | 3 | 2.0 (50%) | 2.0 (50%) | 4.0 | 5.0 |",
        "| Base | 3 | 4.0 (25%) | 12.0 (75%) | 16.0 | 5.0 |",
    ):
        assert needle in text, needle
    with open(out_dir / "runs.csv", encoding="utf-8") as fh:
        rows = {(r["variant"], r["seed"]): r for r in csv.DictReader(fh)}
    assert list(rows["CBD", "0"])[-5:] == builder.STABILITY_COLUMNS
    assert rows["CBD", "0"]["early_auc_train_return"] == "2.000"
    assert rows["CBD", "0"]["late_std_train_return"] == "2.000"
    assert rows["CBD", "0"]["n_late_episodes"] == "3"
    assert rows["Base", "2"]["late_mean_train_return"] == "nan"
    assert rows["Base", "2"]["n_late_episodes"] == "0"

    # Without the suite flag: no stability section or columns; the perf section stays.
    plain = dataclasses.replace(suite, stability_stats=False)
    summary = builder.build_report(plain, str(tmp_path / "runs"), str(out_dir), reps=20)
    text = (out_dir / "REPORT.md").read_text()
    assert summary["stability"] is None and "## Early returns" not in text
    assert "## Where the time goes" in text
    with open(out_dir / "runs.csv", encoding="utf-8") as fh:
        assert "early_auc_train_return" not in next(csv.reader(fh))


def test_report_says_when_cbd_loses(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    suite = Suite(
        "lose",
        (EnvSpec("CartPole-v1", 100),),
        (Variant("CBD", "a.py"), Variant("Base", "a.py")),
        (0, 1, 2, 3, 4),
        cbd="CBD",
    )
    monkeypatch.setitem(suites.SUITES, "lose", suite)
    for r in suite.runs():
        write_fake_run(tmp_path / r.rel_dir, [1.0 if r.variant.name == "CBD" else 9.0], 100.0)
    builder.build_report(suite, str(tmp_path), str(tmp_path / "out"), reps=50)
    text = (tmp_path / "out" / "REPORT.md").read_text()
    # One env, one baseline: each family (the final score, the AUC) holds one comparison. All
    # five CBD scores below all five Base ones: 2 of the 252 splits are as far, p = 2/252.
    assert (
        "CBD against Base: final: worse (P(improvement) 0.00 [0.00, 0.00], n=5 vs 5; "
        "Holm-adjusted Mann–Whitney p 0.008 in a family of 1: survives the correction at "
        "α = 0.05)"
    ) in text


def test_fewer_than_five_runs_print_no_ci_and_no_verdict(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    suite = Suite(
        "few",
        (EnvSpec("CartPole-v1", 100),),
        (Variant("CBD", "a.py"), Variant("Base", "a.py")),
        (0, 1, 2),
        cbd="CBD",
    )
    monkeypatch.setitem(suites.SUITES, "few", suite)
    for r in suite.runs():
        final = (1.0 if r.variant.name == "CBD" else 9.0) + r.seed
        write_fake_run(tmp_path / r.rel_dir, [final] * 5, 100.0)
    builder.build_report(suite, str(tmp_path), str(tmp_path / "out"), reps=50)
    text = (tmp_path / "out" / "REPORT.md").read_text()
    assert "2.0 (n=3; range 1.0–3.0, no CI: n < 5)" in text
    assert "0.00 (n=3 vs 3; no CI: n < 5)" in text
    # No verdict says "worse" (the tests' section names the word only to say what rules it).
    assert ": worse (" not in text and "too few runs for a CI" in text


def test_rliable_library_imports_and_gives_the_ci() -> None:
    from rliable import library, metrics

    x = np.arange(20, dtype=np.float64).reshape(10, 2)
    np.random.seed(7)  # noqa: NPY002 (rliable draws from the global generator)
    _, ci = library.get_interval_estimates(
        {"x": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=500
    )
    ours = stats.stratified_bootstrap_ci(stats.iqm, x, reps=500, seed=7)
    assert ours == pytest.approx(tuple(ci["x"].reshape(2)))
    assert stats.stratified_bootstrap_ci(stats.iqm, x, reps=500, seed=7) == ours  # seeded
    y = x[::-1] - 5.0
    low, high = stats.stratified_bootstrap_ci(stats.probability_of_improvement, x, y, reps=200)
    assert 0.0 <= low <= high <= 1.0


def test_bootstrap_ci_is_scipys_paired_percentile_bootstrap() -> None:
    from scipy.stats import bootstrap

    x, y = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0], [2.0, 6.0, 5.0, 3.0, 5.0, 8.0]
    diff = lambda a, b, axis: np.mean(a, axis=axis) - np.mean(b, axis=axis)
    ours = stats.bootstrap_ci(diff, x, y, paired=True, reps=2_000, seed=3)
    ref = bootstrap(
        (np.array(x), np.array(y)),
        diff,
        paired=True,
        n_resamples=2_000,
        method="percentile",
        rng=np.random.default_rng(3),
    ).confidence_interval
    assert ours == pytest.approx((ref.low, ref.high))
    assert stats.bootstrap_ci(diff, x, y, paired=True, reps=2_000, seed=3) == ours  # seeded
    # Paired: a shift shared by both samples cancels, so the CI of the difference is a point.
    shared = [v + 100.0 * i for i, v in enumerate(x)]
    low, high = stats.bootstrap_ci(diff, shared, [v - 1.0 for v in shared], paired=True)
    assert low == pytest.approx(1.0) and high == pytest.approx(1.0)
    with pytest.raises(ValueError, match="equal lengths"):
        stats.bootstrap_ci(diff, x, y[:5], paired=True)


def test_auc_and_torn_lines(tmp_path: Path) -> None:
    r = run_folders.RunResult("E", "V", 0, "", np.array([10, 20]), np.array([2.0, 4.0]), 1.0, True)
    assert r.auc() == pytest.approx((10 * 2 + 10 * 3) / 20)
    path = tmp_path / "m.jsonl"
    path.write_text('{"step": 1}\n{"step": 2, "to')
    assert run_folders.read_metrics(str(path)) == [{"step": 1}]


def test_binned_training_curve_by_hand() -> None:
    run = run_folders.RunResult(
        "e",
        "v",
        0,
        "d",
        np.zeros(0),
        np.zeros(0),
        1.0,
        True,
        train_steps=np.array([1, 10, 50, 99, 100]),
        train_returns=np.array([1.0, 3.0, 5.0, 7.0, 9.0]),
    )
    # Windows (0, 25], (25, 50], (50, 75], (75, 100], as the early/late windows count steps.
    curve = plots.binned_training_curve(run, 100, 4)
    assert curve[[0, 1, 3]].tolist() == [2.0, 5.0, 8.0] and np.isnan(curve[2])
