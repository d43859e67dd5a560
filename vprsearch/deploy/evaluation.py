"""Evaluate a deployed model on a whole folder: ``evaluate_model`` and what ``vprsearch evaluate`` prints.

``evaluate_model(model, data, format)`` encodes the database and the queries of a whole
folder (every frame: split fractions (0, 0, 1), no gap; ``synthetic``: its test split)
and reports Recall@1/5/10/20, AUC-PR, precision at recall 0..100 %, timings and storage
(definitions in ``vprsearch.vpr.evaluate``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..fileio import atomic_write_text, json_clean
from ..vpr.evaluate import RECALL_LEVELS, RECALL_NS, evaluate_retrieval
from .eval_sets import load_eval_set
from .model import DeployedModel, DeployError, _check_code, check_device, load_model


def _as_model(model: DeployedModel | dict | str | os.PathLike) -> tuple[DeployedModel, dict]:
    """The model to evaluate and where it came from (recorded in the result)."""
    if isinstance(model, DeployedModel):
        return model, {"model": str(model.path) if model.path else None}
    if isinstance(model, dict):  # a trial record (vprsearch.deploy.records)
        return load_model(model["model_file"]), {
            "model": str(model["model_file"]),
            "run_dir": str(model["run_dir"]),
            "trial": int(model["number"]),
            "run_value": model.get("value"),
        }
    return load_model(model), {"model": str(Path(model))}


def evaluate_model(
    model: DeployedModel | dict | str | os.PathLike,
    data_path: str | os.PathLike | None,
    data_format: str,
    queries: str | Sequence[str] | None = None,
    database: str | None = None,
    tolerance: float | None = None,
    *,
    code: str | None = None,
    seed: int = 0,
    data_options: dict | None = None,
    device: str | None = None,
) -> dict:
    """Recall@1/5/10/20, AUC-PR, P@R, timings and counts of a model on a whole folder.

    ``model``: a :class:`DeployedModel`, a model file, or a trial record
    (``vprsearch.deploy.records``; ``vprsearch.deploy.evaluate_model`` also takes a run
    folder). ``code`` overrides the trial's descriptor code. ``device``
    (``auto``, ``cpu``, ``cuda``, ``cuda:N``, ``mps``): the images are encoded there,
    the search runs with faiss on the host; recorded as ``"device"``. Returns a
    JSON-strict dict.
    """
    dev = check_device(device)
    dm, where = _as_model(model)
    code = _check_code(code or dm.code)
    ev, info = load_eval_set(data_path, data_format, dm.image_size, queries, database, tolerance, seed, data_options)
    res = _timed_retrieval(dm, ev, code, dev)
    out: dict[str, Any] = {
        **{f"recall@{n}": res[f"recall@{n}"] for n in RECALL_NS},
        "auc_pr": res["auc_pr"],
        "auc_pr_trapezoid": res["auc_pr_trapezoid"],
        "precision_at_recall": {str(k): res["precision_at_recall"][k] for k in RECALL_LEVELS},
        "extended_precision": res["extended_precision"],
        "encoding_ms_per_image": res["encoding_ms_per_image"],
        "matching_ms_per_query": res["matching_ms_per_query"],
        "bytes_per_descriptor": res["bytes_per_descriptor"],
        "descriptor_dim": res["descriptor_dim"],
        "num_database": res["num_database"],
        "num_queries": res["num_queries"],
        "num_queries_without_positives": res["num_queries_without_positives"],
        "dropped_queries": int(info.get("dropped_queries", 0)),
        "code": code,
        "minkowski_p": res["minkowski_p"],
        "image_size": list(dm.image_size),
        "data": {
            "path": None if data_path is None else str(data_path),
            "format": data_format,
            **{k: v for k, v in info.items() if k not in ("format", "cache_key")},
        },
        **where,
        "model_name": dm.metadata.get("model"),
    }
    if dev is not None:
        from ..device import device_name

        out["device"] = device_name(dev)
    if ev.query_conditions:  # Recall@1 per query condition (seasons, illumination, ...)
        out["recall@1_by_condition"] = _recall_by_condition(res["top1_correct"], ev.query_conditions)
    return json_clean(out, unknown="keep")


def _recall_by_condition(top1: np.ndarray, conditions: Sequence[str]) -> dict[str, float]:
    """Recall@1 of the queries of each condition, in the order the conditions first appear."""
    conds = np.asarray(conditions)
    return {c: float(top1[conds == c].mean()) for c in dict.fromkeys(conditions)}


def _timed_retrieval(dm: DeployedModel, ev: Any, code: str, dev: Any) -> dict[str, Any]:
    """``evaluate_retrieval`` of the set's queries against its database, encoded on ``dev``,
    with the encoding time per image and the descriptor counts added."""
    db, ms_db = dm.encode_timed(ev.database, device=dev)
    q, ms_q = dm.encode_timed(ev.queries, device=dev)
    res = evaluate_retrieval(
        db, q, ev.positives, code=code, minkowski_p=dm.minkowski_p, ns=RECALL_NS, calibration=dm.calibration
    )
    n_db, n_q = len(db), len(q)
    return {
        **res,
        "encoding_ms_per_image": (ms_db * n_db + ms_q * n_q) / (n_db + n_q),
        "descriptor_dim": int(db.shape[1]),
        "num_database": n_db,
        "num_queries": n_q,
    }


def format_summary(res: dict) -> str:
    """A readable multi-line summary of an ``evaluate_model`` result."""
    d = res.get("data", {})
    p = "" if res.get("minkowski_p") is None else f", p={res['minkowski_p']}"
    H, W = res["image_size"]
    dropped = f", {res['dropped_queries']} dropped (no positive)" if res.get("dropped_queries") else ""
    lines = [
        f"model     {res.get('model')} ({res.get('model_name')}, image {H}x{W}, code {res['code']}{p})",
        f"data      {d.get('path') or d.get('source')} [{d.get('format')}, {d.get('split')}]: "
        f"{res['num_database']} database, {res['num_queries']} queries{dropped}",
    ]
    # recalls as fractions of queries (0-1), as the leaderboard and the JSON give them
    lines.append("recall    " + "  ".join(f"R@{n} {res[f'recall@{n}']:.3f}" for n in RECALL_NS) + "  (fractions)")
    lines.append(f"AUC-PR    {res['auc_pr']:.4f}   extended precision {res['extended_precision']:.4f}")
    lines.append(
        "P@R       " + "  ".join(f"R={int(k) / 100:.1f}: {v:.3f}" for k, v in res["precision_at_recall"].items())
    )
    if res.get("recall@1_by_condition"):
        lines.append("R@1 by condition  " + "  ".join(f"{c} {v:.3f}" for c, v in res["recall@1_by_condition"].items()))
    on = f" on {res['device']}" if res.get("device") else ""
    lines.append(
        f"timing    encoding {res['encoding_ms_per_image']:.3f} ms/image{on}, "
        f"matching {res['matching_ms_per_query']:.4f} ms/query; "
        f"{res['bytes_per_descriptor']} bytes per database descriptor ({res['descriptor_dim']}-D)"
    )
    return "\n".join(lines)


def print_evaluation(res: dict, as_json: bool, json_out: str | None) -> None:
    """What ``vprsearch evaluate`` prints (and writes) of an :func:`evaluate_model` result.

    ``as_json`` without ``json_out``: print the JSON only; with ``json_out``: write it
    there and print the summary.
    """
    text = json.dumps(res, indent=2, allow_nan=False)
    if json_out:
        try:
            atomic_write_text(json_out, text + "\n", fsync=False)
        except OSError as e:
            raise DeployError(f"cannot write {json_out}: {e.strerror}") from None
    if as_json and not json_out:
        print(text)
    else:
        print(format_summary(res))
        if json_out:
            print(f"wrote {json_out}")
