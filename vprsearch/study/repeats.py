"""Seeded repeats of a trial: ``objective: {repeats: N}`` scores a configuration by
the mean of N runs, each with its own seed, and records their spread.

A noisy objective (a trained network: initialisation, data order, dropout) gives one
configuration scores that differ from seed to seed, so one run ranks configurations
partly by luck. Averaging N runs divides the seed noise of the score by ``sqrt(N)``
at N times the cost of a trial.

Seeds. Repeat 0 is the trial itself: its own seed and trial folder, unchanged, so
``repeats: 1`` (the default) runs exactly what a run without the key runs, and
repeat 0 of a repeated trial is that same run. Repeat r > 0 has the seed
:func:`repeat_seed` derives from (trial seed, r), a pure function like the trial
seed itself (:mod:`vprsearch.study.seeds`), so a resumed or re-run trial repeats
the same runs; its folder is ``<trial_dir>/repeats/<r>``.

The aggregate (:func:`aggregate`) is one result dict, read by the study as a single
trial's: the score key and every other number that is finite in all runs is the
mean over the runs, ``metrics["seconds"]`` the sum, and ``metrics["repeats"]``
holds ``n``, ``seeds``, ``score`` (the score's key), ``sd`` (the sample standard
deviation of each averaged number, ddof = 1), ``se`` (the standard error of the
mean score, ``sd / sqrt(n)``) and ``values`` (the score of every run, in order).
A repeat that raises :class:`~vprsearch.errors.TrialFailed`, returns the failed
marker, no score or a non-finite one fails the whole trial, with a reason that
names the repeat and its seed; the runs after it are not started.
"""

from __future__ import annotations

import math
import numbers
import statistics
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TrialFailed
from ..optimizers.base import seed_sequence

__all__ = ["aggregate", "repeat_count", "repeat_dir", "repeat_seed", "run_repeats"]

FAILED = "__trial_failed__"  # the marker dict key execute_trial returns for a TrialFailed
_REPEAT_PURPOSE = 2  # the second word of a repeat seed's entropy (trial seeds use 1)


def repeat_count(space: Mapping[str, Any] | None) -> int:
    """``objective.repeats`` of a resolved space dict (absent, or no space: 1)."""
    return int(((space or {}).get("objective") or {}).get("repeats", 1))


def repeat_seed(seed: int, r: int) -> int:
    """The seed of repeat ``r`` of a trial whose seed is ``seed`` (31 bits).

    ``r == 0`` gives ``seed`` itself (the trial's own run). Otherwise the first uint32
    of ``numpy.random.SeedSequence([seed, 2, r])``, shifted right by one: the trial
    seeds are ``SeedSequence([run_seed, 1, number])`` (:func:`~.seeds.trial_seed`),
    so the purpose word 2 keeps the two families apart, and SeedSequence's hash makes
    nearby (seed, r) pairs give unrelated seeds.
    """
    if r == 0:
        return int(seed)
    return int(seed_sequence(seed, _REPEAT_PURPOSE, r).generate_state(1, dtype=np.uint32)[0] >> 1)


def repeat_dir(trial_dir: str | None, r: int) -> str | None:
    """Repeat ``r``'s folder: the trial's own for r = 0, else ``<trial_dir>/repeats/<r>``."""
    if trial_dir is None or r == 0:
        return trial_dir
    return str(Path(trial_dir) / "repeats" / str(r))


def run_repeats(call: Callable[[int, str | None], Any], n: int, seed: int, trial_dir: str | None, score: str) -> Any:
    """Run ``call(seed_r, trial_dir_r)`` for r = 0 .. n-1, one after another; the
    :func:`aggregate` of the results, or the failed marker of the first repeat that
    failed (``{"__trial_failed__": "repeat r of n (seed s): why"}``).

    ``score``: the space's score key (a float result is that score). Exceptions other
    than :class:`~vprsearch.errors.TrialFailed` propagate, as they do without repeats.
    """
    runs: list[dict] = []
    seeds = [repeat_seed(seed, r) for r in range(n)]
    for r, s in enumerate(seeds):
        try:
            out = call(s, repeat_dir(trial_dir, r))
        except TrialFailed as e:
            out = {FAILED: str(e)}
        problem, result = _as_result(out, score, runs[0] if runs else None)
        if problem is not None:
            return {FAILED: f"repeat {r} of {n} (seed {s}): {problem}"}
        runs.append(result)
    return aggregate(runs, seeds, score)


