"""``model.pt`` files and ``--eval-only``.

A script's ``--save-model`` writes ``model.pt``: state dicts and a ``meta`` dict of plain data
(the env id and its ``--env-kwargs``, the architecture, the final β), loaded with
``torch.load(weights_only=True)``, so nothing is unpickled; the beliefs go to ``beliefs.npz``
beside it. ``--eval-only --load-model FILE`` evaluates the file on the env it names.

Example:
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = os.path.join(d, "model.pt")
    ...     torch.save({"net": {}, "meta": {"env_id": "CartPole-v1"}}, path)
    ...     file_meta(path)
    {'env_id': 'CartPole-v1'}
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

MODEL_FILE = "model.pt"
BELIEFS_FILE = "beliefs.npz"


def save_model(run_dir: str, model: dict[str, Any], store: Any = None) -> str:
    """Write ``model.pt`` (state dicts and a ``meta`` dict of plain data) and, with a belief
    store, ``beliefs.npz`` (every executed pair credited first); returns the path of
    ``model.pt``."""
    path = os.path.join(run_dir, MODEL_FILE)
    torch.save(dict(model), path)
    if store is not None:
        store.save(os.path.join(run_dir, BELIEFS_FILE))
    print(f"model saved to {path}")
    return path


def load_model_file(path: str, required: Iterable[str], script: str) -> dict[str, Any]:
    """Read a ``model.pt`` of ``script`` (tensors and plain data only: no pickle).

    A missing file, a file torch cannot read and a file of another script each raise
    ``ValueError`` with one line that names the problem.
    """
    if not os.path.isfile(path):
        raise ValueError(f"--load-model {path!r}: no such file")
    try:
        model = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt or foreign files
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"--load-model {path!r} is not a {script} model.pt ({first})") from None
    missing = [key for key in required if not isinstance(model, dict) or key not in model]
    if missing:
        raise ValueError(
            f"--load-model {path!r} is not a {script} model.pt (missing {', '.join(missing)})"
        )
    return model


def meta_of(model: dict[str, Any]) -> dict[str, Any]:
    """The file's ``meta`` (empty for files written before it existed)."""
    meta = model.get("meta", {})
    return dict(meta) if isinstance(meta, dict) else {}


def file_meta(path: str) -> dict[str, Any]:
    """The ``meta`` of a ``model.pt``; empty when there is none or the file cannot be read (the
    checks of :func:`load_model_file` report that)."""
    try:
        model = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # torch raises several types for corrupt or foreign files
        return {}
    return meta_of(model) if isinstance(model, dict) else {}


def check_model(args: Any, required: Iterable[str], script: str) -> dict[str, Any]:
    """``--load-model``'s file is a model of ``script`` and of ``--env-id``; returns it."""
    model = load_model_file(str(args.load_model), required, script)
    env_id = meta_of(model).get("env_id")
    if env_id is not None and env_id != args.env_id:
        raise ValueError(
            f"--env-id {args.env_id} differs from the env of --load-model {args.load_model!r} "
            f"({env_id}): leave --env-id out to evaluate on {env_id}"
        )
    return model


def read_for_eval(
    args: Any, required: Iterable[str], script: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The model to evaluate and its meta; says on stdout which file and env it evaluates."""
    model = check_model(args, required, script)
    meta = meta_of(model)
    source = "from the model file" if "env_id" in meta else "(--env-id: the file names no env)"
    print(f"evaluating {args.load_model} on {args.env_id} {source}")
    return model, meta


def beliefs_beside(model_path: str, envs: Any) -> Any:
    """The ``BeliefStore`` saved beside ``model_path`` (``beliefs.npz``), for the spaces of the
    vector env ``envs``; None if the run had none (``--no-cbd``). Evaluation only looks priors
    up, so it changes nothing in it."""
    from cbd_wrappers.store import BeliefStore

    path = os.path.join(os.path.dirname(os.path.abspath(model_path)), BELIEFS_FILE)
    if not os.path.isfile(path):
        return None
    return BeliefStore.load(path, envs.single_observation_space, envs.single_action_space)


def write_eval_only(args: Any, default_name: str, returns: Any) -> dict[str, Any]:
    """``--eval-only``'s result: ``<output dir>/<run name>/eval.json`` (``default_name`` unless
    ``--run-name``) with the mean and every episode's return, and its summary line.

    Example:
        >>> import tempfile
        >>> from types import SimpleNamespace
        >>> with tempfile.TemporaryDirectory() as d:
        ...     args = SimpleNamespace(output_dir=d, run_name=None)
        ...     write_eval_only(args, "ev", np.array([1.0, 3.0]))["eval/episodic_return"]
        ev: eval/episodic_return=2.00 ± 1.00
        2.0
    """
    run_dir = os.path.join(args.output_dir, args.run_name or default_name)
    os.makedirs(run_dir, exist_ok=True)
    summary = {
        "eval/episodic_return": float(np.mean(returns)),
        "returns": np.asarray(returns).tolist(),
    }
    with open(os.path.join(run_dir, "eval.json"), "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
    name = args.run_name or default_name
    print(f"{name}: eval/episodic_return={np.mean(returns):.2f} ± {np.std(returns):.2f}")
    return summary
