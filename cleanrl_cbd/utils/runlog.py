"""The run-folder contract: what a script writes into ``<output dir>/<run name>/`` and how anything
else (the benchmark runner, reports, a user's notebook) reads it back. One module holds both sides,
so a file name or a key is spelled once.

A run folder holds:

* ``config.json`` (:data:`CONFIG_FILE`): the run's flags and a few versions, written first;
* ``metrics.jsonl`` (:data:`METRICS_FILE`): one JSON object per line, each with the env step
  (:data:`STEP_KEY`) and any of the TensorBoard keys, e.g. :data:`TRAIN_KEY` (one line per finished
  episode), :data:`EVAL_KEY`, :data:`SPS_KEY`, :data:`FINAL_KEY` (true on the last evaluation) and
  wall-clock timings under :data:`PERF_PREFIX`;
* ``DONE`` (:data:`DONE_FILE`): written last, when the run has finished, one JSON object of the
  schema :data:`DONE_KEYS`: ``{"global_step": int, "eval/episodic_return": float | null,
  "charts/SPS": float}``. Older runs (and ``benchmarks/sb3_train.py``) wrote the text ``done``, or
  JSON without some keys: both still read as finished, the unknown numbers as None;
* ``provenance.json`` (:data:`PROVENANCE_FILE`): written by the benchmark runner, not here.

Example:
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as run_dir:
    ...     _ = write_config(run_dir, {"seed": 1})
    ...     with open(os.path.join(run_dir, METRICS_FILE), "w") as fh:
    ...         _ = fh.write('{"step": 10, "charts/SPS": 100}\\n{"step": 2')  # killed mid-line
    ...     before = is_done(run_dir)
    ...     _ = write_done(run_dir, 10, float("nan"), 100.0)
    ...     before, read_metrics(run_dir), read_config(run_dir)["seed"], is_done(run_dir)
    (False, [{'step': 10, 'charts/SPS': 100}], 1, True)
    >>> done_summary(10, float("nan"), 100.0)
    {'global_step': 10, 'eval/episodic_return': None, 'charts/SPS': 100.0}
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import asdict, is_dataclass
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from cleanrl_cbd.utils.progress import summary_line

if TYPE_CHECKING:
    import torch

    from cbd_wrappers.store import BeliefStore

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.json"
DONE_FILE = "DONE"
PROVENANCE_FILE = "provenance.json"

STEP_KEY = "step"
EVAL_KEY = "eval/episodic_return"
TRAIN_KEY = "charts/episodic_return"
SPS_KEY = "charts/SPS"
FINAL_KEY = "final"
PERF_PREFIX = "perf/"
GLOBAL_STEP_KEY = "global_step"

LEGACY_DONE_TEXT = "done"
"""What ``DONE`` held before it was a JSON summary (``benchmarks/sb3_train.py`` still writes it)."""

DONE_KEYS = (GLOBAL_STEP_KEY, EVAL_KEY, SPS_KEY)
"""The keys of the ``DONE`` summary, in order."""

Done = TypedDict(
    "Done",
    {"global_step": int | None, "eval/episodic_return": float | None, "charts/SPS": float | None},
)
"""The ``DONE`` summary as :func:`read_done` returns it: None for what the file does not say."""

RunResult = TypedDict(
    "RunResult",
    {
        "run_dir": str,
        "global_step": int,
        "eval/episodic_return": float,
        "charts/SPS": float,
        "eval_returns": "list[float]",
        "gradient_steps": int,
        "beta": float,
        "agent": "torch.nn.Module",
        "store": "BeliefStore | None",
    },
)
"""What every script's ``main()`` returns: the run folder, the ``DONE`` numbers (the mean final
evaluation return is NaN when there was none), each final evaluation episode's return, the number
of gradient steps, the final β (0 without CBD), the trained policy network (DQN's Q-network, SAC's
actor, PPO's actor-critic) and the belief store (None with ``--no-cbd``)."""


def _finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


# ---------------------------------------------------------------- writers


class MetricLogger:
    """Each record goes to TensorBoard (numbers only) and as one JSON line to ``metrics.jsonl``.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     logger = MetricLogger(d)
        ...     logger.log(10, {"charts/SPS": 100})
        ...     logger.close()
        ...     open(os.path.join(d, METRICS_FILE)).read().strip()
        '{"step": 10, "charts/SPS": 100}'
    """

    def __init__(
        self,
        run_dir: str,
        hyperparameters: Mapping[str, Any] | None = None,
        purge_step: int | None = None,
        truncate_at: int | None = None,
    ) -> None:
        """``purge_step`` and ``truncate_at`` resume a run: TensorBoard drops the events from
        ``purge_step`` on and ``metrics.jsonl`` is cut back to ``truncate_at`` bytes."""
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(run_dir, purge_step=purge_step)
        if hyperparameters:
            rows = "\n".join(f"|{k}|{v}|" for k, v in hyperparameters.items())
            self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + rows)
        path = os.path.join(run_dir, METRICS_FILE)
        if truncate_at is not None:
            if not os.path.isfile(path) or os.path.getsize(path) < truncate_at:
                raise ValueError(f"{path} is shorter than the checkpoint's position {truncate_at}")
            os.truncate(path, truncate_at)
        self.file = open(path, "a", encoding="utf-8")  # noqa: SIM115

    def sync(self) -> int:
        """Flush both logs to disk; returns the byte offset of ``metrics.jsonl`` (a checkpoint's
        metric position)."""
        self.file.flush()
        os.fsync(self.file.fileno())
        self.writer.flush()
        return self.file.tell()

    def log(self, step: int, values: Mapping[str, Any]) -> None:
        for key, value in values.items():
            if isinstance(value, int | float | np.number) and not isinstance(value, bool):
                self.writer.add_scalar(key, value, step)
        record = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in values.items()}
        self.file.write(json.dumps({STEP_KEY: int(step), **record}) + "\n")

    def close(self) -> None:
        self.file.close()
        self.writer.close()


