"""benchmarks/speed.py: configurations, parsing, statistics, the report, and a tiny real run."""

from __future__ import annotations

import json
import math

import pytest

from benchmarks import speed
from benchmarks.speed import Config, Measurement


def test_configs_cover_the_issue() -> None:
    names = {c.name for c in speed.all_configs()}
    for setting in ("dqn-cleanrl", "dqn-defaults", "sac-HalfCheetah-v5", "sac-Humanoid-v5"):
        assert {f"{setting}/{impl}" for impl in ("cbd", "off", "sb3", "cleanrl")} <= names
    assert {"ppo-Breakout/cbd", "ppo-Breakout/off", "ppo-Breakout/sb3"} <= names
    by_name = {c.name: c for c in speed.all_configs()}
    # The main job is the script with nothing changed.
    assert by_name[speed.MAIN_JOB].argv == ("cleanrl_cbd/cbd_dqn.py",)
    assert by_name["dqn-defaults/off"].argv == ("cleanrl_cbd/cbd_dqn.py", "--no-cbd")
    torch_threads = ("cleanrl_cbd/cbd_dqn.py", "--threads", "0")
    assert by_name["dqn-defaults-torch-threads/cbd"].argv == torch_threads
    # CleanRL's DQN settings: 500 env steps between target copies = 50 gradient steps.
    argv = list(by_name["dqn-cleanrl/off"].argv)
    value = lambda flag: argv[argv.index(flag) + 1]
    assert value("--target-network-frequency") == "50" and value("--train-frequency") == "10"
    assert argv[argv.index("--hidden-sizes") :][:3] == ["--hidden-sizes", "120", "84"]
    assert by_name["sac-Humanoid-v5/cleanrl"].argv[2] == "Humanoid-v4"


def test_select_and_commands(tmp_path) -> None:
    configs = speed.all_configs(quick=True)
    assert [c.name for c in speed.select(configs, ["main"])] == [speed.MAIN_JOB]
    dqn = speed.select(configs, ["dqn-cleanrl"], anchors=False)
    assert [c.impl for c in dqn] == ["cbd", "off"]
    assert {c.group for c in speed.select(configs, ["sac", "ppo"])} == {"sac", "ppo"}
    cmd = dqn[0].command(str(tmp_path))
    assert cmd[-4:] == ["--output-dir", str(tmp_path), "--run-name", "run"]
    sb3 = next(c for c in configs if c.impl == "sb3")
    assert json.loads(sb3.command("x")[-1])["algo"] == "dqn"
    clean = next(c for c in configs if c.impl == "cleanrl")
    assert clean.command("x", "/a/run.sh")[:2] == ["/a/run.sh", "dqn.py"]


def test_median_ratio_status() -> None:
    assert speed.median([5.0, 1.0, None, float("nan"), 3.0]) == 3.0
    assert math.isnan(speed.median([None]))
    assert speed.ratio(1.0, 4.0) == 0.25
    assert math.isnan(speed.ratio(1.0, 0.0)) and math.isnan(speed.ratio(math.nan, 1.0))
    assert speed.status(0.95, 0.95) == "met"
    assert speed.status(80.0, 75.0, at_least=False) == "missed"
    assert speed.status(70.0, 75.0, at_least=False) == "met"


def test_parsers(tmp_path) -> None:
    assert speed.last_number("SPS: 4\nfoo\nSPS: 4861\n", r"SPS: (\d+)") == 4861.0
    assert speed.last_number("nothing", r"SPS: (\d+)") is None
    assert speed.child_result('x\nSPEED_RESULT {"sps": 12.5, "learn_s": 2}\n') == {
        "sps": 12.5,
        "learn_s": 2,
    }
    run = tmp_path / "run"
    run.mkdir()
    records = [{"step": 10, "charts/SPS": 100}, {"step": 20, "eval/episodic_return": 9.5}]
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    (run / "DONE").write_text(json.dumps({"global_step": 20}) + "\n")
    assert speed.script_result(str(run)) == (100.0, 9.5)  # from metrics.jsonl
    (run / "DONE").write_text(json.dumps({"charts/SPS": 123, "eval/episodic_return": 1.0}))
    assert speed.script_result(str(run)) == (123.0, 1.0)  # the DONE summary comes first


