"""The leaderboard's order and which trials the best cannot be told apart from.

Ordering (docs/architecture.md, "Ranking trials": BCR saturates, so ties on the primary
score are broken by ``objective.tiebreak``, default recall@1):

1. ``ok`` trials with a finite value, best first in the objective's direction
   (maximize: larger first); ties broken by ``tiebreak_value`` and then by number.
   The tiebreak is "larger is better" (recalls, AUC, MAE, BCR) unless its name is
   ``size_mib`` or ``eta_m`` (smaller is better). A trial with no tiebreak value
   comes after those with one at the same score.
   Noise-aware BCR (score ``bcr``, maximized): a trial whose metrics say
   ``bcr_saturated: true`` (its binary model is within noise of, or better than, its
   full-precision twin) has a BCR that only says "no measurable loss", so the
   saturated trials come first, ranked among themselves by the tiebreak, and the
   other trials follow by BCR (:func:`vprsearch.scores.bcr_sort_key`). Trials
   without the flag (older runs) are never saturated, so older leaderboards keep
   their order.
2. every other finished trial (failed, timeout, pruned, or ok without a value), by number;
3. trials still ``running``, by number.

Uncertainty (issue 12): the best and every ranked trial whose 95 % interval overlaps
the best's are ``top_indistinguishable`` (:func:`indistinguishable_from_best`); a
trial averaged over seed repeats has its interval widened by their spread
(:func:`judged_interval`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache
from typing import Any

from ..scores import bcr_sort_key
from ..space.file import DIRECTIONS
from .values import CONFIDENCE, LeaderboardError, _count, _finite, _interval, _saturated

# Tiebreak scores where smaller is better; every other tiebreak is maximised.
_MINIMIZED_TIEBREAKS = ("size_mib", "eta_m")


def tiebreak_direction(name: str | None) -> str:
    """``"minimize"`` for ``size_mib``/``eta_m``, else ``"maximize"`` (recalls, AUC, ...)."""
    return "minimize" if name in _MINIMIZED_TIEBREAKS else "maximize"


def repeat_spread(metrics: Any, key: str | None = None) -> dict | None:
    """``{"n", "sd", "se"}`` of ``key`` (default: the score the repeats were run for)
    from ``metrics["repeats"]`` (:mod:`vprsearch.study.repeats`): ``sd`` the sample SD
    over the n runs, ``se = sd / sqrt(n)``. None without n >= 2 runs and a finite SD."""
    rep = metrics.get("repeats") if isinstance(metrics, dict) else None
    if not isinstance(rep, dict) or not isinstance(rep.get("sd"), dict):
        return None
    n = _count(rep.get("n"))
    sd = _finite(rep["sd"].get(rep.get("score") if key is None else key))
    if n is None or n < 2 or sd is None:
        return None
    return {"n": n, "sd": sd, "se": sd / math.sqrt(n)}


def _ranked(t: dict) -> bool:
    """True for a trial that takes a place in the ranking: ``ok`` with a finite value."""
    return t["status"] == "ok" and t["value"] is not None


def rank_key(
    value: float,
    tiebreak_value: float | None,
    number: int,
    metrics: dict | None,
    *,
    score: str | None,
    direction: str,
    tiebreak: str | None,
) -> tuple:
    """Sort key (ascending = best first) of one ranked trial: the leaderboard's one rule.

    ``value``: the finite score; ``tiebreak_value``: the tiebreak score or None;
    ``metrics``: the trial's metrics (only ``bcr_saturated`` is read). With
    ``score == "bcr"`` maximized, :func:`vprsearch.scores.bcr_sort_key` decides the
    primary order (saturated trials first, by the tiebreak); otherwise the value in
    the objective's direction. Then the tiebreak (a missing one last), then the number.
    ``Study.best`` should pick ``min(ok trials, key=rank_key(...))`` so that the run's
    best and the leaderboard's best are the same trial.
    """
    if direction not in DIRECTIONS:
        raise LeaderboardError(f"direction must be one of {list(DIRECTIONS)}, got {direction!r}")
    st = -1.0 if tiebreak_direction(tiebreak) == "maximize" else 1.0  # ascending on st * tb
    tb = _finite(tiebreak_value)
    if score == "bcr" and direction == "maximize":
        # bcr_sort_key is "larger is better": give it the tiebreak oriented that way
        oriented = -math.inf if tb is None else -st * tb
        group, primary = bcr_sort_key(value, _saturated(metrics), oriented)
        head: tuple = (-group, -primary)
    else:
        head = ((-1.0 if direction == "maximize" else 1.0) * value,)
    return (*head, tb is None, st * tb if tb is not None else 0.0, number)


def plain_rank_key(direction: str, tiebreak: str | None) -> Callable[[float, Any, int], tuple]:
    """:func:`rank_key` of the plain order (every score but the noise-aware BCR
    maximized), as ``key(value, tiebreak_value, number)`` with its constants worked out
    once: the leaderboard's sort and the study's best take a key per trial."""
    sign = -1.0 if direction == "maximize" else 1.0
    st = -1.0 if tiebreak_direction(tiebreak) == "maximize" else 1.0

    def key(value: float, tiebreak_value: Any, number: int) -> tuple:
        tb = _finite(tiebreak_value)
        return (sign * value, tb is None, st * tb if tb is not None else 0.0, number)

    return key


def sort_trials(trials: list[dict], direction: str, tiebreak: str | None, score: str | None = None) -> list[dict]:
    """Leaderboard order (see the module docstring); ``trials`` must be normalised.

    ``score``: the optimised score's name; ``"bcr"`` turns on the saturated-BCR rule
    (:func:`rank_key`). Left out, the order is the plain value/tiebreak/number one.
    """
    if direction not in DIRECTIONS:
        raise LeaderboardError(f"direction must be one of {list(DIRECTIONS)}, got {direction!r}")

    if score == "bcr" and direction == "maximize":

        def key(t: dict) -> tuple:
            return rank_key(
                t["value"],
                t["tiebreak_value"],
                t["number"],
                t.get("metrics"),
                score=score,
                direction=direction,
                tiebreak=tiebreak,
            )

    else:
        plain = plain_rank_key(direction, tiebreak)

        def key(t: dict) -> tuple:
            return plain(t["value"], t["tiebreak_value"], t["number"])

    ranked = sorted((t for t in trials if _ranked(t)), key=key)
    done = sorted((t for t in trials if not _ranked(t) and t["status"] != "running"), key=lambda t: t["number"])
    running = sorted((t for t in trials if t["status"] == "running"), key=lambda t: t["number"])
    return ranked + done + running


# ---------------------------------------------------------- the intervals
def _overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """True when the closed intervals ``a`` and ``b`` share a point."""
    return a[0] <= b[1] and b[0] <= a[1]


@lru_cache(maxsize=64)
def _t_quantile(df: int) -> float:
    """Student's t quantile of ``(1 + CONFIDENCE) / 2`` at ``df`` degrees of freedom."""
    from scipy.stats import t as student_t  # only for runs with seed repeats

    return float(student_t.ppf(0.5 + CONFIDENCE / 2, df))


