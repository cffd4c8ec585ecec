"""The studies of benchmarks/PROTOCOL.md's amendment "Beyond the paper — CBDQ+ and Munchausen
DQN": their search spaces (every sampled trial's command parses and passes the script's checks),
the plus suites, the tuning and run dry runs, the reproduction check (a fake launcher) and the
fair-classic-plus report end to end on fake data."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import optuna
import pytest
import tyro

from benchmarks import report, run, spaces, suites, tune, tuning
from benchmarks.reporting import plus, reproduction
from cleanrl_cbd.utils import checks
from tests.benchmarks.test_benchmarks import write_fake_run
from tests.benchmarks.test_paper_suites import script_module

REPS = 200


def sampled_commands(variant: str, env_id: str, n: int) -> list[list[str]]:
    """The first seed's command of ``n`` trials of a fresh study, sampled with a fixed seed
    (the startup trials and, past them, TPE's)."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=tuning.SAMPLER_SEED, n_startup_trials=5)
    study = optuna.create_study(direction="maximize", sampler=sampler)
    plan_suite = tuning.find_suite(env_id, variant)
    commands = []
    for number in range(n):
        trial = study.ask()
        flags = spaces.suggest(trial, variant)
        config = tuning.TrialConfig(
            plan_suite.variant(variant), env_id, (100,), 10_000, 2_000, 1, flags, "/tmp/t", number
        )
        commands.append(list(config.jobs()[0].command))
        study.tell(trial, float(number % 3))
    return commands


@pytest.mark.parametrize(
    ("variant", "env_id", "script", "check"),
    [
        ("CBDQ+", "CartPole-v1", "cleanrl_cbd/cbd_dqn.py", checks.check_dqn_flags),
        ("M-DQN", "Acrobot-v1", "cleanrl_cbd/cbd_dqn.py", checks.check_dqn_flags),
        ("CBDSAC+", "Hopper-v5", "cleanrl_cbd/cbd_sac_continuous.py", checks.check_sac_flags),
    ],
)
def test_every_sampled_trial_parses_and_passes_the_scripts_checks(
    variant: str, env_id: str, script: str, check
) -> None:
    module = script_module(script)
    seen: dict[str, set] = {}
    for command in sampled_commands(variant, env_id, 12):
        assert command[1] == script
        args = tyro.cli(module.Args, args=command[2:])
        check(args)  # the script's own validation of its flags, before anything is written
        for name in ("belief_credit", "fusion", "gaussian_blend", "munchausen"):
            if hasattr(args, name):
                seen.setdefault(name, set()).add(getattr(args, name))
        if variant == "M-DQN":
            assert args.munchausen and not args.cbd
            assert 0.5 <= args.munchausen_alpha <= 0.99 and 0.003 <= args.munchausen_tau <= 0.3
        else:
            assert args.cbd
            if args.belief_credit == "outcome":
                assert args.credit_horizon in (25, 100, 400)
                assert 0.3 <= args.credit_temperature <= 3.0
            if args.fusion == "evidence":
                assert 1.0 <= args.fusion_n0 <= 1000.0
    if variant != "M-DQN":  # both options of each choice come up in twelve trials
        assert seen["belief_credit"] == {"frequency", "outcome"}
        assert seen["fusion"] == {"fixed", "evidence"}
    if variant == "CBDSAC+":
        assert seen["gaussian_blend"] == {"moment", "precision"}


def test_the_plus_spaces_extend_the_fair_trials_exactly() -> None:
    assert spaces.SPACES["CBDQ+"][0] is spaces.SPACES["DQN"][0] is spaces.SPACES["M-DQN"][0]
    assert spaces.SPACES["CBDSAC+"][0] is spaces.SPACES["SAC"][0]
    cbdq = spaces.own_knobs("CBDQ")
    assert spaces.own_knobs("CBDQ+")[: len(cbdq)] == cbdq
    assert spaces.own_knobs("CBDSAC+")[:3] == spaces.own_knobs("CBDSAC")
    assert "gaussian_blend" in spaces.own_knobs("CBDSAC+")


def test_the_plus_suites_follow_the_amendment() -> None:
    s = suites.get_suite("fair-classic-plus")
    fair = suites.get_suite("fair-classic")
    assert s.envs == fair.envs and s.seeds == tuple(range(1000, 1010)) and s.tuned
    assert [v.name for v in s.variants] == [
        "CBDQ+",
        "M-DQN",
        "CBDQ+ one category",
        "CBDQ+ shuffled categories",
    ]
    assert s.variant("M-DQN").args == ("--no-cbd", "--munchausen")
    assert s.variant("CBDQ+ one category").overrides == (("n-categories", 1),)
    assert s.variant("CBDQ+ shuffled categories").tuned_from == "CBDQ+"
    assert tuning.PLANS["fair-classic-plus"] == tuning.TuningPlan(
        "fair-classic-plus", 16, (100, 101, 102), 5, eval_episodes=10
    )
    m = suites.get_suite("fair-mujoco-plus")
    assert [e.env_id for e in m.envs] == ["Hopper-v5", "HalfCheetah-v5"]
    assert m.seeds == tuple(range(1000, 1005)) and "Decision rule" in m.conditional
    plan = tuning.PLANS["fair-mujoco-plus"]
    assert (plan.trials, plan.seeds, plan.total_timesteps) == (8, (100, 101), 50_000)
    assert tuning.find_suite("CartPole-v1", "CBDQ+").name == "fair-classic-plus"
    assert tuning.find_suite("Hopper-v5", "CBDSAC+").name == "fair-mujoco-plus"
    with pytest.raises(SystemExit, match="not tuned by a fair suite of suite 'fair-classic'"):
        tuning.find_suite("CartPole-v1", "CBDQ+", "fair-classic")


def test_tune_dry_run_prints_the_next_trial_and_writes_nothing(tmp_path: Path, capsys) -> None:
    storage = f"sqlite:///{tmp_path}/studies.db"
    argv = ["--suite", "fair-classic-plus", "--env", "CartPole-v1", "--variant", "CBDQ+"]
    assert tune.main([*argv, "--dry-run", "--storage", storage]) == 0
    out = capsys.readouterr().out
    assert "study fair/CartPole-v1/CBDQ+" in out and "0 of 16 trials count" in out
    assert "meets benchmarks/PROTOCOL.md" in out and "--belief-credit" in out
    assert "--seed 100" in out and out.rstrip().endswith("--cbd")
    assert not (tmp_path / "studies.db").exists()


def write_tuned(root: Path, env_id: str, variant: str, flags: dict) -> None:
    path = Path(suites.tuned_path(env_id, variant, str(root)))
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"flags": flags, "meets_protocol": True, "best_trial": 7, "seeds": [100, 101, 102]}
    path.write_text(json.dumps(data))


