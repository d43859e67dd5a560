"""The figures of a comparison: summaries, best-so-far curves, reaching the target, the Bayesian tests.

Every function works on goodness ``g = s * value`` (larger is better, see
:mod:`vprsearch.compare.runner`) and gives back numbers in the score's own units.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import rankdata

from .bayes import SamplerSettings, best_pair, plackett_luce
from .data import RunData

TARGET_FRACTION = 0.01  # default target: 1 % of the observed range below the best
ROPE_FRACTION = 0.005  # default ROPE: 0.5 % of the observed range
SECONDS_POINTS = 101


def _num(v: float | None) -> float | None:
    """JSON-safe number: nan / inf -> None."""
    return None if v is None or not math.isfinite(v) else float(v)


def _nums(a: np.ndarray) -> list[float | None]:
    """``a`` as a JSON-safe list (:func:`_num` of each)."""
    return [_num(float(v)) for v in a]


def _summary(values: list[float]) -> dict[str, Any]:
    """n, median, quartiles, IQR, mean, sample SD (None for one value), min and max; all None for none."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return {
            "n": 0,
            "median": None,
            "q25": None,
            "q75": None,
            "iqr": None,
            "mean": None,
            "sd": None,
            "min": None,
            "max": None,
        }
    q25, med, q75 = np.percentile(x, [25, 50, 75])
    return {
        "n": int(x.size),
        "median": float(med),
        "q25": float(q25),
        "q75": float(q75),
        "iqr": float(q75 - q25),
        "mean": float(x.mean()),
        "sd": float(x.std(ddof=1)) if x.size > 1 else None,
        "min": float(x.min()),
        "max": float(x.max()),
    }


def _held(runs: list[RunData], t_max: int) -> np.ndarray:
    """[R, t_max] best-so-far goodness, each run's last value held past its end."""
    out = np.full((len(runs), t_max), np.nan)
    for i, r in enumerate(runs):
        b = r.best_so_far
        if b.size:
            out[i, : b.size] = b
            out[i, b.size :] = b[-1]
    return out


def _on_seconds(run: RunData, grid: np.ndarray) -> np.ndarray:
    """Best-so-far goodness [len(grid)] of trials whose cumulative seconds <= tau."""
    b = run.best_so_far
    if b.size == 0:
        return np.full(grid.size, np.nan)
    c = np.cumsum(run.seconds)
    idx = np.searchsorted(c, grid, side="right") - 1  # last trial done by tau
    return np.where(idx >= 0, b[np.clip(idx, 0, None)], np.nan)


