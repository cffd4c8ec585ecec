"""Throughput side by side: the scripts with CBD on and off, SB3 and CleanRL, one process at a time.

Every configuration is a subprocess: a script of ``cleanrl_cbd/`` (``--cbd`` / ``--no-cbd``), the
same algorithm in Stable-Baselines3 (``python -m benchmarks.speed --sb3-child SPEC``, the same
venv) or CleanRL's own script through ``../shared/anchors/cleanrl/run.sh`` (its own Gymnasium-0.29
venv, built on first use). Runs are interleaved (one round over all configurations per repeat,
every other round in reverse order), never in parallel, with the user's environment variables
untouched (no thread pinning). Each run writes into a temporary ``--output-dir`` that is removed
afterwards.

Two speeds are kept per run: the program's own SPS (the scripts' ``charts/SPS``, training steps
per second of the training loop without evaluation; CleanRL's last ``SPS: N``; SB3's steps over
the seconds of ``learn()``) and the wall clock of the whole process (start-up and final
evaluation included). Ratios use the median of the programs' own SPS; wall-clock ratios sit beside
them. The report (markdown) and the raw data (JSON, same name) go to ``--out``.

Example:
    python -m benchmarks.speed                                  # everything, 3 repeats
    python -m benchmarks.speed --only dqn,main --repeats 5
    python -m benchmarks.speed --only goals --repeats 8             # what the goals read, with CIs
    python -m benchmarks.speed --quick --only dqn-cleanrl --no-anchors --out /tmp/speed.md
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import re
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from benchmarks.core.paths import REPO_ROOT
from benchmarks.core.provenance import code_version, machine
from benchmarks.core.stats import MIN_RUNS_FOR_CI, bootstrap_ci
from cleanrl_cbd.utils.runlog import (
    EVAL_KEY,
    METRICS_FILE,
    SPS_KEY,
    is_done,
    read_done,
    read_metrics,
)

Impl = Literal["cbd", "off", "sb3", "cleanrl"]
CLEANRL_RUN = os.path.normpath(
    os.path.join(REPO_ROOT, "..", "shared", "anchors", "cleanrl", "run.sh")
)
CLEANRL_VENV = os.path.join(
    os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "cbd-anchors", "cleanrl"
)
DEFAULT_OUT = "benchmarks/results/speed.md"
CONTENTION_OUT = "benchmarks/results/speed-contention.md"
RESULT_PREFIX = "SPEED_RESULT "  # the line an SB3 child prints its numbers on
MAIN_JOB = "dqn-defaults/cbd"  # `python cleanrl_cbd/cbd_dqn.py` with nothing changed
MAIN_WALL_GOAL_S = 75.0
IMPL_LABEL = {
    "cbd": "script --cbd",
    "off": "script --no-cbd",
    "sb3": "Stable-Baselines3",
    "cleanrl": "CleanRL",
}


# ---------------------------------------------------------------------------- configurations
@dataclass(frozen=True)
class Config:
    """One measured program at one setting.

    ``argv`` follows the program: the script's path (``kind`` script), CleanRL's script name
    (``cleanrl``) or nothing (``sb3``, whose child reads ``sb3``: algorithm, env and
    hyperparameters).
    """

    setting: str
    """the setting's key, e.g. ``dqn-cleanrl`` (configs of one setting are compared)"""
    group: str
    """what ``--only`` selects: dqn, sac or ppo"""
    impl: Impl
    argv: tuple[str, ...] = ()
    steps: int = 0
    """environment steps of the run"""
    sb3: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    tags: tuple[str, ...] = ()
    """further ``--only`` names (the main job also answers to ``main``)"""

    @property
    def name(self) -> str:
        return f"{self.setting}/{self.impl}"

    @property
    def kind(self) -> str:
        return {"cbd": "script", "off": "script"}.get(self.impl, self.impl)

    def command(self, output_dir: str, cleanrl_run: str = CLEANRL_RUN) -> list[str]:
        """The command line, with the run going into ``output_dir``."""
        if self.kind == "script":
            return [sys.executable, *self.argv, "--output-dir", output_dir, "--run-name", "run"]
        if self.kind == "cleanrl":
            return [cleanrl_run, *self.argv]
        spec = json.dumps(self.sb3, sort_keys=True)
        return [sys.executable, "-m", "benchmarks.speed", "--sb3-child", spec]

    def display(self) -> str:
        """The command as a user would type it (without the temporary output folder)."""
        if self.kind == "script":
            return shlex.join(["python", *self.argv])
        if self.kind == "cleanrl":
            return shlex.join(["../shared/anchors/cleanrl/run.sh", *self.argv])
        return shlex.join(["python", "-m", "benchmarks.speed", "--sb3-child", json.dumps(self.sb3)])


@dataclass(frozen=True)
class Budgets:
    """Step budgets of one benchmark run (full, or ``--quick`` for tests)."""

    dqn_cleanrl: tuple[int, int]  # (total steps, learning_starts)
    dqn_defaults: int | None  # None: the script's default (100k)
    sac: tuple[int, int]
    ppo: tuple[int, int, int]  # (num_envs, num_steps, total steps)


FULL = Budgets(
    dqn_cleanrl=(30_000, 10_000), dqn_defaults=None, sac=(3_000, 1_000), ppo=(8, 128, 8_192)
)
QUICK = Budgets(dqn_cleanrl=(1_200, 500), dqn_defaults=1_500, sac=(300, 150), ppo=(2, 64, 256))
DQN_DEFAULT_STEPS = 100_000  # cbd_dqn.py's --total-timesteps
SAC_ENVS = ("HalfCheetah-v5", "Humanoid-v5")
PPO_ENV = "ALE/Breakout-v5"

# SB3's DQN at the script's defaults: rl-baselines3-zoo's tuned CartPole DQN, the defaults of
# benchmarks/sb3_train.py (not imported: it loads cbd_wrappers, and the wall clock would show it).
SB3_DQN_ZOO: dict[str, Any] = {
    "learning_rate": 2.3e-3,
    "buffer_size": 100_000,
    "learning_starts": 1_000,
    "batch_size": 64,
    "gamma": 0.99,
    "target_update_interval": 10,
    "train_freq": 256,
    "gradient_steps": 128,
    "exploration_fraction": 0.16,
    "exploration_final_eps": 0.04,
    "net_arch": (256, 256),
}
# SB3's DQN at CleanRL's DQN settings.
SB3_DQN_CLEANRL = {
    "learning_rate": 2.5e-4,
    "buffer_size": 10_000,
    "batch_size": 128,
    "gamma": 0.99,
    "target_update_interval": 500,  # SB3 counts environment steps here
    "train_freq": 10,
    "gradient_steps": 1,
    "exploration_fraction": 0.5,
    "exploration_final_eps": 0.05,
    "net_arch": (120, 84),
}