CBDQ_PLUS = {
    "learning-rate": 0.001,
    "n-categories": 8,
    "beta-final": 0.3,
    "belief-credit": "outcome",
    "credit-horizon": 100,
    "credit-temperature": 1.5,
    "fusion": "fixed",
}
MDQN = {"learning-rate": 0.0005, "munchausen-alpha": 0.9, "munchausen-tau": 0.03}


def test_run_dry_run_lists_the_runs_and_refuses_missing_configs(tmp_path: Path, capsys) -> None:
    argv = ["--suite", "fair-classic-plus", "--dry-run", "--tuned-dir", str(tmp_path)]
    with pytest.raises(SystemExit) as exit_info:
        run.main(argv)
    assert exit_info.value.code == 2
    out, err = capsys.readouterr()
    assert "120 runs declared" in out and "fair-classic-plus/CartPole-v1/cbdq+/seed1000" in out
    assert "no tuned configuration of CBDQ+ on CartPole-v1" in err
    for env in ("CartPole-v1", "Acrobot-v1", "LunarLander-v3"):
        write_tuned(tmp_path, env, "CBDQ+", CBDQ_PLUS)
        write_tuned(tmp_path, env, "M-DQN", MDQN)
    assert run.main([*argv, "--env", "CartPole-v1", "--seed", "1000"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "cbd_dqn.py" in line]
    assert len(lines) == 4
    assert "--belief-credit outcome" in lines[0] and lines[0].endswith("--cbd")
    assert "--munchausen-alpha 0.9" in lines[1] and lines[1].endswith("--no-cbd --munchausen")
    assert "--n-categories 1" in lines[2] and "--n-categories 8" not in lines[2]
    assert lines[3].endswith("--cbd-ablation shuffled-categories")


# ---------------------------------------------------------------------------- reproduction


def write_fake_run_into(run_dir: Path, evals: list[float]) -> None:
    lines = [
        {"step": (i + 1) * 10_000, "eval/episodic_return": v, "charts/SPS": 1.0}
        for i, v in enumerate(evals)
    ]
    lines[-1]["final"] = True
    (run_dir / "metrics.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    (run_dir / "DONE").write_text("{}\n")


def write_runs_csv(path: Path, rows: list[tuple[str, str, int, str, str]]) -> None:
    header = ["env", "variant", "seed", "budget", "final_eval_return", "auc_eval_return", "sps"]
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for env, variant, seed, final, auc in rows:
            writer.writerow([env, variant, seed, 100_000, final, auc, 1000])


def test_the_reproduction_check_with_a_fake_launcher(tmp_path: Path) -> None:
    tuned = tmp_path / "tuned"
    write_tuned(tuned, "CartPole-v1", "DQN", {"learning-rate": 0.001})
    write_tuned(tuned, "CartPole-v1", "CBDQ", {"learning-rate": 0.001, "n-categories": 8})
    evals = [
        10.0 * i for i in range(1, 11)
    ]  # final 100, AUC 50.5 (the curve held at 10 before 10k)
    runs_csv = tmp_path / "runs.csv"
    write_runs_csv(
        runs_csv,
        [
            ("CartPole-v1", "DQN", 1000, "100.000", "50.500"),
            ("CartPole-v1", "CBDQ", 1000, "100.000", "50.501"),  # one decimal off: differs
        ],
    )

    def launch(command, cwd, stdout, env) -> int:
        run_dir = Path(command[command.index("--output-dir") + 1]) / "seed1000"
        write_fake_run_into(run_dir, evals)
        return 0

    record = reproduction.check(
        "fair-classic",
        str(tmp_path / "scratch"),
        runs_csv=str(runs_csv),
        tuned_dir=str(tuned),
        launch=launch,
        echo=lambda line: None,
    )
    verdicts = {row["variant"]: row["verdict"] for row in record["rows"]}
    assert verdicts == {"DQN": "reproduces", "CBDQ": "differs"} and not record["reproduces"]
    assert record["rows"][0]["ours"] == {"final": "100.000", "auc": "50.500"}
    assert "--learning-rate 0.001" in record["rows"][0]["command"]
    assert (tmp_path / "scratch/fair-classic/CartPole-v1/dqn/seed1000/DONE").exists()
    json_path, md_path = reproduction.write_record(record, str(tmp_path / "rec/reproduction.json"))
    assert [row["variant"] for row in record["rows"]] == ["CBDQ", "DQN"]  # the suite's order
    assert reproduction.read_record(json_path)["rows"][0]["verdict"] == "differs"
    md = Path(md_path).read_text()
    assert "| CartPole-v1 | CBDQ | 1000 | 100.000 / 100.000 | 50.500 / 50.501 | differs |" in md


def test_reproduce_cli_runs_the_check(tmp_path: Path, monkeypatch, capsys) -> None:
    seen = {}

    def fake_check(suite, into, envs, variants, seeds, tuned_dir):
        seen.update(suite=suite, into=into, envs=envs, variants=variants, seeds=seeds)
        return {
            "commit": "abc",
            "machine": "m",
            "runs_csv": "r.csv",
            "rows": [],
            "reproduces": True,
        }

    monkeypatch.setattr(reproduction, "check", fake_check)
    record = tmp_path / "r.json"
    argv = ["--suite", "fair-classic", "--reproduce", "--into", str(tmp_path / "s")]
    assert run.main([*argv, "--record", str(record)]) == 0
    assert seen["variants"] == ("DQN", "CBDQ") and seen["seeds"] == (1000,)
    assert seen["envs"] == ("CartPole-v1",) and record.exists()
    assert "reproduces: record in" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        run.main(["--suite", "fair-classic", "--reproduce"])
    with pytest.raises(SystemExit):
        run.main(["--suite", "fair-classic", "--preliminary"])
    preliminary = tmp_path / "p.json"
    assert run.main([*argv, "--preliminary", "--record", str(preliminary)]) == 0
    assert reproduction.read_record(str(preliminary))["preliminary"] is True
    assert "## Preliminary reproduction check" in (tmp_path / "p.md").read_text()
    assert "preliminary" not in reproduction.read_record(str(record))


# ---------------------------------------------------------------------------- the plus report


@pytest.fixture
def plus_data(tmp_path: Path) -> dict[str, Path]:
    """Fake plus runs on all three envs (CBDQ+ far above everything but its one-category
    ablation, tied with it), a fake fair-classic runs.csv, and tuned files."""
    runs = tmp_path / "runs"
    suite = suites.get_suite("fair-classic-plus")
    levels = {
        "CBDQ+": 400.0,
        "M-DQN": 200.0,
        "CBDQ+ one category": 400.0,
        "CBDQ+ shuffled categories": 50.0,
    }
    for env in suite.envs:
        every = int(env.args[env.args.index("--eval-every") + 1])
        for seed in suite.seeds:
            for variant in suite.variants:
                level = levels[variant.name] + (seed - 1000) * 0.5
                run_dir = runs / suite.name / env.slug / variant.slug / f"seed{seed}"
                write_fake_run(run_dir, [level] * 10, 100.0, every=every)
    rows = []
    for env in ("CartPole-v1", "Acrobot-v1", "LunarLander-v3"):
        for variant, level in (
            ("DQN", 100),
            ("Double DQN", 110),
            ("Expected SARSA", 500),
            ("CBDQ", 120),
            ("CBDQ uniform prior", 1),
        ):
            for seed in range(1000, 1010):
                score = f"{level + seed - 1000:.3f}"
                rows.append((env, variant, seed, score, score))
    runs_csv = tmp_path / "fair-runs.csv"
    write_runs_csv(runs_csv, rows)
    tuned = tmp_path / "tuned"
    write_tuned(tuned, "CartPole-v1", "CBDQ+", CBDQ_PLUS)
    write_tuned(tuned, "CartPole-v1", "M-DQN", MDQN)
    record = tmp_path / "reproduction.json"
    preliminary = tmp_path / "preliminary-reproduction.json"
    return {
        "runs": runs,
        "runs_csv": runs_csv,
        "tuned": tuned,
        "record": record,
        "preliminary": preliminary,
    }


def build_plus(tmp_path: Path, data: dict[str, Path], **kwargs) -> tuple[dict, str]:
    out = tmp_path / "out"
    summary = plus.build_plus_report(
        str(data["runs"]),
        str(out),
        reps=REPS,
        record_path=str(data["record"]),
        preliminary_path=str(data["preliminary"]),
        runs_csv=str(data["runs_csv"]),
        tuned_dir=str(data["tuned"]),
        rerun_dir=str(tmp_path / "rerun"),
        **kwargs,
    )
    return summary, (out / "REPORT.md").read_text()


def check_record(ours: str, **extra: object) -> dict:
    """A reproduction record of one DQN run on CartPole-v1 seed 1000 whose scores are both
    ``ours``, against a published 1.000."""
    verdict = "reproduces" if ours == "1.000" else "differs"
    row = {
        "env": "CartPole-v1",
        "variant": "DQN",
        "seed": 1000,
        "command": "x",
        "ours": {"final": ours, "auc": ours},
        "published": {"final": "1.000", "auc": "1.000"},
        "verdict": verdict,
    }
    record = {"commit": "abc123", "machine": "2 cores", "runs_csv": "r", "rows": [row]}
    return {**record, "reproduces": verdict == "reproduces", **extra}


def test_plus_report_with_the_fair_trials_baselines(tmp_path: Path, plus_data) -> None:
    record = check_record("1.000")
    plus_data["record"].write_text(json.dumps(record))
    summary, text = build_plus(tmp_path, plus_data)
    table = summary["comparisons"]
    assert summary["baseline_mode"] == "fair-classic" and summary["n_runs"] == 120
    dqn = table["CBDQ+", "DQN", "CartPole-v1", "auc"]
    assert dqn["n"] == (10, 10) and dqn["poi"] == 1.0 and dqn["ci"][0] > 0.5
    # Family of 15: 13 complete separations at 2/C(20, 10) and two reversed (Expected SARSA).
    assert dqn["size"] == 15 and dqn["holm"] < 0.05
    assert table["CBDQ+", "Expected SARSA", "Acrobot-v1", "final"]["poi"] == 0.0
    assert table["CBDQ+", "CBDQ+ one category", "LunarLander-v3", "auc"]["size"] == 6
    assert table["M-DQN", "DQN", "Acrobot-v1", "auc"]["size"] == 3
    assert "P(CBDQ+ > DQN): better (P(improvement) 1.00" in text
    assert "P(CBDQ+ > Expected SARSA): worse" in text
    assert "P(CBDQ+ > CBDQ+ one category): no difference shown at this budget" in text
    assert "a family of 15: survives the correction" in text
    assert "- DQN: `" + str(plus_data["runs_csv"]) + "` (per-seed final and AUC, no curves)" in text
    assert "- M-DQN: `fair-classic-plus`'s runs (run folders)" in text
    assert "`fair-mujoco-plus` runs (PROTOCOL.md, Decision rule)" in text
    assert "uses an option, belief-credit outcome, credit-horizon 100" in text
    assert "munchausen-alpha 0.9" in text and "not tuned yet" in text
    assert "| CartPole-v1 | DQN | 1000 | 1.000 / 1.000 | 1.000 / 1.000 | reproduces |" in text
    assert (tmp_path / "out" / "manifest.json").exists()


def test_plus_report_without_the_check_and_from_the_data(tmp_path: Path, plus_data) -> None:
    summary, text = build_plus(tmp_path, plus_data)
    assert summary["baseline_mode"] == "none"
    assert "Preliminary reproduction check" not in text
    assert "not used yet: the reproduction check has not been run" in text
    assert "P(CBDQ+ > DQN): not available (n = 10 vs 0)" in text
    assert "[13 of 15 tested so far" not in text  # M-DQN and CBDQ+ only: 3 of 15 per env
    assert "[3 of 15 tested so far; untested count as p = 1]" in text
    assert "Reproduction check\n\nNot run yet" in text
    # The same report from the published data alone.
    import shutil

    shutil.rmtree(plus_data["runs"])
    _, again = build_plus(tmp_path, plus_data)
    assert again.replace("(published data)", "(run folders)") == text


def test_plus_report_through_the_cli(tmp_path: Path, plus_data, monkeypatch, capsys) -> None:
    real = plus.build_plus_report

    def into_tmp(runs_dir, out, reps, commands, notes, from_data):
        return real(
            runs_dir,
            out,
            REPS,
            commands,
            notes,
            from_data,
            record_path=str(plus_data["record"]),
            preliminary_path=str(plus_data["preliminary"]),
            runs_csv=str(plus_data["runs_csv"]),
            tuned_dir=str(plus_data["tuned"]),
        )

    monkeypatch.setattr(report, "build_plus_report", into_tmp)
    out = tmp_path / "cli"
    argv = ["--suite", "fair-classic-plus", "--runs-dir", str(plus_data["runs"]), "--out", str(out)]
    assert report.main(argv) == 0
    assert "120 runs" in capsys.readouterr().out and (out / "REPORT.md").exists()


def test_plus_report_lists_a_preliminary_check_beside_the_check(tmp_path: Path, plus_data) -> None:
    """A preliminary check is listed, marked, and decides nothing: the baselines still wait for
    the check on the report runs' commit."""
    record = check_record("2.000", preliminary=True)
    plus_data["preliminary"].write_text(json.dumps(record))
    summary, text = build_plus(tmp_path, plus_data)
    assert summary["baseline_mode"] == "none"
    first, second = text.index("## Preliminary reproduction check"), text.index("Not run yet")
    assert first < second
    assert "It is not the check the amendment requires" in text
    assert "| CartPole-v1 | DQN | 1000 | 2.000 / 1.000 | 2.000 / 1.000 | differs |" in text
