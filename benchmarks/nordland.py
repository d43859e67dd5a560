"""Do the models learn places? Nordland test-section Recall@N of every model beside its floors.

    python benchmarks/nordland.py --data ../shared/datasets/nordland64 [--seeds 0 1 2]
        [--methods raw linear fp18 bireal18 ...] [--epochs 40] [--threads 2]
        [--out benchmarks/figures/nordland.jsonl]

Winter queries against the summer database, +-2 frames, the sequence reader's default
60/20/20 contiguous route split, images 32x64 (H x W). Every model is trained on the
train section with the trials' own code path (``objectives.vpr.fit``: multi-similarity
loss, P x K batches by route position, AdamW with warm-up and cosine decay, per-image
input norm, season augmentation), the last epoch's weights kept, and evaluated once
on the TEST section (the validation figure is printed beside it). Methods:

* ``raw``: raw pixels (grey, 32x16, z-normalised, cosine), the floor;
* ``linear``: a learned linear map of those pixels (``baselines.LinearMapDescriptor``),
  the floor a trained model must beat, with the models' recipe; ``linear_r1``: the
  same with the recipe that suits it best (neighbouring frames as extra positives,
  K = 4, lr 2e-3, 1.5x the epochs);
* ``fp18``: full-precision ForestsNet-18 (the twin of the binary nets below);
* ``paper18``, ``bireal18``, ``reactnet18``: binary ForestsNet-18 with each block layout;
  ``bireal18_2s``: bireal with two-stage binarisation (real activations for the first
  half of the epochs); ``bireal18_kd``: bireal with similarity distillation from
  ``fp18`` of the same seed; ``bireal18_kd2s``: both; ``reactnet18_kd2s``: both on
  reactnet blocks;
* ``caps_fp``, ``caps_bin``: the CapsNet descriptor, full precision and binarized;
  ``caps_bin_kd2s``: binarized with two stages and distillation from ``caps_fp``.

Each finished (method, seed) is appended to ``--out`` as one JSON line as it ends, so an
interrupted run resumes where it stopped (a line that exists is not run again). The
table gives mean +- standard deviation over seeds, and every code of the descriptor
(float, uint8 / Gray bits / thermometer with calibrated Eq. 6, uint8 per descriptor,
sign) for the models. Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from vprsearch.data.batches import VPR_AUGMENT
from vprsearch.data.loader import load_data
from vprsearch.data.norm import InputNorm
from vprsearch.objectives.vpr.config import split_config
from vprsearch.objectives.vpr.fit import Fitted, fit
from vprsearch.vpr.baselines import LinearMapDescriptor, raw_pixel_descriptors
from vprsearch.vpr.build import build_model, full_precision_twin_config
from vprsearch.vpr.codes import calibrate
from vprsearch.vpr.evaluate import encode_images, evaluate_retrieval
from vprsearch.vpr.size import model_size
from vprsearch.vpr.train.loop import train_model

NS = (1, 5, 10)
IMAGE_SIZE = [32, 64]
RECIPE = {
    "loss": "multi_similarity",
    "lr": 5e-3,
    "batch_size": 128,
    "images_per_place": 2,
    "optimizer": "adamw",
    "schedule": "cosine",
    "warmup_epochs": 1.0,
    "weight_decay": 1e-4,
    "ema": 0.0,
    "input_norm": "per_image",
    "positive_radius": 0,
    "image_size": IMAGE_SIZE,
}
# ForestsNet-18 at Nordland's 32x64: 3x3 stride-1 stem, width 16, three stride-2 stages
# down to a 4x8 map, MixVPR-style head to 512-d.
FORESTSNET = {
    "depth": 18,
    "width": 16,
    "stem": "small",
    "stage1_stride": 2,
    "out_stage": 3,
    "branch_gamma": 0.1,
    "aggregator": "mixer_forests",
    "mixer_layers": 2,
    "descriptor_dim": 512,
    "out_rows": 4,
    "activation_binarizer": "leaky_sign",
    "weight_binarizer": "magnitude_aware_sign",
}
CAPSNET = {
    "depth": 4,
    "width": 32,
    "routing_iters": 3,
    "descriptor_dim": 512,
    "block": "bireal",
    "branch_gamma": 0.1,
    "activation_binarizer": "leaky_sign",
    "weight_binarizer": "magnitude_aware_sign",
}
METHODS = (
    "raw",
    "linear",
    "linear_r1",
    "linear_small",
    "fp18",
    "paper18",
    "bireal18",
    "reactnet18",
    "bireal18_2s",
    "bireal18_kd",
    "bireal18_kd2s",
    "reactnet18_kd2s",
    "caps_fp",
    "caps_bin",
    "caps_bin_kd2s",
)
# ``linear_small``: a linear map with as few stored bytes as a small binary net (set by
# --small-dim; 16 outputs x 513 floats = 32.1 KiB, the size of a width-8 binary
# ForestsNet-18 with a 256-d descriptor, 0.028 MiB): the fair floor of a binary model.
SMALL_DIM = [16]
BINARY_LR = 1e-2  # binary nets train best at a higher lr than their twins (measured on synthetic)
DISTILL_WEIGHT = 10.0  # similarity-matrix MSE is ~0.01-0.1; x10 puts it beside the MS loss (~0.5)
CODES = (
    ("float", "calibrated"),
    ("uint8", "calibrated"),
    ("uint8", "per_descriptor"),
    ("bits", "calibrated"),
    ("thermometer", "calibrated"),
    ("sign", "calibrated"),
)


def method_config(method: str) -> tuple[str, dict]:
    """(model name, trial configuration) of a method."""
    if method.startswith("caps"):
        cfg = {**RECIPE, **CAPSNET}
        if method == "caps_fp":
            return "capsnet", {**cfg, **_twin("capsnet", cfg)}
        return "capsnet", {**cfg, "lr": BINARY_LR, **({"two_stage": 0.5} if method.endswith("_kd2s") else {})}
    block = {
        "fp18": "bireal",
        "paper18": "paper",
        "bireal18": "bireal",
        "reactnet18": "reactnet",
        "bireal18_2s": "bireal",
        "bireal18_kd": "bireal",
        "bireal18_kd2s": "bireal",
        "reactnet18_kd2s": "reactnet",
    }[method]
    cfg = {**RECIPE, **FORESTSNET, "block": block, "lr": BINARY_LR}
    if method.endswith("_2s") or method.endswith("_kd2s"):
        cfg["two_stage"] = 0.5
    if method == "fp18":
        cfg.update(_twin("forestsnet", cfg), lr=RECIPE["lr"])
    return "forestsnet", cfg


def _twin(model: str, cfg: dict) -> dict:
    """The full-precision twin's model settings of a trial configuration."""
    return full_precision_twin_config(model, split_config(model, cfg)[3])


