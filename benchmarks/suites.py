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
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cbd_wrappers.envs import METADRIVE_MAPS, metadrive_env_id

DQN_SCRIPT = "cleanrl_cbd/cbd_dqn.py"
SB3_SCRIPT = "benchmarks/sb3_train.py"
SAC_SCRIPT = "cleanrl_cbd/cbd_sac_continuous.py"
SB3_SAC_SCRIPT = "benchmarks/sb3_sac_reference.py"
PPO_SCRIPT = "cleanrl_cbd/cbd_ppo_atari.py"


@dataclass(frozen=True)
class Variant:
    """One algorithm: a script and the flags that select it."""

    name: str
    script: str
    args: tuple[str, ...] = ()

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
            *self.variant.args,
        ]


@dataclass(frozen=True)
class Suite:
    """Variants × envs × seeds. ``cbd`` names the variant compared with every other one.

    ``stability_stats`` adds the report's early and late-stage statistics of the training
    episodes (early returns, late spread), for suites whose claim is about those;
    ``stability_claim`` says, in a sentence, what the paper claims there and what that predicts.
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
# cbd_dqn.py's previous, cheaper DQN settings: 4 envs, a 64x64 network, 64 gradient steps per
# 256 env steps (a replay ratio of 1/4, half the default's), lr 1e-3 annealed to 0. The
# LunarLander, CarRacing and MetaDrive budgets were sized for them; the defaults (zoo's CartPole
# DQN) cost about 3x the compute per env step.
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
    # Both run (benchmarks/results/mujoco, benchmarks/results/atari). On idle cores with
    # --jobs 2: mujoco ~75 min (SAC: ~130 gradient updates/s for the machine), atari ~50 min
    # (PPO: ~200 agent steps/s per job).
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
#   ~30 minutes (the committed run: 690-745 s a run, 36 minutes in all).
# - metadrive: state-only MetaDrive, 4 simulator processes a run in an AsyncVectorEnv plus one
#   for evaluation, measured at ~140 steps/s a run with two runs side by side; 25k steps plus
#   start-up take ~3.3 minutes a run, 24 rounds of 2 runs ~80 minutes (the committed run: 57
#   minutes; SROYCTRYS is among the slowest maps, the others ran at up to 342 steps/s).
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


def get_suite(name: str) -> Suite:
    try:
        return SUITES[name]
    except KeyError:
        raise KeyError(f"unknown suite {name!r}; choose one of {sorted(SUITES)}") from None
