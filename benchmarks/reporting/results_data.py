"""A suite's results as data: what the report reads from the run folders, published beside the
report so that the report can be rebuilt without them.

A run folder (``<runs-dir>/<suite>/<env>/<variant>/seed<k>/``) holds ``metrics.jsonl``,
``config.json``, ``command.json``, ``DONE``, ``provenance.json`` (runs of the current runner),
often ``beliefs.npz`` and, on the machine that made it, weights and TensorBoard events. The
report needs a small part of that. :func:`publish` writes it into the suite's results folder:

- ``curves.csv.gz``: every evaluation and every training-episode return, one row each, columns
  :data:`CURVE_COLUMNS`; ``kind`` is ``eval`` (``eval/episodic_return``) or ``train``
  (``charts/episodic_return``). Runs come in the suite's order (env, seed, variant, as the
  runner starts them); within a run the evaluations, then the training episodes, each in the
  order logged. A return is written as Python's shortest repr of the float, which reads back to
  the same float, so the rebuilt report is the same to the last digit. The gzip header has no
  name and ``mtime=0``: the same runs give the same bytes.
- ``manifest.json``: :data:`FORMAT` and :data:`FORMAT_VERSION`, the suite, the machine that read
  the folders (the report's fallback machine line), the curves file's SHA-256 and row count, and
  one entry per run: env, variant, seed, where its folder was, ``done`` and the ``DONE`` summary,
  the last logged SPS, the last ``perf/<section>_s`` timings, its config (``config.json``), its
  command (``command.json``), its provenance (``provenance.json``; for older runs what the folder
  holds, said to be "not recorded" where it holds nothing), the SHA-256 and size of every file in
  the folder, and a summary of its belief store (see :func:`belief_summary`).

:func:`read_published` reads both back into the :class:`RunResult` list the report works on.

Example:
    >>> import tempfile
    >>> run = RunResult("CartPole-v1", "CBDQ", 0, "/runs/tiny/CartPole-v1/cbdq/seed0",
    ...                 np.array([100, 200]), np.array([9.5, 20.0]), 1234.0, True,
    ...                 record={"config": {"seed": 0}})
    >>> out = tempfile.mkdtemp()
    >>> manifest = publish([run], "tiny", out, report_machine="2 CPU cores")
    >>> manifest["format"], manifest["version"], manifest["curves"]["rows"]
    ('cbd-rl-results', 1, 2)
    >>> [(r.final, r.sps, r.record["config"]) for r in read_published(out)[1]]
    [(20.0, 1234.0, {'seed': 0})]
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import json
import math
import os
from collections.abc import Iterable
from typing import Any

import numpy as np

from benchmarks.core.paths import REPO_ROOT
from benchmarks.run_folders import COMMAND_FILE, RunResult, load_run, read_json
from benchmarks.suites import Suite, get_suite
from cleanrl_cbd.utils.runlog import CONFIG_FILE, METRICS_FILE, PROVENANCE_FILE, read_done

FORMAT = "cbd-rl-results"
FORMAT_VERSION = 1
CURVES = "curves.csv.gz"
MANIFEST = "manifest.json"
CURVE_COLUMNS = ("env", "variant", "seed", "kind", "step", "return")
NOT_RECORDED = "not recorded"
# Versions an older run's config.json holds, where it predates provenance.json.
CONFIG_VERSIONS = ("torch", "gymnasium", "numpy", "stable-baselines3", "scikit-learn")


class PublishedDataError(RuntimeError):
    """Published data that cannot be read back, or run folders that contradict it."""


# ---------------------------------------------------------------------------- run folders


def shown_dir(path: str) -> str:
    """A run folder as reports name it: relative to the repository inside it, else absolute.

    Example:
        >>> shown_dir(os.path.join(REPO_ROOT, "benchmarks", "runs", "x"))
        'benchmarks/runs/x'
    """
    path = os.path.abspath(path)
    inside = path == REPO_ROOT or path.startswith(REPO_ROOT + os.sep)
    return os.path.relpath(path, REPO_ROOT) if inside else path


def file_hashes(run_dir: str) -> dict[str, dict[str, Any]]:
    """SHA-256 and size of every file under ``run_dir``, by path relative to it, sorted."""
    found = {}
    for root, dirs, files in os.walk(run_dir):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(root, name)
            digest = hashlib.sha256()
            with open(path, "rb") as fh:
                for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                    digest.update(block)
            rel = os.path.relpath(path, run_dir).replace(os.sep, "/")
            found[rel] = {"sha256": digest.hexdigest(), "bytes": os.path.getsize(path)}
    return dict(sorted(found.items()))


def run_provenance(run_dir: str, config: dict[str, Any] | None) -> dict[str, Any]:
    """What the folder says the run ran on: ``provenance.json`` (and any resume's), else the
    commit and versions its ``config.json`` holds, and "not recorded" for what it does not."""
    recorded = read_json(os.path.join(run_dir, PROVENANCE_FILE))
    resumes = sorted(name for name in os.listdir(run_dir) if name.startswith("provenance-resume-"))
    if recorded is not None:
        out = {"source": PROVENANCE_FILE, **recorded}
    else:
        config = config or {}
        out = {
            "source": NOT_RECORDED,
            "code": str(config.get("code", NOT_RECORDED)),
            "machine": NOT_RECORDED,
            "versions": {k: config[k] for k in CONFIG_VERSIONS if k in config},
            "note": "the run predates provenance.json; its folder records no machine"
            + ("" if "code" in config else " and no commit"),
        }
    if resumes:
        out["resumes"] = [read_json(os.path.join(run_dir, name)) for name in resumes]
    return out


def belief_summary(path: str) -> dict[str, Any]:
    """What the report draws from a saved store: for action frequencies, each used category's
    count and P_k(a); a Gaussian store (continuous actions) gives no figure, so only its kind;
    a file this code cannot read, its error (no figure either).

    Example (a store saved by the scripts' ``--save-model``):
        >>> import gymnasium as gym, tempfile
        >>> from cbd_wrappers import BeliefStore
        >>> store = BeliefStore(gym.spaces.Box(-1, 1, (2,)), gym.spaces.Discrete(2),
        ...                     n_categories=2, warmup=4, seed=0)
        >>> store.observe(np.zeros((4, 2), dtype=np.float32), np.zeros(4, dtype=np.int64))
        >>> path = os.path.join(tempfile.mkdtemp(), "beliefs.npz")
        >>> store.save(path)
        >>> summary = belief_summary(path)
        >>> summary["kind"], [c["count"] for c in summary["categories"]]
        ('frequency', [4])
    """
    from cbd_wrappers import BeliefStore  # the store's code (and scikit-learn) only here

    try:
        rows = BeliefStore.load(path).summary()
    except ValueError as err:  # the store's one error for a file it cannot read
        return {"kind": "unreadable", "error": str(err), "categories": []}
    if "probs" not in rows[0]:
        return {"kind": "gaussian", "categories": []}
    used = [
        {"category": int(r["category"]), "count": int(r["count"]), "probs": list(r["probs"])}
        for r in rows
        if r["count"] > 0
    ]
    return {"kind": "frequency", "categories": used}


def _number(value: float) -> float | None:
    """JSON has no NaN: a missing number is null."""
    return float(value) if math.isfinite(value) else None


def describe_run(result: RunResult) -> dict[str, Any]:
    """The manifest's entry of a run read from its folder (its curves go to curves.csv.gz)."""
    run_dir = result.run_dir
    config = read_json(os.path.join(run_dir, CONFIG_FILE))
    beliefs = os.path.join(run_dir, "beliefs.npz")
    return {
        "env": result.env_id,
        "variant": result.variant,
        "seed": result.seed,
        "run_dir": shown_dir(run_dir),
        "done": result.done,
        "done_summary": read_done(run_dir),
        "sps": _number(result.sps),
        "perf": result.perf,
        "n_eval": len(result.eval_returns),
        "n_train": len(result.train_returns),
        "config": config,
        "command": read_json(os.path.join(run_dir, COMMAND_FILE)),
        "provenance": run_provenance(run_dir, config),
        "files": file_hashes(run_dir),
        "beliefs": belief_summary(beliefs) if os.path.exists(beliefs) else None,
    }


def suite_order(suite: Suite) -> dict[tuple[str, str, int], int]:
    """Each declared (env, variant, seed)'s place in ``suite.runs()``."""
    return {(r.env.env_id, r.variant.name, r.seed): i for i, r in enumerate(suite.runs())}


def collect(suite: Suite, runs_dir: str, describe: bool = False) -> list[RunResult]:
    """Every finished run of the suite found under ``runs_dir``, in the suite's order;
    ``describe`` fills each one's manifest entry (``record``: hashes, config, beliefs)."""
    results = []
    for run in suite.runs():
        result = load_run(
            os.path.join(runs_dir, run.rel_dir), run.env.env_id, run.variant.name, run.seed
        )
        if result is not None and result.done:
            if describe:
                result.record = describe_run(result)
            results.append(result)
    return results


# ---------------------------------------------------------------------------- published data


def _curve_rows(results: Iterable[RunResult]) -> Iterable[list[Any]]:
    for r in results:
        for kind, steps, returns in (
            ("eval", r.eval_steps, r.eval_returns),
            ("train", r.train_steps, r.train_returns),
        ):
            for step, value in zip(steps.tolist(), returns.tolist(), strict=True):
                yield [r.env_id, r.variant, r.seed, kind, int(step), repr(float(value))]


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def curves_bytes(results: list[RunResult]) -> bytes:
    """``curves.csv.gz`` of the runs, byte for byte the same for the same runs."""
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(CURVE_COLUMNS)
    writer.writerows(_curve_rows(results))
    packed = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=packed, compresslevel=9, mtime=0) as gz:
        gz.write(text.getvalue().encode("utf-8"))
    return packed.getvalue()


def _entry(result: RunResult) -> dict[str, Any]:
    """A run's manifest entry; the curves' counts and SPS always from the run itself."""
    entry = dict(result.record)
    entry.update(
        env=result.env_id,
        variant=result.variant,
        seed=result.seed,
        run_dir=entry.get("run_dir", shown_dir(result.run_dir)),
        done=result.done,
        sps=_number(result.sps),
        perf=result.perf,
        n_eval=len(result.eval_returns),
        n_train=len(result.train_returns),
    )
    return entry


def publish(
    results: list[RunResult], suite_name: str, out_dir: str, report_machine: str
) -> dict[str, Any]:
    """Write ``curves.csv.gz`` and ``manifest.json`` of ``results`` into ``out_dir``; return the
    manifest. ``report_machine`` describes the machine that read the run folders: the report
    names it where the runs record none."""
    os.makedirs(out_dir, exist_ok=True)
    curves = curves_bytes(results)
    manifest = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "suite": suite_name,
        "report_machine": report_machine,
        "curves": {
            "file": CURVES,
            "sha256": _sha256(curves),
            "columns": list(CURVE_COLUMNS),
            "rows": sum(len(r.eval_returns) + len(r.train_returns) for r in results),
            "order": "runs in the suite's order; a run's evaluations, then its training "
            "episodes, each as logged",
        },
        "runs": [_entry(r) for r in results],
    }
    with open(os.path.join(out_dir, CURVES), "wb") as fh:
        fh.write(curves)
    with open(os.path.join(out_dir, MANIFEST), "w", encoding="utf-8") as fh:
        json.dump(manifest, fh, indent=1, ensure_ascii=False, allow_nan=False)
        fh.write("\n")
    return manifest