def recalls(db: np.ndarray, q: np.ndarray, positives: list, code: str = "float", calibration=None) -> dict:
    res = evaluate_retrieval(db, q, positives, code=code, ns=NS, calibration=calibration)
    return {f"recall@{n}": float(res[f"recall@{n}"]) for n in NS}


def evaluate_fitted(fitted: Fitted, data) -> dict:
    """Test-section recalls for every code, and validation Recall@1 (float)."""
    enc = lambda imgs: encode_images(fitted.model, imgs, 256, fitted.input_norm)[0]  # noqa: E731
    train_desc = enc(data.train.images)
    cal = calibrate(train_desc)
    db, q = enc(data.test.database), enc(data.test.queries)
    out = {"val_recall@1": recalls(enc(data.val.database), enc(data.val.queries), data.val.positives)["recall@1"]}
    for code, rng in CODES:
        out[f"{code}/{rng}"] = recalls(db, q, data.test.positives, code, cal if rng == "calibrated" else None)
    out["test"] = out["float/calibrated"]
    return out


def _teacher_method(method: str) -> str:
    """The full-precision twin a method distils from: fp18 for ForestsNet, caps_fp for CapsNet."""
    return "caps_fp" if method.startswith("caps") else "fp18"


def _teacher_file(seed: int, epochs: int, teachers: dict, twin: str = "fp18") -> Path:
    return Path(teachers["folder"]) / f"{twin}-s{seed}-e{epochs}.pt"