def fake_runs() -> tuple[list[Config], list[Measurement]]:
    configs = [
        Config("dqn-defaults", "dqn", "cbd", ("s",), 1000),
        Config("dqn-defaults", "dqn", "off", ("s", "--no-cbd"), 1000),
    ]
    runs = [
        Measurement("dqn-defaults/cbd", 0, True, 10.0, 90.0, 500.0),
        Measurement("dqn-defaults/off", 0, True, 9.0, 100.0),
        Measurement("dqn-defaults/cbd", 1, True, 12.0, 80.0, 400.0),
        Measurement("dqn-defaults/off", 1, True, 8.0, 110.0),
        Measurement("dqn-defaults/cbd", 2, True, 11.0, 100.0, 450.0),
        Measurement("dqn-defaults/off", 2, False, 1.0, None, error="exit 1"),
    ]
    return configs, runs


def test_summary_ratios_goals_and_report(tmp_path) -> None:
    configs, runs = fake_runs()
    summary = speed.summarize(configs, runs)
    cbd, off = summary["dqn-defaults/cbd"], summary["dqn-defaults/off"]
    assert cbd["median_sps"] == 90.0 and cbd["median_wall_s"] == 11.0
    assert cbd["wall_sps"] == pytest.approx(1000 / 11.0) and cbd["median_eval_return"] == 450.0
    assert off["median_sps"] == 105.0 and off["sps"] == [100.0, 110.0]
    assert off["failures"] == ["exit 1"]
    rows = {r["label"]: r for r in speed.compute_ratios(summary)}
    row = rows["cbd_dqn --cbd / --no-cbd, script defaults"]
    assert row["ratio"] == pytest.approx(90 / 105) and row["status"] == "missed"
    assert row["wall_ratio"] == pytest.approx(8.5 / 11.0)
    assert len(rows) == 1  # ratios need both configurations
    main = speed.main_job_goal(summary)
    assert main is not None and main["status"] == "met" and main["median_eval_return"] == 450.0

    data = {
        "date": "today",
        "command": "python -m benchmarks.speed",
        "machine": speed.machine_info(),
        "quick": False,
        "repeats": 3,
        "notes": ["a note"],
        "configs": [
            {"name": c.name, "impl": c.impl, "kind": c.kind, "steps": c.steps, "display": "x"}
            for c in configs
        ],
        "runs": [],
        "summary": summary,
        "ratios": list(rows.values()),
        "main_job": main,
    }
    out = tmp_path / "speed.md"
    json_path = speed.write_outputs(data, str(out))
    text = out.read_text()
    assert "| dqn-defaults/cbd | script --cbd | 1,000 | 90 | 90, 80, 100 |" in text
    assert "| 0.857 |" in text and "missed" in text and "<= 75 s | met |" in text
    assert "a note" in text
    raw = json.loads(open(json_path).read())  # standard JSON: NaN became null
    assert raw["summary"]["dqn-defaults/off"]["median_eval_return"] is None


def test_quick_run_writes_the_report(tmp_path) -> None:
    """The real thing, tiny: cbd_dqn at CleanRL's settings, CBD on and off, no anchors."""
    out = tmp_path / "speed.md"
    argv = ["--quick", "--only", "dqn-cleanrl", "--no-anchors", "--repeats", "1"]
    assert speed.main([*argv, "--out", str(out)]) == 0
    raw = json.loads((tmp_path / "speed.json").read_text())
    assert [c["name"] for c in raw["configs"]] == ["dqn-cleanrl/cbd", "dqn-cleanrl/off"]
    assert all(run["ok"] and run["sps"] > 0 and run["wall_s"] > 0 for run in raw["runs"])
    (row,) = raw["ratios"]
    assert row["ratio"] > 0 and row["status"] in ("met", "missed")
    assert "## Ratios and goals" in out.read_text()


@pytest.mark.slow
def test_quick_run_of_every_configuration(tmp_path) -> None:
    """Every configuration at tiny budgets, SB3 and CleanRL included (CleanRL skips itself
    when its venv cannot be built)."""
    out = tmp_path / "speed.md"
    assert speed.main(["--quick", "--repeats", "1", "--out", str(out)]) == 0
    raw = json.loads((tmp_path / "speed.json").read_text())
    assert all(run["ok"] for run in raw["runs"])
    assert raw["main_job"]["median_wall_s"] > 0