def has_published(data_dir: str) -> bool:
    """Whether ``data_dir`` holds a manifest (and so, published data)."""
    return os.path.exists(os.path.join(data_dir, MANIFEST))


def read_manifest(data_dir: str) -> dict[str, Any]:
    """The manifest in ``data_dir``, checked to be of the format this code reads."""
    manifest = read_json(os.path.join(data_dir, MANIFEST))
    if manifest is None:
        raise PublishedDataError(f"no {MANIFEST} in {data_dir}")
    if manifest.get("format") != FORMAT or manifest.get("version") != FORMAT_VERSION:
        raise PublishedDataError(
            f"{os.path.join(data_dir, MANIFEST)}: format {manifest.get('format')!r} version "
            f"{manifest.get('version')!r}; this code reads {FORMAT!r} version {FORMAT_VERSION}"
        )
    return manifest


def read_published(data_dir: str) -> tuple[dict[str, Any], list[RunResult]]:
    """The manifest and the runs of the data in ``data_dir``, in the manifest's order; the
    curves are checked against the manifest's SHA-256 and per-run counts."""
    manifest = read_manifest(data_dir)
    with open(os.path.join(data_dir, manifest["curves"]["file"]), "rb") as fh:
        packed = fh.read()
    if _sha256(packed) != manifest["curves"]["sha256"]:
        raise PublishedDataError(f"{data_dir}: {CURVES} does not match its manifest's SHA-256")
    curves: dict[tuple[str, str, int], dict[str, tuple[list[int], list[float]]]] = {}
    reader = csv.reader(io.StringIO(gzip.decompress(packed).decode("utf-8")))
    if tuple(next(reader)) != CURVE_COLUMNS:
        raise PublishedDataError(f"{data_dir}: {CURVES} columns are not {CURVE_COLUMNS}")
    for env, variant, seed, kind, step, value in reader:
        per_kind = curves.setdefault(
            (env, variant, int(seed)), {"eval": ([], []), "train": ([], [])}
        )
        per_kind[kind][0].append(int(step))
        per_kind[kind][1].append(float(value))
    results = []
    for entry in manifest["runs"]:
        key = (entry["env"], entry["variant"], int(entry["seed"]))
        per_kind = curves.get(key, {"eval": ([], []), "train": ([], [])})
        evals, train = per_kind["eval"], per_kind["train"]
        if (len(evals[0]), len(train[0])) != (entry["n_eval"], entry["n_train"]):
            raise PublishedDataError(f"{data_dir}: {key} has other curves than its manifest says")
        run_dir = entry["run_dir"]
        command = (entry.get("command") or {}).get("command", [])
        results.append(
            RunResult(
                env_id=key[0],
                variant=key[1],
                seed=key[2],
                run_dir=run_dir if os.path.isabs(run_dir) else os.path.join(REPO_ROOT, run_dir),
                eval_steps=np.array(evals[0], dtype=np.int64),
                eval_returns=np.array(evals[1], dtype=np.float64),
                sps=math.nan if entry["sps"] is None else float(entry["sps"]),
                done=bool(entry["done"]),
                command=list(command),
                train_steps=np.array(train[0], dtype=np.int64),
                train_returns=np.array(train[1], dtype=np.float64),
                perf={k: float(v) for k, v in entry["perf"].items()},
                record=entry,
            )
        )
    return manifest, results


