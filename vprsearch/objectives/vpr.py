"""The VPR trial: train one configuration, evaluate place recognition, score it.

A trial's configuration is the space's ``fixed`` settings overlaid with the
searched ``params``. Its keys fall into four groups:

* training (``vprsearch.train``; VPR's metric-learning recipe by default):
  ``loss`` (multi_similarity | cross_entropy), ``lr`` (1e-3), ``batch_size`` (64, P x K
  with K = ``images_per_place`` 4), ``epochs`` (3), ``optimizer`` (adamw | adam),
  ``schedule`` (cosine | constant), ``warmup_epochs`` (1), ``weight_decay`` (1e-4),
  ``ema`` (0: weight average decay, 0 = off), ``augment`` (true), ``input_norm``
  (per_image | dataset | imagenet), ``positive_radius`` (0: on sequence data a frame's
  positives are the same frame under the other conditions; 1 adds its neighbours, which
  halved a Nordland CNN's Recall@1 after 4 epochs), ``ms_alpha`` / ``ms_beta`` / ``ms_base`` / ``ms_epsilon``
  (2, 50, 0.5, 0.1: multi-similarity), ``two_stage`` (0: fraction of epochs with real
  activations), ``distill_weight`` (0: weight of the similarity distillation from the
  trial's full-precision twin, which then also serves as the teacher);
* evaluation: ``code`` (float | uint8 | bits | thermometer | sign), ``code_range``
  (calibrated | per_descriptor, Eq. 6's min and max), ``minkowski_p`` (2, for uint8),
  ``eval_batch_size`` (64);
* data: ``image_size`` ([H, W], default [64, 64]);
* device (:mod:`vprsearch.device`): ``device`` (auto | cpu | cuda | cuda:N | mps;
  auto = CUDA when present), ``precision`` (32 | bf16 | 16-mixed), ``deterministic``
  (false: true asks torch for deterministic kernels on CUDA; the CPU always is);
* recording: ``val_curve`` (false: when true, the validation Recall@1 of float
  descriptors after every epoch, ``metrics.val_curve``, for multi-fidelity replay) and
  ``test_split`` (false: when true, every trial is also evaluated on the test split,
  ``metrics.test``, for lookup tables; the search itself still only sees validation);
* everything else goes to :func:`vprsearch.vpr.build.build_model`, which refuses
  keys it does not know.

Scores (all recorded, the space names the one optimised): Recall@1/5/10/20 on the
validation split, AUC-PR, extended precision, size MiB (Larq's rule), MAE
(ForestsNet Eq. 12), BCR (Eq. 13) and eta_m (Eq. 11).

BCR needs a full-precision reference. S_F is the 32-bit size of the trial's own
network (its exact twin), S_B the trial's deployed size, R_B its Recall@1, and R_F
the Recall@1 of the full-precision twin trained once per value of
``reference.keys`` (default: depth) with the ``reference`` hyperparameters; every
other setting of the twin is the space's ``fixed`` value or the model default.
References are cached in the run folder and in the user cache
(``$VPRSEARCH_CACHE`` or ``~/.cache/vprsearch``), keyed by everything that changes
them, the data fingerprint included.

Rungs (multi-fidelity): :func:`run_trial_rung` trains epochs [from_epoch, to_epoch) of
the trial's ``epochs``-long schedule, resuming from the checkpoint its previous rung
left in ``checkpoint_dir`` (:func:`rung_checkpoint_path`), and scores the model at
to_epoch exactly as :func:`run_trial` scores a finished one; rungs [0, a), [a, b), ...
end with the figures of one uninterrupted run_trial (timings aside).
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import json
import os
import resource
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..data.loader import INPUT_NORMS, VPR_AUGMENT, EvalSet, InputNorm, VPRData, load_data
from ..device import DETERMINISTIC_CUBLAS, DeviceError, check_precision, device_name, resolve_device
from ..errors import TrialFailed
from ..evaluate import encode_images, evaluate_retrieval
from ..fileio import atomic_path, atomic_write_text, json_clean
from ..intervals import mae_interval
from ..runtime import current as runtime_settings
from ..scores import bcr, eta_m, mae, mae_resolution
from ..space import Space
from ..train import (
    OPTIMIZERS,
    SCHEDULES,
    TrainCheckpoint,
    TrainingDiverged,
    TrainStats,
    load_checkpoint,
    save_checkpoint,
    train_model,
)
from ..vpr.build import build_model, config_keys, full_precision_twin_config
from ..vpr.codes import CODE_RANGES, CODES, Calibration, calibrate
from ..vpr.losses import LOSSES
from ..vpr.size import model_size, save_packed

__all__ = [
    "TRAIN_DEFAULTS",
    "EVAL_DEFAULTS",
    "split_config",
    "run_trial",
    "run_trial_rung",
    "rung_checkpoint_path",
    "vpr_objective",
    "reference_result",
    "cache_root",
    "get_data",
]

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
}
RECORD_DEFAULTS: dict[str, Any] = {"val_curve": False, "test_split": False}
DEVICE_DEFAULTS: dict[str, Any] = {"device": "auto", "precision": "32", "deterministic": False}
EVAL_DEFAULTS: dict[str, Any] = {"code": "float", "code_range": "calibrated", "minkowski_p": 2.0, "eval_batch_size": 64}
DATA_DEFAULTS: dict[str, Any] = {"image_size": [64, 64]}
RECALL_NS = (1, 5, 10, 20)
REFERENCE_VERSION = 2  # 2: the metric-learning recipe

_DATA_MEMO: dict[str, VPRData] = {}
_BASELINE_MEMO: dict[str, float] = {}


def cache_root() -> Path:
    """The user cache folder: ``$VPRSEARCH_CACHE`` or ``~/.cache/vprsearch``."""
    return Path(os.environ.get("VPRSEARCH_CACHE", Path.home() / ".cache" / "vprsearch"))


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


def get_data(spec: dict, image_size: list[int] | tuple[int, int], seed: int = 0) -> VPRData:
    """Load (once per process) the data a spec names, at ``image_size`` (H, W)."""
    key = json.dumps([spec, list(image_size), seed], sort_keys=True, default=str)
    if key not in _DATA_MEMO:
        _DATA_MEMO.clear()  # one data set per process at a time: they are large
        _DATA_MEMO[key] = load_data(spec, tuple(image_size), seed=seed)
    return _DATA_MEMO[key]


def raw_pixel_recall(data: VPRData) -> float:
    """Recall@1 of the raw-pixel baseline on the validation split (memoised per data set).

    Grey, 32x16, z-normalised, cosine (``baselines.raw_pixel_descriptors``): the floor
    every trial is recorded beside, on the same split.
    """
    if data.fingerprint not in _BASELINE_MEMO:
        from ..baselines import raw_pixel_descriptors

        db = raw_pixel_descriptors(data.val.database.numpy())
        q = raw_pixel_descriptors(data.val.queries.numpy())
        _BASELINE_MEMO[data.fingerprint] = float(
            evaluate_retrieval(db, q, data.val.positives, code="float", ns=(1,))["recall@1"]
        )
    return _BASELINE_MEMO[data.fingerprint]


def _jsonable(d: dict) -> dict:
    """``d`` without its arrays and tensors (per-query data), as strict JSON (``fileio.json_clean``)."""

    def drop(v):
        if isinstance(v, dict):
            return {k: drop(x) for k, x in v.items() if not isinstance(x, (np.ndarray, torch.Tensor))}
        return v

    return json_clean(drop(d))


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

    ``stop_epoch`` / ``resume``: train one rung only (:func:`vprsearch.train.train_model`);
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
            **options,
        )
    except TrainingDiverged as e:
        raise TrialFailed(str(e)) from None
    except ValueError as e:  # a recipe value the loop refuses (e.g. multi_similarity with K = 1)
        raise TrialFailed(str(e)) from None
    return Fitted(model, stats, norm, _calibration(model, data, norm, ev))


def retrieval_figures(res: dict) -> dict:
    """The recall / PR figures of one evaluation (with Wilson 95 % intervals), as a trial records them."""
    return {
        **{f"recall@{n}": res[f"recall@{n}"] for n in RECALL_NS},
        **{f"recall@{n}_ci": res.get(f"recall@{n}_ci") for n in RECALL_NS},
        "auc_pr": res["auc_pr"],
        "extended_precision": res["extended_precision"],
        "precision_at_recall": {str(k): v for k, v in res["precision_at_recall"].items()},
    }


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


@dataclass(frozen=True)
class _Rung:
    """Train only up to ``stop``, from ``resume`` (None: from scratch); save to ``save_to``."""

    stop: int
    resume: TrainCheckpoint | None
    save_to: Path | None


def _train_and_measure(
    model_name: str,
    config: dict,
    data: VPRData,
    seed: int,
    trial_dir: Path | None,
    teacher: torch.nn.Module | None = None,
    keep_weights: bool = False,
    rung: _Rung | None = None,
) -> dict:
    """Build, train and evaluate one configuration on the validation split
    (and on the test split too when ``test_split`` is set).

    ``rung``: train one rung only; its checkpoint is saved before the evaluation.
    """
    train_cfg, ev, _, model_cfg = split_config(model_name, config)
    hook = (
        _val_recall_hook(data, ev, train_cfg["input_norm"])
        if config.get("val_curve", RECORD_DEFAULTS["val_curve"])
        else None
    )
    fitted = fit(
        model_name,
        config,
        data,
        seed,
        teacher=teacher,
        distill_weight=float(train_cfg["distill_weight"]),
        epoch_hook=hook,
        **({} if rung is None else {"stop_epoch": rung.stop, "resume": rung.resume}),
    )
    model, stats = fitted.model, fitted.stats
    if rung is not None:
        if rung.save_to is not None:
            save_checkpoint(rung.save_to, stats.checkpoint)
        stats.checkpoint = None  # its copies of the weights are not needed any more
    t0 = time.perf_counter()
    res = _evaluate(fitted, data.val, ev)
    eval_seconds = time.perf_counter() - t0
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
    if keep_weights:  # a reference: its weights may teach the trials (distill_weight)
        out["_state_dict"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if hook is not None:
        out["val_curve"] = [float(v) for v in stats.epoch_scores]
    if config.get("test_split", RECORD_DEFAULTS["test_split"]):
        tres = _evaluate(fitted, data.test, ev)
        out["test"] = {
            **retrieval_figures(tres),
            "queries": int(len(data.test.queries)),
            "database": int(len(data.test.database)),
        }
    if trial_dir is not None:
        trial_dir.mkdir(parents=True, exist_ok=True)
        curve = res["pr_curve"]
        with open(trial_dir / "pr_curve.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["recall", "precision"])
            for r, p in zip(curve["recall"], curve["precision"]):
                w.writerow([f"{float(r):.6g}", f"{float(p):.6g}"])
        meta = {
            "model": model_name,
            "config": model_cfg,
            "eval": ev,
            "image_size": list(config.get("image_size", DATA_DEFAULTS["image_size"])),
            "normalisation": fitted.input_norm.mode,
            "input_norm": fitted.input_norm.to_dict(),
            "calibration": None if fitted.calibration is None else fitted.calibration.to_dict(),
            "metrics": _jsonable(out),
        }
        out["packed_file_bytes"] = save_packed(model, trial_dir / "model.vprs", meta)
    return out


REFERENCE_MODES = ("sweep", "same_as_trial", "fixed")
DEFAULT_SWEEP_LRS = (1e-3, 3e-3)
_REFERENCE_META = ("keys", "seed", "mode", "lrs")  # reference: keys that are not trial settings


def _reference_config(model_name: str, fixed: dict, reference: dict, params: dict) -> dict:
    """The twin's configuration (before any lr sweep): see :func:`reference_result`."""
    mode = reference.get("mode", "sweep")
    keys = reference.get("keys", ["depth"])
    cfg = dict(fixed)
    if mode == "same_as_trial":
        cfg.update(params)
    else:
        cfg.update({k: v for k, v in reference.items() if k not in _REFERENCE_META})
        cfg.update({k: params[k] for k in keys if k in params})
    model_cfg = split_config(model_name, cfg)[3]
    cfg = {**cfg, **full_precision_twin_config(model_name, model_cfg)}
    cfg.pop("code", None)  # the twin's recall is measured on float descriptors
    for key in ("distill_weight", *RECORD_DEFAULTS):  # the twin has no teacher, records no extras
        cfg.pop(key, None)
    return cfg