def write_config(run_dir: str, config: Mapping[str, Any]) -> str:
    """Write ``config.json`` (indented JSON; tuples become lists); returns its path."""
    path = os.path.join(run_dir, CONFIG_FILE)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(dict(config), fh, indent=2, default=str)
    return path


def done_summary(global_step: int, eval_return: float | None, sps: float) -> Done:
    """The ``DONE`` schema: a non-finite evaluation return (no evaluation) is None.

    Example:
        >>> done_summary(100, float("nan"), 12.5)
        {'global_step': 100, 'eval/episodic_return': None, 'charts/SPS': 12.5}
    """
    return {
        GLOBAL_STEP_KEY: int(global_step),
        EVAL_KEY: _finite_or_none(eval_return),
        SPS_KEY: float(sps),
    }


def write_done(run_dir: str, global_step: int, eval_return: float | None, sps: float) -> Done:
    """Write the ``DONE`` marker, the last file of a finished run; returns its summary."""
    summary = done_summary(global_step, eval_return, sps)
    with open(os.path.join(run_dir, DONE_FILE), "w", encoding="utf-8") as fh:
        fh.write(json.dumps(summary) + "\n")
    return summary


# ---------------------------------------------------------------- readers


def _metrics_path(path_or_dir: str | os.PathLike[str]) -> str:
    path = os.fspath(path_or_dir)
    return os.path.join(path, METRICS_FILE) if os.path.isdir(path) else path


