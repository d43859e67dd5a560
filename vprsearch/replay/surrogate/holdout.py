"""The surrogate's validation repeated over many hold-out splits (nested: the model is
chosen inside each split).

One held-out quarter of ~120 configurations is ~30 configurations, and its Spearman
moves a lot with *which* quarter it is (on the Nordland design: 0.53 to 0.88 over 20
splits, by how many training collapses the quarter holds). :func:`repeated_holdout`
runs the whole procedure of :func:`vprsearch.replay.surrogate.fit.build_surrogate` for
hold-out seeds ``0..splits-1``: choose the kind by grouped CV on the fit part
(:func:`~vprsearch.replay.surrogate.models.cross_validate`, ``repeats`` splits), fit
every kind on the fit part, and score each kind and the chosen one by the Spearman of
predicted against observed held-out configuration means. The model choice never sees
the held-out part (nested cross-validation: Varma & Simon 2006, "Bias in error
estimation when using cross-validation for model selection", BMC Bioinformatics 7:91).
Split 0 is the file's own hold-out draw.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .data import Rows, SurrogateError
from .models import CANDIDATES, SURROGATE_KINDS, _spearman, choose, cross_validate, predict_every_kind

__all__ = ["COLLAPSE_BELOW", "one_split", "repeated_holdout", "split_holdout", "summarize_splits"]

COLLAPSE_BELOW = 0.2  # a held-out mean under this (Recall@1: raw pixels' level) counts as a collapse


def split_holdout(n_configs: int, fraction: float, seed: int) -> np.ndarray:
    """Indices of the held-out configurations: ``round(fraction * n)`` of them drawn by a
    numpy Generator on ``seed`` (at least 1 when fraction > 0; at least 4 left to fit)."""
    if not (isinstance(fraction, (int, float)) and 0 <= fraction < 1):
        raise SurrogateError(f"--holdout {fraction!r}: must be a fraction in [0, 1)")
    k = int(round(fraction * n_configs))
    k = max(k, 1) if fraction > 0 else 0
    if n_configs - k < 4:
        raise SurrogateError(
            f"--holdout {fraction}: holding out {k} of {n_configs} configurations leaves fewer than 4 to fit"
        )
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 20]))
    return np.sort(rng.permutation(n_configs)[:k])


def one_split(
    rows: Rows, split: int, holdout: float, repeats: int, kinds: tuple[str, ...] = CANDIDATES, **effort: int
) -> dict[str, Any]:
    """The kind of ``kinds`` chosen on hold-out split ``split`` and every kind's held-out Spearman."""
    held = split_holdout(len(rows.configs), holdout, split)
    fit = ~np.isin(rows.groups, held)
    X, y, g = rows.X[fit], rows.y[fit], rows.groups[fit]
    cv = cross_validate(X, y, g, split, repeats=repeats, kinds=kinds, **effort)
    kept = choose(cv)
    obs = np.array([rows.y[rows.groups == c].mean() for c in held])
    held_groups = rows.groups[~fit]
    scores: dict[str, float | None] = {}
    for kind, pred in predict_every_kind(X, y, rows.X[~fit], split, kinds, **effort).items():
        scores[kind] = _spearman(np.array([pred[held_groups == c].mean() for c in held]), obs)
    return {
        "split": split,
        "held_out": int(held.size),
        "kept": kept,
        "cv": {k: cv[k]["spearman"] for k in cv},
        "held_out_spearman": scores,
        "chosen": scores[kept],
        "collapses_held_out": int(np.sum(rows.sign * obs < rows.sign * COLLAPSE_BELOW)),
    }


def summarize_splits(lines: list[dict[str, Any]]) -> dict[str, Any]:
    """Median, quartiles, mean and range of the held-out Spearman over the splits, per kind
    and for the chosen model; how often each kind was chosen (the kinds the lines hold)."""

    def stats(v: list[float | None]) -> dict[str, float] | None:
        a = np.array([x for x in v if x is not None], dtype=float)
        if a.size == 0:
            return None
        q1, med, q3 = np.percentile(a, [25, 50, 75])
        return {"median": float(med), "q1": float(q1), "q3": float(q3), "mean": float(a.mean()),
                "min": float(a.min()), "max": float(a.max())}  # fmt: skip

    kinds = [k for k in SURROGATE_KINDS if any(k in x["cv"] for x in lines)]
    return {
        "splits": len(lines),
        "held_out": lines[0]["held_out"] if lines else 0,
        "chosen": stats([x["chosen"] for x in lines]),
        "per_kind": {k: stats([x["held_out_spearman"].get(k) for x in lines]) for k in kinds},
        "kept": {k: sum(x["kept"] == k for x in lines) for k in kinds},
        "rule": "nested: the kind chosen by grouped CV on each split's fit part (Varma & Simon 2006)",
    }


def repeated_holdout(
    rows: Rows,
    splits: int,
    holdout: float = 0.25,
    repeats: int = 3,
    *,
    done: list[dict[str, Any]] | None = None,
    each: Callable[[dict[str, Any]], None] | None = None,
    kinds: tuple[str, ...] = CANDIDATES,
    **effort: int,
) -> dict[str, Any]:
    """:func:`summarize_splits` of splits ``0..splits-1`` (module doc), the model chosen among
    ``kinds``; ``done``: splits already scored (not run again; a line must hold the same kinds),
    ``each``: called with every new split's line as it finishes."""
    lines = list(done or [])
    for x in lines:
        if set(x["cv"]) != set(kinds):
            raise SurrogateError(f"split {x['split']} was scored on kinds {sorted(x['cv'])}, not {sorted(kinds)}")
    have = {x["split"] for x in lines}
    for s in range(splits):
        if s not in have:
            line = one_split(rows, s, holdout, repeats, kinds, **effort)
            lines.append(line)
            if each is not None:
                each(line)
    lines.sort(key=lambda x: x["split"])
    return {**summarize_splits([x for x in lines if x["split"] < splits]), "lines": lines}
