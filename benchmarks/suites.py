"""Benchmark suites, declared as data: environments with budgets, variants, seeds.

A variant is a script plus the flags that make it that variant. Every variant of a suite shares
every other hyperparameter (the script's defaults plus ``Suite.common_args``); the only
per-environment setting is the budget. To add a suite, append a :class:`Suite` to ``SUITES``.

Example:
    >>> suite = SUITES["classic"]
    >>> [v.name for v in suite.variants]
    ['CBDQ', 'DQN', 'Double DQN', 'Dueling DQN']
    >>> len(suite.runs())
    60

The fair trial's suites (``fair-classic``, ``fair-mujoco``; ``benchmarks/PROTOCOL.md``) run
each variant with its tuned configuration, read from ``benchmarks/tuned/<env>/<variant>.json``
(written by ``python -m benchmarks.tune --export``); :func:`resolve_tuned` refuses a run whose
configuration is missing:

    >>> fair = SUITES["fair-classic"]
    >>> [v.name for v in fair.variants][:4], fair.seeds[0], len(fair.seeds)
    (['CBDQ', 'DQN', 'Double DQN', 'Expected SARSA'], 1000, 10)
    >>> fair.variant("CBDQ one category").tuned_from
    'CBDQ'
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from typing import Any

from cbd_wrappers.envs import METADRIVE_MAPS, metadrive_env_id

DQN_SCRIPT = "cleanrl_cbd/cbd_dqn.py"
SB3_SCRIPT = "benchmarks/sb3_train.py"
SAC_SCRIPT = "cleanrl_cbd/cbd_sac_continuous.py"
SB3_SAC_SCRIPT = "benchmarks/sb3_sac_reference.py"
PPO_SCRIPT = "cleanrl_cbd/cbd_ppo_atari.py"
RUNS_DIR = "benchmarks/runs"  # ignored by git: a suite's runs are its machine's


@dataclass(frozen=True)
class Variant:
    """One algorithm: a script and the flags that select it.

    ``tuned_from`` names the variant whose tuned configuration this one runs (itself for a tuned
    variant, CBDQ for CBDQ's ablations; "" for none); ``overrides`` are (flag, value) pairs set
    on top of that configuration (an ablation's one change, e.g. ``("n-categories", 1)``).
    """

    name: str
    script: str
    args: tuple[str, ...] = ()
    tuned_from: str = ""
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def slug(self) -> str:
        """File-system name of the variant."""
        return self.name.lower().replace(" ", "-")


@dataclass(frozen=True)
class EnvSpec:
    """An environment, its budget in environment steps, and flags for this env only."""

    env_id: str
    total_timesteps: int
    args: tuple[str, ...] = ()

    @property
    def slug(self) -> str:
        return self.env_id.replace("/", "-")


@dataclass(frozen=True)
class Run:
    """One (variant, env, seed) cell of a suite."""

    suite: str
    variant: Variant
    env: EnvSpec
    seed: int
    common_args: tuple[str, ...] = ()
    tuned_args: tuple[str, ...] = ()

    @property
    def rel_dir(self) -> str:
        """Run directory relative to the runs root: ``<suite>/<env>/<variant>/seed<k>``."""
        return f"{self.suite}/{self.env.slug}/{self.variant.slug}/seed{self.seed}"

    def command(self, python: str, run_dir_parent: str) -> list[str]:
        """The script's command line; the run lands in ``run_dir_parent/seed<k>``."""
        return [
            python,
            self.variant.script,
            "--env-id",
            self.env.env_id,
            "--total-timesteps",
            str(self.env.total_timesteps),
            "--seed",
            str(self.seed),
            "--output-dir",
            run_dir_parent,
            "--run-name",
            f"seed{self.seed}",
            *self.common_args,
            *self.env.args,
            *self.tuned_args,
            *self.variant.args,
        ]


@dataclass(frozen=True)
class Suite:
    """Variants × envs × seeds. ``cbd`` names the variant compared with every other one.

    ``stability_stats`` adds the report's early and late-stage statistics of the training
    episodes (early returns, late spread), for suites whose claim is about those;
    ``stability_claim`` says, in a sentence, what the paper claims there and what that predicts.
    ``runs_dir`` is where ``benchmarks.run`` writes the suite's runs and ``benchmarks.report``
    reads them unless ``--runs-dir`` says otherwise. ``early_fraction`` > 0 adds the report's
    early and late AUC of the eval curve (windows [0, f·budget] and [f·budget, budget]) and the
    count of runs that reach the env's ``reward_threshold`` by f·budget (the replication's C2
    and C3). ``conditional`` says, for a suite that runs only under a decision rule, what rule.
    ``comparisons_rule`` says, in a sentence, where the suite's protocol fixes its families of
    comparisons; empty where the protocol, fixed before the runs, has no such rule.
    """

    name: str
    envs: tuple[EnvSpec, ...]
    variants: tuple[Variant, ...]
    seeds: tuple[int, ...]
    cbd: str
    common_args: tuple[str, ...] = ()
    description: str = ""
    results_dir: str = field(default="")
    stability_stats: bool = False
    stability_claim: str = ""
    tuned: bool = False
    runs_dir: str = RUNS_DIR
    early_fraction: float = 0.0
    conditional: str = ""
    comparisons_rule: str = ""

    def __post_init__(self) -> None:
        names = [v.name for v in self.variants]
        if self.cbd not in names:
            raise ValueError(f"suite {self.name}: cbd variant {self.cbd!r} not in {names}")
        if len(set(names)) != len(names):
            raise ValueError(f"suite {self.name}: duplicate variant names {names}")

    @property
    def baselines(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variants if v.name != self.cbd)

    def variant(self, name: str) -> Variant:
        return next(v for v in self.variants if v.name == name)

    def runs(self) -> list[Run]:
        """Every run, env by env in declaration order, then seed by seed, every variant of a
        seed together, so an interrupted suite leaves complete comparisons behind."""
        return [
            Run(self.name, v, e, s, self.common_args)
            for e in self.envs
            for s in self.seeds
            for v in self.variants
        ]


DQN_VARIANTS = (
    Variant("CBDQ", DQN_SCRIPT, ("--cbd",)),
    Variant("DQN", DQN_SCRIPT, ("--no-cbd",)),
    Variant("Double DQN", DQN_SCRIPT, ("--no-cbd", "--double")),
    Variant("Dueling DQN", DQN_SCRIPT, ("--no-cbd", "--dueling")),
)
# Cheaper DQN settings than cbd_dqn.py's defaults (zoo's CartPole DQN, about 3x the compute per
# env step): 4 envs, a 64x64 network, 64 gradient steps per 256 env steps (a replay ratio of 1/4,
# half the default's), lr 1e-3 annealed to 0. The LunarLander, CarRacing and MetaDrive budgets
# are sized for these.
COMPACT_DQN_ARGS = (
    "--num-envs",
    "4",
    "--hidden-sizes",
    "64",
    "64",
    "--gradient-steps",
    "64",
    "--target-network-frequency",
    "64",
    "--learning-rate",
    "0.001",
    "--anneal-lr",
)
CLASSIC_ENVS = (
    EnvSpec("CartPole-v1", 100_000),
    EnvSpec("Acrobot-v1", 100_000),
    EnvSpec("LunarLander-v3", 300_000, COMPACT_DQN_ARGS),
)

SUITES: dict[str, Suite] = {
    "classic": Suite(
        name="classic",
        envs=CLASSIC_ENVS,
        variants=DQN_VARIANTS,
        seeds=(0, 1, 2, 3, 4),
        cbd="CBDQ",
        common_args=("--save-model",),
        description="CBDQ against DQN, Double DQN and Dueling DQN on classic control and Box2D "
        "(the script's defaults, zoo's CartPole DQN, on CartPole and Acrobot; LunarLander's 300k "
        "steps use the cheaper COMPACT_DQN_ARGS).",
        results_dir="benchmarks/results/classic",
    ),
    # Throughput only: CBDQ and DQN with the same settings, run one at a time (--jobs 1) so
    # that neither slows the other.
    "classic-sps": Suite(
        name="classic-sps",
        envs=(EnvSpec("CartPole-v1", 30_000), EnvSpec("LunarLander-v3", 30_000, COMPACT_DQN_ARGS)),
        variants=DQN_VARIANTS[:2],
        seeds=(0, 1, 2),
        cbd="CBDQ",
        common_args=("--eval-every=0", "--eval-episodes=1"),
        description="Throughput of CBDQ against DQN (same settings), runs one at a time.",
        results_dir="benchmarks/results/classic/sps",
    ),
    # CBDQ and DQN on the tuning seeds 100-104, for tuning the CBD knobs (never on 0-4); the
    # runs that chose the defaults are in benchmarks/results/classic/TUNING.md.
    "classic-tune": Suite(
        name="classic-tune",
        envs=CLASSIC_ENVS[:2],
        variants=DQN_VARIANTS[:2],
        seeds=(100, 101, 102, 103, 104),
        cbd="CBDQ",
        description="Tuning runs (seeds 100-104) for the classic suite's defaults.",
        results_dir="benchmarks/results/classic-tune",
    ),
    "sb3-cartpole": Suite(
        name="sb3-cartpole",
        envs=(EnvSpec("CartPole-v1", 50_000),),
        variants=(
            Variant("SB3 CBDDQN", SB3_SCRIPT, ("--cbd",)),
            Variant("SB3 DQN", SB3_SCRIPT, ("--no-cbd",)),
        ),
        seeds=(0, 1, 2, 3, 4),
        cbd="SB3 CBDDQN",
        common_args=("--save-model",),
        description="CBDDQN (cbd_wrappers.sb3) against Stable-Baselines3's DQN on CartPole-v1, "
        "both with rl-baselines3-zoo's tuned CartPole DQN hyperparameters; 50k steps.",
        results_dir="benchmarks/results/sb3-cartpole",
    ),
    # Budgets that fit a session on 2 idle cores with --jobs 2: SAC makes ~130 gradient
    # updates/s on such a machine, PPO ~200 agent steps/s a job.
    "mujoco": Suite(
        name="mujoco",
        envs=(
            EnvSpec("InvertedPendulum-v5", 30_000),
            EnvSpec("Hopper-v5", 50_000),
            EnvSpec("HalfCheetah-v5", 50_000),
        ),
        variants=(
            Variant("CBDSAC", SAC_SCRIPT, ("--cbd",)),
            Variant("SAC", SAC_SCRIPT, ("--no-cbd",)),
            # An independent implementation at the same budget: is the SAC baseline sound?
            # Run for one seed only (--variant "SB3 SAC" --seed 0), for lack of time.
            Variant("SB3 SAC", SB3_SAC_SCRIPT),
        ),
        seeds=(0, 1, 2),
        cbd="CBDSAC",
        common_args=("--eval-every", "10000", "--eval-episodes", "10", "--save-model"),
        description="CBDSAC against SAC on MuJoCo v5 at reduced budgets (the paper uses 1M).",
        results_dir="benchmarks/results/mujoco",
    ),
    "atari": Suite(
        name="atari",
        envs=(EnvSpec("ALE/Breakout-v5", 100_000), EnvSpec("ALE/Alien-v5", 100_000)),
        variants=(
            Variant("CBDPPO", PPO_SCRIPT, ("--cbd",)),
            Variant("PPO", PPO_SCRIPT, ("--no-cbd",)),
        ),
        seeds=(0, 1, 2),
        cbd="CBDPPO",
        common_args=(
            "--threads",
            "1",
            "--eval-every",
            "50000",
            "--eval-episodes",
            "4",
            "--eval-max-steps",
            "4500",
            "--save-model",
        ),
        description="CBDPPO against PPO on two of the paper's games at 100k agent steps "
        "(400k frames; the paper uses 10M steps).",
        results_dir="benchmarks/results/atari",
        # The paper's Atari claim is about early returns and late variance, not final scores.
        stability_stats=True,
        stability_claim="The paper claims higher initial returns and lower late variance for "
        "CBDPPO (§6.1, Figure 3), so the claim predicts a higher early AUC and a lower late "
        "spread (within-run and across seeds) than PPO's.",
    ),
}


# Budgets sized to run both suites in one session on 2 cores with --jobs 2 and nothing else
# running (each run then has one core):
# - carracing: CarRacing steps at ~190/s; a batch-32 Nature-CNN update takes ~39 ms on one
#   idle thread (63 ms with both cores busy: benchmarks/results/carracing/pixel_overhead.md),
#   64 of them every 256 steps (Nature DQN's one update per 4 steps at batch 32), so ~65 steps/s
#   a run: 30k steps plus 2 evaluations of 5 episodes take ~9 minutes a run, 3 rounds of 2 runs
#   ~30 minutes.
# - metadrive: state-only MetaDrive, 4 simulator processes a run in an AsyncVectorEnv plus one
#   for evaluation, measured at ~140 steps/s a run with two runs side by side; 25k steps plus
#   start-up take ~3.3 minutes a run, 24 rounds of 2 runs ~80 minutes (SROYCTRYS is among the
#   slowest maps).
#   The greedy policy on a fixed map is deterministic, so 2 eval episodes suffice.
SUITES["carracing"] = Suite(
    name="carracing",
    envs=(EnvSpec("CarRacing-v3", 30_000),),
    variants=DQN_VARIANTS[:2],
    seeds=(0, 1, 2),
    cbd="CBDQ",
    common_args=(
        *COMPACT_DQN_ARGS,
        "--env-kwargs",
        '{"continuous": false}',
        "--buffer-size",
        "50000",
        "--batch-size",
        "32",
        "--learning-rate",
        "0.00025",
        "--eval-every",
        "15000",
        "--eval-episodes",
        "5",
        "--save-model",
    ),
    description="CBDQ against DQN on CarRacing-v3 from pixels (5 discrete actions; grayscale "
    "84x84, 4 stacked frames, Nature CNN) at 30k steps (the paper runs 2M): "
    "benchmarks.suites.COMPACT_DQN_ARGS with batch 32 (one update per 4 steps, as Nature DQN), "
    "a 50k-transition uint8 replay buffer (2.6 GiB a run) and the paper's learning rate 2.5e-4.",
    results_dir="benchmarks/results/carracing",
    # Two evaluations a run are too few for a curve; the training episodes give one.
    stability_stats=True,
    stability_claim='The paper says that on CarRacing CBDQ "attains convergence within the '
    "first 20% of training iterations while maintaining the highest observed reward levels "
    'throughout learning" (§6.1), so the claim predicts a higher early AUC and a higher late '
    "mean than DQN's.",
)
SUITES["metadrive"] = Suite(
    name="metadrive",
    envs=tuple(EnvSpec(metadrive_env_id(m), 25_000) for m in METADRIVE_MAPS),
    variants=DQN_VARIANTS[:2],
    seeds=(0, 1, 2),
    cbd="CBDQ",
    common_args=(
        *COMPACT_DQN_ARGS,
        "--eval-every",
        "12500",
        "--eval-episodes",
        "2",
        "--save-model",
    ),
    description="CBDQ against DQN on the paper's eight MetaDrive maps (state observations, "
    "25 discrete actions, traffic density 0.1, no accidents) at 25k steps (the paper runs 2M), "
    "with benchmarks.suites.COMPACT_DQN_ARGS. Needs the metadrive extra and its assets, e.g. "
    "`python -m cbd_wrappers.envs.metadrive --prepare-offline` for state-only offline runs.",
    results_dir="benchmarks/results/metadrive",
    # Two evaluations a run are too few for a curve; the training episodes give one.
    stability_stats=True,
    stability_claim='The paper says that on MetaDrive CBDQ "consistently outperforms all '
    'baselines, showing stable learning and higher cumulative rewards" (§6.1), so the claim '
    "predicts a higher late mean and a lower late spread than DQN's on every map.",
)


# ---------------------------------------------------------------------------- the fair trial
# benchmarks/PROTOCOL.md fixes these: variants, report seeds, budgets, evaluations (>= 5 points).
TUNED_DIR = "benchmarks/tuned"
FAIR_CLASSIC_ENVS = (
    EnvSpec("CartPole-v1", 100_000, ("--eval-every", "10000")),
    EnvSpec("Acrobot-v1", 100_000, ("--eval-every", "10000")),
    EnvSpec("LunarLander-v3", 200_000, ("--eval-every", "20000")),
)
FAIR_DQN_VARIANTS = (
    Variant("CBDQ", DQN_SCRIPT, ("--cbd",), tuned_from="CBDQ"),
    Variant("DQN", DQN_SCRIPT, ("--no-cbd",), tuned_from="DQN"),
    Variant("Double DQN", DQN_SCRIPT, ("--no-cbd", "--double"), tuned_from="Double DQN"),
    Variant(
        "Expected SARSA",
        DQN_SCRIPT,
        ("--no-cbd", "--smoothing", "softmax"),
        tuned_from="Expected SARSA",
    ),
    Variant("CBDQ one category", DQN_SCRIPT, ("--cbd",), "CBDQ", (("n-categories", 1),)),
    Variant("CBDQ uniform prior", DQN_SCRIPT, ("--cbd", "--cbd-ablation", "uniform-prior"), "CBDQ"),
    Variant(
        "CBDQ shuffled categories",
        DQN_SCRIPT,
        ("--cbd", "--cbd-ablation", "shuffled-categories"),
        "CBDQ",
    ),
)
FAIR_MUJOCO_ENVS = tuple(
    EnvSpec(env_id, 100_000, ("--eval-every", "20000"))
    for env_id in ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Humanoid-v5")
)
FAIR_SAC_VARIANTS = (
    Variant("CBDSAC", SAC_SCRIPT, ("--cbd",), tuned_from="CBDSAC"),
    Variant("SAC", SAC_SCRIPT, ("--no-cbd",), tuned_from="SAC"),
    Variant("CBDSAC one category", SAC_SCRIPT, ("--cbd",), "CBDSAC", (("n-categories", 1),)),
)
SUITES["fair-classic"] = Suite(
    name="fair-classic",
    envs=FAIR_CLASSIC_ENVS,
    variants=FAIR_DQN_VARIANTS,
    seeds=tuple(range(1000, 1010)),
    cbd="CBDQ",
    common_args=("--threads", "1", "--eval-episodes", "10", "--save-model"),  # runs go 2 at once
    description="The fair trial on classic control (benchmarks/PROTOCOL.md): CBDQ against DQN, "
    "Double DQN and Expected SARSA, each tuned by its own Optuna study with the same number of "
    "trials on tuning seeds 100-102, and three ablations of CBDQ (one category, a uniform "
    "P_k, shuffled categories) on CBDQ's tuned configuration; report seeds 1000-1009.",
    results_dir="benchmarks/results/fair-classic",
    tuned=True,
)
SUITES["fair-mujoco"] = Suite(
    name="fair-mujoco",
    envs=FAIR_MUJOCO_ENVS,
    variants=FAIR_SAC_VARIANTS,
    seeds=tuple(range(1000, 1005)),
    cbd="CBDSAC",
    common_args=("--threads", "1", "--eval-episodes", "5", "--save-model"),  # runs go 2 at once
    description="The fair trial on MuJoCo (benchmarks/PROTOCOL.md): CBDSAC against SAC, each "
    "tuned by its own Optuna study with the same number of trials on tuning seeds 100-101, and "
    "CBDSAC with one category on CBDSAC's tuned configuration; report seeds 1000-1004.",
    results_dir="benchmarks/results/fair-mujoco",
    tuned=True,
)


# ---------------------------------------------------------------------------- the replication
# benchmarks/PROTOCOL.md, amendment "Replication at the paper's settings", fixes these: the
# paper's Table 4 Q-family settings for every Q variant, its PPO column for SB3's PPO, script
# defaults for SAC, report seeds 2000-2004, and nothing tuned.
PAPER_SEEDS = tuple(range(2000, 2005))
# The claims' "first 20% of training iterations" (C2) and the rest of training (C3).
PAPER_EARLY_FRACTION = 0.2
# Table 4, Q-family column, in cbd_dqn.py's flags. "Training Frequency 1": one gradient step of
# 64 every env step; "Sync Frequency 50": a hard target copy every 50 gradient steps (the script
# counts its target period in gradient steps, which here are env steps after learning starts);
# ε 1.0 -> 0.01 over 50k of the 500k steps.
PAPER_Q_ARGS = (
    "--learning-rate",
    "0.00025",
    "--buffer-size",
    "500000",
    "--batch-size",
    "64",
    "--start-e",
    "1.0",
    "--end-e",
    "0.01",
    "--exploration-fraction",
    "0.1",
    "--target-network-frequency",
    "50",
    "--tau",
    "1.0",
    "--train-frequency",
    "1",
    "--gradient-steps",
    "1",
    "--learning-starts",
    "1000",
    "--hidden-sizes",
    "256",
    "256",
    "--gamma",
    "0.99",
    "--num-envs",
    "1",
)
# Table 4, PPO column, through benchmarks/sb3_train.py (its --ppo-* defaults are that column).
PAPER_PPO_ARGS = ("--algo", "ppo", "--no-cbd", "--num-envs", "10", "--learning-rate", "0.00025")
PAPER_CLASSIC_VARIANTS = (
    Variant("CBDQ", DQN_SCRIPT, (*PAPER_Q_ARGS, "--cbd", "--n-categories", "16")),
    Variant("DQN", DQN_SCRIPT, (*PAPER_Q_ARGS, "--no-cbd")),
    Variant("Double DQN", DQN_SCRIPT, (*PAPER_Q_ARGS, "--no-cbd", "--double")),
    Variant("Dueling DQN", DQN_SCRIPT, (*PAPER_Q_ARGS, "--no-cbd", "--dueling")),
    Variant("PPO", SB3_SCRIPT, PAPER_PPO_ARGS),
    Variant("CBDQ one category", DQN_SCRIPT, (*PAPER_Q_ARGS, "--cbd", "--n-categories", "1")),
)
PAPER_COMPARISONS_RULE = (
    "The replication's amendment in `benchmarks/PROTOCOL.md` fixes its verdict families claim "
    "by claim (C1–C5), and `benchmarks/results/paper/CLAIMS.md` holds those tests and their "
    "verdicts. The families here are this report's own, one per score over every variant and "
    "env, so their Holm-adjusted p-values are not CLAIMS.md's: read the verdicts there."
)
SUITES["paper-classic"] = Suite(
    name="paper-classic",
    envs=tuple(
        EnvSpec(env_id, 500_000, ("--eval-every", "25000"))
        for env_id in ("CartPole-v1", "Acrobot-v1", "LunarLander-v3")
    ),
    variants=PAPER_CLASSIC_VARIANTS,
    seeds=PAPER_SEEDS,
    cbd="CBDQ",
    common_args=("--threads", "1", "--eval-episodes", "10", "--save-model"),  # runs go 2 at once
    description="The replication at the paper's settings (benchmarks/PROTOCOL.md): CBDQ, DQN, "
    "Double DQN and Dueling DQN with the paper's Table 4 Q-family settings, SB3's PPO with its "
    "PPO column, and CBDQ with one category, on classic control at 500k steps (a quarter of the "
    "paper's 2M); nothing tuned; report seeds 2000-2004.",
    results_dir="benchmarks/results/paper-classic",
    early_fraction=PAPER_EARLY_FRACTION,
    comparisons_rule=PAPER_COMPARISONS_RULE,
)
SUITES["paper-mujoco"] = Suite(
    name="paper-mujoco",
    envs=tuple(
        EnvSpec(env_id, 100_000, ("--eval-every", "10000"))
        for env_id in (
            "InvertedPendulum-v5",
            "InvertedDoublePendulum-v5",
            "Reacher-v5",
            "Pusher-v5",
        )
    ),
    variants=(
        Variant("CBDSAC", SAC_SCRIPT, ("--cbd",)),
        Variant("SAC", SAC_SCRIPT, ("--no-cbd",)),
        Variant("CBDSAC one category", SAC_SCRIPT, ("--cbd", "--n-categories", "1")),
    ),
    seeds=PAPER_SEEDS,
    cbd="CBDSAC",
    common_args=("--threads", "1", "--eval-episodes", "5", "--save-model"),  # runs go 2 at once
    description="The replication of the paper's Table 1 rows that fit here (benchmarks/"
    "PROTOCOL.md): CBDSAC, SAC and CBDSAC with one category at the script's defaults (CleanRL's "
    "SAC; CBDSAC's default β) on four MuJoCo v5 envs at 100k steps; report seeds 2000-2004.",
    results_dir="benchmarks/results/paper-mujoco",
    early_fraction=PAPER_EARLY_FRACTION,
    comparisons_rule=PAPER_COMPARISONS_RULE,
)


# ---------------------------------------------------------------------------- CBDQ+ and M-DQN
# benchmarks/PROTOCOL.md, amendment "Beyond the paper — CBDQ+ and Munchausen DQN", fixes these:
# the fair trial's envs, budgets, evaluations and report seeds; CBDQ+ and M-DQN tuned by their
# own studies (fair/<env>/CBDQ+, fair/<env>/M-DQN); two ablations on CBDQ+'s configuration.
FAIR_PLUS_DQN_VARIANTS = (
    Variant("CBDQ+", DQN_SCRIPT, ("--cbd",), tuned_from="CBDQ+"),
    Variant("M-DQN", DQN_SCRIPT, ("--no-cbd", "--munchausen"), tuned_from="M-DQN"),
    Variant("CBDQ+ one category", DQN_SCRIPT, ("--cbd",), "CBDQ+", (("n-categories", 1),)),
    Variant(
        "CBDQ+ shuffled categories",
        DQN_SCRIPT,
        ("--cbd", "--cbd-ablation", "shuffled-categories"),
        "CBDQ+",
    ),
)
SUITES["fair-classic-plus"] = Suite(
    name="fair-classic-plus",
    envs=FAIR_CLASSIC_ENVS,
    variants=FAIR_PLUS_DQN_VARIANTS,
    seeds=tuple(range(1000, 1010)),
    cbd="CBDQ+",
    common_args=SUITES["fair-classic"].common_args,
    description="CBDQ+ (CBDQ with the options of outcome crediting and evidence fusion) and "
    'Munchausen DQN on classic control (benchmarks/PROTOCOL.md, amendment "Beyond the paper"), '
    "each tuned by its own Optuna study with the fair trial's 16 trials on tuning seeds 100-102, "
    "and two ablations of CBDQ+ (one category, shuffled categories) on CBDQ+'s tuned "
    "configuration; report seeds 1000-1009, compared with the fair trial's baselines.",
    results_dir="benchmarks/results/fair-classic-plus",
    tuned=True,
)
# Only where the reproduction check of fair-classic's runs fails (PROTOCOL.md): the fair trial's
# variants again, on the same tuned configurations, from the commit of the plus runs.
SUITES["fair-classic-plus-baselines"] = replace(
    SUITES["fair-classic"],
    name="fair-classic-plus-baselines",
    description="The fair trial's variants run again on the commit of fair-classic-plus, used "
    "in its report only where the reproduction check of fair-classic's runs failed "
    "(benchmarks/PROTOCOL.md).",
    results_dir="benchmarks/results/fair-classic-plus/baselines",
    conditional="only if the reproduction check of fair-classic's DQN and CBDQ runs differs",
)
SUITES["fair-mujoco-plus"] = Suite(
    name="fair-mujoco-plus",
    envs=FAIR_MUJOCO_ENVS[:2],
    variants=(
        Variant("CBDSAC+", SAC_SCRIPT, ("--cbd",), tuned_from="CBDSAC+"),
        Variant("CBDSAC+ one category", SAC_SCRIPT, ("--cbd",), "CBDSAC+", (("n-categories", 1),)),
    ),
    seeds=tuple(range(1000, 1005)),
    cbd="CBDSAC+",
    common_args=SUITES["fair-mujoco"].common_args,
    description="CBDSAC+ (CBDSAC with outcome crediting, evidence fusion and the precision "
    "blend as options) and CBDSAC+ with one category on Hopper-v5 and HalfCheetah-v5, compared "
    "with fair-mujoco's SAC and CBDSAC; report seeds 1000-1004.",
    results_dir="benchmarks/results/fair-mujoco-plus",
    tuned=True,
    conditional="only if CBDQ+ is better than DQN on the AUC score (P(improvement) CI wholly "
    "above 0.5) on at least one classic env of fair-classic-plus (PROTOCOL.md, Decision rule)",
)


class TunedConfigError(RuntimeError):
    """A fair-trial run whose tuned configuration is missing or did not follow the protocol."""


def slug(name: str) -> str:
    """File-system name of a variant or env: ``"Double DQN"`` -> ``"double-dqn"``."""
    return name.lower().replace(" ", "-").replace("/", "-")


def tuned_path(env_id: str, variant: str, root: str = TUNED_DIR) -> str:
    """Where ``benchmarks.tune --export`` writes a study's best configuration.

    Example:
        >>> tuned_path("CartPole-v1", "Double DQN")
        'benchmarks/tuned/CartPole-v1/double-dqn.json'
    """
    return os.path.join(root, env_id.replace("/", "-"), f"{slug(variant)}.json")


def config_flags(config: dict[str, Any]) -> tuple[str, ...]:
    """Script flags of a ``{flag name: value}`` configuration (tyro's spelling).

    Example:
        >>> config_flags({"learning-rate": 0.001, "hidden-sizes": [64, 64], "anneal-lr": False})
        ('--learning-rate', '0.001', '--hidden-sizes', '64', '64', '--no-anneal-lr')
    """
    flags: list[str] = []
    for name, value in config.items():
        if isinstance(value, bool):
            flags.append(f"--{name}" if value else f"--no-{name}")
        elif isinstance(value, list | tuple):
            flags += [f"--{name}", *map(str, value)]
        else:
            flags += [f"--{name}", str(value)]
    return tuple(flags)


def load_tuned(
    env_id: str, variant: str, root: str = TUNED_DIR, allow_off_protocol: bool = False
) -> dict[str, Any]:
    """The exported tuning result of ``variant`` on ``env_id``; :class:`TunedConfigError` when
    the file is missing, or when its study did not follow the protocol (unless allowed)."""
    path = tuned_path(env_id, variant, root)
    command = (
        f"python -m benchmarks.tune --env {env_id} --variant {variant!r}, then "
        "python -m benchmarks.tune --export"
    )
    if not os.path.exists(path):
        raise TunedConfigError(
            f"no tuned configuration of {variant} on {env_id} ({path}): the fair trial runs a "
            f"variant only with its tuned configuration (benchmarks/PROTOCOL.md). Tune it first: "
            f"{command}"
        )
    with open(path, encoding="utf-8") as fh:
        data = json.load(fh)
    if not isinstance(data.get("flags"), dict):
        raise TunedConfigError(f"{path} has no 'flags' object; export it again: {command}")
    if not data.get("meets_protocol", False) and not allow_off_protocol:
        issues = "; ".join(data.get("protocol_issues", [])) or "not marked as meeting it"
        raise TunedConfigError(
            f"{path} comes from a study that did not follow benchmarks/PROTOCOL.md ({issues}); "
            f"finish the study ({command}) or pass --allow-off-protocol for a smoke test"
        )
    return data


def resolve_tuned(
    run: Run,
    root: str = TUNED_DIR,
    allow_off_protocol: bool = False,
    data: dict[str, Any] | None = None,
) -> Run:
    """The run with its tuned flags: the configuration of ``run.variant.tuned_from`` on the
    run's env, with the variant's ``overrides`` on top. A variant tuned from nothing is returned
    unchanged. ``data``: that configuration's file, already read with :func:`load_tuned`."""
    variant = run.variant
    if not variant.tuned_from:
        return run
    if data is None:
        data = load_tuned(run.env.env_id, variant.tuned_from, root, allow_off_protocol)
    config = {**data["flags"], **dict(variant.overrides)}
    return replace(run, tuned_args=config_flags(config))


def ablation_names(suite: Suite) -> tuple[str, ...]:
    """The variants that run the CBD variant's tuned configuration with one change.

    Example:
        >>> ablation_names(SUITES["fair-mujoco"]), ablation_names(SUITES["classic"])
        (('CBDSAC one category',), ())
    """
    return tuple(
        v.name for v in suite.variants if v.tuned_from == suite.cbd and v.name != suite.cbd
    )


def get_suite(name: str) -> Suite:
    try:
        return SUITES[name]
    except KeyError:
        raise KeyError(f"unknown suite {name!r}; choose one of {sorted(SUITES)}") from None
