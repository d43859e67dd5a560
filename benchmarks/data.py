"""Data-layer figures: synthetic render time and raw-pixel Recall@1 per condition / data set.

    python benchmarks/data.py [--data ../shared/datasets] [--seed 0]

Raw-pixel baseline: grey, resized to 32x16 (W x H, INTER_AREA), z-normalised, cosine.
Not run by CI.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from vprsearch.data.loader import load_data


def raw_descriptors(images: np.ndarray) -> np.ndarray:
    """uint8 [N, 3, H, W] -> float [N, 512] unit rows."""
    out = []
    for im in images.transpose(0, 2, 3, 1):
        g = cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY)
        d = cv2.resize(g, (32, 16), interpolation=cv2.INTER_AREA).astype(np.float64).ravel()
        d = (d - d.mean()) / (d.std() + 1e-8)
        out.append(d / np.linalg.norm(d))
    return np.array(out)


def recall_at_1(ev, mask: np.ndarray | None = None) -> float:
    top = np.argmax(raw_descriptors(ev.queries.numpy()) @ raw_descriptors(ev.database.numpy()).T, axis=1)
    hit = np.array([t in p for t, p in zip(top, ev.positives)])
    return float(hit[mask].mean() if mask is not None else hit.mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "datasets"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        t = time.perf_counter()
        d = load_data({"dataset": "synthetic"}, (64, 64), seed=args.seed, cache_dir=cache)
        render = time.perf_counter() - t
        t = time.perf_counter()
        load_data({"dataset": "synthetic"}, (64, 64), seed=args.seed, cache_dir=cache)
        cached = time.perf_counter() - t
    n_img = (
        d.info["train_images"]
        + d.info["val_database"]
        + d.info["val_queries"]
        + d.info["test_database"]
        + d.info["test_queries"]
    )
    print(f"synthetic default: {n_img} images 64x64 rendered in {render:.2f} s, cache hit {cached:.3f} s")
    print({k: v for k, v in d.info.items() if k.endswith(("images", "places", "database", "queries"))})
    for split, ev in (("val", d.val), ("test", d.test)):
        cond = np.array(ev.query_conditions)
        rec = {c: round(recall_at_1(ev, cond == c), 3) for c in dict.fromkeys(ev.query_conditions)}
        print(f"synthetic {split} raw-pixel R@1 per condition: {rec} (chance {1 / len(ev.database):.3f})")
    root = Path(args.data)
    if (root / "nordland64").is_dir():
        full = load_data(
            {"path": str(root / "nordland64"), "format": "sequence", "split": [0.01, 0.01, 0.98], "gap": 0}, (32, 64)
        )
        print(f"nordland64 winter vs summer +-2, {len(full.test.queries)} frames: R@1 {recall_at_1(full.test):.3f}")
    if (root / "corridor").is_dir():
        full = load_data(
            {"path": str(root / "corridor"), "format": "vprbench", "split": [0.01, 0.01, 0.98]}, (120, 160)
        )
        print(f"corridor {len(full.test.queries)} queries: R@1 {recall_at_1(full.test):.3f}")


if __name__ == "__main__":
    main()
