"""How well a surrogate predicts configurations it never saw, over many hold-out splits.

    python benchmarks/surrogate_holdout.py benchmarks/surrogate_runs/design-s{0,1,2} \
        --score recall@1 --splits 20 --out benchmarks/figures/surrogate_holdout.jsonl

``vprsearch surrogate`` holds out one seeded quarter of the configurations and reports
one Spearman on it. With ~30 held-out configurations that one figure moves a lot with
*which* quarter is held out (a split with three training collapses in it scores far
lower than one without). This repeats the whole procedure for ``--splits`` hold-out seeds
(Varma & Simon 2006, "Bias in error estimation when using cross-validation for model
selection", BMC Bioinformatics 7:91: nested CV, so the model choice is made inside each
split and never sees its held-out part): for each split, choose the kind by grouped CV
on the fit part (:func:`vprsearch.replay.surrogate.models.cross_validate`, ``--repeats``
splits), fit every kind on the fit part, and score each kind and the chosen one by the
Spearman of predicted against observed held-out configuration means. Lines are appended
to ``--out`` as splits finish; a split already there is not run again. The summary is the
median, quartiles and mean over the splits, per kind and for the chosen model.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vprsearch.replay.surrogate.data import read_rows  # noqa: E402
from vprsearch.replay.surrogate.fit import split_holdout  # noqa: E402
from vprsearch.replay.surrogate.models import SURROGATE_KINDS, choose, cross_validate, fit_model  # noqa: E402


def one_split(rows, split: int, holdout: float, repeats: int) -> dict:
    """The chosen kind and every kind's held-out Spearman for hold-out seed ``split``."""
    held = split_holdout(len(rows.configs), holdout, split)
    fit = ~np.isin(rows.groups, held)
    X, y, g = rows.X[fit], rows.y[fit], rows.groups[fit]
    cv = cross_validate(X, y, g, split, repeats=repeats)
    kept = choose(cv)
    obs = np.array([rows.y[rows.groups == c].mean() for c in held])
    scores = {}
    for kind in SURROGATE_KINDS:
        pred = fit_model(kind, X, y, split).predict(rows.X[~fit])
        means = np.array([pred[rows.groups[~fit] == c].mean() for c in held])
        scores[kind] = float(spearmanr(means, obs).statistic)
    return {
        "split": split,
        "held_out": int(held.size),
        "kept": kept,
        "cv": {k: cv[k]["spearman"] for k in SURROGATE_KINDS},
        "held_out_spearman": scores,
        "chosen": scores[kept],
        "collapses_held_out": int(np.sum(obs < 0.2)),
    }


def summary(lines: list[dict]) -> str:
    def row(name: str, v: np.ndarray) -> str:
        q1, med, q3 = np.percentile(v, [25, 50, 75])
        return f"| {name} | {med:.3f} | {q1:.3f}-{q3:.3f} | {v.mean():.3f} | {v.min():.3f}-{v.max():.3f} |"

    out = [
        f"{len(lines)} hold-out splits of {lines[0]['held_out']} configurations each",
        "",
        "| model | median | IQR | mean | range |",
        "|---|---|---|---|---|",
    ]
    out += [row(k, np.array([x["held_out_spearman"][k] for x in lines])) for k in SURROGATE_KINDS]
    out.append(row("chosen by CV", np.array([x["chosen"] for x in lines])))
    kept = {k: sum(x["kept"] == k for x in lines) for k in SURROGATE_KINDS}
    out += ["", f"kept by the inner CV: {kept}"]
    for n in sorted({x["collapses_held_out"] for x in lines}):
        v = np.array([x["chosen"] for x in lines if x["collapses_held_out"] == n])
        out.append(f"splits with {n} collapses (< 0.2) held out: {v.size}, chosen model's median {np.median(v):.3f}")
    return "\n".join(out)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--score", default=None)
    p.add_argument("--splits", type=int, default=20)
    p.add_argument("--holdout", type=float, default=0.25)
    p.add_argument("--repeats", type=int, default=3, help="CV splits inside each hold-out split")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    rows = read_rows(a.runs, a.score)
    out = Path(a.out)
    done = [json.loads(x) for x in out.read_text().splitlines()] if out.is_file() else []
    have = {x["split"] for x in done}
    for s in range(a.splits):
        if s in have:
            continue
        line = one_split(rows, s, a.holdout, a.repeats)
        with out.open("a") as f:
            f.write(json.dumps(line) + "\n")
        done.append(line)
        print(f"split {s}: kept {line['kept']}, held-out Spearman {line['chosen']:.3f}", flush=True)
    print(summary(sorted(done, key=lambda x: x["split"])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