def cleanrl_v4(env_id: str) -> str:
    """CleanRL's Gymnasium 0.29 has MuJoCo ids up to v4: ``Humanoid-v5`` -> ``Humanoid-v4``."""
    return re.sub(r"-v5$", "-v4", env_id)


def dqn_configs(b: Budgets) -> list[Config]:
    """cbd_dqn.py on CartPole-v1 at CleanRL's DQN settings and at its own defaults."""
    script, env = "cleanrl_cbd/cbd_dqn.py", ("--env-id", "CartPole-v1")
    steps, starts = b.dqn_cleanrl
    budget = ("--total-timesteps", str(steps), "--learning-starts", str(starts))
    # CleanRL's dqn.py defaults in the script's flags. The script counts its target period in
    # gradient steps: one per 10 env steps, so CleanRL's 500 env steps are 50.
    cleanrl_flags = (
        "--learning-rate 2.5e-4 --buffer-size 10000 --batch-size 128 --hidden-sizes 120 84"
        " --train-frequency 10 --gradient-steps 1 --target-network-frequency 50 --start-e 1"
        " --end-e 0.05 --exploration-fraction 0.5 --eval-every 0 --eval-episodes 1"
    )
    cleanrl = (*budget, *cleanrl_flags.split())
    sb3_kwargs = {**SB3_DQN_CLEANRL, "learning_starts": starts}
    sb3 = {"algo": "dqn", "env_id": "CartPole-v1", "steps": steps, "kwargs": sb3_kwargs}
    configs = [
        Config("dqn-cleanrl", "dqn", "cbd", (script, *cleanrl, "--cbd"), steps),
        Config("dqn-cleanrl", "dqn", "off", (script, *cleanrl, "--no-cbd"), steps),
        Config("dqn-cleanrl", "dqn", "sb3", steps=steps, sb3=sb3),
        Config("dqn-cleanrl", "dqn", "cleanrl", ("dqn.py", *env, *budget), steps),
    ]

    # Script defaults: nothing but the output folder (and, for --quick, the budget). SB3 runs
    # rl-baselines3-zoo's CartPole DQN (the script's defaults); CleanRL's dqn.py cannot take
    # several gradient steps per phase, so it runs its own defaults.
    steps = b.dqn_defaults or DQN_DEFAULT_STEPS
    budget = () if b.dqn_defaults is None else ("--total-timesteps", str(steps))
    # CleanRL prints SPS only once it learns: a quick budget must cross its learning_starts.
    clean = ("dqn.py", *env, "--total-timesteps", str(steps))
    clean += () if b.dqn_defaults is None else ("--learning-starts", str(starts))
    sb3 = {"algo": "dqn", "env_id": "CartPole-v1", "steps": steps, "kwargs": {}}
    return configs + [
        Config("dqn-defaults", "dqn", "cbd", (script, *budget), steps, tags=("main",)),
        Config("dqn-defaults", "dqn", "off", (script, *budget, "--no-cbd"), steps),
        Config("dqn-defaults", "dqn", "sb3", steps=steps, sb3=sb3),
        Config("dqn-defaults", "dqn", "cleanrl", clean, steps),
        # The same on torch's default threads (one per core): whether more than one helps.
        Config(
            "dqn-defaults-torch-threads", "dqn", "cbd", (script, *budget, "--threads", "0"), steps
        ),
    ]


def sac_configs(b: Budgets) -> list[Config]:
    """cbd_sac_continuous.py on HalfCheetah-v5 and Humanoid-v5 at a short budget."""
    steps, starts = b.sac
    configs = []
    for env_id in SAC_ENVS:
        setting = f"sac-{env_id}"
        budget = ("--total-timesteps", str(steps), "--learning-starts", str(starts))
        script = ("cleanrl_cbd/cbd_sac_continuous.py", "--env-id", env_id, *budget)
        script += ("--eval-episodes", "0")
        clean = ("sac_continuous_action.py", "--env-id", cleanrl_v4(env_id), *budget)
        kwargs = {"learning_starts": starts}
        sb3 = {"algo": "sac", "env_id": env_id, "steps": steps, "kwargs": kwargs}
        configs += [
            Config(setting, "sac", "cbd", (*script, "--cbd"), steps),
            Config(setting, "sac", "off", (*script, "--no-cbd"), steps),
            Config(setting, "sac", "sb3", steps=steps, sb3=sb3),
            Config(setting, "sac", "cleanrl", clean, steps),
        ]
    return configs


def ppo_configs(b: Budgets) -> list[Config]:
    """cbd_ppo_atari.py on Breakout at a short budget (CleanRL's ppo_atari.py is not anchored)."""
    n_envs, n_steps, steps = b.ppo
    flags = ("--env-id", PPO_ENV, "--num-envs", str(n_envs), "--num-steps", str(n_steps))
    script = ("cleanrl_cbd/cbd_ppo_atari.py", *flags, "--total-timesteps", str(steps))
    kwargs = {"n_envs": n_envs, "n_steps": n_steps}
    sb3 = {"algo": "ppo", "env_id": PPO_ENV, "steps": steps, "kwargs": kwargs}
    return [
        Config("ppo-Breakout", "ppo", "cbd", (*script, "--eval-episodes", "0", "--cbd"), steps),
        Config("ppo-Breakout", "ppo", "off", (*script, "--eval-episodes", "0", "--no-cbd"), steps),
        Config("ppo-Breakout", "ppo", "sb3", steps=steps, sb3=sb3),
    ]


def all_configs(quick: bool = False) -> list[Config]:
    """Every configuration, in the order of one round."""
    b = QUICK if quick else FULL
    return [*dqn_configs(b), *sac_configs(b), *ppo_configs(b)]


def goal_configs() -> set[str]:
    """The configurations that a goal reads: both sides of every ratio with a goal, and the
    main job (what ``--only goals`` runs)."""
    names = {MAIN_JOB}
    for spec in ratio_specs():
        if spec.goal is not None:
            names |= {spec.num, spec.den}
    return names


def select(configs: Iterable[Config], only: Sequence[str], anchors: bool = True) -> list[Config]:
    """Configurations whose group, setting, name or tag is in ``only`` (all when empty);
    ``goals`` names those of :func:`goal_configs`."""
    chosen, goals = [], goal_configs()
    for c in configs:
        names = {c.group, c.setting, c.name, *c.tags} | ({"goals"} if c.name in goals else set())
        if only and not names & set(only):
            continue
        if not anchors and c.impl in ("sb3", "cleanrl"):
            continue
        chosen.append(c)
    return chosen