def _save_teacher(model: torch.nn.Module, seed: int, epochs: int, teachers: dict, twin: str = "fp18") -> None:
    """Keep the FP twin's weights beside the results, so a later run can distil from it."""
    f = _teacher_file(seed, epochs, teachers, twin)
    f.parent.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), f)


def _teacher(seed: int, epochs: int, data, teachers: dict, twin: str = "fp18") -> torch.nn.Module:
    """The FP twin (``fp18`` or ``caps_fp``) of this seed: loaded from its saved weights, else trained now."""
    name, cfg = method_config(twin)
    cfg = {**cfg, "epochs": epochs}
    f = _teacher_file(seed, epochs, teachers, twin)
    if f.is_file():
        model = build_model(name, split_config(name, cfg)[3], num_places=data.train.num_places)
        model.load_state_dict(torch.load(f, weights_only=True))
        return model.eval()
    model = fit(name, cfg, data, seed).model
    _save_teacher(model, seed, epochs, teachers, twin)
    return model


def run_method(method: str, seed: int, data, epochs: int, teachers: dict) -> dict:
    t0 = time.perf_counter()
    if method == "raw":
        db = raw_pixel_descriptors(data.test.database.numpy())
        q = raw_pixel_descriptors(data.test.queries.numpy())
        vdb = raw_pixel_descriptors(data.val.database.numpy())
        vq = raw_pixel_descriptors(data.val.queries.numpy())
        return {
            "test": recalls(db, q, data.test.positives),
            "val_recall@1": recalls(vdb, vq, data.val.positives)["recall@1"],
            "size_mib": 0.0,
            "train_minutes": 0.0,
            "epochs": 0,
        }
    if method.startswith("linear"):
        torch.manual_seed(seed)
        model = LinearMapDescriptor(SMALL_DIM[0] if method == "linear_small" else 512)
        norm = InputNorm("per_image")
        r1 = method == "linear_r1"
        stats = train_model(
            model,
            data.train,
            lr=2e-3 if r1 else RECIPE["lr"],
            batch_size=RECIPE["batch_size"],
            epochs=epochs * 3 // 2 if r1 else epochs,
            seed=seed,
            images_per_place=4 if r1 else RECIPE["images_per_place"],
            loss="multi_similarity",
            optimizer="adamw",
            schedule="cosine",
            warmup_epochs=1.0,
            weight_decay=RECIPE["weight_decay"],
            input_norm=norm,
            augment_options=VPR_AUGMENT,
            positive_radius=1 if r1 else RECIPE["positive_radius"],
        )
        fitted = Fitted(model, stats, norm, None)
    else:
        name, cfg = method_config(method)
        cfg["epochs"] = epochs
        teacher = _teacher(seed, epochs, data, teachers, _teacher_method(method)) if "_kd" in method else None
        fitted = fit(
            name, cfg, data, seed, teacher=teacher, distill_weight=DISTILL_WEIGHT if teacher is not None else 0.0
        )
        if method in ("fp18", "caps_fp"):
            _save_teacher(fitted.model, seed, epochs, teachers, method)
    res = evaluate_fitted(fitted, data)
    res.update(
        size_mib=model_size(fitted.model).mib,
        train_minutes=fitted.stats.seconds / 60,
        epochs=fitted.stats.epochs,
        final_loss=fitted.stats.epoch_losses[-1] if fitted.stats.epoch_losses else None,
    )
    res["wall_minutes"] = (time.perf_counter() - t0) / 60
    return res


def _fmt(values: list[float]) -> str:
    if not values:
        return "-"
    m = float(np.mean(values))
    return f"{m:.3f} ± {float(np.std(values, ddof=1)):.3f}" if len(values) > 1 else f"{m:.3f}"


