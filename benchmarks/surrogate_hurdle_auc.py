"""Does the hurdle's classifier find held-out collapses? The AUC over hold-out splits.

    python benchmarks/surrogate_hurdle_auc.py benchmarks/surrogate_runs/design-s{0,1,2} --score recall@1 --splits 20

For each hold-out split (:func:`vprsearch.replay.surrogate.holdout.split_holdout`, the
nested evaluation's draws) the hurdle's classifier is fitted on the fit part as the hurdle
fits it (threshold :func:`~vprsearch.replay.surrogate.hurdle.collapse_threshold`, the
split's seed, the GP's restarts) and the held-out configurations are scored by their mean
``P(collapse)``. The AUC (Mann-Whitney: the chance that a held-out collapse, mean below
:data:`~vprsearch.replay.surrogate.holdout.COLLAPSE_BELOW`, gets a higher probability than a
held-out configuration that trained, ties a half) is printed for each split that holds out
a collapse, with the median and range.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vprsearch.replay.surrogate.data import read_rows  # noqa: E402
from vprsearch.replay.surrogate.holdout import COLLAPSE_BELOW, split_holdout  # noqa: E402
from vprsearch.replay.surrogate.hurdle import collapse_threshold, fit_classifier  # noqa: E402
from vprsearch.replay.surrogate.models import GP_RESTARTS  # noqa: E402


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """``P(a > b) + P(a = b) / 2`` over every pair of a positive ``a`` and a negative ``b``."""
    a, b = pos[:, None], neg[None, :]
    return float(np.mean((a > b) + 0.5 * (a == b)))


def one_split(rows, split: int, holdout: float) -> dict:
    """The threshold, the collapsed fit trials and the held-out AUC (None without a held-out collapse)."""
    from threadpoolctl import threadpool_limits

    held = split_holdout(len(rows.configs), holdout, split)
    fit = ~np.isin(rows.groups, held)
    y = rows.y[fit]
    t = collapse_threshold(y)
    with threadpool_limits(1):
        gpc = fit_classifier(rows.X[fit], y < t, split, GP_RESTARTS)
    hg = rows.groups[~fit]
    p = gpc.predict_proba(rows.X[~fit])[:, 1] if gpc is not None else np.zeros(hg.size)
    pm = np.array([p[hg == c].mean() for c in held])
    obs = np.array([rows.y[rows.groups == c].mean() for c in held])
    down = obs < COLLAPSE_BELOW
    return {"split": split, "threshold": t, "collapsed_fit_trials": int(np.sum(y < t)),
            "held_out_collapses": int(down.sum()), "auc": auc(pm[down], pm[~down]) if down.any() else None}  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--score", default=None)
    p.add_argument("--splits", type=int, default=20)
    p.add_argument("--holdout", type=float, default=0.25)
    a = p.parse_args()
    rows = read_rows(a.runs, a.score)
    lines = [one_split(rows, s, a.holdout) for s in range(a.splits)]
    for x in lines:
        print(x, flush=True)
    aucs = [x["auc"] for x in lines if x["auc"] is not None]
    thr, n = [x["threshold"] for x in lines], [x["collapsed_fit_trials"] for x in lines]
    print(f"threshold {min(thr):.3f}-{max(thr):.3f}; collapsed fit trials {min(n)}-{max(n)}; AUC over the "
          f"{len(aucs)} splits with a held-out collapse: median {np.median(aucs):.3f}, range "
          f"{min(aucs):.3f}-{max(aucs):.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
