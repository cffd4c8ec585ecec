"""benchmarks/tuning.py and its CLI tune.py: resumable studies on tuning seeds only, export, and
the fair suites that read the exported configurations."""

from __future__ import annotations

import json
import os

import pytest

optuna = pytest.importorskip("optuna")

from benchmarks import execute, run, spaces, suites, tune, tuning  # noqa: E402

TINY = ["--seed", "100", "--total-timesteps", "300", "--eval-every", "60", "--eval-episodes", "1"]


def test_tiny_study_resumes_refuses_report_seeds_and_exports(tmp_path, capsys) -> None:
    storage = f"sqlite:///{tmp_path}/studies.db"
    base = ["--env", "CartPole-v1", "--variant", "DQN", "--storage", storage]
    base += ["--runs-dir", str(tmp_path / "runs"), *TINY]
    assert tune.main([*base, "--trials", "2"]) == 0
    study = optuna.load_study(study_name="fair/CartPole-v1/DQN", storage=storage)
    assert [t.number for t in study.trials] == [0, 1]
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    first = [t.params for t in study.trials]
    # Run again with a larger total: it continues at the third trial.
    assert tune.main([*base, "--trials", "3"]) == 0
    study = optuna.load_study(study_name="fair/CartPole-v1/DQN", storage=storage)
    assert [t.number for t in study.trials] == [0, 1, 2]
    assert [t.params for t in study.trials[:2]] == first
    assert "trial 2:" in capsys.readouterr().out
    # Each trial ran the script on the tuning seed with the trial's flags.
    config = json.loads((tmp_path / "runs/CartPole-v1/dqn/trial2/seed100/config.json").read_text())
    assert config["seed"] == 100 and config["cbd"] is False and config["total_timesteps"] == 300
    assert config["learning_rate"] == study.trials[2].user_attrs["flags"]["learning-rate"]
    assert study.trials[2].user_attrs["code"] == tuning.code_version()  # the commit it ran on
    # Report seeds are refused, and a study keeps its settings.
    with pytest.raises(SystemExit):
        tune.main([*base[:-8], "--seed", "5", "--trials", "1"])
    with pytest.raises(SystemExit, match="was started with"):
        tune.main([*base[:-8], *TINY[2:], "--seed", "101", "--trials", "4"])

    out = tmp_path / "tuned"
    assert tune.main(["--export", "--storage", storage, "--out-dir", str(out)]) == 0
    data = json.loads((out / "CartPole-v1/dqn.json").read_text())
    best = max(study.trials, key=lambda t: t.value)
    assert data["best_trial"] == best.number and data["best_value"] == pytest.approx(best.value)
    assert data["trials"] == 3 and data["seeds"] == [100] and data["total_timesteps"] == 300
    assert data["study_name"] == "fair/CartPole-v1/DQN" and data["meets_protocol"] is False
    assert any("16" in issue for issue in data["protocol_issues"])
    assert (out / "CartPole-v1/dqn.trials.csv").read_text().count("COMPLETE") == 3

    # The fair suite refuses the off-protocol file, and takes it for a smoke test.
    with pytest.raises(suites.TunedConfigError, match="did not follow"):
        execute.plan("fair-classic", str(tmp_path / "r"), variants=("DQN",), tuned_dir=str(out))
    jobs = execute.plan(
        "fair-classic",
        str(tmp_path / "r"),
        envs=("CartPole-v1",),
        variants=("DQN",),
        seeds=(1000,),
        tuned_dir=str(out),
        allow_off_protocol=True,
    )
    command = list(jobs[0].command)
    lr = command.index("--learning-rate")
    assert command[lr + 1] == str(data["flags"]["learning-rate"])
    assert command[command.index("--seed") + 1] == "1000"


def test_seeds_outside_tuning_range_are_refused() -> None:
    for seeds in ((5,), (100, 1000), ()):
        with pytest.raises(ValueError, match="tuning seeds 100-109"):
            tuning.check_seeds(seeds)
    tuning.check_seeds((100, 109))


def test_interrupted_trial_is_failed_uncounted_and_requeued(tmp_path) -> None:
    storage = f"sqlite:///{tmp_path}/s.db"
    settings = tuning.StudySettings("CartPole-v1", "DQN", "fair-classic", (100,), 300, 60, 1, 5)
    study = tuning.open_study(settings, storage)
    trial = study.ask()
    spaces.suggest(trial, "DQN")  # a session dies here, the trial left RUNNING
    params = dict(trial.params)
    study = tuning.open_study(settings, storage)
    states = [t.state for t in study.trials]
    assert states[0] == optuna.trial.TrialState.FAIL and study.trials[0].user_attrs["interrupted"]
    assert tuning.counted(study.trials) == []
    assert study.trials[1].state == optuna.trial.TrialState.WAITING  # the same params, queued
    assert study.trials[1].system_attrs["fixed_params"] == params