def table(rows: list[dict]) -> str:
    """Markdown: one line per method, mean ± SD over seeds."""
    lines = [
        "| method | block | seeds | R@1 test | R@5 test | R@10 test | R@1 val | size MiB | train min | epochs |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method in METHODS:
        rs = [r for r in rows if r["method"] == method]
        if not rs:
            continue
        block = (
            "-"
            if method in ("raw", "linear", "linear_r1", "linear_small")
            else method_config(method)[1].get("block", "-")
        )
        t = [r["result"]["test"] for r in rs]
        lines.append(
            f"| {method} | {block} | {len(rs)} | "
            + " | ".join(_fmt([x[f"recall@{n}"] for x in t]) for n in NS)
            + f" | {_fmt([r['result']['val_recall@1'] for r in rs])} | {rs[0]['result']['size_mib']:.3f}"
            f" | {np.mean([r['result']['train_minutes'] for r in rs]):.1f} | {rs[0]['result']['epochs']} |"
        )
    code_lines = ["", "| method | " + " | ".join(f"{c} ({r})" for c, r in CODES) + " |", "|---|" + "---|" * len(CODES)]
    for method in METHODS:
        rs = [r for r in rows if r["method"] == method and "float/calibrated" in r["result"]]
        if rs:
            code_lines.append(
                f"| {method} | "
                + " | ".join(_fmt([r["result"][f"{c}/{g}"]["recall@1"] for r in rs]) for c, g in CODES)
                + " |"
            )
    return "\n".join(lines + (code_lines if len(code_lines) > 3 else []))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=os.environ.get("VPRSEARCH_DATA_NORDLAND", "../shared/datasets/nordland64"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/figures/nordland.jsonl")
    ap.add_argument(
        "--split",
        default="contiguous",
        choices=("contiguous", "blocks"),
        help="the route split: contiguous sections (default) or interleaved blocks (the tables' split)",
    )
    ap.add_argument("--small-dim", type=int, default=16, help="outputs of linear_small (default 16)")
    ap.add_argument("--table-only", action="store_true", help="print the table of --out and stop")
    a = ap.parse_args()
    out = Path(a.out)
    rows = [json.loads(line) for line in out.read_text().splitlines() if line.strip()] if out.is_file() else []
    if not a.table_only:
        if not Path(a.data).is_dir():
            raise SystemExit(f"skipped: no Nordland folder at {a.data} (pass --data)")
        torch.set_num_threads(a.threads)
        spec = {"path": a.data, "format": "sequence", "database": "summer", "queries": "winter", "tolerance": 2}
        if a.split == "blocks":
            spec["split"] = "blocks"
        SMALL_DIM[0] = a.small_dim
        data = load_data(spec, tuple(IMAGE_SIZE))
        print(
            f"train {len(data.train.images)} images, val {len(data.val.queries)} queries, "
            f"test {len(data.test.queries)} queries",
            flush=True,
        )
        done = {(r["method"], r["seed"], r["epochs"]) for r in rows}
        teachers: dict = {"folder": "benchmarks/results/teachers"}  # git-ignored weights
        out.parent.mkdir(parents=True, exist_ok=True)
        for seed in a.seeds:
            for method in a.methods:
                epochs = 0 if method == "raw" else a.epochs
                if (method, seed, epochs) in done:
                    continue
                res = run_method(method, seed, data, epochs, teachers)
                row = {"method": method, "seed": seed, "epochs": epochs, "threads": a.threads, "result": res}
                rows.append(row)
                with open(out, "a") as f:
                    f.write(json.dumps(row) + "\n")
                print(
                    f"{method} seed {seed}: test R@1 {res['test']['recall@1']:.3f} "
                    f"(val {res['val_recall@1']:.3f}), {res['train_minutes']:.1f} min",
                    flush=True,
                )
    print(table(rows))


if __name__ == "__main__":
    main()
