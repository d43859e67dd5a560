"""How well a surrogate predicts configurations it never saw, over many hold-out splits.

    python benchmarks/surrogate_holdout.py benchmarks/surrogate_runs/design-s{0,1,2} \
        --score recall@1 --splits 20 --out benchmarks/figures/surrogate_holdout.jsonl

``vprsearch surrogate`` holds out one seeded quarter of the configurations and reports
one Spearman on it. With ~30 held-out configurations that one figure moves a lot with
*which* quarter is held out (a split with three training collapses in it scores far
lower than one without). This repeats the whole procedure for ``--splits`` hold-out seeds
(Varma & Simon 2006, "Bias in error estimation when using cross-validation for model
selection", BMC Bioinformatics 7:91: nested CV, so the model choice is made inside each
split and never sees its held-out part), with
:func:`vprsearch.replay.surrogate.holdout.one_split` (``vprsearch surrogate --splits K``
stores the same summary in the file). Lines are appended to ``--out`` as splits finish; a
split already there is not run again. The summary is the median, quartiles and mean over
the splits, per kind and for the chosen model.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vprsearch.replay.surrogate.data import read_rows  # noqa: E402
from vprsearch.replay.surrogate.holdout import repeated_holdout  # noqa: E402
from vprsearch.replay.surrogate.models import CANDIDATES, SURROGATE_KINDS  # noqa: E402

EARLIER = ("gp", "warped_gp", "forest", "ensemble")  # the kinds before the hurdle


def chosen_among(line: dict, kinds: tuple[str, ...]) -> float | None:
    """The held-out Spearman of the kind the split's inner CV would have kept among ``kinds``
    (the higher CV Spearman, the first on a tie: the lines keep no RMSE to break it)."""
    cv = line["cv"]
    kept = max(kinds, key=lambda k: cv[k] if cv.get(k) is not None else -1.0)
    return line["held_out_spearman"][kept]


def _stats(v: list) -> dict:
    a = np.array([x for x in v if x is not None], dtype=float)
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return {
        "median": med,
        "q1": q1,
        "q3": q3,
        "mean": a.mean(),
        "min": a.min(),
        "max": a.max(),
        "n08": int(np.sum(a >= 0.8)),
    }


def table(rep: dict) -> str:
    """The summary as the markdown the docs quote."""

    def row(name: str, s: dict) -> str:
        return (
            f"| {name} | {s['median']:.3f} | {s['q1']:.3f}-{s['q3']:.3f} | {s['mean']:.3f} | "
            f"{s['min']:.3f}-{s['max']:.3f} | {s['n08']} |"
        )

    lines = rep["lines"]
    out = [
        f"{rep['splits']} hold-out splits of {rep['held_out']} configurations each",
        "",
        "| model | median | IQR | mean | range | splits >= 0.8 |",
        "|---|---|---|---|---|---|",
    ]
    per = {k: _stats([x["held_out_spearman"].get(k) for x in lines]) for k in SURROGATE_KINDS if rep["per_kind"].get(k)}
    out += [row(k, s) for k, s in per.items()]
    out += [row("chosen by CV", _stats([x["chosen"] for x in lines]))]
    if all("hurdle" in x["cv"] for x in lines):
        out += [row("chosen by CV among the earlier four", _stats([chosen_among(x, EARLIER) for x in lines]))]
    out += ["", f"kept by the inner CV: {rep['kept']}"]
    for n in sorted({x["collapses_held_out"] for x in lines}):
        v = [x["chosen"] for x in lines if x["collapses_held_out"] == n]
        out.append(f"splits with {n} collapses held out: {len(v)}, chosen model's median {np.median(v):.3f}")
    return "\n".join(out)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--score", default=None)
    p.add_argument("--splits", type=int, default=20)
    p.add_argument("--holdout", type=float, default=0.25)
    p.add_argument("--repeats", type=int, default=3, help="CV splits inside each hold-out split")
    p.add_argument("--out", required=True)
    p.add_argument("--kinds", default=",".join(CANDIDATES), help="candidate models, comma-separated")
    a = p.parse_args()
    kinds = tuple(k for k in a.kinds.split(",") if k)
    rows = read_rows(a.runs, a.score)
    out = Path(a.out)
    done = [json.loads(x) for x in out.read_text().splitlines()] if out.is_file() else []

    def each(line: dict) -> None:
        with out.open("a") as f:
            f.write(json.dumps(line) + "\n")
        print(f"split {line['split']}: kept {line['kept']}, held-out Spearman {line['chosen']:.3f}", flush=True)

    print(table(repeated_holdout(rows, a.splits, a.holdout, a.repeats, done=done, each=each, kinds=kinds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