# ---------------------------------------------------------------------------- one measurement
@dataclass
class Measurement:
    """One run of one configuration."""

    config: str
    repeat: int
    ok: bool
    wall_s: float
    sps: float | None = None
    """the program's own steps per second"""
    eval_return: float | None = None
    error: str | None = None


def last_number(text: str, pattern: str) -> float | None:
    """The last match of ``pattern``'s group 1 in ``text`` as a float (None if none).

    >>> last_number("SPS: 10\\nSPS: 12\\n", r"SPS: (\\d+)")
    12.0
    """
    matches = re.findall(pattern, text)
    return float(matches[-1]) if matches else None


def script_result(run_dir: str) -> tuple[float | None, float | None]:
    """(SPS, final eval return) of a script's run: the ``DONE`` summary, else ``metrics.jsonl``."""
    summary = read_done(run_dir) or {}
    sps, ret = summary.get(SPS_KEY), summary.get(EVAL_KEY)
    metrics = os.path.join(run_dir, METRICS_FILE)
    records = read_metrics(metrics) if os.path.exists(metrics) else []
    for record in reversed(records):
        if sps is None and SPS_KEY in record:
            sps = record[SPS_KEY]
        if ret is None and EVAL_KEY in record:
            ret = record[EVAL_KEY]
    as_float = lambda x: None if x is None or not math.isfinite(float(x)) else float(x)
    return as_float(sps), as_float(ret)


def child_result(text: str) -> dict[str, Any] | None:
    """The JSON an SB3 child printed after ``SPEED_RESULT``."""
    for line in reversed(text.splitlines()):
        if line.startswith(RESULT_PREFIX):
            return json.loads(line[len(RESULT_PREFIX) :])
    return None


def measure(
    config: Config, repeat: int, timeout: float, cleanrl_run: str = CLEANRL_RUN
) -> tuple[Measurement, str]:
    """Run ``config`` once in a fresh temporary output folder; return it and the output's tail."""
    out = tempfile.mkdtemp(prefix="cbd-speed-")
    log_path = os.path.join(out, "stdout.log")
    try:
        start = time.perf_counter()
        with open(log_path, "w", encoding="utf-8") as log:
            try:
                proc = subprocess.run(
                    config.command(out, cleanrl_run),
                    cwd=REPO_ROOT,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    timeout=timeout,
                    check=False,
                )
                code: int | str = proc.returncode
            except subprocess.TimeoutExpired:
                code = f"timeout after {timeout:.0f}s"
        wall = time.perf_counter() - start
        with open(log_path, encoding="utf-8", errors="replace") as fh:
            text = fh.read()
        result = Measurement(config.name, repeat, ok=code == 0, wall_s=wall)
        if config.kind == "script":
            run_dir = os.path.join(out, "run")
            result.sps, result.eval_return = script_result(run_dir)
            result.ok = result.ok and is_done(run_dir)
        elif config.kind == "cleanrl":
            result.sps = last_number(text, r"SPS: (\d+(?:\.\d+)?)")
        else:
            child = child_result(text)
            result.sps = None if child is None else float(child["sps"])
        if result.ok and result.sps is None:
            result.ok = False
        if not result.ok:
            result.error = f"exit {code}; no SPS found" if code == 0 else f"exit {code}"
        return result, text[-3000:]
    finally:
        shutil.rmtree(out, ignore_errors=True)


