"""The leaderboard's vocabulary: its error, its constants and the tolerant readers of a trial's numbers.

Every leaderboard module (:mod:`vprsearch.leaderboard.build` and the ranking, checks and
table beside it) reads values from trials that may come from a hand-edited or
foreign file, so the readers here never raise: a value that is not what they expect
is ``None`` (or ``{}``). They sit in a module of their own so that the others can
share them without importing each other in a circle.
"""

from __future__ import annotations

import math
from typing import Any

from ..errors import VprsearchError

SCHEMA_VERSION = 1
EXECUTORS = ("serial", "process", "dask")
CONFIDENCE = 0.95  # of every ``*_ci`` interval
COUNT_KEYS = ("trials", "ok", "failed", "timeout", "pruned", "repeats", "retries", "running")


class LeaderboardError(ValueError, VprsearchError):
    """A leaderboard (or the input to build one) breaks the schema-1 contract."""


def _finite(v: Any) -> float | None:
    """``float(v)`` when it is a finite number, else ``None`` (NaN/inf/None/bool/str)."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _count(v: Any) -> int | None:
    """``v`` when it is an integer >= 0 (a bool is not), else None."""
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


def _metrics(t: dict) -> dict:
    """A trial's metrics, or {} when a (hand-edited) file holds something else there."""
    m = t.get("metrics")
    return m if isinstance(m, dict) else {}


def _saturated(metrics: dict | None) -> bool:
    """True only when the trial's metrics flag its BCR as saturated (``bcr_saturated: true``)."""
    return isinstance(metrics, dict) and metrics.get("bcr_saturated") is True


def _interval(metrics: Any, key: str) -> tuple[float, float] | None:
    """``metrics[key + "_ci"]`` as ``(lo, hi)`` when it is two finite numbers, lo <= hi; else None."""
    if not isinstance(metrics, dict):
        return None
    ci = metrics.get(f"{key}_ci")
    if not isinstance(ci, (list, tuple)) or len(ci) != 2:
        return None
    lo, hi = _finite(ci[0]), _finite(ci[1])
    if lo is None or hi is None or lo > hi:
        return None
    return lo, hi
