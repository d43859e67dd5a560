"""The full-precision reference of BCR: the trial's twin, trained once and cached.

:func:`reference_result` trains (or loads) the full-precision twin of a trial
(``vprsearch.vpr.build.full_precision_twin_config``) with the ``reference`` settings of
the space, and caches its record (metrics, the sweep, the per-query hits) and weights
in the run folder and the user cache, keyed by everything that changes it. The twin is
trained by the function the caller passes as ``measure`` (the trial's own
``_train_and_measure``), so it trains exactly as a trial does and this module needs no
training code of its own.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ...data.sets import VPRData
from ...data.synthetic import cache_root
from ...errors import TrialFailed
from ...fileio import atomic_path, atomic_write_text
from ...space.file import REFERENCE_MODES
from ...vpr.build import build_model, full_precision_twin_config
from .config import RECORD_DEFAULTS, TRAIN_DEFAULTS, _jsonable, split_config

REFERENCE_VERSION = 2  # 2: the metric-learning recipe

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


# measure(model_name, config, data, seed, trial_dir, keep_weights=True) -> the figures of
# one trained configuration, its weights under "_state_dict"
Measure = Callable[..., dict]


def _measure_reference(
    model_name: str, cfg: dict, data: VPRData, seed: int, mode: str, lrs: list[float], measure: Measure
) -> tuple[dict, list[dict], dict]:
    """(metrics of the twin, the sweep: [{lr, recall@1}], its weights); hits@1 kept as a 0/1 list."""
    candidates = [dict(cfg, lr=float(lr)) for lr in lrs] if mode == "sweep" else [cfg]
    best, sweep, weights = None, [], {}
    for c in candidates:
        m = measure(model_name, c, data, seed, None, keep_weights=True)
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
    *,
    measure: Measure,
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
    ``measure`` trains and measures one configuration (see :data:`Measure`).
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
    key = _reference_key(model_name, cfg, mode, lrs, seed, data.fingerprint)
    places = [cache_root() / "references"]
    if run_dir is not None:
        places.insert(0, Path(run_dir) / "references")
    for folder in places:
        rec = _cached(folder, key, need_weights)
        if rec is not None:
            _store(rec, places)
            return rec
    places[-1].mkdir(parents=True, exist_ok=True)
    with open(places[-1] / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two workers never train the same reference
        rec = _cached(places[-1], key, need_weights)
        if rec is None:
            keys = {k: params.get(k, fixed.get(k)) for k in reference.get("keys", ["depth"])}
            rec = _train_reference(model_name, cfg, data, seed, mode, lrs, keys, measure, key, places[-1])
    _store(rec, places)
    return rec


def _train_reference(
    model_name: str,
    cfg: dict,
    data: VPRData,
    seed: int,
    mode: str,
    lrs: list[float],
    keys: dict,
    measure: Measure,
    key: str,
    folder: Path,
) -> dict:
    """Train the twin ``key`` (its weights saved in ``folder``); its record (``keys``: the
    trial's values of the reference keys it stands for)."""
    try:
        m, sweep, weights = _measure_reference(model_name, cfg, data, seed, mode, lrs, measure)
    except TrialFailed as e:
        raise TrialFailed(f"full-precision reference failed: {e}") from None
    return {
        "key": key,
        "model": model_name,
        "config": cfg,
        "seed": seed,
        "mode": mode,
        "sweep": sweep,
        "data_fingerprint": data.fingerprint,
        "keys": keys,
        "metrics": _jsonable(m),
        "weights": _save_weights(weights, folder / f"{key}.pt"),
    }


def _reference_key(model_name: str, cfg: dict, mode: str, lrs: list[float], seed: int, data_fingerprint: str) -> str:
    """The cache key of a twin: a hash of everything that changes it."""
    blob = json.dumps(
        {
            "v": REFERENCE_VERSION,
            "model": model_name,
            "config": cfg,
            "mode": mode,
            "lrs": lrs,
            "seed": seed,
            "data": data_fingerprint,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _cached(folder: Path, key: str, need_weights: bool) -> dict | None:
    """The record ``key`` in ``folder`` (``weights``: its ``.pt``, or None), or None when
    it is not there (or has no weights and ``need_weights``)."""
    f = folder / f"{key}.json"
    if not f.is_file() or (need_weights and not (folder / f"{key}.pt").is_file()):
        return None
    rec = json.loads(f.read_text())
    rec["weights"] = str(folder / f"{key}.pt") if (folder / f"{key}.pt").is_file() else None
    return rec


def _save_weights(weights: dict, pt: Path) -> str:
    """Write a twin's weights to ``pt`` atomically; its path."""
    with atomic_path(pt) as tmp:
        torch.save(weights, tmp)
    return str(pt)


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