def test_every_other_round_runs_in_reverse(monkeypatch) -> None:
    configs = speed.select(speed.all_configs(quick=True), ["dqn-cleanrl"])
    seen: list[tuple[int, str]] = []

    def fake(config, repeat, timeout, cleanrl_run):
        seen.append((repeat, config.name))
        return Measurement(config.name, repeat, True, 1.0, 100.0), ""

    monkeypatch.setattr(speed, "measure", fake)
    runs = speed.run_benchmark(configs, repeats=3, timeout=1.0)
    names = [c.name for c in configs]
    assert len(names) == 4 and len(runs) == 12
    rounds = [[n for r, n in seen if r == k] for k in range(3)]
    assert rounds == [names, names[::-1], names]


def test_goals_selects_what_the_goals_read() -> None:
    chosen = {c.name for c in speed.select(speed.all_configs(), ["goals"])}
    assert speed.MAIN_JOB in chosen and "dqn-cleanrl/cleanrl" in chosen
    assert {"sac-Humanoid-v5/cbd", "sac-Humanoid-v5/off", "ppo-Breakout/off"} <= chosen
    # Anchors that only inform (SB3, CleanRL's SAC) and the torch-threads variant are left out.
    informative = {"dqn-cleanrl/sb3", "sac-Humanoid-v5/cleanrl", "dqn-defaults-torch-threads/cbd"}
    assert not informative & chosen


def test_paired_ratio_ci_and_status() -> None:
    """Rounds pair up by repeat; the CI is that of the ratio of medians, rounds resampled in
    pairs, and decides the status only from 5 rounds on."""
    sps = {0: (90.0, 100.0), 1: (45.0, 50.0), 2: (99.0, 110.0), 3: (72.0, 80.0), 4: (81.0, 90.0)}
    runs = [Measurement("a/cbd", r, True, 1.0, num) for r, (num, _) in sps.items()]
    runs += [Measurement("a/off", r, True, 1.0, den) for r, (_, den) in sps.items()]
    runs.append(Measurement("a/cbd", 5, True, 1.0, 10.0))  # its partner is missing: unpaired
    runs.append(Measurement("a/off", 6, False, 1.0, None, error="exit 1"))
    num, den = speed.paired_sps(runs, "a/cbd", "a/off")
    assert num == [90.0, 45.0, 99.0, 72.0, 81.0] and den == [100.0, 50.0, 110.0, 80.0, 90.0]
    # num is 0.9 × den round by round, so the ratio of medians of every paired resample is 0.9.
    low, high = speed.ratio_ci(num, den)
    assert low == pytest.approx(0.9) and high == pytest.approx(0.9)
    assert speed.ratio_ci(num[:4], den[:4]) is None  # below 5 rounds: no CI
    assert speed.status(0.9, 0.95, ci=(0.85, 0.94)) == "missed"
    assert speed.status(0.96, 0.95, ci=(0.93, 0.99)) == "not shown"
    assert speed.status(0.97, 0.95, ci=(0.95, 0.99)) == "met"


