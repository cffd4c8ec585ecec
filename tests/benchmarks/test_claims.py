"""The replication's report (benchmarks/PROTOCOL.md, "Replication at the paper's settings"): the
window scores by hand, and CLAIMS.md end to end on fake runs of the real paper suites, with
partial data, and rebuilt from the published data alone."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

from benchmarks import report
from benchmarks.reporting import builder, claims, windows
from benchmarks.run_folders import RunResult
from benchmarks.suites import get_suite
from tests.benchmarks.test_benchmarks import write_fake_run

REPS = 200


def run_of(steps: list[int], returns: list[float], env: str = "CartPole-v1") -> RunResult:
    return RunResult(env, "V", 0, "", np.array(steps), np.array(returns, dtype=float), 1.0, True)


def test_window_auc_by_hand_with_the_boundary_between_two_evaluations() -> None:
    # Budget 500k, window 100k; evaluations every 30k, so 100k lies between 90k and 120k.
    steps = [30_000, 60_000, 90_000, 120_000, 500_000]
    returns = [10.0, 20.0, 50.0, 110.0, 110.0]
    run = run_of(steps, returns)
    # [0, 30k] flat at 10: 300k; [30k, 60k]: 450k; [60k, 90k]: 1,050k; [90k, 100k]: the curve
    # goes 50 -> 110 over 30k, so 70 at 100k: (50 + 70) / 2 * 10k = 600k. Sum 2,400k / 100k.
    assert run.early_eval_auc(500_000, 0.2) == pytest.approx(24.0)
    # [100k, 120k]: (70 + 110) / 2 * 20k = 1,800k; [120k, 500k] at 110: 41,800k; / 400k.
    assert run.late_eval_auc(500_000, 0.2) == pytest.approx(43_600_000 / 400_000)
    # The two windows' areas add up to the AUC's.
    total = run.early_eval_auc(500_000, 0.2) * 100_000 + run.late_eval_auc(500_000, 0.2) * 400_000
    assert total / 500_000 == pytest.approx(run.auc())


def test_window_auc_on_an_evaluation_and_before_the_first() -> None:
    run = run_of([25_000, 50_000, 75_000, 100_000], [4.0, 8.0, 8.0, 0.0])
    # The window [0, 50k] ends on an evaluation: flat 4 to 25k (100k), ramp 4 -> 8 (150k).
    assert run.window_auc(0, 50_000) == pytest.approx(5.0)
    # A window inside the flat part before the first evaluation is that value.
    assert run.window_auc(0, 10_000) == pytest.approx(4.0)
    assert np.isnan(run.window_auc(10, 10)) and np.isnan(run_of([], []).window_auc(0, 1))


def test_threshold_count_reads_the_env_spec_and_stops_at_the_window() -> None:
    assert windows.reward_threshold("CartPole-v1") == 475.0
    assert windows.reward_threshold("Acrobot-v1") == -100.0
    early = RunResult(
        "Acrobot-v1", "A", 0, "", np.array([50, 100, 150]), np.array([-120, -100, -80.0]), 1, True
    )
    late = RunResult(
        "Acrobot-v1", "A", 1, "", np.array([50, 100, 150]), np.array([-500, -101, -80.0]), 1, True
    )
    # 20% of a 500-step budget is step 100: the first reaches -100 there, the second later.
    assert windows.threshold_count([early, late], "Acrobot-v1", "A", 500, 0.2) == (1, 2)
    assert windows.window_scores(early, 500, 0.2)["reached"] is True


def paper_run(
    runs: Path, suite: str, env: str, variant: str, seed: int, level: float, slope: float = 0.0
) -> None:
    """A fake finished run of a paper suite: its evaluations at the suite's schedule."""
    spec = get_suite(suite)
    env_spec = next(e for e in spec.envs if e.env_id == env)
    every = int(env_spec.args[env_spec.args.index("--eval-every") + 1])
    n = env_spec.total_timesteps // every
    slug = variant.lower().replace(" ", "-")
    evals = [level + slope * i + 0.01 * seed for i in range(n)]
    write_fake_run(runs / suite / env / slug / f"seed{seed}", evals, 100.0, every=every)


@pytest.fixture
def partial_runs(tmp_path: Path) -> Path:
    """CartPole complete (CBDQ far above every baseline), InvertedPendulum three seeds only,
    and all four MuJoCo envs complete for CBDSAC and SAC (CBDSAC above)."""
    runs = tmp_path / "runs"
    classic = get_suite("paper-classic")
    for seed in classic.seeds:
        for variant in classic.variants:
            level = (
                480.0 if variant.name == "CBDQ" else 100.0 + 10 * classic.variants.index(variant)
            )
            paper_run(runs, "paper-classic", "CartPole-v1", variant.name, seed, level)
    for env in claims.MUJOCO:
        for seed in get_suite("paper-mujoco").seeds:
            paper_run(runs, "paper-mujoco", env, "CBDSAC", seed, 50.0)
            paper_run(runs, "paper-mujoco", env, "SAC", seed, 10.0)
    for seed in (2000, 2001, 2002):
        paper_run(runs, "paper-mujoco", "InvertedPendulum-v5", "CBDSAC one category", seed, 5.0)
    return runs


