"""The report's account of a fair suite's tuning: what each variant ran, and how it was chosen.

PROTOCOL.md's wording rule asks every fair report to state the exact commands, that every tuned
variant had the same number of trials, and which variants searched a larger space. This module
writes that section from the exported configurations (``benchmarks/tuned/<env>/<variant>.json``)
and the suite's own definition, so the report cannot drift from what the runner ran.

Example:
    >>> own_knobs("CBDQ"), own_knobs("DQN")
    (['beta_final', 'beta_fraction', 'n_categories', 'smoothing', 'temperature_start'], [])
"""

from __future__ import annotations

import os
import shlex
from typing import Any

from benchmarks.spaces import own_knobs
from benchmarks.suites import (
    TUNED_DIR,
    Run,
    Suite,
    TunedConfigError,
    load_tuned,
    resolve_tuned,
)


def _config_cell(flags: dict[str, Any]) -> str:
    def value(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, list | tuple):
            return "×".join(map(str, v))
        return str(v)

    return ", ".join(f"{name} {value(v)}" for name, v in flags.items())


def tuned_section(suite: Suite, envs: list[str], root: str = TUNED_DIR) -> list[str]:
    """Markdown lines: per env, each variant's configuration, its study and its command."""
    tuned = [v for v in suite.variants if v.tuned_from == v.name]
    larger = [(v.name, own_knobs(v.name)) for v in tuned]
    larger = [(name, knobs) for name, knobs in larger if knobs]
    lines = [
        "## Tuned configurations",
        "",
        f"Every tuned variant ({', '.join(v.name for v in tuned)}) runs the best trial of its "
        "own Optuna study, exported to `benchmarks/tuned/<env>/<variant>.json`; the studies of "
        "one env have the same number of trials, seeds and budget (the columns below). The "
        "variants with knobs of their own searched a larger space with those same trials: "
        + "; ".join(f"{name} ({', '.join(knobs)})" for name, knobs in larger)
        + ". The others searched the shared space only. An ablation is not tuned: it runs its "
        "source's configuration with the one change named in its row.",
        "",
    ]
    first_runs: dict[tuple[str, str], Run] = {}
    for run in suite.runs():
        first_runs.setdefault((run.env.env_id, run.variant.name), run)
    for env in envs:
        lines += [
            f"### {env}",
            "",
            "| Variant | Source | Trials | Tuning seeds | Tuning budget | Tuning AUC | Flags |",
            "|---|---|---:|---|---:|---:|---|",
        ]
        commands = []
        for variant in suite.variants:
            run = first_runs[(env, variant.name)]
            try:
                data = load_tuned(env, variant.tuned_from, root)
                run = resolve_tuned(run, root, data=data)
            except TunedConfigError as err:
                lines.append(f"| {variant.name} | missing: {err} | | | | | |")
                continue
            if variant.tuned_from == variant.name:
                seeds = ", ".join(map(str, data.get("seeds", [])))
                best = float(data.get("best_value", float("nan")))
                study = f"{data.get('complete_trials', '?')} | {seeds} | "
                study += f"{data.get('total_timesteps', 0):,} | {best:.2f}"
                flags = _config_cell(data["flags"])
                lines.append(f"| {variant.name} | own study | {study} | {flags} |")
            else:  # an ablation: its source's configuration and its one change, not tuned
                changed = ", ".join(f"{k} {v}" for k, v in variant.overrides)
                source = suite.variant(variant.tuned_from).args
                own = variant.args
                if own[: len(source)] == source:  # the flags it adds to its source's
                    own = own[len(source) :]
                extra = " ".join(own)
                change = ", ".join(x for x in (changed, extra) if x)
                lines.append(
                    f"| {variant.name} | {variant.tuned_from}'s configuration | – | – | – | – | "
                    f"{change} |"
                )
            # The runner's own layout, so a suite with its own runs_dir shows where it ran.
            out = os.path.dirname(os.path.join(suite.runs_dir, run.rel_dir))
            command = run.command("python", out)
            command[command.index("--seed") + 1] = "SEED"
            command[command.index("--run-name") + 1] = "seedSEED"
            commands.append(shlex.join(command))
        lines += [
            "",
            f"Commands (SEED is each of {suite.seeds[0]}–{suite.seeds[-1]}; "
            "`python -m benchmarks.run` runs them with `OMP_NUM_THREADS=1`, two at a time):",
            "",
            "```",
            *commands,
            "```",
            "",
        ]
    return lines