def merge(published: list[RunResult], found: list[RunResult], suite: Suite) -> list[RunResult]:
    """The published runs with the folders' found runs in their place (and added), in the
    suite's order; runs the suite does not declare are left out. A found run whose
    ``metrics.jsonl`` differs from the one published is refused: a reported seed is run once
    (``benchmarks/PROTOCOL.md``), so its numbers cannot change under the same name."""
    order = suite_order(suite)
    by_key = {r.key: r for r in published if r.key in order}
    for r in found:
        old = by_key.get(r.key)
        old_hash = (old.record.get("files") or {}).get(METRICS_FILE) if old else None
        new_hash = (r.record.get("files") or {}).get(METRICS_FILE)
        if old_hash and new_hash and old_hash["sha256"] != new_hash["sha256"]:
            raise PublishedDataError(
                f"{r.run_dir}: its metrics.jsonl differs from the published run "
                f"{r.env_id} {r.variant} seed {r.seed} (SHA-256 {old_hash['sha256'][:12]}... "
                f"against {new_hash['sha256'][:12]}...); a reported seed is run once. Remove the "
                "published data to publish anew."
            )
        by_key[r.key] = r
    return sorted(by_key.values(), key=lambda r: order[r.key])


def published_runs(suite_name: str) -> set[tuple[str, str, int]]:
    """(env, variant, seed) of every finished run in the suite's committed data
    (``manifest.json`` in its results folder): a reported seed is run once, so these never run
    again, even on a clone without the raw run folders."""
    results_dir = get_suite(suite_name).results_dir
    if not results_dir or not has_published(os.path.join(REPO_ROOT, results_dir)):
        return set()
    manifest = read_manifest(os.path.join(REPO_ROOT, results_dir))
    return {(r["env"], r["variant"], int(r["seed"])) for r in manifest["runs"] if r["done"]}