def _bands(mat: np.ndarray, sign: float) -> dict[str, list]:
    """Median and 25/75 % quantiles over rows (runs), in the score's own units."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan columns -> nan
        q = np.nanpercentile(mat, [25, 50, 75], axis=0)  # [3, T] goodness
    lo, med, hi = sign * q
    # in own units, for minimize the 25 % goodness quantile is the 75 % score quantile
    if sign < 0:
        lo, hi = hi, lo
    return {"median": _nums(med), "q25": _nums(lo), "q75": _nums(hi)}


def _reach(run: RunData, target_g: float) -> tuple[int | None, float | None]:
    """The trials (1-based) and compute seconds a run took to reach ``target_g``; (None, None) if it never did."""
    b = run.best_so_far
    hit = np.nonzero(b >= target_g)[0]  # nan compares False
    if hit.size == 0:
        return None, None
    i = int(hit[0])
    return i + 1, float(np.cumsum(run.seconds)[i])


def _pl_blocks(groups: dict[str, list[RunData]], names: list[str], worst: float) -> tuple[list[dict[int, float]], str]:
    """Per-seed blocks if every optimizer has the same seeds once each, else replicates."""
    seeds = [[r.seed for r in groups[n]] for n in names]
    aligned = all(len(set(s)) == len(s) and None not in s for s in seeds) and all(
        set(s) == set(seeds[0]) for s in seeds
    )
    blocks: list[dict[int, float]] = []
    if aligned:
        for seed in sorted(seeds[0]):
            blocks.append(
                {
                    k: (r.final if r.final is not None else worst)
                    for k, n in enumerate(names)
                    for r in groups[n]
                    if r.seed == seed
                }
            )
        return blocks, "seed"
    reps = max(len(groups[n]) for n in names)
    for j in range(reps):
        block = {}
        for k, n in enumerate(names):
            ordered = sorted(groups[n], key=lambda r: (r.seed is None, r.seed, r.dir))
            if j < len(ordered):
                block[k] = ordered[j].final if ordered[j].final is not None else worst
        blocks.append(block)
    return blocks, "replicate"


@dataclass
class _Frame:
    """What every figure is measured against: the goodness range, target and ROPE."""

    g_min: float
    g_max: float
    target_g: float  # the target in goodness units (sign * score)
    target_src: str  # "default" or "given"
    rope: float
    rope_src: str

    @property
    def span(self) -> float:
        """The observed goodness range, max - min."""
        return self.g_max - self.g_min


def _frame(runs: list[RunData], target: float | None, rope: float | None) -> _Frame:
    """The range of goodness over every ok trial, and the target and ROPE (given or default)."""
    sign = runs[0].sign
    all_g = np.concatenate([r.sign * r.values for r in runs])
    all_g = all_g[np.isfinite(all_g)]
    if all_g.size == 0:
        raise ValueError(f"no run has an ok trial: {[r.dir for r in runs]}")
    g_min, g_max = float(all_g.min()), float(all_g.max())
    span = g_max - g_min
    if target is None:
        target_g, target_src = g_max - TARGET_FRACTION * span, "default"
    else:
        if not math.isfinite(target):
            raise ValueError(f"--target must be a finite number, got {target!r}")
        target_g, target_src = sign * float(target), "given"
    if rope is None:
        rope_v, rope_src = ROPE_FRACTION * span, "default"
    else:
        if not (math.isfinite(rope) and rope >= 0):
            raise ValueError(f"--rope must be a finite number >= 0, got {rope!r}")
        rope_v, rope_src = float(rope), "given"
    return _Frame(g_min, g_max, target_g, target_src, rope_v, rope_src)


def _optimizer_row(name: str, g: list[RunData], target_g: float, final_rank: float | None) -> dict[str, Any]:
    """One optimizer's runs: final scores, reaching the target, failures, compute."""
    finals = [r.final for r in g if r.final is not None]
    reach = [_reach(r, target_g) for r in g]
    r_trials = [t for t, _ in reach if t is not None]
    r_secs = [s for _, s in reach if s is not None]
    return {
        "name": name,
        "n_runs": len(g),
        "seeds": [r.seed for r in g],
        "runs": [r.dir for r in g],
        "final": {**_summary(finals), "values": finals, "runs_without_ok": sum(r.final is None for r in g)},
        "reach": {
            "fraction": len(r_trials) / len(g),
            "n_reached": len(r_trials),
            "trials": [t for t, _ in reach],
            "seconds": [s for _, s in reach],
            "median_trials": float(np.median(r_trials)) if r_trials else None,
            "median_seconds": float(np.median(r_secs)) if r_secs else None,
        },
        "failures": {
            key: int(sum(int(r.counts.get(key, 0)) for r in g))
            for key in ("trials", "failed", "timeout", "pruned", "repeats")
        },
        "compute_seconds": _summary([float(r.seconds.sum()) for r in g]),
        "final_rank": final_rank,
        **budget_row([r.evaluations for r in g], [r.budget for r in g]),
    }


def budget_row(evaluations: list[int], budgets: list[int | None]) -> dict[str, Any]:
    """``evaluations`` (distinct ones: median, min, max over the runs) and ``budget`` (the one
    budget of the runs, or None when they differ or none recorded one) of an optimizer."""
    e = np.asarray(evaluations, dtype=float)
    known = {b for b in budgets if b is not None}
    return {
        "evaluations": {
            "median": float(np.median(e)) if e.size else None,
            "min": int(e.min()) if e.size else None,
            "max": int(e.max()) if e.size else None,
            "values": [int(v) for v in evaluations],
        },
        "budget": known.pop() if len(known) == 1 and None not in budgets else None,
        "budgets": sorted(known),
    }


def fairness_warnings(groups: dict[str, list[RunData]]) -> list[str]:
    """What makes a comparison unfair or thin, one line each: a single run, an optimizer
    with one run, runs that repeat a seed, budgets that differ, and runs that spent fewer
    (or more) distinct evaluations than their budget."""
    warn: list[str] = []
    runs = [r for g in groups.values() for r in g]
    if len(runs) == 1:
        warn.append(f"a single run ({runs[0].dir}): nothing to compare it with")
    for name, g in groups.items():
        seeds = [r.seed for r in g if r.seed is not None]
        dup = sorted({s for s in seeds if seeds.count(s) > 1})
        if dup:
            dirs = [r.dir for r in g if r.seed in dup]
            warn.append(f"{name}: runs repeat seed(s) {dup} ({', '.join(dirs)}): they are not independent samples")
        if len(g) == 1 and len(runs) > 1:
            warn.append(f"{name}: one run only; its probabilities rest on a single seed")
    budgets = sorted({r.budget for r in runs if r.budget is not None})
    if len(budgets) > 1:
        by = {b: [r.dir for r in runs if r.budget == b] for b in budgets}
        warn.append("unequal budgets: " + "; ".join(f"{b} ({len(d)} runs, e.g. {d[0]})" for b, d in by.items()))
    short = [r for r in runs if r.budget is not None and r.evaluations != r.budget]
    if short:
        eg = ", ".join(f"{r.dir}: {r.evaluations} of {r.budget}" for r in short[:3])
        warn.append(
            f"{len(short)} run(s) spent a number of distinct evaluations other than their budget "
            f"({eg}{', ...' if len(short) > 3 else ''}): the optimizers did not spend equal budgets"
        )
    return warn