# ---------------------------------------------------------------------------- SB3 child
def sb3_model(spec: dict[str, Any]) -> Any:
    """An SB3 DQN (``cbd-dqn``: CBDDQN), SAC or PPO for ``spec`` (``algo``, ``env_id``,
    ``steps``, ``kwargs``)."""
    algo, env_id, kwargs = spec["algo"], spec["env_id"], dict(spec.get("kwargs", {}))
    seed = int(spec.get("seed", 1))
    if algo in ("dqn", "cbd-dqn"):
        from stable_baselines3.common.env_util import make_vec_env

        if algo == "dqn":
            from stable_baselines3 import DQN as algorithm
        else:
            from cbd_wrappers.sb3 import CBDDQN as algorithm

        dqn = {**SB3_DQN_ZOO, **kwargs}
        net_arch = list(dqn.pop("net_arch"))
        env = make_vec_env(env_id, n_envs=1, seed=seed)
        policy_kwargs = {"net_arch": net_arch}
        return algorithm(
            "MlpPolicy", env, policy_kwargs=policy_kwargs, seed=seed, device="cpu", **dqn
        )
    if algo == "sac":
        from stable_baselines3 import SAC
        from stable_baselines3.common.env_util import make_vec_env

        # CleanRL's SAC as far as SB3 goes (one learning rate, actor updated every step), as in
        # benchmarks/sb3_sac_reference.py.
        sac = dict(buffer_size=1_000_000, batch_size=256, tau=0.005, gamma=0.99, train_freq=1)
        sac |= dict(gradient_steps=1, ent_coef="auto", learning_rate=3e-4, **kwargs)
        env = make_vec_env(env_id, n_envs=1, seed=seed)
        policy_kwargs = {"net_arch": [256, 256]}
        return SAC("MlpPolicy", env, policy_kwargs=policy_kwargs, seed=seed, device="cpu", **sac)
    if algo == "ppo":
        import ale_py
        import gymnasium as gym
        from stable_baselines3 import PPO
        from stable_baselines3.common.env_util import make_atari_env
        from stable_baselines3.common.vec_env import VecFrameStack

        gym.register_envs(ale_py)
        n_envs, n_steps = int(kwargs.pop("n_envs", 8)), int(kwargs.pop("n_steps", 128))
        # v5 ids skip 4 frames themselves; SB3's AtariWrapper skips 4 more unless frameskip=1.
        env = make_atari_env(env_id, n_envs=n_envs, seed=seed, env_kwargs={"frameskip": 1})
        env = VecFrameStack(env, n_stack=4)
        lr = lambda progress: 2.5e-4 * progress  # annealed to 0, as CleanRL's PPO
        ppo = dict(n_steps=n_steps, batch_size=n_envs * n_steps // 4, n_epochs=4, learning_rate=lr)
        ppo |= dict(clip_range=0.1, ent_coef=0.01, vf_coef=0.5, max_grad_norm=0.5, gae_lambda=0.95)
        return PPO("CnnPolicy", env, seed=seed, device="cpu", verbose=0, **ppo, **kwargs)
    raise ValueError(f"unknown SB3 algorithm {algo!r} (dqn, cbd-dqn, sac or ppo)")


def sb3_child(spec: dict[str, Any]) -> dict[str, float]:
    """Build the model, time ``learn()`` and print ``SPEED_RESULT {"sps": ..., "learn_s": ...}``."""
    model = sb3_model(spec)
    start = time.perf_counter()
    model.learn(int(spec["steps"]))
    seconds = time.perf_counter() - start
    result = {"sps": model.num_timesteps / seconds, "learn_s": seconds}
    print(RESULT_PREFIX + json.dumps(result), flush=True)
    return result


# ---------------------------------------------------------------------------- CleanRL's venv
def prepare_cleanrl(run_sh: str, mujoco: bool = True, timeout: float = 3_600) -> tuple[bool, str]:
    """Make sure CleanRL's venv exists (``run.sh`` builds it on first use); (ready, message).

    With ``mujoco``, also the one package of Gymnasium 0.29's ``mujoco`` extra that ``run.sh``
    leaves out (``imageio``, imported by every MuJoCo env), installed into that venv with pip.
    """
    if not os.path.exists(run_sh):
        return False, f"CleanRL anchors skipped: {run_sh} does not exist"
    python = os.path.join(CLEANRL_VENV, "bin", "python")
    if not os.path.exists(os.path.join(CLEANRL_VENV, ".ok")):
        print(f"building CleanRL's venv in {CLEANRL_VENV} (once; a few minutes) ...", flush=True)
        cmd = [run_sh, "dqn.py", "--total-timesteps", "300", "--learning-starts", "100"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            return False, f"CleanRL anchors skipped: building its venv took over {timeout:.0f}s"
        if proc.returncode != 0:
            tail = (proc.stdout + proc.stderr).strip().splitlines()[-5:]
            return False, "CleanRL anchors skipped: its venv did not build: " + " | ".join(tail)
    if mujoco and subprocess.run([python, "-c", "import imageio"], check=False).returncode:
        pip = [python, "-m", "pip", "install", "-q", "imageio>=2.14.1"]
        if subprocess.run(pip, capture_output=True, timeout=timeout, check=False).returncode:
            return False, "CleanRL anchors skipped: imageio (for its MuJoCo envs) did not install"
    code = "import gymnasium, mujoco, numpy, sys, torch; print(sys.version.split()[0], "
    code += "torch.__version__, gymnasium.__version__, mujoco.__version__, numpy.__version__)"
    try:
        out = subprocess.run([python, "-c", code], capture_output=True, text=True, check=True)
        py, torch_v, gym_v, mj_v, np_v = out.stdout.split()
    except (OSError, subprocess.CalledProcessError, ValueError):
        return True, f"CleanRL's venv: {CLEANRL_VENV}"
    return True, (
        f"CleanRL's venv: Python {py}, torch {torch_v}, gymnasium {gym_v}, mujoco {mj_v}, "
        f"numpy {np_v}; its MuJoCo envs are the -v4 ids (Gymnasium 0.29 has no -v5)"
    )


# ---------------------------------------------------------------------------- statistics
def median(values: Iterable[float | None]) -> float:
    """The median of the finite values; NaN when there are none.

    >>> median([3.0, None, 1.0, 2.0])
    2.0
    """
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return statistics.median(finite) if finite else math.nan


def ratio(num: float, den: float) -> float:
    """``num / den``; NaN when either is missing or the denominator is not positive.

    >>> ratio(3.0, 2.0)
    1.5
    """
    if not (math.isfinite(num) and math.isfinite(den)) or den <= 0:
        return math.nan
    return num / den


def summarize(configs: Sequence[Config], runs: Sequence[Measurement]) -> dict[str, dict[str, Any]]:
    """Per configuration: every repeat and the medians of SPS, wall seconds and eval return."""
    table = {}
    for c in configs:
        mine = [m for m in runs if m.config == c.name]
        ok = [m for m in mine if m.ok]
        walls = [round(m.wall_s, 2) for m in ok]
        wall = median(walls)
        table[c.name] = {
            "sps": [m.sps for m in ok],
            "wall_s": walls,
            "median_sps": median(m.sps for m in ok),
            "median_wall_s": wall,
            "wall_sps": ratio(c.steps, wall),
            "median_eval_return": median(m.eval_return for m in ok),
            "failures": [m.error for m in mine if not m.ok],
        }
    return table


@dataclass(frozen=True)
class RatioSpec:
    """``num``'s median SPS over ``den``'s, with the goal it must reach (None: for information)."""

    num: str
    den: str
    goal: float | None
    label: str


def ratio_specs() -> list[RatioSpec]:
    """The ratios of the report and the issue's goals."""
    specs = []
    for setting, what in (
        ("dqn-cleanrl", "CleanRL's settings"),
        ("dqn-defaults", "script defaults"),
    ):
        specs += [
            RatioSpec(
                f"{setting}/cbd", f"{setting}/off", 0.95, f"cbd_dqn --cbd / --no-cbd, {what}"
            ),
            RatioSpec(
                f"{setting}/off",
                f"{setting}/cleanrl",
                1.0,
                f"cbd_dqn --no-cbd / CleanRL dqn.py, {what}",
            ),
            RatioSpec(
                f"{setting}/off", f"{setting}/sb3", None, f"cbd_dqn --no-cbd / SB3 DQN, {what}"
            ),
        ]
    specs.append(
        RatioSpec(
            "dqn-defaults-torch-threads/cbd",
            "dqn-defaults/cbd",
            None,
            "cbd_dqn --threads 0 (torch's default) / --threads 1 (the default), script defaults",
        )
    )
    for env_id in SAC_ENVS:
        s = f"sac-{env_id}"
        specs += [
            RatioSpec(f"{s}/cbd", f"{s}/off", 0.95, f"CBDSAC / SAC (--no-cbd), {env_id}"),
            RatioSpec(f"{s}/off", f"{s}/cleanrl", None, f"SAC (--no-cbd) / CleanRL SAC, {env_id}"),
            RatioSpec(f"{s}/off", f"{s}/sb3", None, f"SAC (--no-cbd) / SB3 SAC, {env_id}"),
        ]
    specs += [
        RatioSpec(
            "ppo-Breakout/cbd", "ppo-Breakout/off", 0.95, "CBDPPO / PPO (--no-cbd), Breakout"
        ),
        RatioSpec(
            "ppo-Breakout/off", "ppo-Breakout/sb3", None, "PPO (--no-cbd) / SB3 PPO, Breakout"
        ),
    ]
    return specs


def status(
    value: float, goal: float | None, at_least: bool = True, ci: tuple[float, float] | None = None
) -> str:
    """``met``, ``missed``, ``not shown`` (the CI holds the goal), ``n/a`` (no goal) or ``not
    measured``. With a CI the whole interval decides; without one (too few rounds) the value.

    >>> status(0.97, 0.95), status(0.9, 0.95), status(float("nan"), 0.95), status(1.2, None)
    ('met', 'missed', 'not measured', 'n/a')
    >>> status(0.97, 0.95, ci=(0.96, 0.99)), status(0.97, 0.95, ci=(0.93, 0.99))
    ('met', 'not shown')
    >>> status(70.0, 75.0, at_least=False, ci=(66.0, 77.0))
    'not shown'
    """
    if not math.isfinite(value):
        return "not measured"
    if goal is None:
        return "n/a"
    if ci is None:
        return "met" if (value >= goal if at_least else value <= goal) else "missed"
    low, high = ci
    if at_least:
        return "met" if low >= goal else "missed" if high < goal else "not shown"
    return "met" if high <= goal else "missed" if low > goal else "not shown"


def paired_sps(runs: Sequence[Measurement], num: str, den: str) -> tuple[list[float], list[float]]:
    """The SPS of ``num`` and of ``den`` in each round where both ran and reported one."""
    by_round: dict[int, dict[str, float]] = {}
    for m in runs:
        if m.ok and m.sps is not None and math.isfinite(m.sps) and m.config in (num, den):
            by_round.setdefault(m.repeat, {})[m.config] = float(m.sps)
    pairs = [r for _, r in sorted(by_round.items()) if len(r) == 2]
    return [r[num] for r in pairs], [r[den] for r in pairs]


def _ratio_of_medians(a: Any, b: Any, axis: int = -1) -> Any:
    return np.median(a, axis=axis) / np.median(b, axis=axis)


def rounds_ci(
    statistic: Any, *samples: Sequence[float], paired: bool = False
) -> tuple[float, float] | None:
    """The 95% CI of ``statistic`` over the rounds (:func:`benchmarks.core.stats.bootstrap_ci`);
    None below ``MIN_RUNS_FOR_CI`` rounds (no interval is printed as if it meant 95%)."""
    if len(samples[0]) < MIN_RUNS_FOR_CI:
        return None
    return bootstrap_ci(statistic, *samples, paired=paired)


def ratio_ci(num_sps: Sequence[float], den_sps: Sequence[float]) -> tuple[float, float] | None:
    """The CI of the ratio of median SPS, the rounds resampled in pairs (see :func:`rounds_ci`)."""
    return rounds_ci(_ratio_of_medians, num_sps, den_sps, paired=True)


def compute_ratios(
    summary: dict[str, dict[str, Any]], runs: Sequence[Measurement] = ()
) -> list[dict[str, Any]]:
    """Every ratio whose two configurations were run, from the medians of this run, with its
    paired-round CI where ``runs`` hold enough rounds of both (see :func:`ratio_ci`)."""
    rows = []
    for spec in ratio_specs():
        if spec.num not in summary or spec.den not in summary:
            continue
        num, den = summary[spec.num], summary[spec.den]
        value = ratio(num["median_sps"], den["median_sps"])
        num_sps, den_sps = paired_sps(runs, spec.num, spec.den)
        ci = ratio_ci(num_sps, den_sps) if math.isfinite(value) else None
        rows.append(
            {
                **asdict(spec),
                "ratio": value,
                "ci": ci,
                "n_rounds": len(num_sps),
                "wall_ratio": ratio(den["median_wall_s"], num["median_wall_s"]),
                "status": status(value, spec.goal, ci=ci),
            }
        )
    return rows


def main_job_goal(summary: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The main job's goal: median wall time <= 75 s; its final eval return beside it."""
    if MAIN_JOB not in summary:
        return None
    walls = summary[MAIN_JOB]["wall_s"]
    wall = summary[MAIN_JOB]["median_wall_s"]
    ci = rounds_ci(np.median, walls)
    return {
        "config": MAIN_JOB,
        "median_wall_s": wall,
        "ci": ci,
        "n_rounds": len(walls),
        "goal_s": MAIN_WALL_GOAL_S,
        "median_eval_return": summary[MAIN_JOB]["median_eval_return"],
        "status": status(wall, MAIN_WALL_GOAL_S, at_least=False, ci=ci),
    }


# ---------------------------------------------------------------------------- report
def machine_info() -> dict[str, Any]:
    """The commit, the machine and versions (:func:`benchmarks.core.provenance.machine`), torch's
    default thread count and the load average before the runs."""
    import torch

    return {
        "code": code_version(REPO_ROOT),
        **machine(),
        "torch_threads": torch.get_num_threads(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def _num(x: float | None, digits: int = 0) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:,.{digits}f}"


def _all(values: Sequence[float | None], digits: int = 0) -> str:
    return ", ".join(_num(v, digits) for v in values) or "none"


SETTINGS_NOTES = [
    "How the anchors match the scripts:",
    "",
    "- CartPole, CleanRL's settings: every program trains every 10 env steps with one batch of "
    "128 on a 120-84 MLP, lr 2.5e-4, buffer 10k, learning_starts 10k, target copy every 500 env "
    "steps (the script counts gradient steps: `--target-network-frequency 50`), ε 1 → 0.05 "
    "over half the run. CleanRL's loss is MSE without gradient clipping; the script's and SB3's "
    "are smooth L1 with clipping at 10.",
    "- CartPole, script defaults: SB3 runs rl-baselines3-zoo's CartPole DQN (the script's "
    "defaults: 128 gradient steps of 64 every 256 env steps, 256-256 MLP; SB3 copies the target "
    "every 10 env steps, the script once per phase). CleanRL's `dqn.py` cannot take several "
    "gradient steps per phase, so it runs its own defaults at the same budget: that ratio "
    "compares different workloads.",
    "- SAC: CleanRL's `sac_continuous_action.py` runs the MuJoCo -v4 ids in Gymnasium 0.29 "
    "(Humanoid-v4 observes 376 numbers, -v5 348). SB3's SAC has one learning rate (3e-4) and "
    "updates the actor every step, where CleanRL and the script use 3e-4 / 1e-3 and update the "
    "actor twice every second step; the same 256-256 networks, batch 256, one update per step.",
    "- PPO on Breakout: SB3's `make_atari_env` (AtariWrapper: no-ops, 4-frame skip, episodic "
    "life, FIRE on reset, 84×84, reward clipping; the game made with `frameskip=1`) and a "
    "4-frame stack; 4 epochs of 4 minibatches, lr 2.5e-4 annealed, clip 0.1. CleanRL's "
    "`ppo_atari.py` is not among the anchors.",
    "- The scripts run at their default of one torch intra-op thread (`--threads 1`; the "
    "`torch-threads` row passes `--threads 0`, torch's default of one per core); SB3 and "
    "CleanRL use torch's default threads, as they do for their users.",
]


def _ci_cell(row: dict[str, Any], digits: int) -> str:
    """``[low, high] (n)``, or why there is no interval."""
    n = row.get("n_rounds")
    if n is None:
        return ""
    ci = row.get("ci")
    if not ci or not all(isinstance(v, float) and math.isfinite(v) for v in ci):
        return f"no CI ({n} rounds)"
    return f"[{ci[0]:.{digits}f}, {ci[1]:.{digits}f}] ({n})"


def render_markdown(data: dict[str, Any]) -> str:
    """The report: machine, command, per-configuration speeds, ratios and goals, commands."""
    m = data["machine"]
    lines = [
        "# Speed: the scripts with CBD on and off, beside SB3 and CleanRL",
        "",
        f"- Date: {data['date']} ({_num(data.get('elapsed_s'))} s in all)",
        f"- Command: `{data['command']}`",
        f"- Code: commit {m.get('code', 'unknown')}",
        f"- Machine: {m['nproc']} usable cores ({m['cpu_count']} online), {m['cpu_model']}; "
        f"Python {m['python']}, torch {m['torch']} ({m['torch_threads']} threads by default), "
        f"numpy {m['numpy']}, gymnasium {m['gymnasium']}, stable-baselines3 "
        f"{m['stable-baselines3']}; load average before the runs {m['load_average']} (1, 5, 15 "
        "min; other work on the machine slows every number)",
        f"- Repeats: {data['repeats']}, interleaved (one round over every configuration per "
        "repeat, every other round in reverse order), one process at a time, default "
        "environment variables (no thread pinning).",
        "- **SPS** is each program's own: the scripts' `charts/SPS` (training loop, evaluation "
        "excluded), CleanRL's last `SPS: N`, SB3's steps over the seconds of `learn()`. "
        "**Ratios use the median SPS**; *wall* is the whole process (start-up, imports and final "
        "evaluation included), and the wall ratio is the inverse ratio of median wall seconds.",
        "- **CI**: a 95% percentile bootstrap of the SPS ratio (10,000 resamples, seed 0) with "
        "the rounds resampled in pairs (scipy's `bootstrap`, `paired=True`), so that what a round "
        "shares cancels; the main job's is that of its median wall seconds. With a CI a goal is "
        "*met* only when the whole interval clears it, *missed* when the whole interval falls "
        "short, and *not shown* otherwise. Below 5 rounds no CI is printed and the status reads "
        "the median alone.",
    ]
    if data["quick"]:
        lines.append("- **--quick**: tiny budgets for testing; these numbers mean nothing.")
    lines += [f"- {note}" for note in data["notes"]]
    lines += [
        "",
        "## Per configuration",
        "",
        "| configuration | program | steps | median SPS | SPS (all) | median wall s | wall (all) "
        "| steps / wall s | final eval return | failures |",
        "|---|---|---:|---:|---|---:|---|---:|---:|---|",
    ]
    for c in data["configs"]:
        s = data["summary"][c["name"]]
        lines.append(
            f"| {c['name']} | {IMPL_LABEL[c['impl']]} | {c['steps']:,} | {_num(s['median_sps'])} "
            f"| {_all(s['sps'])} | {_num(s['median_wall_s'], 1)} | {_all(s['wall_s'], 1)} "
            f"| {_num(s['wall_sps'])} | {_num(s['median_eval_return'], 1)} "
            f"| {'; '.join(s['failures']) or ''} |"
        )
    lines += [
        "",
        "## Ratios and goals",
        "",
        "| ratio | SPS ratio | 95% CI (rounds) | wall ratio | goal | status |",
        "|---|---:|---|---:|---:|---|",
    ]
    for r in data["ratios"]:
        goal = "" if r["goal"] is None else f">= {r['goal']:.2f}"
        lines.append(
            f"| {r['label']} | {_num(r['ratio'], 3)} | {_ci_cell(r, 3)} "
            f"| {_num(r['wall_ratio'], 3)} | {goal} | {r['status']} |"
        )
    main_goal = data.get("main_job")
    if main_goal is not None:
        lines.append(
            f"| main job `python cleanrl_cbd/cbd_dqn.py`: median wall s (final eval return "
            f"{_num(main_goal['median_eval_return'], 1)}) | | {_ci_cell(main_goal, 1)} "
            f"| {_num(main_goal['median_wall_s'], 1)} | <= {main_goal['goal_s']:.0f} s "
            f"| {main_goal['status']} |"
        )
    lines += ["", *SETTINGS_NOTES, ""]
    lines += [
        "## Commands",
        "",
    ]
    for c in data["configs"]:
        lines.append(f"- {c['name']}: `{c['display']}`")
    return "\n".join(lines) + "\n"


def finite_or_none(x: Any) -> Any:
    """``x`` with every NaN or infinity replaced by None, so the JSON is standard.

    >>> finite_or_none({"a": [1.0, float("nan")]})
    {'a': [1.0, None]}
    """
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_or_none(v) for v in x]
    return x


def write_outputs(
    data: dict[str, Any], out: str, render: Callable[[dict[str, Any]], str] = render_markdown
) -> str:
    """``out`` (markdown, by ``render``) and the raw data beside it (``.json``); returns the
    JSON's path."""
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    json_path = os.path.splitext(out)[0] + ".json"
    with open(out, "w", encoding="utf-8") as fh:
        fh.write(render(data))
    with open(json_path, "w", encoding="utf-8") as fh:
        json.dump(finite_or_none(data), fh, indent=2)
        fh.write("\n")
    return json_path


# ---------------------------------------------------------------------------- contention
CONTENTION_GOAL = 0.65  # each program beside a copy of itself keeps at least this much speed


def contention_configs(quick: bool = False) -> list[Config]:
    """What ``--contention`` runs alone and beside a second copy of itself: each script at its
    defaults (short budgets; evaluation off so that SPS is the training loop's), the SB3 CBDQN
    class, and plain SB3's DQN as the anchor that sets no threads."""
    dqn_steps = 2_000 if quick else 20_000
    sac_steps, sac_starts = (300, 150) if quick else (3_000, 1_000)
    ppo_steps = 256 if quick else 8_192
    sb3_steps = 1_500 if quick else 6_000
    dqn = ("cleanrl_cbd/cbd_dqn.py", "--total-timesteps", str(dqn_steps), "--eval-every", "0")
    sac = ("cleanrl_cbd/cbd_sac_continuous.py", "--env-id", "Humanoid-v5")
    sac += ("--total-timesteps", str(sac_steps), "--learning-starts", str(sac_starts))
    ppo = ("cleanrl_cbd/cbd_ppo_atari.py", "--env-id", PPO_ENV)
    ppo += ("--total-timesteps", str(ppo_steps), "--eval-episodes", "0")
    if quick:
        ppo += ("--num-envs", "2", "--num-steps", "64")
    sb3_kwargs = {"learning_starts": 500 if quick else 1_000}
    sb3 = {"algo": "dqn", "env_id": "CartPole-v1", "steps": sb3_steps, "kwargs": sb3_kwargs}
    cbd_sb3 = {**sb3, "algo": "cbd-dqn"}
    return [
        Config("contention-dqn", "contention", "cbd", dqn, dqn_steps),
        Config(
            "contention-sac-Humanoid-v5",
            "contention",
            "cbd",
            (*sac, "--eval-episodes", "0"),
            sac_steps,
        ),
        Config("contention-ppo-Breakout", "contention", "cbd", ppo, ppo_steps),
        Config(
            "contention-ppo-Breakout-torch-threads",
            "contention",
            "cbd",
            (*ppo, "--threads", "0"),
            ppo_steps,
        ),
        Config("contention-sb3-cbddqn", "contention", "sb3", steps=sb3_steps, sb3=cbd_sb3),
        Config("contention-sb3-dqn", "contention", "sb3", steps=sb3_steps, sb3=sb3),
    ]


def measure_beside_copy(
    config: Config, repeat: int, timeout: float
) -> list[tuple[Measurement, str]]:
    """Two copies of ``config`` started together, each in its own temporary folder."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = [pool.submit(measure, config, repeat, timeout) for _ in range(2)]
        return [f.result() for f in futures]


def run_contention(
    configs: Sequence[Config], repeats: int, timeout: float
) -> tuple[list[Measurement], list[Measurement]]:
    """Per round and configuration: one run alone, then two copies side by side. Returns (alone,
    beside) measurements; each pair's two copies share their repeat number."""
    alone: list[Measurement] = []
    beside: list[Measurement] = []
    for r in range(repeats):
        for c in round_order(configs, r):
            m, tail = measure(c, r, timeout)
            alone.append(m)
            print(f"[round {r}] {c.name} alone: {_num(m.sps)} SPS", flush=True)
            if not m.ok:
                print("  " + "\n  ".join(tail.strip().splitlines()[-8:]), flush=True)
            pair = measure_beside_copy(c, r, timeout)
            beside += [p for p, _ in pair]
            speeds = ", ".join(_num(p.sps) if p.ok else f"FAILED ({p.error})" for p, _ in pair)
            print(f"[round {r}] {c.name} beside a copy: {speeds} SPS", flush=True)
    return alone, beside


def contention_rows(
    configs: Sequence[Config], alone: Sequence[Measurement], beside: Sequence[Measurement]
) -> list[dict[str, Any]]:
    """Per configuration: median SPS alone and beside a copy (both copies of every round),
    their ratio, the slowest copy's ratio to its round's run alone, and the goal's status."""
    rows = []
    for c in configs:
        mine_alone = [m for m in alone if m.config == c.name]
        mine_beside = [m for m in beside if m.config == c.name]
        alone_sps = median(m.sps for m in mine_alone if m.ok)
        beside_sps = median(m.sps for m in mine_beside if m.ok)
        worst = []
        for m in mine_alone:
            copies = [p.sps for p in mine_beside if p.repeat == m.repeat]
            if m.ok and m.sps and copies and all(v is not None for v in copies):
                worst.append(min(float(v) for v in copies) / m.sps)
        # Plain SB3 and torch's default threads show what the defaults avoid; no goal.
        informative = ""
        if c.impl == "sb3" and "cbd" not in c.sb3["algo"]:
            informative = "n/a (anchor)"
        elif "--threads" in c.argv:
            informative = "n/a (not the default)"
        # Failed or timed-out copies count as a miss: they did not finish at any speed.
        failures = [m.error for m in (*mine_alone, *mine_beside) if not m.ok]
        value = ratio(beside_sps, alone_sps)
        rows.append(
            {
                "config": c.name,
                "display": c.display(),
                "steps": c.steps,
                "alone_sps": [m.sps for m in mine_alone],
                "beside_sps": [m.sps for m in mine_beside],
                "median_alone_sps": alone_sps,
                "median_beside_sps": beside_sps,
                "ratio": value,
                "worst_copy_ratio": min(worst) if worst else math.nan,
                "failures": failures,
                "goal": None if informative else CONTENTION_GOAL,
                "status": informative or ("missed" if failures else status(value, CONTENTION_GOAL)),
            }
        )
    return rows


def render_contention(data: dict[str, Any]) -> str:
    """The contention report: machine, method, and one row per configuration."""
    m = data["machine"]
    lines = [
        "# Speed beside a second copy: each program alone, then two copies at once",
        "",
        f"- Date: {data['date']} ({_num(data.get('elapsed_s'))} s in all)",
        f"- Command: `{data['command']}`",
        f"- Code: commit {m.get('code', 'unknown')}",
        f"- Machine: {m['nproc']} usable cores ({m['cpu_count']} online), {m['cpu_model']}; "
        f"Python {m['python']}, torch {m['torch']}, numpy {m['numpy']}, gymnasium "
        f"{m['gymnasium']}, stable-baselines3 {m['stable-baselines3']}; load average before "
        f"the runs {m['load_average']} (1, 5, 15 min)",
        f"- Rounds: {data['repeats']}. In each, every configuration runs once alone, then twice "
        "at the same time (two processes started together), with default environment variables "
        "and the programs' default threads (nothing pinned).",
        "- **SPS** is each program's own (the scripts' `charts/SPS`, SB3's steps over the "
        "seconds of `learn()`). *Beside / alone* is the median SPS of every copy over the median "
        "SPS alone; *slowest copy* is the lowest of one round's two copies over that round's run "
        f"alone. The goal is beside / alone >= {CONTENTION_GOAL}. Fewer than 5 rounds: no CI, "
        "and the status reads the median alone.",
    ]
    if data["quick"]:
        lines.append("- **--quick**: tiny budgets for testing; these numbers mean nothing.")
    lines += [
        "",
        "| program | steps | median SPS alone | median SPS beside a copy | beside / alone "
        "| slowest copy | goal | status |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in data["rows"]:
        goal = "" if r["goal"] is None else f">= {r['goal']:.2f}"
        failures = f" ({'; '.join(r['failures'])})" if r["failures"] else ""
        lines.append(
            f"| {r['config']} | {r['steps']:,} | {_num(r['median_alone_sps'])} "
            f"| {_num(r['median_beside_sps'])} | {_num(r['ratio'], 2)} "
            f"| {_num(r['worst_copy_ratio'], 2)} | {goal} | {r['status']}{failures} |"
        )
    lines += ["", "## Every run", ""]
    for r in data["rows"]:
        lines.append(
            f"- {r['config']}: alone {_all(r['alone_sps'])}; beside a copy "
            f"{_all(r['beside_sps'])} SPS"
        )
    lines += ["", "## Commands", ""]
    lines += [f"- {r['config']}: `{r['display']}`" for r in data["rows"]]
    return "\n".join(lines) + "\n"


def invocation(argv: list[str] | None) -> str:
    """The command line of this benchmark run, as a user would type it."""
    return shlex.join(
        ["python", "-m", "benchmarks.speed", *(sys.argv[1:] if argv is None else argv)]
    )


def contention_main(args: argparse.Namespace, argv: list[str] | None) -> int:
    """``--contention``: run :func:`contention_configs` and write the report to ``args.out``."""
    only = [name.strip() for name in args.only.split(",") if name.strip()]
    configs = contention_configs(args.quick)
    if only:
        configs = [c for c in configs if c.name in only or c.setting in only]
    if args.no_anchors:
        configs = [c for c in configs if c.impl != "sb3" or "cbd" in c.sb3["algo"]]
    if args.dry_run:
        for c in configs:
            print(f"{c.name}: {c.display()}")
        return 0
    machine = machine_info()
    started, start = datetime.datetime.now().astimezone(), time.perf_counter()
    alone, beside = run_contention(configs, args.repeats, args.timeout)
    data = {
        "date": started.isoformat(timespec="seconds"),
        "elapsed_s": round(time.perf_counter() - start, 1),
        "command": invocation(argv),
        "machine": machine,
        "quick": args.quick,
        "repeats": args.repeats,
        "rows": contention_rows(configs, alone, beside),
        "alone": [asdict(m) for m in alone],
        "beside": [asdict(m) for m in beside],
    }
    out = args.out if args.out != DEFAULT_OUT else CONTENTION_OUT
    json_path = write_outputs(data, out, render_contention)
    print(f"wrote {out} and {json_path}")
    return 0


# ---------------------------------------------------------------------------- main
def round_order(configs: Sequence[Config], r: int) -> list[Config]:
    """Round ``r``'s order: as listed in even rounds, reversed in odd ones. A run's speed depends
    on what ran just before it (a MuJoCo or Atari run leaves caches and the host's scheduler in
    another state than a CartPole run), so a fixed order would put the same configuration in the
    same place every round; reversing every other round balances the places of the
    configurations compared in a ratio, which sit next to each other."""
    return list(configs) if r % 2 == 0 else list(reversed(configs))


def run_benchmark(
    configs: Sequence[Config],
    repeats: int,
    timeout: float,
    cleanrl_run: str = CLEANRL_RUN,
) -> list[Measurement]:
    """``repeats`` rounds, each running every configuration once, one at a time (see
    :func:`round_order`)."""
    runs = []
    total = repeats * len(configs)
    for r in range(repeats):
        for c in round_order(configs, r):
            m, tail = measure(c, r, timeout, cleanrl_run)
            runs.append(m)
            state = f"SPS {_num(m.sps)}, wall {m.wall_s:.1f}s" if m.ok else f"FAILED ({m.error})"
            print(f"[{len(runs)}/{total}] {c.name}: {state}", flush=True)
            if not m.ok:
                print("  " + "\n  ".join(tail.strip().splitlines()[-8:]), flush=True)
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only",
        default="",
        help="comma-separated groups (dqn, sac, ppo, main, goals: what the goals read), settings "
        "(e.g. dqn-cleanrl, sac-Humanoid-v5) or configurations (e.g. dqn-cleanrl/cbd); "
        "default: all",
    )
    parser.add_argument("--repeats", type=int, default=3, help="rounds over all configurations")
    parser.add_argument("--quick", action="store_true", help="tiny budgets (for testing)")
    parser.add_argument("--out", default=DEFAULT_OUT, help="markdown report")
    parser.add_argument(
        "--contention",
        action="store_true",
        help=f"each script alone and beside a second copy of itself (report: {CONTENTION_OUT})",
    )
    parser.add_argument(
        "--no-anchors", action="store_true", help="only the scripts (no SB3/CleanRL)"
    )
    parser.add_argument("--cleanrl-run", default=CLEANRL_RUN, help="CleanRL's run.sh")
    parser.add_argument("--timeout", type=float, default=1_800, help="seconds per run")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    parser.add_argument("--sb3-child", metavar="SPEC", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.sb3_child:
        sb3_child(json.loads(args.sb3_child))
        return 0
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if args.contention:
        return contention_main(args, argv)
    only = [name.strip() for name in args.only.split(",") if name.strip()]
    configs = select(all_configs(args.quick), only, anchors=not args.no_anchors)
    if not configs:
        parser.error(f"--only {args.only!r} selects no configuration")
    if args.dry_run:
        for c in configs:
            print(f"{c.name}: {c.display()}")
        return 0

    notes = []
    if any(c.impl == "cleanrl" for c in configs):
        mujoco = any(c.impl == "cleanrl" and c.group == "sac" for c in configs)
        ready, message = prepare_cleanrl(args.cleanrl_run, mujoco)
        print(message, flush=True)
        notes.append(message)
        if not ready:
            configs = [c for c in configs if c.impl != "cleanrl"]
    if args.no_anchors:
        notes.append("--no-anchors: SB3 and CleanRL were not run")

    machine = machine_info()  # before the runs: its load average says how busy the machine was
    started, start = datetime.datetime.now().astimezone(), time.perf_counter()
    runs = run_benchmark(configs, args.repeats, args.timeout, args.cleanrl_run)
    summary = summarize(configs, runs)
    data = {
        "date": started.isoformat(timespec="seconds"),
        "elapsed_s": round(time.perf_counter() - start, 1),
        "command": invocation(argv),
        "machine": machine,
        "quick": args.quick,
        "repeats": args.repeats,
        "notes": notes,
        "configs": [
            {
                "name": c.name,
                "impl": c.impl,
                "kind": c.kind,
                "steps": c.steps,
                "display": c.display(),
            }
            for c in configs
        ],
        "runs": [asdict(m) for m in runs],
        "summary": summary,
        "ratios": compute_ratios(summary, runs),
        "main_job": main_job_goal(summary),
    }
    json_path = write_outputs(data, args.out)
    print(f"wrote {args.out} and {json_path}")
    return 0 if all(m.ok for m in runs) else 1


if __name__ == "__main__":
    # On SIGTERM too, the running child is killed and its temporary folder removed.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    sys.exit(main())
