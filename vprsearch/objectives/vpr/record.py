"""What a trained VPR trial records: its figures, and its trial folder's files.

:func:`_figures` gathers the validation retrieval figures, the deployed size (Larq's
rule), the training statistics, timings and the device of a :class:`Fitted` model;
:func:`_write_trial_files` writes the trial folder's ``pr_curve.csv`` and the packed
``model.vprs`` with the metadata of :func:`_packed_metadata`.
"""

from __future__ import annotations

import csv
from pathlib import Path

import torch

from ...data.sets import VPRData
from ...device import device_name
from ...runtime import current as runtime_settings
from ...vpr.packed import save_packed
from ...vpr.size import model_size
from .config import DATA_DEFAULTS, _jsonable, retrieval_figures
from .fit import Fitted, _device_of


def _figures(fitted: Fitted, res: dict, data: VPRData, config: dict, eval_seconds: float) -> dict:
    """A trained trial's figures: retrieval on validation, size, training, timings, device."""
    model, stats = fitted.model, fitted.stats
    size = model_size(model)
    shape = getattr(model, "aggregated_shape", None)
    device, precision = _device_of(config)
    out = {
        **retrieval_figures(res),
        "hits@1": res.get("hits@1"),  # per-query hits, for the paired bootstrap (not stored)
        "size_mib": size.mib,
        "size_bits": size.total_bits,
        "fp32_equivalent_mib": size.fp32_equivalent_mib,
        "classifier_mib": size.classifier_mib,
        "train_seconds": stats.seconds,
        "eval_seconds": eval_seconds,
        "epochs_run": stats.epochs,
        "train_steps": stats.steps,
        "epoch_losses": stats.epoch_losses,
        "train_accuracy": stats.final_train_accuracy,
        "encoding_ms_per_image": res["encoding_ms_per_image"],
        "matching_ms_per_query": res["matching_ms_per_query"],
        "bytes_per_descriptor": res["bytes_per_descriptor"],
        "aggregated_shape": None if shape is None else [int(v) for v in shape],
        "val_queries": int(len(data.val.queries)),
        "device": device_name(device),
        "precision": precision,
    }
    if device.type == "cuda" and {**config, **runtime_settings()}.get("deterministic"):
        out["deterministic"] = True  # torch's deterministic kernels were on (the CPU always is)
    return out


def _packed_metadata(model_name: str, config: dict, model_cfg: dict, ev: dict, fitted: Fitted, out: dict) -> dict:
    """What ``model.vprs`` records beside the weights: enough to rebuild the model and
    encode exactly as the trial did (``vprsearch.deploy``), and the trial's figures."""
    return {
        "model": model_name,
        "config": model_cfg,
        "eval": ev,
        "image_size": list(config.get("image_size", DATA_DEFAULTS["image_size"])),
        "normalisation": fitted.input_norm.mode,
        "input_norm": fitted.input_norm.to_dict(),
        "calibration": None if fitted.calibration is None else fitted.calibration.to_dict(),
        "metrics": _jsonable(out),
    }


def _write_trial_files(trial_dir: Path, model: torch.nn.Module, curve: dict, meta: dict) -> int:
    """The trial folder's ``pr_curve.csv`` and packed ``model.vprs`` (with ``meta``); the
    packed file's bytes."""
    trial_dir.mkdir(parents=True, exist_ok=True)
    with open(trial_dir / "pr_curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["recall", "precision"])
        for r, p in zip(curve["recall"], curve["precision"]):
            w.writerow([f"{float(r):.6g}", f"{float(p):.6g}"])
    return save_packed(model, trial_dir / "model.vprs", meta)
