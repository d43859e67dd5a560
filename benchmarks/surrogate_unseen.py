"""A surrogate file's ranking of real runs it was never fitted on.

    python benchmarks/surrogate_unseen.py search_spaces/surrogates/nordland_surrogate.json \
        benchmarks/surrogate_runs/design-s0 benchmarks/surrogate_runs/cliff-s0

The first run folder is read only for its space (the surrogate's design run); the trials
of the others, read on its space (``read_rows``: a narrower copy, or design points trained
again, are fine), are averaged per configuration over their own seeds and compared with
the file's predictions there: Spearman's rho over the configurations, and its 95 %
bootstrap interval over them. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vprsearch.replay.surrogate.data import read_rows  # noqa: E402
from vprsearch.replay.surrogate.file import load_file  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("surrogate")
    p.add_argument("design", help="the run whose space the trials are read on (its own trials are left out)")
    p.add_argument("runs", nargs="+", help="run folders the surrogate was not fitted on")
    p.add_argument("--score", default="recall@1")
    p.add_argument("--boot", type=int, default=2000)
    a = p.parse_args()
    _, _, predict = load_file(a.surrogate)
    n_design = len(read_rows([a.design], score=a.score).y)
    rows = read_rows([a.design, *a.runs], score=a.score)
    unseen = np.arange(len(rows.y)) >= n_design  # read_rows keeps the runs' order
    groups = np.unique(rows.groups[unseen])
    X = np.array([rows.X[rows.groups == g][0] for g in groups])  # [C, d]
    y = np.array([rows.y[(rows.groups == g) & unseen].mean() for g in groups])  # [C]
    pred = predict(X)
    rho = float(spearmanr(pred, y).statistic)
    rng = np.random.default_rng(0)
    boots = []
    for _ in range(a.boot):
        i = rng.integers(0, len(y), len(y))
        if len(np.unique(y[i])) > 1 and len(np.unique(pred[i])) > 1:
            boots.append(spearmanr(pred[i], y[i]).statistic)
    lo, hi = np.percentile(boots, [2.5, 97.5]) if boots else (float("nan"), float("nan"))
    out = {"runs": a.runs, "configurations": len(groups), "trials": int(unseen.sum()), "spearman": rho}
    out |= {"ci95": [float(lo), float(hi)], "real": [float(y.min()), float(y.max())]}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