def _as_result(out: Any, score: str, first: dict | None) -> tuple[str | None, dict]:
    """One run's result as a dict holding a finite score, or why it cannot count.

    The score is ``out[score]``, else ``out["value"]``, as the study reads it; a
    number is the score itself. Every run must name its score as the ``first`` did.
    """
    if isinstance(out, dict):
        if FAILED in out:
            return str(out[FAILED]), {}
        key = score if score in out else "value"
        if key not in out:
            return f"objective returned keys {sorted(out)[:12]} without the score {score!r}", {}
        result = dict(out)
    else:
        try:
            result = {score: float(out)}
        except (TypeError, ValueError):
            return f"objective returned {type(out).__name__}, not a number or a dict", {}
        key = score
    v = result[key]
    if not _number(v) or not math.isfinite(v):
        return f"score {key} is {v!r}", {}
    if first is not None and key != (score if score in first else "value"):
        return f"the score is {key!r} here, not as in repeat 0's result", {}
    return None, result


def _number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _finite_numbers(values: list[Any]) -> list[float] | None:
    """``values`` as floats when every one is a finite number, else None."""
    if not all(_number(v) and math.isfinite(v) for v in values):
        return None
    return [float(v) for v in values]


def _interval_mean(values: list[Any]) -> list[float] | None:
    """The endpoint means of ``[lo, hi]`` pairs, when every run has two finite numbers."""
    if not all(isinstance(v, (list, tuple)) and len(v) == 2 for v in values):
        return None
    lo, hi = _finite_numbers([v[0] for v in values]), _finite_numbers([v[1] for v in values])
    return None if lo is None or hi is None else [statistics.fmean(lo), statistics.fmean(hi)]


def _combine(key: str, values: list[Any], sd: dict[str, float]) -> Any:
    """One metric over the runs (``values``, repeat 0 first); ``sd`` gets its spread.

    A number: the mean when it is finite in every run (the value itself when all runs
    agree, so an exact count stays exact), else None; ``<key>_ci`` intervals: the mean
    of each endpoint; a boolean: kept when every run agrees, else None; anything else
    (text, curves, nested reports): repeat 0's.
    """
    first = values[0]
    if _number(first):
        nums = _finite_numbers(values)
        if nums is None:
            return None
        sd[key] = statistics.stdev(nums)
        return first if all(v == first for v in values) else statistics.fmean(nums)
    if key.endswith("_ci"):
        mean = _interval_mean(values)
        return first if mean is None else mean
    if isinstance(first, bool):
        return first if all(v is first for v in values) else None
    return first


def aggregate(runs: list[dict], seeds: list[int], score: str) -> dict:
    """The trial result of ``runs`` (each a result dict with a finite score, repeat 0
    first; at least two), with ``metrics["repeats"]`` as the module docstring says.

    With the mean score ``m = (1/n) sum v_r``, the spread is the sample standard
    deviation ``sd = sqrt(sum (v_r - m)^2 / (n - 1))`` and the standard error of the
    mean ``se = sd / sqrt(n)``. Keys are repeat 0's (a key missing from a later run
    gives None for a number). ``seconds`` is the sum over the runs when every run
    reports it; otherwise it is left out and the study records the measured time of
    the whole call, which covers every run.
    """
    n = len(runs)
    key = score if score in runs[0] else "value"
    sd: dict[str, float] = {}
    out = {k: _combine(k, [r.get(k) for r in runs], sd) for k in runs[0] if k != "seconds"}
    seconds = _finite_numbers([r.get("seconds") for r in runs])
    if seconds is not None:
        out["seconds"] = math.fsum(seconds)
    out["repeats"] = {
        "n": n,
        "seeds": list(seeds),
        "score": key,
        "sd": sd,
        "se": sd[key] / math.sqrt(n),
        "values": {key: [float(r[key]) for r in runs]},
    }
    return out