def test_ratios_carry_their_ci_into_the_report(tmp_path) -> None:
    configs = [
        Config("dqn-defaults", "dqn", "cbd", ("s",), 1000),
        Config("dqn-defaults", "dqn", "off", ("s", "--no-cbd"), 1000),
    ]
    off = [100.0, 120.0, 90.0, 110.0, 105.0, 95.0]
    cbd = [x * f for x, f in zip(off, [0.97, 0.99, 0.96, 0.98, 0.97, 0.99], strict=True)]
    runs = [Measurement("dqn-defaults/cbd", r, True, 60.0 + r, v, 500.0) for r, v in enumerate(cbd)]
    runs += [Measurement("dqn-defaults/off", r, True, 50.0, v) for r, v in enumerate(off)]
    summary = speed.summarize(configs, runs)
    (row,) = speed.compute_ratios(summary, runs)
    low, high = row["ci"]
    assert row["n_rounds"] == 6 and 0.95 <= low <= row["ratio"] <= high <= 1.0
    assert row["status"] == "met"
    assert speed.compute_ratios(summary)[0]["ci"] is None  # no runs given: medians only
    main = speed.main_job_goal(summary)
    assert main is not None and main["n_rounds"] == 6
    assert 60.0 <= main["ci"][0] <= main["median_wall_s"] == 62.5 <= main["ci"][1] <= 65.0
    assert main["status"] == "met"  # the whole CI is below 75 s
    data = {
        "date": "today",
        "command": "python -m benchmarks.speed",
        "machine": speed.machine_info(),
        "quick": False,
        "repeats": 6,
        "notes": [],
        "configs": [
            {"name": c.name, "impl": c.impl, "kind": c.kind, "steps": c.steps, "display": "x"}
            for c in configs
        ],
        "runs": [],
        "summary": summary,
        "ratios": [row],
        "main_job": main,
    }
    out = tmp_path / "speed.md"
    speed.write_outputs(data, str(out))
    text = out.read_text()
    assert f"| [{low:.3f}, {high:.3f}] (6) |" in text
    assert "| >= 0.95 | met |" in text and "<= 75 s | met |" in text


def test_contention_runs_each_program_alone_then_beside_a_copy(monkeypatch) -> None:
    """A round runs every configuration alone, then two copies at once; the rows compare the
    copies' median SPS with the median alone, and only the defaults carry the goal."""
    configs = speed.contention_configs(quick=True)
    by_name = {c.name: c for c in configs}
    assert {"contention-dqn/cbd", "contention-sac-Humanoid-v5/cbd"} <= set(by_name)
    assert "--threads" not in by_name["contention-dqn/cbd"].argv  # the defaults, untouched
    speeds = {"alone": 100.0, "beside": 70.0}
    seen: list[tuple[str, str]] = []

    def fake(config, repeat, timeout):
        import threading

        kind = "beside" if threading.current_thread() is not threading.main_thread() else "alone"
        seen.append((config.name, kind))
        sps = speeds[kind] * (0.5 if "torch-threads" in config.name and kind == "beside" else 1)
        return Measurement(config.name, repeat, True, 1.0, sps), ""

    monkeypatch.setattr(speed, "measure", fake)
    alone, beside = speed.run_contention(configs, repeats=2, timeout=1.0)
    assert len(alone) == 2 * len(configs) and len(beside) == 4 * len(configs)
    first = configs[0].name
    assert seen[:3] == [(first, "alone"), (first, "beside"), (first, "beside")]
    rows = {r["config"]: r for r in speed.contention_rows(configs, alone, beside)}
    dqn = rows["contention-dqn/cbd"]
    assert dqn["ratio"] == pytest.approx(0.7) and dqn["worst_copy_ratio"] == pytest.approx(0.7)
    assert dqn["goal"] == speed.CONTENTION_GOAL and dqn["status"] == "met"
    assert rows["contention-ppo-Breakout-torch-threads/cbd"]["status"] == "n/a (not the default)"
    assert rows["contention-sb3-dqn/sb3"]["status"] == "n/a (anchor)"
    assert rows["contention-sb3-cbddqn/sb3"]["goal"] == speed.CONTENTION_GOAL
    data = {
        "date": "2026-01-01T00:00:00+00:00",
        "command": "python -m benchmarks.speed --contention",
        "machine": speed.machine_info(),
        "quick": True,
        "repeats": 2,
        "rows": list(rows.values()),
    }
    text = speed.render_contention(data)
    assert "| contention-dqn/cbd | 2,000 | 100 | 70 | 0.70 | 0.70 | >= 0.65 | met |" in text


def test_contention_goal_is_missed_when_a_copy_fails() -> None:
    config = speed.contention_configs(quick=True)[0]
    alone = [Measurement(config.name, 0, True, 1.0, 100.0)]
    beside = [
        Measurement(config.name, 0, True, 1.0, 90.0),
        Measurement(config.name, 0, False, 1.0, None, error="exit timeout after 1s"),
    ]
    (row,) = speed.contention_rows([config], alone, beside)
    assert row["status"] == "missed" and row["failures"] == ["exit timeout after 1s"]
