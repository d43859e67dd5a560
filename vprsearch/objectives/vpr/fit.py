"""Build, train and evaluate one VPR configuration: the data, the device, :func:`fit`.

:func:`get_data` loads a data set once per process; :func:`fit` builds the model, trains
it with the trial's recipe (:func:`vprsearch.vpr.train.loop.train_model`) on the trial's device
and returns a :class:`Fitted` (the model with the input norm and calibration that
evaluation must encode with); :func:`_evaluate` measures it on a split.
:func:`test_metrics` evaluates a trial's packed model on the test split.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from ...data.batches import VPR_AUGMENT
from ...data.loader import load_data
from ...data.norm import InputNorm
from ...data.sets import EvalSet, VPRData
from ...device import DETERMINISTIC_CUBLAS, DeviceError, check_precision, resolve_device
from ...errors import TrialFailed
from ...runtime import current as runtime_settings
from ...space.core import Space
from ...vpr.build import build_model
from ...vpr.codes import Calibration, calibrate
from ...vpr.evaluate import RECALL_NS, encode_images, evaluate_retrieval
from ...vpr.train.loop import TrainingDiverged, train_model
from ...vpr.train.state import TrainCheckpoint, TrainStats
from .config import (
    DATA_DEFAULTS,
    DEVICE_DEFAULTS,
    EVAL_DEFAULTS,
    check_choices,
    retrieval_figures,
    split_config,
)

_DATA_MEMO: dict[str, VPRData] = {}


def get_data(spec: dict, image_size: list[int] | tuple[int, int], seed: int = 0) -> VPRData:
    """Load (once per process) the data a spec names, at ``image_size`` (H, W)."""
    key = json.dumps([spec, list(image_size), seed], sort_keys=True, default=str)
    if key not in _DATA_MEMO:
        _DATA_MEMO.clear()  # one data set per process at a time: they are large
        _DATA_MEMO[key] = load_data(spec, tuple(image_size), seed=seed)
    return _DATA_MEMO[key]


@dataclass
class Fitted:
    """A trained model with what evaluation needs to encode exactly as training did."""

    model: torch.nn.Module
    stats: TrainStats
    input_norm: InputNorm
    calibration: Calibration | None


def _calibration(model: torch.nn.Module, data: VPRData, norm: InputNorm, ev: dict) -> Calibration | None:
    """Eq. 6's per-dimension min / max on the training descriptors (``code_range: calibrated``).

    Measured whatever the trial's code, so an exported float model can be evaluated with
    any code (``vprsearch evaluate --code``) under the same calibration.
    """
    if ev["code_range"] == "per_descriptor":
        return None
    desc, _ = encode_images(model, data.train.images, ev["eval_batch_size"], norm)
    return calibrate(desc)


def _evaluate(fitted: Fitted, split: EvalSet, ev: dict) -> dict:
    model, norm = fitted.model, fitted.input_norm
    db, enc_db = encode_images(model, split.database, ev["eval_batch_size"], norm)
    q, enc_q = encode_images(model, split.queries, ev["eval_batch_size"], norm)
    res = evaluate_retrieval(
        db,
        q,
        split.positives,
        code=ev["code"],
        minkowski_p=float(ev["minkowski_p"]),
        ns=RECALL_NS,
        calibration=fitted.calibration,
    )
    n = len(split.database) + len(split.queries)
    res["encoding_ms_per_image"] = (enc_db * len(split.database) + enc_q * len(split.queries)) / n
    return res


def _device_of(config: dict) -> tuple[torch.device, str]:
    """(device, precision) of a trial configuration, checked (TrialFailed, one line).

    The run's runtime settings (``vprsearch run --device/--precision/--deterministic``,
    :mod:`vprsearch.runtime`) win over the configuration's own keys.
    """
    config = {**config, **runtime_settings()}
    try:
        device = resolve_device(config.get("device", DEVICE_DEFAULTS["device"]))
        precision = check_precision(config.get("precision", DEVICE_DEFAULTS["precision"]), device)
    except DeviceError as e:
        raise TrialFailed(str(e)) from None
    if config.get("deterministic", DEVICE_DEFAULTS["deterministic"]) and device.type == "cuda":
        # cuBLAS needs a fixed workspace for deterministic matmuls; set before its first use
        # (a pinned process worker has it from its start, executors/process.py)
        for k, v in DETERMINISTIC_CUBLAS.items():
            os.environ.setdefault(k, v)
        torch.use_deterministic_algorithms(True)
        torch.backends.cudnn.benchmark = False
    return device, precision


def fit(
    model_name: str,
    config: dict,
    data: VPRData,
    seed: int,
    teacher: torch.nn.Module | None = None,
    distill_weight: float = 0.0,
    epoch_hook=None,
    stop_epoch: int | None = None,
    resume: TrainCheckpoint | None = None,
) -> Fitted:
    """Build and train one configuration (no evaluation); TrialFailed if it cannot.

    ``stop_epoch`` / ``resume``: train one rung only (:func:`vprsearch.vpr.train.loop.train_model`);
    ``Fitted.stats.checkpoint`` is then the state to continue from.
    """
    train_cfg, ev, _, model_cfg = split_config(model_name, config)
    check_choices(train_cfg, ev)
    torch.manual_seed(seed)
    try:
        model = build_model(model_name, model_cfg, num_places=data.train.num_places)
    except ValueError as e:
        raise TrialFailed(f"cannot build {model_name}: {e}") from None
    norm = InputNorm.for_training(train_cfg["input_norm"], data.train)
    device, precision = _device_of(config)
    options = {
        k: train_cfg[k] for k in ("loss", "optimizer", "schedule", "ms_alpha", "ms_beta", "ms_base", "ms_epsilon")
    }
    try:
        stats = train_model(
            model,
            data.train,
            lr=float(train_cfg["lr"]),
            batch_size=int(train_cfg["batch_size"]),
            epochs=int(train_cfg["epochs"]),
            seed=seed,
            images_per_place=int(train_cfg["images_per_place"]),
            augment=bool(train_cfg["augment"]),
            weight_decay=float(train_cfg["weight_decay"]),
            warmup_epochs=float(train_cfg["warmup_epochs"]),
            ema=float(train_cfg["ema"]),
            input_norm=norm,
            augment_options=VPR_AUGMENT if train_cfg["input_norm"] == "per_image" else None,
            positive_radius=int(train_cfg["positive_radius"]),
            two_stage=float(train_cfg["two_stage"]),
            teacher=teacher,
            distill_weight=distill_weight if teacher is not None else 0.0,
            epoch_hook=epoch_hook,
            device=device,
            precision=precision,
            stop_epoch=stop_epoch,
            resume=resume,
            channels_last=bool(train_cfg["channels_last"]),
            **options,
        )
    except TrainingDiverged as e:
        raise TrialFailed(str(e)) from None
    except ValueError as e:  # a recipe value the loop refuses (e.g. multi_similarity with K = 1)
        raise TrialFailed(str(e)) from None
    return Fitted(model, stats, norm, _calibration(model, data, norm, ev))


def _val_recall_hook(data: VPRData, ev: dict, norm_mode: str):
    """``epoch_hook`` for ``val_curve``: validation Recall@1 of float descriptors.

    The input norm is built at the first call, after ``fit`` has checked the mode.
    """
    norms: list[InputNorm] = []

    def hook(_epoch: int, model: torch.nn.Module) -> float:
        if not norms:
            norms.append(InputNorm.for_training(norm_mode, data.train))
        norm = norms[0]
        db, _ = encode_images(model, data.val.database, ev["eval_batch_size"], norm)
        q, _ = encode_images(model, data.val.queries, ev["eval_batch_size"], norm)
        return float(evaluate_retrieval(db, q, data.val.positives, code="float", ns=(1,))["recall@1"])

    return hook


def test_metrics(space: Space, trial_dir: str | Path) -> dict:
    """Recall@N and PR figures of a trial's packed model on the TEST split.

    The search only ever sees the validation split; this is run once, for the best
    configuration, at the end of a run.
    """
    from ...vpr.packed import load_packed

    model, meta = load_packed(Path(trial_dir) / "model.vprs")
    data = get_data(dict(space.data), meta.get("image_size", DATA_DEFAULTS["image_size"]), 0)
    ev = {**EVAL_DEFAULTS, **meta.get("eval", {})}
    cal = meta.get("calibration")
    fitted = Fitted(
        model,
        TrainStats(0, 0, 0.0),
        InputNorm.from_dict(meta.get("input_norm")),
        None if cal is None else Calibration.from_dict(cal),
    )
    res = _evaluate(fitted, data.test, ev)
    return {**retrieval_figures(res), "queries": int(len(data.test.queries)), "database": int(len(data.test.database))}