def build(tmp_path: Path, runs: Path, **kwargs) -> tuple[dict, str]:
    data = {name: str(tmp_path / "results" / name) for name in claims.CLAIM_SUITES}
    out = tmp_path / "paper" / "CLAIMS.md"
    summary = claims.build_claims(str(out), str(runs), data, reps=REPS, **kwargs)
    return summary, out.read_text()


def test_claims_end_to_end_with_partial_data(tmp_path: Path, partial_runs: Path) -> None:
    summary, text = build(tmp_path, partial_runs)
    verdicts = summary["claims"]
    # C1: CartPole's 8 cells are reproduced, the other envs not run yet.
    assert verdicts["C1"] == "incomplete (8 of 24 cells complete)"
    assert verdicts["C4"] == "reproduced (4 of 4 cells)"
    assert verdicts["C5"].startswith("incomplete")
    assert summary["n_runs"] == 30 + 40 + 3
    rows = {
        (r["cell"].env, r["cell"].other, r["cell"].score): r
        for item in summary["evaluated"]
        for r in item["rows"]
    }
    cartpole = rows["CartPole-v1", "PPO", "auc"]
    assert cartpole["status"] == "reproduced" and cartpole["ci"][0] > 0.5
    # Holm over the declared 12 of C1 AUC; complete separation of 5 vs 5 cannot survive it.
    adjusted, size, tested = cartpole["holm"]
    assert (size, tested) == (12, 4) and adjusted > 0.05 / 12
    assert rows["Acrobot-v1", "DQN", "auc"]["status"] == "not run yet (n = 0)"
    assert rows["InvertedPendulum-v5", "CBDSAC one category", "final"]["status"] == (
        "incomplete (n = 5 vs 3 of 5)"
    )
    # C4: 4 tied p-values 2/252, Holm over 4: 4 · 0.0079 = 0.032 survives for every cell.
    c4 = rows["Reacher-v5", "SAC", "final"]
    assert c4["holm"][0] == pytest.approx(4 * 2 / 252) and c4["holm"][1] == 4
    assert "| C4 | §6.2, Table 1 |" in text and "reproduced (4 of 4 cells)" in text
    assert "Table 1: CBDSAC -3.96 ± 0.71, SAC -4.65 ± 1.77" in text
    assert "Table 1: CBDSAC 9247.71 ± 103.3, SAC 8703.18 ± 644.18" in text
    assert "not run yet (n = 0)" in text and "survives the correction at α = 0.05" in text
    # C2's threshold count: every CBDQ run scores 480 ≥ 475 by 20%; no baseline does.
    assert "CBDQ 5 of 5; DQN 0 of 5" in text and "Acrobot-v1: runs that reach" in text
    for words in (
        "Not tested, and why",
        "Atari",
        "Stable-Baselines3's PPO",
        "target KL",
        "shared 512-unit",
        "K = 16",
        "another implementation",
        "## Power",
        "2/C(10, 5) = 0.008",
    ):
        assert words in text, words
    # The suites' data is published beside their reports.
    for name in claims.CLAIM_SUITES:
        assert (tmp_path / "results" / name / "manifest.json").exists()
        assert (tmp_path / "results" / name / "curves.csv.gz").exists()


def test_claims_rebuild_from_the_published_data_alone(tmp_path: Path, partial_runs: Path) -> None:
    _, from_runs = build(tmp_path, partial_runs)
    shutil.rmtree(partial_runs)
    summary, from_data = build(tmp_path, tmp_path / "no-runs")
    assert from_data == from_runs and summary["n_runs"] == 73
    _, forced = build(tmp_path, tmp_path / "no-runs", from_data=True)
    assert forced == from_runs


def test_claims_with_no_runs_at_all(tmp_path: Path) -> None:
    summary, text = build(tmp_path, tmp_path / "none")
    assert all(v.startswith("incomplete (0 of") for v in summary["claims"].values())
    rows = [line for line in text.splitlines() if line.endswith("not run yet (n = 0)) |")]
    cells = [line for line in text.splitlines() if line.endswith("| not run yet (n = 0) |")]
    assert len(rows) + len(cells) == sum(len(c.cells) for c in claims.CLAIMS) and len(rows) == 4


def test_claims_cli_and_the_paper_suites_report(
    tmp_path: Path, partial_runs: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    monkeypatch.setattr(claims, "CLAIMS_PATH", str(tmp_path / "unused.md"))
    data = {name: str(tmp_path / "results" / name) for name in claims.CLAIM_SUITES}
    real = claims.build_claims

    def into_tmp(out, runs_dir, data_dirs, from_data, reps):
        return real(out, runs_dir, data, from_data, REPS)

    monkeypatch.setattr(report, "build_claims", into_tmp)
    out = tmp_path / "CLAIMS.md"
    argv = ["--claims", "--runs-dir", str(partial_runs), "--out", str(out)]
    assert report.main(argv) == 0
    assert "C4: reproduced (4 of 4 cells)" in capsys.readouterr().out and out.exists()
    # The suite's own report adds the window scores to runs.csv and REPORT.md.
    suite_out = tmp_path / "paper-classic-report"
    builder.build_report(get_suite("paper-classic"), str(partial_runs), str(suite_out), reps=REPS)
    with open(suite_out / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    cbdq = next(r for r in rows if r["variant"] == "CBDQ")
    assert cbdq["reached_threshold_early"] == "1" and float(cbdq["early_auc_eval_return"]) > 475
    assert (
        "Runs that reach the reward threshold by 0.2·budget"
        in (suite_out / "REPORT.md").read_text()
    )
