"""Do two-stage binarisation and distillation from the twin pay on a space's own data?

    python benchmarks/recipe_ablation.py [--space search_spaces/forestsnet.yaml]
        [--seeds 0 1 2] [--set KEY=VALUE ...] [--threads 1]
        [--out benchmarks/figures/recipe_ablation_<space>.jsonl]

One binary configuration of the space (its ``fixed`` settings and the middle of each
parameter's range, or ``--set`` values) is trained through the real trial objective in
four variants: the plain recipe, ``two_stage: 0.5``, ``distill_weight: 10`` (similarity
distillation from the trial's full-precision twin, which the BCR reference trains
anyway), and both. It prints validation Recall@1 (mean +- sd over seeds, with the
Wilson interval of one trial beside it), BCR, training seconds per trial, and the
raw-pixel baseline of the same split. Each finished (variant, seed) is appended to
``--out`` as it ends; a rerun skips what is there. Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from vprsearch.objectives.vpr.trial import vpr_objective
from vprsearch.space.core import Space

VARIANTS = {
    "plain": {},
    "two_stage": {"two_stage": 0.5},
    "distill": {"distill_weight": 10.0},
    "two_stage+distill": {"two_stage": 0.5, "distill_weight": 10.0},
}


def middle_config(space: Space) -> dict:
    """The middle level of every parameter's grid (a fixed, ordinary configuration)."""
    return {p.name: levels[len(levels) // 2] for p, levels in zip(space.params, space.grid_levels())}


def summary(rows: list[dict]) -> str:
    """The table of finished rows: one line per variant."""
    lines = [
        "| variant | val Recall@1 mean +- sd (seeds) | one trial's 95 % interval | BCR mean | train s |",
        "|---|---|---|---|---|",
    ]
    for name in VARIANTS:
        rs = [r for r in rows if r["variant"] == name]
        if not rs:
            continue
        r1 = np.array([r["recall@1"] for r in rs])
        lo, hi = rs[0]["recall@1_ci"]
        sd = f" +- {r1.std(ddof=1):.3f}" if len(rs) > 1 else ""
        lines.append(
            f"| {name} | {r1.mean():.3f}{sd} ({len(rs)}) | [{lo:.3f}, {hi:.3f}] | "
            f"{np.mean([r['bcr'] for r in rs]):.2f} | {np.mean([r['train_seconds'] for r in rs]):.0f} |"
        )
    if rows:
        lines.append(
            f"raw pixels on the same split: {rows[0]['raw_pixels_recall_at_1']:.3f}; "
            f"twin R_F {rows[0]['R_F']:.3f}; {rows[0]['val_queries']} validation queries"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--space", default="search_spaces/forestsnet.yaml")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out")
    ap.add_argument("--table-only", action="store_true")
    a = ap.parse_args()
    space = Space.from_yaml(a.space)
    out = Path(a.out or f"benchmarks/figures/recipe_ablation_{space.name}.jsonl")
    rows = [json.loads(x) for x in out.read_text().splitlines() if x.strip()] if out.is_file() else []
    if not a.table_only:
        import torch

        torch.set_num_threads(a.threads)
        params = middle_config(space)
        for kv in a.set:
            key, _, value = kv.partition("=")
            params[key] = yaml.safe_load(value)
        objective = vpr_objective(
            space, run_dir=Path("benchmarks/results") / f"recipe_ablation_{space.name}"
        )  # git-ignored
        done = {(r["variant"], r["seed"]) for r in rows}
        out.parent.mkdir(parents=True, exist_ok=True)
        print(f"{space.name}: {params}", flush=True)
        for seed in a.seeds:
            for name, extra in VARIANTS.items():
                if (name, seed) in done:
                    continue
                objective.fixed = {**space.fixed, **extra}
                m = objective(params, seed=seed)
                row = {
                    "variant": name,
                    "seed": seed,
                    "params": params,
                    **{
                        k: m[k]
                        for k in (
                            "recall@1",
                            "recall@1_ci",
                            "bcr",
                            "R_F",
                            "train_seconds",
                            "raw_pixels_recall_at_1",
                            "val_queries",
                        )
                    },
                }
                rows.append(row)
                with open(out, "a") as f:
                    f.write(json.dumps(row) + "\n")
                print(
                    f"{name} seed {seed}: val R@1 {m['recall@1']:.3f}, BCR {m['bcr']:.2f}, {m['train_seconds']:.0f} s",
                    flush=True,
                )
    print(summary(rows))


if __name__ == "__main__":
    main()