def judged_interval(t: dict, key: str | None, centre: Any) -> tuple[float, float] | None:
    """The 95 % interval of ``key`` (value ``centre``) that :func:`indistinguishable_from_best`
    compares: ``metrics[key + "_ci"]``, widened by the seed spread when the trial has repeats.

    Without repeats it is ``[lo, hi]`` as recorded. With n >= 2 seeded runs (mean
    ``m``, standard error ``se``, :func:`repeat_spread`) two independent sources of
    error are combined in quadrature, on each side of the mean::

        s  = t_{0.975, n-1} * se                       (the seed noise of the mean)
        lo' = m - sqrt((m - lo)^2 + s^2),   hi' = m + sqrt((hi - m)^2 + s^2)

    where ``[lo, hi]`` (the mean of the runs' endpoints) is the evaluation's own
    interval (which queries happen to be in the validation split); a trial without
    one gets ``[m - s, m + s]``. Student's t, not the normal quantile, because the SD
    itself is estimated from a few runs (t = 12.7 at n = 2, 4.30 at n = 3).
    """
    m = t.get("metrics")
    ci = _interval(m, key) if key else None
    spread = repeat_spread(m, key) if key else None
    c = _finite(centre)
    if spread is None or c is None:
        return ci
    s = _t_quantile(spread["n"] - 1) * spread["se"]
    if ci is None:
        return c - s, c + s
    return c - math.hypot(max(0.0, c - ci[0]), s), c + math.hypot(max(0.0, ci[1] - c), s)


