"""Does a trial train the same on a GPU as on the CPU, and how much faster?

    python benchmarks/device_check.py [--epochs 2] [--places 120] [--precision 32 bf16]
        [--devices cpu cuda] [--threads 2] [--out benchmarks/figures/device_check.json]

Trains the full-precision and the binary ForestsNet-18 (64x64 synthetic places, width 8,
the trials' recipe: multi-similarity loss, P x K batches of 64, AdamW, cosine) for
``--epochs`` epochs with one seed on every device asked for (CUDA where torch sees
one; a device that is not there is reported and skipped), and prints per device and
precision (after one warm-up epoch): the loss per epoch, its largest relative difference from the CPU float32
curve (tolerance 5 % per epoch for float32 on another device, 10 % for bf16: CUDA
kernels sum in another order and binary nets amplify it), training images/s, and peak
GPU memory. At most a few minutes on one GPU. Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from vprsearch.data.loader import load_data
from vprsearch.device import DeviceError, check_precision, device_name, resolve_device
from vprsearch.vpr.build import build_model
from vprsearch.vpr.train.loop import train_model

MODEL = {
    "depth": 18,
    "width": 8,
    "stem": "small",
    "stage1_stride": 2,
    "out_stage": 3,
    "block": "bireal",
    "branch_gamma": 0.1,
    "descriptor_dim": 512,
    "mixer_layers": 2,
    "image_size": [64, 64],
}
FULL_PRECISION = {"activation_binarizer": "none", "weight_binarizer": "none"}
TOLERANCE = {"32": 0.05, "bf16": 0.10, "16-mixed": 0.10}


def train_once(data, binary: bool, device: torch.device, precision: str, epochs: int, seed: int) -> dict:
    """Train one model; its loss per epoch, images/s and peak GPU memory."""
    torch.manual_seed(seed)
    cfg = dict(MODEL) if binary else {**MODEL, **FULL_PRECISION}
    model = build_model("forestsnet", cfg)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    stats = train_model(
        model,
        data.train,
        lr=3e-3,
        batch_size=64,
        epochs=epochs,
        seed=seed,
        loss="multi_similarity",
        optimizer="adamw",
        schedule="cosine",
        warmup_epochs=1.0,
        images_per_place=4,
        device=device,
        precision=precision,
    )
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    seconds = time.perf_counter() - t0
    images = epochs * len(data.train.images)
    return {
        "losses": stats.epoch_losses,
        "seconds": seconds,
        "images_per_s": images / seconds,
        "peak_gpu_mib": (torch.cuda.max_memory_allocated(device) / 2**20) if device.type == "cuda" else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--places", type=int, default=120)
    ap.add_argument("--devices", nargs="+", default=["cpu", "cuda"])
    ap.add_argument("--precision", nargs="+", default=["32", "bf16"])
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/figures/device_check.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    data = load_data({"dataset": "synthetic", "places": args.places}, (64, 64), seed=0)
    print(
        f"torch {torch.__version__}, CUDA build {torch.version.cuda or 'none'}, "
        f"{torch.cuda.device_count()} GPU(s) visible; {args.threads} CPU threads; "
        f"{len(data.train.images)} training images, {args.epochs} epochs"
    )
    rows, reference, warmed = [], {}, set()
    for binary in (False, True):
        name = "binary" if binary else "full precision"
        for dev_spec in args.devices:
            try:
                dev = resolve_device(dev_spec)
            except DeviceError as e:
                print(f"{name}: skipped {dev_spec}: {e}")
                continue
            for prec in args.precision:
                try:
                    prec = check_precision(prec, dev)
                except DeviceError as e:
                    print(f"{name}: skipped {dev_spec} {prec}: {e}")
                    continue
                if (dev, prec) not in warmed:  # first kernels, allocator and oneDNN/cuDNN set-up
                    train_once(data, binary, dev, prec, 1, args.seed)
                    warmed.add((dev, prec))
                r = train_once(data, binary, dev, prec, args.epochs, args.seed)
                if dev.type == "cpu" and prec == "32":
                    reference[binary] = r
                ref = reference.get(binary)
                diff = (
                    None
                    if ref is None
                    else max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(r["losses"], ref["losses"]))
                )
                ok = None if diff is None else diff <= TOLERANCE[prec]
                rows.append(
                    {
                        "model": name,
                        "device": device_name(dev),
                        "precision": prec,
                        **r,
                        "max_rel_loss_diff_vs_cpu32": diff,
                        "within_tolerance": ok,
                        "tolerance": TOLERANCE[prec],
                    }
                )
                speed = "" if ref is None or r is ref else f", {r['images_per_s'] / ref['images_per_s']:.1f}x the CPU"
                mem = "" if r["peak_gpu_mib"] is None else f", peak GPU memory {r['peak_gpu_mib']:.0f} MiB"
                cmp_ = (
                    ""
                    if diff is None or r is ref
                    else (f", loss within {diff:.1%} of CPU fp32 ({'ok' if ok else 'OUTSIDE'} {TOLERANCE[prec]:.0%})")
                )
                print(
                    f"{name:>14} | {device_name(dev)} | {prec:>8} | losses "
                    f"{', '.join(f'{v:.4f}' for v in r['losses'])} | {r['images_per_s']:.0f} images/s"
                    f"{speed}{cmp_}{mem}"
                )
    if not any(r["device"].startswith("cuda") for r in rows):
        print("no GPU measured on this machine: the GPU figures need a machine with CUDA")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"rows": rows, "epochs": args.epochs, "threads": args.threads, "torch": torch.__version__}, indent=1)
        + "\n"
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