def test_search_spaces_are_shared_and_never_set_identity_flags() -> None:
    for variant in spaces.SPACES:
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
        sac = spaces.SPACES[variant][0] is spaces.sac_shared
        suite = tuning.find_suite("Hopper-v5" if sac else "CartPole-v1", variant)
        identity = {a[2:] for a in suite.variant(variant).args if a.startswith("--")}
        for _ in range(20):
            flags = spaces.suggest(study.ask(), variant)
            assert not identity & set(flags), (variant, flags)
    sac_family = ("SAC", "CBDSAC", "CBDSAC+")
    dqn_family = {v: s for v, (s, _) in spaces.SPACES.items() if v not in sac_family}
    assert set(dqn_family.values()) == {spaces.dqn_shared}
    assert {spaces.SPACES[v][0] for v in sac_family} == {spaces.sac_shared}


def write_tuned(root, env_id: str, variant: str, flags: dict) -> None:
    path = suites.tuned_path(env_id, variant, str(root))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump({"flags": flags, "meets_protocol": True}, fh)


def test_fair_suites_read_the_tuned_json_and_ablations_use_cbdqs(tmp_path) -> None:
    with pytest.raises(suites.TunedConfigError, match="python -m benchmarks.tune"):
        execute.plan("fair-classic", str(tmp_path / "runs"), tuned_dir=str(tmp_path / "none"))
    cbdq = {"learning-rate": 0.0005, "n-categories": 8, "hidden-sizes": [64, 64], "anneal-lr": True}
    write_tuned(tmp_path, "CartPole-v1", "CBDQ", cbdq)
    jobs = execute.plan(
        "fair-classic",
        str(tmp_path / "runs"),
        envs=("CartPole-v1",),
        variants=("CBDQ", "CBDQ one category", "CBDQ uniform prior", "CBDQ shuffled categories"),
        seeds=(1000,),
        tuned_dir=str(tmp_path),
    )
    commands = {job.run.variant.name: " ".join(job.command) for job in jobs}
    for command in commands.values():
        assert "--learning-rate 0.0005 " in command and "--hidden-sizes 64 64 " in command
        assert "--anneal-lr" in command and "--seed 1000" in command
        assert "--eval-every 10000" in command and "--eval-episodes 10" in command
    assert "--n-categories 8 " in commands["CBDQ"]
    assert "--n-categories 1 " in commands["CBDQ one category"]
    assert "--n-categories 8" not in commands["CBDQ one category"]
    assert commands["CBDQ uniform prior"].endswith("--cbd --cbd-ablation uniform-prior")
    assert "--cbd-ablation shuffled-categories" in commands["CBDQ shuffled categories"]
    # DQN has no tuned file yet: refused, naming it.
    with pytest.raises(suites.TunedConfigError, match="DQN on CartPole-v1"):
        execute.plan(
            "fair-classic", str(tmp_path / "runs"), variants=("DQN",), tuned_dir=str(tmp_path)
        )
    with pytest.raises(SystemExit) as exit_info:
        run.main(["--suite", "fair-mujoco", "--dry-run", "--tuned-dir", str(tmp_path)])
    assert exit_info.value.code == 2


def test_fair_suites_follow_the_protocol() -> None:
    classic, mujoco = suites.SUITES["fair-classic"], suites.SUITES["fair-mujoco"]
    assert classic.seeds == tuple(range(1000, 1010)) and mujoco.seeds == tuple(range(1000, 1005))
    for suite in (classic, mujoco):
        for env in suite.envs:
            every = int(env.args[env.args.index("--eval-every") + 1])
            assert env.total_timesteps // every >= 5  # an AUC rests on >= 5 evaluations
        for variant in suite.variants:
            assert variant.tuned_from in spaces.SPACES
    for plan in tuning.PLANS.values():
        tuning.check_seeds(plan.seeds)
        budget = plan.total_timesteps or suites.get_suite(plan.suite).envs[0].total_timesteps
        assert budget // (plan.eval_every or budget // 10) >= 5


def test_code_version_names_the_commit_and_a_dirty_tree(tmp_path) -> None:
    import subprocess

    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    assert tuning.code_version(str(tmp_path)) == "unknown"
    git("init", "-q")
    (tmp_path / "script.py").write_text("x = 1\n")
    (tmp_path / "benchmarks" / "tuned").mkdir(parents=True)
    (tmp_path / "benchmarks" / "tuned" / "studies.db").write_text("a")
    git("add", ".")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-q", "-m", "c")
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout.strip()
    assert tuning.code_version(str(tmp_path)) == head
    (tmp_path / "benchmarks" / "tuned" / "studies.db").write_text("b")  # data, not code
    (tmp_path / "new_untracked.py").write_text("")
    assert tuning.code_version(str(tmp_path)) == head
    (tmp_path / "script.py").write_text("x = 2\n")
    assert tuning.code_version(str(tmp_path)) == head + "+dirty"