def read_metrics(path_or_dir: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The records of a ``metrics.jsonl`` (its path or its run folder), in order. A line that is
    not JSON, such as the torn last line of a killed run, is left out."""
    records = []
    with open(_metrics_path(path_or_dir), encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(record, dict):
                records.append(record)
    return records


def read_config(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The run's ``config.json``."""
    with open(os.path.join(os.fspath(run_dir), CONFIG_FILE), encoding="utf-8") as fh:
        return dict(json.load(fh))


def is_done(run_dir: str | os.PathLike[str]) -> bool:
    """Whether the run has finished: its ``DONE`` marker exists, whatever it holds."""
    return os.path.isfile(os.path.join(os.fspath(run_dir), DONE_FILE))


def read_done(run_dir: str | os.PathLike[str]) -> Done | None:
    """The ``DONE`` summary; None when the run has not finished. A marker that is not a JSON
    object (the legacy text ``done``) or lacks a key still says the run finished: its unknown
    numbers are None.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = open(os.path.join(d, DONE_FILE), "w").write("done\\n")
        ...     read_done(d)
        {'global_step': None, 'eval/episodic_return': None, 'charts/SPS': None}
    """
    path = os.path.join(os.fspath(run_dir), DONE_FILE)
    if not os.path.isfile(path):
        return None
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    try:
        saved = json.loads(text)
    except json.JSONDecodeError:
        saved = None
    if not isinstance(saved, dict):
        saved = {}
    step = saved.get(GLOBAL_STEP_KEY)
    return {
        GLOBAL_STEP_KEY: step if isinstance(step, int) and not isinstance(step, bool) else None,
        EVAL_KEY: _finite_or_none(saved.get(EVAL_KEY)),
        SPS_KEY: _finite_or_none(saved.get(SPS_KEY)),
    }


# ---------------------------------------------------------------- a script's run folder


def default_run_name(env_id: str, variant: str, seed: int) -> str:
    """``<env>__<variant>__<seed>__<unix time>``, the folder name when ``--run-name`` is not given
    (a ``/`` in the id becomes ``-``).

    Example:
        >>> default_run_name("ALE/Breakout-v5", "cbdppo", 1).rsplit("__", 1)[0]
        'ALE-Breakout-v5__cbdppo__1'
    """
    return f"{env_id.replace('/', '-')}__{variant}__{seed}__{int(time.time())}"


def start_run(
    args: Any, default_name: str, extra_config: Mapping[str, Any] | None = None
) -> tuple[str, MetricLogger]:
    """Create ``<output_dir>/<run_name>`` with its ``config.json`` (the flags, the versions and
    ``extra_config``), start wandb with ``--track``; returns (run folder, metric logger).

    With ``--resume`` the folder is the run's own, its ``config.json`` stays as it was written and
    ``metrics.jsonl`` is cut back to the checkpoint's position.
    """
    config = asdict(args) if is_dataclass(args) else dict(vars(args))
    if getattr(args, "resume", None):
        from cleanrl_cbd.utils import checkpoint

        run_dir = args.resume
        manifest = checkpoint.read_manifest(run_dir, None)
        offset = manifest["metrics_offset"]
        return run_dir, MetricLogger(run_dir, None, int(manifest["step"]), offset)
    import gymnasium
    import torch

    run_name = args.run_name or default_name
    run_dir = os.path.join(args.output_dir, run_name)
    try:
        os.makedirs(run_dir, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create the run folder {run_dir!r}: {exc.strerror}") from None
    versions = {"torch": torch.__version__, "gymnasium": gymnasium.__version__}
    write_config(run_dir, {**config, "run_name": run_name, **versions, **dict(extra_config or {})})
    if args.track:
        try:
            import wandb
        except ImportError as exc:
            raise ImportError('--track needs wandb: pip install "cbd-rl[wandb]"') from exc
        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=config,
            name=run_name,
            save_code=True,
        )
    return run_dir, MetricLogger(run_dir, config)


def finish_run(
    run_dir: str, global_step: int, eval_return: float | None, sps: float, track: bool = False
) -> Done:
    """Write ``DONE`` (the benchmark runner counts a run as finished only then), print the run's
    summary line and end wandb's run; returns the ``DONE`` summary."""
    summary = write_done(run_dir, global_step, eval_return, sps)
    print(summary_line(run_dir, summary), flush=True)
    if track:
        import wandb

        wandb.finish()
    return summary