def _measure_reference(
    model_name: str, cfg: dict, data: VPRData, seed: int, mode: str, lrs: list[float]
) -> tuple[dict, list[dict], dict]:
    """(metrics of the twin, the sweep: [{lr, recall@1}], its weights); hits@1 kept as a 0/1 list."""
    candidates = [dict(cfg, lr=float(lr)) for lr in lrs] if mode == "sweep" else [cfg]
    best, sweep, weights = None, [], {}
    for c in candidates:
        m = _train_and_measure(model_name, c, data, seed, None, keep_weights=True)
        sweep.append({"lr": float(c.get("lr", TRAIN_DEFAULTS["lr"])), "recall@1": m["recall@1"]})
        if best is None or m["recall@1"] > best["recall@1"]:  # ties keep the lower lr (listed first)
            best, weights = m, m.pop("_state_dict")
        m.pop("_state_dict", None)
    hits = best.get("hits@1")
    best["hits@1"] = None if hits is None else [int(h) for h in np.asarray(hits).ravel()]
    return best, sweep, weights


def reference_result(
    model_name: str,
    fixed: dict,
    reference: dict,
    params: dict,
    data: VPRData,
    run_dir: Path | None = None,
    need_weights: bool = False,
) -> dict:
    """Train (or load from cache) the full-precision twin of a trial, for BCR.

    ``reference.mode``:

    * ``sweep`` (default, a fair twin): the trials' own recipe (the space's ``fixed``
      settings) with the trial's values of ``reference.keys`` (default: depth), its lr
      chosen by validation Recall@1 over ``reference.lrs`` (default 1e-3, 3e-3); trained
      once per value of the keys. A twin trained with one fixed lr once reached 0.207
      where a binary trial reached 0.353, which made BCR reward a poor reference.
    * ``same_as_trial``: every searched value of the trial (one twin per configuration).
    * ``fixed``: the ``reference`` hyperparameters (``lr``, ``batch_size``, ...) as given.

    Cached in the run folder and the user cache, keyed by everything that changes it.
    The record keeps the twin's per-query Recall@1 hits for the paired bootstrap of
    R_F - R_B (noise-aware BCR), and its weights (``<key>.pt``, ``rec["weights"]``) so
    it can teach the trials; ``need_weights`` treats a record without them as missing.
    """
    mode = reference.get("mode", "sweep")
    if mode not in REFERENCE_MODES:
        raise TrialFailed(f"reference.mode: unknown value {mode!r}; allowed: {', '.join(REFERENCE_MODES)}")
    lrs = [float(v) for v in reference.get("lrs", DEFAULT_SWEEP_LRS)] if mode == "sweep" else []
    try:
        cfg = _reference_config(model_name, fixed, reference, params)
    except ValueError as e:  # a model key the builder refuses: the trial's own error
        raise TrialFailed(f"cannot build {model_name}: {e}") from None
    seed = int(reference.get("seed", 0))
    blob = json.dumps(
        {
            "v": REFERENCE_VERSION,
            "model": model_name,
            "config": cfg,
            "mode": mode,
            "lrs": lrs,
            "seed": seed,
            "data": data.fingerprint,
        },
        sort_keys=True,
        default=str,
    )
    key = hashlib.sha256(blob.encode()).hexdigest()[:20]
    places = [cache_root() / "references"]
    if run_dir is not None:
        places.insert(0, Path(run_dir) / "references")

    def cached(folder: Path) -> dict | None:
        f = folder / f"{key}.json"
        if not f.is_file() or (need_weights and not (folder / f"{key}.pt").is_file()):
            return None
        rec = json.loads(f.read_text())
        rec["weights"] = str(folder / f"{key}.pt") if (folder / f"{key}.pt").is_file() else None
        return rec

    for folder in places:
        rec = cached(folder)
        if rec is not None:
            _store(rec, places)
            return rec
    places[-1].mkdir(parents=True, exist_ok=True)
    with open(places[-1] / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two workers never train the same reference
        rec = cached(places[-1])
        if rec is None:
            try:
                m, sweep, weights = _measure_reference(model_name, cfg, data, seed, mode, lrs)
            except TrialFailed as e:
                raise TrialFailed(f"full-precision reference failed: {e}") from None
            rec = {
                "key": key,
                "model": model_name,
                "config": cfg,
                "seed": seed,
                "mode": mode,
                "sweep": sweep,
                "data_fingerprint": data.fingerprint,
                "keys": {k: params.get(k, fixed.get(k)) for k in reference.get("keys", ["depth"])},
                "metrics": _jsonable(m),
            }
            pt = places[-1] / f"{key}.pt"
            with atomic_path(pt) as tmp:
                torch.save(weights, tmp)
            rec["weights"] = str(pt)
    _store(rec, places)
    return rec


def _store(rec: dict, places: list[Path]) -> None:
    """Copy a reference record (and its weights, when it has them) into every place."""
    for folder in places:
        folder.mkdir(parents=True, exist_ok=True)
        f = folder / f"{rec['key']}.json"
        if not f.is_file():
            atomic_write_text(f, json.dumps({k: v for k, v in rec.items() if k != "weights"}, indent=1, sort_keys=True))
        src, dst = rec.get("weights"), folder / f"{rec['key']}.pt"
        if src and Path(src) != dst and not dst.is_file():
            with atomic_path(dst) as tmp:
                shutil.copyfile(src, tmp)


def reference_teacher(model_name: str, rec: dict, data: VPRData) -> torch.nn.Module:
    """The full-precision twin of a reference record, rebuilt with its trained weights."""
    if not rec.get("weights"):
        raise TrialFailed(f"reference {rec['key']}: no stored weights to distil from")
    model = build_model(model_name, split_config(model_name, rec["config"])[3], num_places=data.train.num_places)
    model.load_state_dict(torch.load(rec["weights"], weights_only=True, map_location="cpu"))
    return model.eval()


def run_trial(
    model_name: str,
    params: dict,
    fixed: dict,
    data_spec: dict,
    seed: int,
    *,
    reference: dict | None = None,
    bcr_eps: float = 1e-3,
    bcr_floor: str = "noise",
    data_seed: int = 0,
    trial_dir: str | Path | None = None,
    run_dir: str | Path | None = None,
) -> dict:
    """Train and score one configuration; returns every figure (JSON-able).

    Raises :class:`~vprsearch.study.TrialFailed` when the configuration cannot be
    built or its training diverges.
    """
    return _scored_trial(
        model_name,
        params,
        fixed,
        data_spec,
        seed,
        reference=reference,
        bcr_eps=bcr_eps,
        bcr_floor=bcr_floor,
        data_seed=data_seed,
        trial_dir=trial_dir,
        run_dir=run_dir,
    )


def rung_checkpoint_path(checkpoint_dir: str | Path, epoch: int) -> Path:
    """Where a trial's training state after ``epoch`` epochs lives: ``epoch_0004.pt``."""
    return Path(checkpoint_dir) / f"epoch_{int(epoch):04d}.pt"


def run_trial_rung(
    model_name: str,
    params: dict,
    fixed: dict,
    data_spec: dict,
    seed: int,
    *,
    from_epoch: int,
    to_epoch: int,
    checkpoint_dir: str | Path,
    reference: dict | None = None,
    bcr_eps: float = 1e-3,
    bcr_floor: str = "noise",
    data_seed: int = 0,
    trial_dir: str | Path | None = None,
    run_dir: str | Path | None = None,
) -> dict:
    """Train epochs [from_epoch, to_epoch) of a trial's schedule and score it at to_epoch.

    The schedule is the configuration's ``epochs`` (the max fidelity: warm-up, cosine,
    ``two_stage`` all refer to it); a rung from 0 starts from scratch, a later one
    resumes from ``rung_checkpoint_path(checkpoint_dir, from_epoch)``, which the rung
    that ended there wrote. When to_epoch < epochs, the state after to_epoch is written
    (atomically) to ``rung_checkpoint_path(checkpoint_dir, to_epoch)`` before the
    evaluation; nothing is deleted, so a rung killed part-way can be run again from the
    same file (removing older checkpoints once a rung is recorded is the caller's job).
    At max fidelity no checkpoint is written.

    Returns :func:`run_trial`'s figures for the model at to_epoch (the EMA weights when
    ``ema`` > 0), with ``epochs_run`` = to_epoch, ``epoch_losses`` / ``val_curve`` /
    ``train_seconds`` cumulative over the rungs, and ``rung_epoch`` (to_epoch),
    ``rung_from_epoch``, ``rung_train_seconds`` (this rung's training time) and
    ``checkpoint`` (the file written, or None). BCR's R_F is the twin's full-fidelity
    Recall@1 at every rung. ``trial_dir`` receives this rung's model and PR curve.

    ValueError (one line) for a range outside 0 <= from_epoch < to_epoch <= epochs;
    :class:`~vprsearch.errors.TrialFailed` (one line) when the checkpoint to resume from
    is missing, unreadable, at another epoch or made with other training settings, and
    for everything :func:`run_trial` fails on.
    """
    config = {**fixed, **params}
    epochs = int(config.get("epochs", TRAIN_DEFAULTS["epochs"]))
    from_epoch, to_epoch = int(from_epoch), int(to_epoch)
    if not 0 <= from_epoch < to_epoch <= epochs:
        raise ValueError(
            f"rung: need 0 <= from_epoch < to_epoch <= epochs; got from_epoch={from_epoch}, "
            f"to_epoch={to_epoch}, epochs={epochs}"
        )
    resume = None
    if from_epoch > 0:
        path = rung_checkpoint_path(checkpoint_dir, from_epoch)
        if not path.is_file():
            raise TrialFailed(
                f"rung [{from_epoch}, {to_epoch}): no training checkpoint at {path} "
                f"to resume from_epoch={from_epoch} from"
            )
        try:
            resume = load_checkpoint(path)
        except ValueError as e:
            raise TrialFailed(str(e)) from None
        if resume.epoch != from_epoch:
            raise TrialFailed(
                f"rung [{from_epoch}, {to_epoch}): the checkpoint {path} is at "
                f"epoch {resume.epoch}, not from_epoch={from_epoch}"
            )
    save_to = rung_checkpoint_path(checkpoint_dir, to_epoch) if to_epoch < epochs else None
    out = _scored_trial(
        model_name,
        params,
        fixed,
        data_spec,
        seed,
        reference=reference,
        bcr_eps=bcr_eps,
        bcr_floor=bcr_floor,
        data_seed=data_seed,
        trial_dir=trial_dir,
        run_dir=run_dir,
        rung=_Rung(to_epoch, resume, save_to),
    )
    before = 0.0 if resume is None else float(resume.stats["seconds"])
    out.update(
        rung_epoch=to_epoch,
        rung_from_epoch=from_epoch,
        rung_train_seconds=out["train_seconds"] - before,
        checkpoint=None if save_to is None else str(save_to),
    )
    return out


def _scored_trial(
    model_name: str,
    params: dict,
    fixed: dict,
    data_spec: dict,
    seed: int,
    *,
    reference: dict | None,
    bcr_eps: float,
    bcr_floor: str,
    data_seed: int,
    trial_dir: str | Path | None,
    run_dir: str | Path | None,
    rung: _Rung | None = None,
) -> dict:
    """The body of :func:`run_trial` (and of one rung, :func:`run_trial_rung`)."""
    config = {**fixed, **params}
    threads = config.get("threads")  # else the task's threads, set by study.execute_trial
    if threads:
        torch.set_num_threads(int(threads))
    t_start = time.perf_counter()
    _, _, data_cfg, _ = split_config(model_name, config)
    t0 = time.perf_counter()
    data = get_data(data_spec, data_cfg["image_size"], data_seed)
    data_seconds = time.perf_counter() - t0
    distil = float(config.get("distill_weight", TRAIN_DEFAULTS["distill_weight"])) > 0
    ref = reference_result(
        model_name,
        fixed,
        reference or {},
        params,
        data,
        None if run_dir is None else Path(run_dir),
        need_weights=distil,
    )
    teacher = reference_teacher(model_name, ref, data) if distil else None
    out = _train_and_measure(
        model_name,
        config,
        data,
        seed,
        None if trial_dir is None else Path(trial_dir),
        teacher=teacher,
        **({} if rung is None else {"rung": rung}),
    )
    r1 = out["recall@1"]
    hits = out.pop("hits@1", None)
    n_q = int(out["val_queries"])
    out["mae"] = mae(r1, out["size_mib"])
    out["mae_ci"] = list(mae_interval(int(round(r1 * n_q)), n_q, out["size_mib"])) if out["size_mib"] > 0 else None
    out["mae_resolution"] = mae_resolution(n_q, out["size_mib"]) if out["size_mib"] > 0 else None
    out["eta_m"] = eta_m(out["size_mib"], out["precision_at_recall"]["100"])
    rm = ref["metrics"]
    ref_hits = rm.get("hits@1")
    noisy = bcr_floor == "noise" and hits is not None and ref_hits is not None and len(ref_hits) == len(hits)
    mode = bcr_floor if bcr_floor != "noise" or noisy else "resolution"
    b = bcr(
        out["fp32_equivalent_mib"],
        out["size_mib"],
        rm["recall@1"],
        r1,
        eps=bcr_eps if mode == "paper" else None,
        floor=mode,
        hits_fp=np.asarray(ref_hits, bool) if noisy else None,
        hits_bin=hits if noisy else None,
        n_queries=n_q,
        seed=seed,
    )
    out.update(
        bcr=b.value,
        bcr_raw_loss=b.raw_loss,
        bcr_reduction=b.reduction,
        bcr_not_worse_than_twin=b.not_worse_than_twin,
        bcr_saturated=b.saturated,
        bcr_floor=b.floor,
        bcr_floor_mode=b.floor_mode,
        bcr_loss_se=b.loss_se,
        bcr_ci=None if b.ci is None else list(b.ci),
        S_F=out["fp32_equivalent_mib"],
        S_B=out["size_mib"],
        R_F=rm["recall@1"],
        R_F_ci=rm.get("recall@1_ci"),
        R_B=r1,
        reference=ref["key"],
        val_database=int(data.info.get("val_database", len(data.val.database))),
        raw_pixels_recall_at_1=raw_pixel_recall(data),
        train_images=int(len(data.train.images)),
        data_seconds=data_seconds,
        data_fingerprint=data.fingerprint,
        peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        seconds=time.perf_counter() - t_start,
    )
    return out


def test_metrics(space: Space, trial_dir: str | Path) -> dict:
    """Recall@N and PR figures of a trial's packed model on the TEST split.

    The search only ever sees the validation split; this is run once, for the best
    configuration, at the end of a run.
    """
    from ..vpr.size import load_packed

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


class vpr_objective:  # noqa: N801 - used like a function: vpr_objective(space)
    """The objective of a model space: ``params, seed[, trial_dir] -> metrics dict``."""

    def __init__(self, space: Space, run_dir: str | Path | None = None):
        self.model = space.objective["model"]
        self.fixed = dict(space.fixed)
        self.data = dict(space.data)
        self.reference = dict(space.reference)
        self.eps = float(space.objective.get("bcr_eps", 1e-3))
        self.floor = str(space.objective.get("bcr_floor", "noise"))
        self.run_dir = run_dir

    def __call__(self, params: dict, seed: int = 0, trial_dir: str | Path | None = None) -> dict:
        return run_trial(
            self.model,
            params,
            self.fixed,
            self.data,
            seed,
            reference=self.reference,
            bcr_eps=self.eps,
            bcr_floor=self.floor,
            trial_dir=trial_dir,
            run_dir=self.run_dir,
        )

    def rung(
        self,
        params: dict,
        *,
        from_epoch: int,
        to_epoch: int,
        max_epochs: int,
        checkpoint_dir: str | Path,
        seed: int = 0,
        trial_dir: str | Path | None = None,
    ) -> dict:
        """One rung of a multi-fidelity trial (:func:`run_trial_rung`): epochs
        [from_epoch, to_epoch) of a ``max_epochs``-long schedule (the fidelity's max_epochs
        replaces the space's fixed ``epochs``, for the trial and for its twin)."""
        fixed = {**self.fixed, "epochs": int(max_epochs)}
        # a promotion whose checkpoint is gone (a finished run resumed with a higher
        # budget, its paused trials' checkpoints deleted at its end): train from epoch 0
        restart = from_epoch > 0 and not rung_checkpoint_path(checkpoint_dir, from_epoch).is_file()
        out = run_trial_rung(
            self.model,
            params,
            fixed,
            self.data,
            seed,
            from_epoch=0 if restart else from_epoch,
            to_epoch=to_epoch,
            checkpoint_dir=checkpoint_dir,
            reference=self.reference,
            bcr_eps=self.eps,
            bcr_floor=self.floor,
            trial_dir=trial_dir,
            run_dir=self.run_dir,
        )
        if restart:
            out["rung_restarted"] = True
        return out
