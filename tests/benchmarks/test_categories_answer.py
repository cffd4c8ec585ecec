"""The fair trial's ablation question (benchmarks/reporting/ablations.py), on fake runs and by
hand."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks import suites
from benchmarks.reporting import builder
from benchmarks.reporting.ablations import categories_decision
from benchmarks.suites import EnvSpec, Suite, Variant, ablation_names
from tests.benchmarks.test_benchmarks import write_fake_run

TIE = (0.5, (0.3, 0.7), (10, 10))
BETTER = (0.8, (0.6, 0.95), (10, 10))
WORSE = (0.2, (0.05, 0.4), (10, 10))


def test_the_protocols_rule_by_hand() -> None:
    decide = categories_decision
    assert decide({"a": BETTER, "b": BETTER, "c": BETTER}) == "matter"
    assert decide({"a": BETTER, "b": WORSE, "c": BETTER}) == "do not matter"
    assert decide({"a": TIE, "b": TIE, "c": TIE}) == "no difference shown"
    assert decide({"a": BETTER, "b": TIE, "c": TIE}) == "not shown"
    # A CI that touches 0.5 excludes no tie: not "better".
    touching = (0.75, (0.5, 1.0), (10, 10))
    assert decide({"a": touching}) == "no difference shown"
    assert decide({"a": (0.9, (0.7, 1.0), (4, 10))}) == "too few runs"
    assert decide({}) == "too few runs"


def test_fair_suites_ask_it_of_their_ablations() -> None:
    assert ablation_names(suites.SUITES["fair-classic"]) == (
        "CBDQ one category",
        "CBDQ uniform prior",
        "CBDQ shuffled categories",
    )
    assert ablation_names(suites.SUITES["fair-mujoco"]) == ("CBDSAC one category",)
    assert ablation_names(suites.SUITES["classic"]) == ()


def test_report_answers_per_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    envs = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "Pendulum-v1")
    suite = Suite(
        name="abl",
        envs=tuple(EnvSpec(env, 300) for env in envs),
        variants=(
            Variant("CBD", "a.py", tuned_from="CBD"),
            Variant("Base", "a.py", ("--no-cbd",), tuned_from="Base"),
            Variant("CBD A", "a.py", tuned_from="CBD"),
            Variant("CBD B", "a.py", tuned_from="CBD"),
        ),
        seeds=(0, 1, 2, 3, 4),
        cbd="CBD",
        description="fake",
    )
    monkeypatch.setitem(suites.SUITES, "abl", suite)
    high, low = 10.0, 0.0
    level = {  # env -> variant -> score level; each run adds its seed
        "CartPole-v1": {"CBD": high, "CBD A": low, "CBD B": low},  # beats both: matter
        "Acrobot-v1": {"CBD": low, "CBD A": high, "CBD B": low},  # A is better: do not matter
        "MountainCar-v0": {"CBD": low, "CBD A": low, "CBD B": low},  # all tie
        "Pendulum-v1": {"CBD": high, "CBD A": low, "CBD B": high},  # beats A, ties B
    }
    for r in suite.runs():
        score = level[r.env.env_id].get(r.variant.name, low) + r.seed
        write_fake_run(tmp_path / r.rel_dir, [score] * 3, 100.0)
    summary = builder.build_report(suite, str(tmp_path), str(tmp_path / "out"), reps=200)
    decisions = {env: summary["categories"][env]["auc"] for env in envs}
    assert decisions == {
        "CartPole-v1": "matter",
        "Acrobot-v1": "do not matter",
        "MountainCar-v0": "no difference shown",
        "Pendulum-v1": "not shown",
    }
    assert all(summary["categories"][env]["final"] == decisions[env] for env in envs)
    text = (tmp_path / "out" / "REPORT.md").read_text()
    section = text[text.index("## Do categories matter?") : text.index("## Verdict")]
    for needle in (
        "| CartPole-v1 | AUC (decides) | 1.00 [1.00, 1.00] (n=5 vs 5) | 1.00 [1.00, 1.00] "
        "(n=5 vs 5) | **yes**: CBD beats every ablation; the tests against CBD A (adjusted p "
        "0.063) and CBD B (adjusted p 0.063) do not survive Holm's correction |",
        "**no**: CBD A is better than CBD; the test against CBD A (adjusted p 0.063) does not "
        "survive Holm's correction |",
        "| MountainCar-v0 | AUC (decides) | 0.50 [",
        "**no difference shown at this budget**",
        "**not shown**: CBD beats CBD A; no difference shown against CBD B",
        "removes the state information from P_k: CBD A, CBD B.",
    ):
        assert needle in section, needle
    assert "Base" not in section  # a baseline is not an ablation
    # Holm's family here is the 8 (env, ablation) comparisons on one score. Each of the four
    # where one side's five scores all lie above the other's has p = 2/252; the rest tie with
    # p = 1. The smallest four all adjust to 8 * 2/252 = 0.063: a claim, not a significant one.
    tests = summary["tests"]["CBD A"]["auc"]
    assert tests["CartPole-v1"].p == pytest.approx(2 / 252)
    assert tests["CartPole-v1"].adjusted == pytest.approx(16 / 252)
    assert tests["CartPole-v1"].size == 8 and not tests["CartPole-v1"].survives
    assert tests["MountainCar-v0"].adjusted == pytest.approx(1.0)
    # The baselines are their own family of 4 (one baseline, four envs): 4 * 2/252 survives.
    base = summary["tests"]["Base"]["auc"]["CartPole-v1"]
    assert base.size == 4 and base.adjusted == pytest.approx(8 / 252) and base.survives
