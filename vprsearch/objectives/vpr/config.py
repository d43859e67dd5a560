"""A VPR trial's settings: the defaults of each group and the split of a configuration.

A trial's configuration (the space's ``fixed`` settings overlaid with the searched
``params``, documented in :mod:`vprsearch.objectives.vpr.trial`) falls into training, evaluation,
data, device and recording settings, and model settings (everything else).
:func:`split_config` fills the defaults and separates them; every module of the trial
reads its settings through it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ...data.norm import INPUT_NORMS
from ...errors import TrialFailed
from ...fileio import json_clean
from ...vpr.build import config_keys
from ...vpr.codes import CODE_RANGES, CODES
from ...vpr.evaluate import RECALL_NS
from ...vpr.losses import LOSSES
from ...vpr.train.recipe import OPTIMIZERS, SCHEDULES

TRAIN_DEFAULTS: dict[str, Any] = {
    "loss": "multi_similarity",
    "lr": 1e-3,
    "batch_size": 64,
    "epochs": 3,
    "images_per_place": 4,
    "optimizer": "adamw",
    "schedule": "cosine",
    "warmup_epochs": 1.0,
    "weight_decay": 1e-4,
    "ema": 0.0,
    "augment": True,
    "input_norm": "per_image",
    "positive_radius": 0,
    "ms_alpha": 2.0,
    "ms_beta": 50.0,
    "ms_base": 0.5,
    "ms_epsilon": 0.1,
    "two_stage": 0.0,
    "distill_weight": 0.0,
    "channels_last": False,
}
RECORD_DEFAULTS: dict[str, Any] = {"val_curve": False, "test_split": False}
DEVICE_DEFAULTS: dict[str, Any] = {"device": "auto", "precision": "32", "deterministic": False}
EVAL_DEFAULTS: dict[str, Any] = {"code": "float", "code_range": "calibrated", "minkowski_p": 2.0, "eval_batch_size": 64}
DATA_DEFAULTS: dict[str, Any] = {"image_size": [64, 64]}


def split_config(model: str, config: dict[str, Any]) -> tuple[dict, dict, dict, dict]:
    """Split a trial configuration into (train, eval, data, model) settings with defaults."""
    train = {k: config.get(k, v) for k, v in TRAIN_DEFAULTS.items()}
    ev = {k: config.get(k, v) for k, v in EVAL_DEFAULTS.items()}
    data = {k: config.get(k, v) for k, v in DATA_DEFAULTS.items()}
    own = (
        set(TRAIN_DEFAULTS)
        | set(EVAL_DEFAULTS)
        | set(DATA_DEFAULTS)
        | set(RECORD_DEFAULTS)
        | set(DEVICE_DEFAULTS)
        | {"threads"}
    )
    model_cfg = {k: v for k, v in config.items() if k not in own}
    if "image_size" in config_keys(model):  # mixer weights depend on the feature map size
        model_cfg["image_size"] = list(data["image_size"])
    return train, ev, data, model_cfg


def check_choices(train_cfg: dict, ev: dict) -> None:
    """One-line errors for unknown recipe or code values (before any training)."""
    for key, value, allowed in (
        ("loss", train_cfg["loss"], LOSSES),
        ("optimizer", train_cfg["optimizer"], OPTIMIZERS),
        ("schedule", train_cfg["schedule"], SCHEDULES),
        ("input_norm", train_cfg["input_norm"], INPUT_NORMS),
        ("code", ev["code"], CODES),
        ("code_range", ev["code_range"], CODE_RANGES),
    ):
        if value not in allowed:
            raise TrialFailed(f"{key}: unknown value {value!r}; allowed: {', '.join(allowed)}")


def retrieval_figures(res: dict) -> dict:
    """The recall / PR figures of one evaluation (with Wilson 95 % intervals), as a trial records them."""
    return {
        **{f"recall@{n}": res[f"recall@{n}"] for n in RECALL_NS},
        **{f"recall@{n}_ci": res.get(f"recall@{n}_ci") for n in RECALL_NS},
        "auc_pr": res["auc_pr"],
        "extended_precision": res["extended_precision"],
        "precision_at_recall": {str(k): v for k, v in res["precision_at_recall"].items()},
    }


def _jsonable(d: dict) -> dict:
    """``d`` without its arrays and tensors (per-query data), as strict JSON (``fileio.json_clean``)."""

    def drop(v):
        if isinstance(v, dict):
            return {k: drop(x) for k, x in v.items() if not isinstance(x, (np.ndarray, torch.Tensor))}
        return v

    return json_clean(drop(d))