def indistinguishable_from_best(ordered: list[dict], score: str, tiebreak: str | None) -> dict | None:
    """Which ranked trials the best cannot be told apart from, at 95 %.

    ``ordered``: normalised trials in leaderboard order (the first ranked original is
    the best). A ranked original trial (repeats left out) is indistinguishable from the
    best when its 95 % interval of the optimised score (``metrics[score + "_ci"]``)
    overlaps the best's. When both are saturated BCR trials (so their BCRs differ only
    by noise and the tiebreak ranked them) or their scores tie exactly, the interval of
    the tiebreak (default Recall@1, ``metrics[tiebreak + "_ci"]``) is compared instead.
    A trial with seed repeats has its interval widened by their spread, or one made
    from it (:func:`judged_interval`). A trial without the interval needed is left out.

    Returns ``{"n", "trials", "score", "reason"}`` (``trials``: numbers in
    leaderboard order, the best first; ``n`` = their count, 1 when the best stands
    apart) or None when there is no best or the best carries no interval.
    """
    ranked = [t for t in ordered if _ranked(t) and t["repeat_of"] is None]
    if not ranked:
        return None
    best = ranked[0]
    best_sat = score == "bcr" and _saturated(best.get("metrics"))
    b_score = judged_interval(best, score, best["value"])
    b_tb = judged_interval(best, tiebreak, best["tiebreak_value"])
    if b_score is None and b_tb is None:
        return None
    if best_sat and b_tb is None:
        return None
    members, by_tb, by_score = [best["number"]], 0, 0
    for t in ranked[1:]:
        m = t.get("metrics")
        use_tb = (best_sat and _saturated(m)) or t["value"] == best["value"]
        if use_tb and b_tb is not None:
            ci = judged_interval(t, tiebreak, t["tiebreak_value"])
            if ci is not None and _overlap(ci, b_tb):
                members.append(t["number"])
                by_tb += 1
        elif b_score is not None:
            ci = judged_interval(t, score, t["value"])
            if ci is not None and _overlap(ci, b_score):
                members.append(t["number"])
                by_score += 1
    reason = _indistinguishable_reason(len(members), by_score, by_tb, score, tiebreak, best_sat)
    if repeat_spread(best.get("metrics")) is not None:
        reason += " (intervals widened by the seed spread of the repeats)"
    return {"n": len(members), "trials": members, "score": tiebreak if best_sat else score, "reason": reason}


def _indistinguishable_reason(
    n: int, by_score: int, by_tb: int, score: str, tiebreak: str | None, best_sat: bool
) -> str:
    """The ``reason`` line of ``top_indistinguishable``: how many trials overlap, on which score."""
    pct = f"{CONFIDENCE:.0%}"
    if n == 1:
        return f"no other trial's {pct} interval overlaps the best's"
    parts = []
    if by_score:
        parts.append(f"{by_score} on {score}")
    if by_tb:
        why = "both saturated BCR" if best_sat else "tied score"
        parts.append(f"{by_tb} on {tiebreak} ({why})")
    return f"other trials whose {pct} interval overlaps the best's: " + ", ".join(parts)