def _pairwise_best(
    groups: dict[str, list[RunData]],
    names: list[str],
    direction: str,
    rope: float,
    sampler: SamplerSettings,
    warn: list[str],
) -> list[dict]:
    """BEST for every pair of optimizers on their final scores (warnings appended to ``warn``)."""
    pairwise = []
    for a, b in itertools.combinations(names, 2):
        ya = [r.final for r in groups[a] if r.final is not None]
        yb = [r.final for r in groups[b] if r.final is not None]
        if not ya or not yb:
            warn.append(f"BEST {a} vs {b} skipped: a group has no run with an ok trial")
            continue
        if min(len(ya), len(yb)) < 3:
            # with 2 scores a group's posterior of (mu, sigma) keeps mass out to the
            # prior's bounds (the integral over sigma of sigma^-n * sigma diverges slowly)
            warn.append(
                f"BEST {a} vs {b}: fewer than 3 runs in a group, the posterior is "
                f"dominated by the vague prior; run more seeds"
            )
        res = best_pair(ya, yb, direction=direction, rope=rope, settings=sampler)
        pairwise.append({"a": a, "b": b, **res})
        d = res["diagnostics"]
        if d and d["warning"]:
            warn.append(f"BEST {a} vs {b}: {d['warning']}")
    return pairwise


def _plackett_luce(
    groups: dict[str, list[RunData]], names: list[str], direction: str, sampler: SamplerSettings, warn: list[str]
) -> dict | None:
    """Plackett-Luce over three or more optimizers (None for two, or when it cannot run)."""
    if len(names) < 3:
        return None
    worst = -np.inf if direction == "maximize" else np.inf
    blocks, kind = _pl_blocks(groups, names, worst)
    try:
        res = plackett_luce(blocks, len(names), direction=direction, settings=sampler)
    except ValueError as e:
        warn.append(f"Plackett-Luce skipped: {e}")
        return None
    if res["diagnostics"]["warning"]:
        warn.append(f"Plackett-Luce: {res['diagnostics']['warning']}")
    return {
        "blocks": kind,
        "n_blocks": res["n_blocks"],
        "p_best": dict(zip(names, res["p_best"])),
        "worth_mean": dict(zip(names, res["worth_mean"])),
        "expected_rank": dict(zip(names, res["expected_rank"])),
        "diagnostics": res["diagnostics"],
    }


def _run_row(r: RunData) -> dict[str, Any]:
    """One run as ``comparison.json`` lists it."""
    return {
        "dir": r.dir,
        "name": r.name,
        "optimizer": r.optimizer,
        "seed": r.seed,
        "trials": int(r.values.size),
        "final": r.final,
        "compute_seconds": float(r.seconds.sum()),
        "counts": {k: int(v) for k, v in r.counts.items() if isinstance(v, (int, np.integer))},
    }


@dataclass
class _Ranks:
    """Every run's best-so-far over the trials and the optimizers' average rank at each trial."""

    t_max: int  # the longest run's trial count
    held: np.ndarray  # [R, t_max] best-so-far goodness, held past a run's end (:func:`_held`)
    opt_of: np.ndarray  # [R] the index of each run's optimizer in the sorted names
    mean_rank: dict[str, np.ndarray]  # optimizer -> [t_max] average rank of its runs


def _ranks(runs: list[RunData], names: list[str]) -> _Ranks:
    """All runs of all optimizers ranked at each ``t`` (1 = best, ties averaged, no ok trial yet worst)."""
    t_max = max(r.values.size for r in runs)
    held = _held(runs, t_max)  # [R, T]
    if t_max:
        ranks = rankdata(-np.nan_to_num(held, nan=-np.inf), axis=0, method="average")
    else:
        ranks = np.zeros((len(runs), 0))
    opt_of = np.array([names.index(r.optimizer) for r in runs])
    mean_rank = {n: ranks[opt_of == k].mean(axis=0) for k, n in enumerate(names)}
    return _Ranks(t_max, held, opt_of, mean_rank)


def _anytime(runs: list[RunData], groups: dict[str, list[RunData]], names: list[str], ranks: _Ranks) -> dict:
    """The anytime curves (median and 25-75 % band over seeds) on the trial and compute-seconds axes."""
    sign = runs[0].sign
    total_s = max(float(r.seconds.sum()) for r in runs)
    s_grid = np.linspace(0.0, total_s, SECONDS_POINTS) if total_s > 0 else np.array([0.0])
    curves_t, curves_s = {}, {}
    for k, n in enumerate(names):
        curves_t[n] = _bands(ranks.held[ranks.opt_of == k], sign)
        curves_s[n] = _bands(np.array([_on_seconds(r, s_grid) for r in groups[n]]), sign)
    return {
        "trials": {"grid": list(range(1, ranks.t_max + 1)), "curves": curves_t},
        "seconds": {"grid": [float(v) for v in s_grid], "curves": curves_s},
    }
