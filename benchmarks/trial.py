"""VPR objective on real data, and where a trial's time goes.

    nice -n 5 python benchmarks/trial.py --threads 2 [--quick] [--out trial.json]

1. On ``nordland64`` (winter queries vs summer database, +-2 frames, the sequence
   reader's default 60/20/20 route split) and ``corridor`` (VPR-Bench layout, default
   split), Recall@1/5/10 on the TEST section of
   (a) a raw-pixel baseline: grey, resized to 32x16 (W x H, INTER_AREA), z-normalised
       per image, L2-normalised, cosine (``evaluate_retrieval`` code "float"); read from
       the images at their native size (Nordland 64x32, corridor 160x120);
   (b) ForestsNet-18 with search_spaces/forestsnet.yaml's ``fixed`` block and a middle
       configuration (lr 3e-3, batch 32, L = 4, D = 1024, leaky_sign, dorefa, float);
       image_size [32, 64] (H, W) on Nordland, [64, 64] on corridor;
   (c) the CapsNet descriptor with search_spaces/capsnet.yaml's ``fixed`` block (lr 3e-3,
       batch 32, depth 3, 3 routing iterations, D = 256, no binarizers, float).
   Models are trained on the train section with ``train_model`` and evaluated on
   ``data.test`` (``_train_and_measure`` would evaluate on val).
2. Seconds per trial (``run_trial``) for the median configuration (``space.decode(0.5)``)
   of forestsnet.yaml and capsnet.yaml on the default synthetic data, split into data
   loading, training, evaluation and the rest (full-precision reference, scores),
   in a temporary ``VPRSEARCH_CACHE``: the first trial of a space renders (or reads)
   the synthetic bank and trains the reference; the second finds both memoised/cached.

``--data-root`` defaults to ``$VPRSEARCH_DATA`` or ``../shared/datasets`` from the
repository; a missing data set is skipped with a message. Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from vprsearch.data.loader import load_data
from vprsearch.data.norm import normalize
from vprsearch.data.sets import EvalSet
from vprsearch.objectives.vpr import fit as vpr_fit
from vprsearch.objectives.vpr.config import split_config
from vprsearch.objectives.vpr.trial import run_trial
from vprsearch.space.core import Space
from vprsearch.vpr.build import build_model
from vprsearch.vpr.evaluate import encode_images, evaluate_retrieval
from vprsearch.vpr.train.loop import train_model

REPO = Path(__file__).resolve().parents[1]
NS = (1, 5, 10)
# Middle configurations named by the benchmark brief (searched params only).
MIDDLE = {
    "forestsnet": {
        "lr": 3e-3,
        "batch_size": 32,
        "depth": 18,
        "mixer_layers": 4,
        "descriptor_dim": 1024,
        "activation_binarizer": "leaky_sign",
        "weight_binarizer": "dorefa",
        "code": "float",
    },
    "capsnet": {
        "lr": 3e-3,
        "batch_size": 32,
        "depth": 3,
        "routing_iters": 3,
        "descriptor_dim": 256,
        "activation_binarizer": "none",
        "weight_binarizer": "none",
        "code": "float",
    },
}
# name -> (spec without path, model image size (H, W), native size (H, W) for the raw baseline)
DATASETS = {
    "nordland64": (
        {"format": "sequence", "database": "summer", "queries": "winter", "tolerance": 2},
        [32, 64],
        [32, 64],
    ),
    "corridor": ({"format": "vprbench"}, [64, 64], [120, 160]),
}


def raw_pixel_descriptors(images: torch.Tensor) -> np.ndarray:
    """uint8 [N, 3, H, W] RGB -> float32 [N, 512]: grey, 32x16 (W x H), z-scored, unit L2."""
    out = []
    for im in images.numpy().transpose(0, 2, 3, 1):  # [H, W, 3]
        g = cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY)
        d = cv2.resize(g, (32, 16), interpolation=cv2.INTER_AREA).astype(np.float64).ravel()  # [512]
        d = (d - d.mean()) / (d.std() + 1e-8)
        out.append(d / (np.linalg.norm(d) + 1e-12))
    return np.asarray(out, dtype=np.float32)


def recalls(db: np.ndarray, q: np.ndarray, split: EvalSet) -> dict:
    res = evaluate_retrieval(db, q, split.positives, code="float", ns=NS)
    return {f"recall@{n}": res[f"recall@{n}"] for n in NS} | {"auc_pr": res["auc_pr"]}


def train_and_test(model_name: str, fixed: dict, params: dict, data, seed: int, epochs: int) -> dict:
    """Train on data.train (build_model + train_model), evaluate on data.test and data.val."""
    config = {**fixed, **params, "epochs": epochs}
    tr, ev, _, model_cfg = split_config(model_name, config)
    torch.manual_seed(seed)
    model = build_model(model_name, model_cfg, num_places=data.train.num_places)
    stats = train_model(
        model,
        data.train,
        lr=float(tr["lr"]),
        batch_size=int(tr["batch_size"]),
        epochs=int(tr["epochs"]),
        seed=seed,
        images_per_place=int(tr["images_per_place"]),
        augment=bool(tr["augment"]),
        weight_decay=float(tr["weight_decay"]),
    )
    out = {
        "train_seconds": stats.seconds,
        "epochs": stats.epochs,
        "steps": stats.steps,
        "final_loss": stats.epoch_losses[-1] if stats.epoch_losses else None,
        "train_accuracy": stats.final_train_accuracy,
        "config": {**model_cfg, **tr},
    }
    t0 = time.perf_counter()
    for name, split in (("test", data.test), ("val", data.val)):
        db, _ = encode_images(model, split.database, int(ev["eval_batch_size"]), normalize)
        q, _ = encode_images(model, split.queries, int(ev["eval_batch_size"]), normalize)
        out[name] = recalls(db, q, split)
    out["eval_seconds"] = time.perf_counter() - t0
    return out


def real_data(root: Path, names: list[str], epochs: int, seed: int) -> dict:
    spaces = {m: Space.from_yaml(REPO / "search_spaces" / f"{m}.yaml") for m in MIDDLE}
    results: dict = {}
    for name in names:
        folder = root / name
        if not folder.is_dir():
            print(f"skipping {name}: folder {folder} not found (set --data-root or VPRSEARCH_DATA)")
            results[name] = {"skipped": f"{folder} not found"}
            continue
        spec_base, size, native = DATASETS[name]
        spec = {"path": str(folder), **spec_base}
        t0 = time.perf_counter()
        raw_data = load_data(spec, tuple(native), seed=seed)
        r = {
            "info": raw_data.info,
            "raw_pixel": {
                "test": recalls(
                    raw_pixel_descriptors(raw_data.test.database),
                    raw_pixel_descriptors(raw_data.test.queries),
                    raw_data.test,
                ),
                "val": recalls(
                    raw_pixel_descriptors(raw_data.val.database),
                    raw_pixel_descriptors(raw_data.val.queries),
                    raw_data.val,
                ),
                "train_seconds": 0.0,
                "seconds": time.perf_counter() - t0,
            },
        }
        print(
            f"{name}: raw pixels test R@1 {r['raw_pixel']['test']['recall@1']:.3f} "
            f"({raw_data.info['test_queries']} queries, {raw_data.info['test_database']} db)",
            flush=True,
        )
        data = load_data(spec, tuple(size), seed=seed)
        for model_name, sp in spaces.items():
            fixed = {**sp.fixed, "image_size": list(size)}
            r[model_name] = train_and_test(model_name, fixed, MIDDLE[model_name], data, seed, epochs)
            print(
                f"{name}: {model_name} test R@1 {r[model_name]['test']['recall@1']:.3f} "
                f"train {r[model_name]['train_seconds']:.0f} s",
                flush=True,
            )
        results[name] = r
    return results


def trial_timing(epochs: int | None, seed: int) -> dict:
    """Two run_trial calls per default space at its median configuration, in a fresh cache."""
    out: dict = {}
    old = os.environ.get("VPRSEARCH_CACHE")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["VPRSEARCH_CACHE"] = cache  # read at call time by cache_root() and the synthetic bank
        try:
            for m in ("forestsnet", "capsnet"):
                sp = Space.from_yaml(REPO / "search_spaces" / f"{m}.yaml")
                params = sp.decode([0.5] * sp.dim)
                fixed = dict(sp.fixed) if epochs is None else {**sp.fixed, "epochs": epochs}
                vpr_fit._DATA_MEMO.clear()  # the first trial of each space loads the data
                rows = []
                for label in ("first", "second"):
                    r = run_trial(
                        m,
                        params,
                        fixed,
                        dict(sp.data),
                        seed,
                        reference=dict(sp.reference),
                        bcr_eps=float(sp.objective.get("bcr_eps", 1e-3)),
                    )
                    row = {
                        k2: r[k2]
                        for k2 in (
                            "seconds",
                            "data_seconds",
                            "train_seconds",
                            "eval_seconds",
                            "recall@1",
                            "bcr",
                            "R_F",
                            "epochs_run",
                            "train_steps",
                        )
                    }
                    row["other_seconds"] = r["seconds"] - r["data_seconds"] - r["train_seconds"] - r["eval_seconds"]
                    row["trial"] = label
                    rows.append(row)
                    print(f"{m} {label} trial: {r['seconds']:.1f} s", flush=True)
                out[m] = {"params": params, "fixed": fixed, "trials": rows}
        finally:
            if old is None:
                os.environ.pop("VPRSEARCH_CACHE", None)
            else:
                os.environ["VPRSEARCH_CACHE"] = old
    return out


def print_tables(real: dict, timing: dict, epochs: int, timing_epochs: int | None) -> None:
    if real:
        print(f"\n### Recall on the test section ({epochs} training epochs)\n")
        print("| data set | method | R@1 | R@5 | R@10 | train s |")
        print("|---|---|---|---|---|---|")
        for name, r in real.items():
            if "skipped" in r:
                print(f"| {name} | skipped: {r['skipped']} | | | | |")
                continue
            for key, label in (
                ("raw_pixel", "raw pixels 32x16"),
                ("forestsnet", "ForestsNet-18"),
                ("capsnet", "CapsNet"),
            ):
                t = r[key]["test"]
                print(
                    f"| {name} | {label} | {t['recall@1']:.3f} | {t['recall@5']:.3f} | {t['recall@10']:.3f} "
                    f"| {r[key]['train_seconds']:.0f} |"
                )
        nord = real.get("nordland64", {})
        if "raw_pixel" in nord:
            raw, fn = nord["raw_pixel"]["test"]["recall@1"], nord["forestsnet"]["test"]["recall@1"]
            ratio = fn / raw if raw > 0 else float("inf")
            print(
                f"\nNordland test: ForestsNet R@1 / raw-pixel R@1 = {fn:.3f} / {raw:.3f} = {ratio:.2f}x "
                f"-> goal (>= 2x) {'MET' if ratio >= 2 else 'NOT met'}"
            )
    if timing:
        ep = "yaml default" if timing_epochs is None else str(timing_epochs)
        print(f"\n### Seconds per trial, median configuration, synthetic data (epochs: {ep})\n")
        print("| space | trial | total s | data s | train s | eval s | reference + scores s | R@1 |")
        print("|---|---|---|---|---|---|---|---|")
        for m, t in timing.items():
            for row in t["trials"]:
                print(
                    f"| {m} | {row['trial']} | {row['seconds']:.1f} | {row['data_seconds']:.2f} | "
                    f"{row['train_seconds']:.1f} | {row['eval_seconds']:.2f} | {row['other_seconds']:.1f} | "
                    f"{row['recall@1']:.3f} |"
                )
        for m, t in timing.items():
            print(f"\n{m} median params: {t['params']}")
        print(
            "\nfirst trial: empty VPRSEARCH_CACHE for forestsnet (synthetic bank rendered, FP reference trained); "
            "capsnet's first trial reads the bank from that cache and trains its reference; "
            "second trial: data memoised in the process, reference read from the cache."
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", default=os.environ.get("VPRSEARCH_DATA", str(REPO.parent / "shared" / "datasets")))
    ap.add_argument("--datasets", default="nordland64,corridor", help="comma list of data sets for part 1")
    ap.add_argument("--quick", action="store_true", help="4 training epochs instead of the yaml's 20")
    ap.add_argument("--epochs", type=int, default=None, help="override the training epochs (both parts)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--out", default=None, help="write every figure to this JSON file")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    timing_epochs = args.epochs if args.epochs is not None else (4 if args.quick else None)
    epochs = (
        timing_epochs
        if timing_epochs is not None
        else int(Space.from_yaml(REPO / "search_spaces" / "forestsnet.yaml").fixed.get("epochs", 20))
    )
    names = [n for n in args.datasets.split(",") if n]
    unknown = sorted(set(names) - set(DATASETS))
    if unknown:
        raise SystemExit(f"--datasets: unknown {unknown}; allowed: {sorted(DATASETS)}")
    t0 = time.perf_counter()
    real = {} if args.skip_real else real_data(Path(args.data_root), names, epochs, args.seed)
    timing = {} if args.skip_timing else trial_timing(timing_epochs, args.seed)
    print_tables(real, timing, epochs, timing_epochs)
    print(f"\nthreads {torch.get_num_threads()}, total {time.perf_counter() - t0:.0f} s")
    if args.out:
        Path(args.out).write_text(
            json.dumps(
                {
                    "args": vars(args),
                    "epochs": epochs,
                    "timing_epochs": timing_epochs,
                    "threads": torch.get_num_threads(),
                    "real": real,
                    "timing": timing,
                },
                indent=1,
                default=str,
            )
        )


if __name__ == "__main__":
    main()
