"""The leaderboard of a run: build it from trials, write it atomically, check, print.

``leaderboard.json`` (schema version 1, the shared run-folder contract) is derived
from the journal; the JSON Schema ships in ``vprsearch/schemas/leaderboard.schema.json``.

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

Repeats (``repeat_of`` set) are listed in that order but never chosen as ``best``:
the original, which has the same score and a smaller number, is.

Uncertainty (issue 12): trials may carry 95 % intervals in their metrics
(``recall@N_ci``, ``mae_ci``, ``bcr_ci``: ``[lo, hi]``). The leaderboard adds

- ``run.splits``: the split sizes (``train_images``, ``val_queries``,
  ``val_database``, and ``test_queries`` / ``test_database`` where known), from the
  trials' metrics;
- ``top_indistinguishable``: the best trial and every ranked trial whose 95 %
  interval overlaps the best's (:func:`indistinguishable_from_best`);
- ``best.val_to_test_gap``: validation Recall@1 minus test Recall@1 of the best.

Seed repeats (``objective: {repeats: N}``, :mod:`vprsearch.study.repeats`): a
trial's value is the mean of N seeded runs and ``metrics.repeats`` holds their
spread. Its row carries ``repeats``: ``{"n", "sd", "se"}`` of the score (sample SD,
standard error of the mean), the table shows the score as ``mean ± SD (n=N)``, and
the spread widens the trial's interval in the indistinguishability judgement
(:func:`judged_interval`); ``run.objective.repeats`` records N.
"""

from __future__ import annotations

import json
import math
import os
import platform
import socket
import subprocess
from datetime import datetime, timezone
from functools import lru_cache
from importlib import metadata, resources
from pathlib import Path
from typing import Any

from .errors import VprsearchError
from .fileio import atomic_write_text, json_clean
from .status import FINISHED, LISTED

__all__ = [
    "SCHEMA_VERSION",
    "STATUSES",
    "EXECUTORS",
    "LeaderboardError",
    "add_fidelity",
    "build_leaderboard",
    "write_leaderboard",
    "read_leaderboard",
    "sort_trials",
    "tiebreak_direction",
    "rank_key",
    "indistinguishable_from_best",
    "judged_interval",
    "repeat_spread",
    "split_sizes",
    "val_to_test_gap",
    "runtime_versions",
    "git_commit",
    "machine_info",
    "load_schema",
    "validate_leaderboard",
    "check_leaderboard",
    "format_table",
    "format_interval",
    "format_mean_sd",
]

SCHEMA_VERSION = 1
STATUSES = LISTED  # the finished statuses and running (vprsearch.status)
DIRECTIONS = ("minimize", "maximize")
EXECUTORS = ("serial", "process", "dask")
# Tiebreak scores where smaller is better; every other tiebreak is maximised.
_MINIMIZED_TIEBREAKS = ("size_mib", "eta_m")

RUN_KEYS = (
    "name",
    "dir",
    "space",
    "objective",
    "score",
    "direction",
    "tiebreak",
    "optimizer",
    "seed",
    "budget",
    "executor",
    "workers",
    "versions",
    "git_commit",
    "machine",
    "started",
    "updated",
    "finished",
    "wall_seconds",
    "splits",
    "runtime",
)
# run keys left out of the run block when the meta has none (runtime: --device etc.)
_RUN_OPTIONAL = ("runtime",)
_RUN_REQUIRED = ("name", "dir", "space", "objective", "optimizer", "seed", "budget", "executor", "workers", "started")
TRIAL_KEYS = (
    "number",
    "params",
    "x",
    "seed",
    "status",
    "value",
    "loss",
    "tiebreak_value",
    "metrics",
    "seconds",
    "started",
    "finished",
    "repeat_of",
    "retry_of",
    "attempts",
    "reason",
    "worker",
)
# Split sizes recorded in run.splits, read from the trials' metrics.
SPLIT_KEYS = ("train_images", "val_queries", "val_database", "test_queries", "test_database")
CONFIDENCE = 0.95  # of every ``*_ci`` interval
COUNT_KEYS = ("trials", "ok", "failed", "timeout", "pruned", "repeats", "retries", "running")
# Distribution names on PyPI for each reported package.
_DISTRIBUTIONS = {
    "vprsearch": ("vprsearch",),
    "numpy": ("numpy",),
    "torch": ("torch",),
    "nlopt": ("nlopt",),
    "emcee": ("emcee",),
    "faiss": ("faiss-cpu", "faiss-gpu", "faiss"),
    "scipy": ("scipy",),
}


class LeaderboardError(ValueError, VprsearchError):
    """A leaderboard (or the input to build one) breaks the schema-1 contract."""


# --------------------------------------------------------------------- helpers
def _finite(v: Any) -> float | None:
    """``float(v)`` when it is a finite number, else ``None`` (NaN/inf/None/bool/str)."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def tiebreak_direction(name: str | None) -> str:
    """``"minimize"`` for ``size_mib``/``eta_m``, else ``"maximize"`` (recalls, AUC, ...)."""
    return "minimize" if name in _MINIMIZED_TIEBREAKS else "maximize"


# ---------------------------------------------------------------- the trials
def _normalise_trial(t: dict, tiebreak: str | None, i: int) -> dict:
    """A <trial> dict with every contract key (defaults filled), extra keys kept."""
    if not isinstance(t, dict):
        raise LeaderboardError(f"trials[{i}] must be a dict, got {type(t).__name__}")
    for k in ("number", "status"):
        if k not in t:
            raise LeaderboardError(f"trials[{i}] has no {k!r} key (keys: {sorted(t)})")
    number = t["number"]
    if isinstance(number, bool) or not isinstance(number, int) or number < 0:
        raise LeaderboardError(f"trials[{i}].number must be an integer >= 0, got {number!r}")
    status = t["status"]
    if status not in STATUSES:
        raise LeaderboardError(f"trial {number}: status {status!r} is not one of {list(STATUSES)}")
    out = dict(t)
    metrics = dict(t.get("metrics") or {})
    tb = t.get("tiebreak_value")
    if tb is None and tiebreak is not None:
        tb = metrics.get(tiebreak)
    attempts = t.get("attempts", 1)
    out.update(
        {
            "number": int(number),
            "status": status,
            "params": dict(t.get("params") or {}),
            "x": [float(v) for v in (t.get("x") or [])],
            "seed": int(t.get("seed", 0)),
            "value": _finite(t.get("value")),
            "loss": _finite(t.get("loss")),
            "tiebreak_value": _finite(tb),
            "metrics": metrics,
            "seconds": _finite(t.get("seconds")) or 0.0,
            "started": _finite(t.get("started")),
            "finished": _finite(t.get("finished")),
            "repeat_of": t.get("repeat_of"),
            "retry_of": t.get("retry_of"),
            "attempts": int(attempts if attempts is not None else 1),
            "reason": t.get("reason"),
            "worker": t.get("worker"),
        }
    )
    spread = repeat_spread(metrics)
    if spread is not None:
        out["repeats"] = spread
    return out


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
    return t["status"] == "ok" and t["value"] is not None


def _saturated(metrics: dict | None) -> bool:
    """True only when the trial's metrics flag its BCR as saturated (``bcr_saturated: true``)."""
    return isinstance(metrics, dict) and metrics.get("bcr_saturated") is True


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
    from .scores import bcr_sort_key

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


def sort_trials(trials: list[dict], direction: str, tiebreak: str | None, score: str | None = None) -> list[dict]:
    """Leaderboard order (see the module docstring); ``trials`` must be normalised.

    ``score``: the optimised score's name; ``"bcr"`` turns on the saturated-BCR rule
    (:func:`rank_key`). Left out, the order is the plain value/tiebreak/number one.
    """
    if direction not in DIRECTIONS:
        raise LeaderboardError(f"direction must be one of {list(DIRECTIONS)}, got {direction!r}")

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

    ranked = sorted((t for t in trials if _ranked(t)), key=key)
    done = sorted((t for t in trials if not _ranked(t) and t["status"] != "running"), key=lambda t: t["number"])
    running = sorted((t for t in trials if t["status"] == "running"), key=lambda t: t["number"])
    return ranked + done + running


# ---------------------------------------------------------- the intervals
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


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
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
    pct = f"{CONFIDENCE:.0%}"
    if len(members) == 1:
        reason = f"no other trial's {pct} interval overlaps the best's"
    else:
        parts = []
        if by_score:
            parts.append(f"{by_score} on {score}")
        if by_tb:
            why = "both saturated BCR" if best_sat else "tied score"
            parts.append(f"{by_tb} on {tiebreak} ({why})")
        reason = f"other trials whose {pct} interval overlaps the best's: " + ", ".join(parts)
    if repeat_spread(best.get("metrics")) is not None:
        reason += " (intervals widened by the seed spread of the repeats)"
    return {"n": len(members), "trials": members, "score": tiebreak if best_sat else score, "reason": reason}


def _count(v: Any) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None


def split_sizes(trials: list[dict]) -> dict | None:
    """``{train_images, val_queries, val_database, test_queries, test_database}`` (those
    known) from the trials' metrics, each from the first trial in number order that has it.

    The test sizes may also sit in ``metrics.test`` (as ``test_queries`` or
    ``queries``). None when no trial records any size.
    """
    out: dict[str, int] = {}
    for t in sorted(trials, key=lambda t: t["number"]):
        m = _metrics(t)
        test = m.get("test") if isinstance(m.get("test"), dict) else {}
        for k in SPLIT_KEYS:
            v = _count(m.get(k))
            if v is None and k.startswith("test_"):
                v = _count(test.get(k))
                v = _count(test.get(k[len("test_") :])) if v is None else v
            if v is not None:
                out.setdefault(k, v)
    return {k: out[k] for k in SPLIT_KEYS if k in out} or None


def val_to_test_gap(best: dict | None) -> float | None:
    """Validation Recall@1 minus test Recall@1 (``metrics.test``) of ``best``; None unless both exist."""
    if not best:
        return None
    m = _metrics(best)
    test = m.get("test")
    val_r1 = _finite(m.get("recall@1"))
    test_r1 = _finite(test.get("recall@1")) if isinstance(test, dict) else None
    if val_r1 is None or test_r1 is None:
        return None
    return val_r1 - test_r1


def _counts(trials: list[dict]) -> dict:
    finished_originals = [t for t in trials if t["repeat_of"] is None and t["status"] != "running"]
    c = {"trials": len(trials)}
    for s in FINISHED:
        c[s] = sum(1 for t in finished_originals if t["status"] == s)
    c["repeats"] = sum(1 for t in trials if t["repeat_of"] is not None)
    c["retries"] = sum(1 for t in trials if t["attempts"] > 1 or t["retry_of"] is not None)
    c["running"] = sum(1 for t in trials if t["status"] == "running")
    return c


# ------------------------------------------------------------------ the run
def _run_block(meta: dict) -> dict:
    if not isinstance(meta, dict):
        raise LeaderboardError(f"meta must be a dict of the 'run' block, got {type(meta).__name__}")
    unknown = sorted(set(meta) - set(RUN_KEYS))
    if unknown:
        raise LeaderboardError(f"meta has unknown keys {unknown}; allowed: {list(RUN_KEYS)}")
    missing = [k for k in _RUN_REQUIRED if k not in meta]
    if missing:
        raise LeaderboardError(f"meta is missing the run keys {missing} (required: {list(_RUN_REQUIRED)})")
    obj = meta["objective"]
    if not isinstance(obj, dict):
        raise LeaderboardError(f"meta['objective'] must be the space's objective dict, got {obj!r}")
    run = dict(meta)
    run.setdefault("score", obj.get("score", "value"))
    run.setdefault("direction", obj.get("direction", "minimize"))
    run.setdefault("tiebreak", obj.get("tiebreak"))
    if run["direction"] not in DIRECTIONS:
        raise LeaderboardError(f"run direction must be one of {list(DIRECTIONS)}, got {run['direction']!r}")
    if run["executor"] not in EXECUTORS:
        raise LeaderboardError(f"run executor must be one of {list(EXECUTORS)}, got {run['executor']!r}")
    if "versions" not in run:
        run["versions"] = runtime_versions()
    if "machine" not in run:
        run["machine"] = machine_info()
    if "git_commit" not in run:
        run["git_commit"] = git_commit(Path(__file__).resolve().parent)
    run.setdefault("updated", _now_iso())
    run.setdefault("finished", False)
    run.setdefault("splits", None)
    if "wall_seconds" not in run:
        try:  # elapsed since the start, when the start is a parseable ISO time
            t0 = datetime.fromisoformat(str(run["started"]))
            t1 = datetime.fromisoformat(str(run["updated"]))
            run["wall_seconds"] = max(0.0, (t1 - t0).total_seconds())
        except (ValueError, TypeError):
            run["wall_seconds"] = 0.0
    run["dir"] = str(run["dir"])
    return {k: run[k] for k in RUN_KEYS if k in run or k not in _RUN_OPTIONAL}


def build_leaderboard(meta: dict, trials: list[dict], references: list[dict]) -> dict:
    """The schema-1 leaderboard of a run.

    ``meta``: the "run" block fields; ``updated`` (default: now, UTC ISO-8601),
    ``finished`` (default False), ``wall_seconds`` (default: updated - started),
    ``score``/``direction``/``tiebreak`` (default: from ``objective``), ``versions``,
    ``machine`` and ``git_commit`` (default: measured here) may be left out.
    ``trials``: <trial> dicts; missing optional keys get their defaults and
    ``tiebreak_value`` defaults to ``metrics[tiebreak]``. NaN/inf become null.
    ``meta["splits"]`` (optional) gives the split sizes; left out they are read from
    the trials' metrics (:func:`split_sizes`). Adds ``top_indistinguishable`` and
    ``best.val_to_test_gap`` (module docstring).
    """
    run = _run_block(meta)
    norm = [_normalise_trial(t, run["tiebreak"], i) for i, t in enumerate(trials)]
    numbers = [t["number"] for t in norm]
    if len(set(numbers)) != len(numbers):
        dup = sorted({n for n in numbers if numbers.count(n) > 1})
        raise LeaderboardError(f"trial numbers must be unique, repeated: {dup}")
    ordered = sort_trials(norm, run["direction"], run["tiebreak"], run["score"])
    best = next((t for t in ordered if _ranked(t) and t["repeat_of"] is None), None)
    if best is not None:  # a copy: the gap belongs to "best", not to its row in "trials"
        best = dict(best, val_to_test_gap=val_to_test_gap(best))
    if run["splits"] is None:
        run["splits"] = split_sizes(norm)
    lb = {
        "schema_version": SCHEMA_VERSION,
        "run": run,
        "references": [dict(r) for r in references],
        "best": best,
        "top_indistinguishable": indistinguishable_from_best(ordered, run["score"], run["tiebreak"]),
        "counts": _counts(norm),
        "trials": ordered,
    }
    return json_clean(lb)


def add_fidelity(lb: dict, spec: dict) -> dict:
    """A multi-fidelity run's leaderboard gets ``fidelity``: the scheduler's settings
    (``spec``: scheduler, min/max epochs, eta, rungs, epoch budget, epochs handed out),
    ``epochs_trained`` (the epochs of every recorded rung: a trial's last rung's epochs,
    since a promotion resumes from a checkpoint), how many trials were complete and
    ``pruned``: the pruned trials apart, each with its last rung, epochs and score,
    those that got furthest first, then by score in the objective's direction.
    Complete trials are the ``ok`` ones, ranked by their score at max_epochs as usual."""
    direction = lb["run"]["direction"]
    sign = -1.0 if direction == "maximize" else 1.0
    pruned, trained, complete = [], 0, 0
    for t in lb["trials"]:
        fid = _metrics(t).get("fidelity")
        if not isinstance(fid, dict) or t.get("repeat_of") is not None:
            continue
        curve = fid.get("curve") or []
        if curve:
            trained += int(curve[-1][0])
        complete += t["status"] == "ok"
        if t["status"] == "pruned":
            pruned.append(
                {"number": t["number"], "rung": fid.get("rung"), "epochs": fid.get("epochs"), "value": t["value"]}
            )
    pruned.sort(key=lambda r: (-(r["epochs"] or 0), math.inf if r["value"] is None else sign * r["value"], r["number"]))
    out = dict(lb)
    out["fidelity"] = json_clean({**spec, "epochs_trained": trained, "complete": complete, "pruned": pruned})
    return out


def write_leaderboard(leaderboard: dict, path: str | Path) -> Path:
    """Write strict JSON (indent 1, NaN/inf -> null) atomically (:mod:`vprsearch.fileio`).

    Readers never see a half-written file: they get the old one or the new one. The
    file gets the mode of any other file we create (0666 less the umask, so 0644
    usually).
    """
    path = Path(path)
    atomic_write_text(path, leaderboard_text(json_clean(leaderboard)))
    return path


def leaderboard_text(lb: dict) -> str:
    """The file's text: the blocks indented by 1 as before, each trial on one line.

    ``json.dumps(indent=...)`` takes json's pure-Python encoder, ~10x slower than
    its C one; a trial on a line of its own is the C encoder's work and still reads
    (and greps) one trial at a time, so a 100 000-trial leaderboard is written in
    seconds. The text parses to the same object as ``json.dumps(lb, indent=1)``.
    """
    parts = []
    for key, value in lb.items():
        name = json.dumps(key)
        if key == "trials" and isinstance(value, list) and value:
            rows = ",\n".join("  " + json.dumps(t, allow_nan=False) for t in value)
            parts.append(f" {name}: [\n{rows}\n ]")
        else:
            block = json.dumps(value, indent=1, allow_nan=False).replace("\n", "\n ")
            parts.append(f" {name}: {block}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def read_leaderboard(path: str | Path, check: bool = True) -> dict:
    """Load a run's ``leaderboard.json`` (``path``: the file or its run folder).

    With ``check`` (the default) its shape is checked by :func:`check_leaderboard`,
    so readers (the terminal table, plots) never fail half-way with a KeyError on a
    foreign or hand-edited file. Raises ``FileNotFoundError`` when there is no
    file and :class:`LeaderboardError` (one line, naming the file) otherwise; the
    full schema check is :func:`validate_leaderboard`.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "leaderboard.json"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"no leaderboard at {path}") from None
    except UnicodeDecodeError as e:
        raise LeaderboardError(
            f"{path}: not UTF-8 text (byte offset {e.start}); expected a vprsearch leaderboard.json"
        ) from None
    except OSError as e:
        raise LeaderboardError(f"{path}: cannot read the leaderboard ({e.strerror or e})") from None
    try:
        lb = json.loads(text)
    except json.JSONDecodeError as e:
        raise LeaderboardError(f"{path} is not valid JSON: {e}") from None
    except RecursionError:
        raise LeaderboardError(f"{path}: JSON nested too deeply; expected a vprsearch leaderboard.json") from None
    if check:
        check_leaderboard(lb, path)
    return lb


_EXPECTED = "a vprsearch leaderboard.json (an object with 'run', 'counts', 'best' and 'trials')"
_NUMBER = (int, float)
# what format_table / plots read from every trial (and from "best")
_SHOWN_TRIAL_KEYS = ("number", "status", "params", "value", "tiebreak_value", "seconds", "repeat_of")


def _kind(v: Any) -> str:
    """JSON name of a value's type, for messages."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    return {dict: "an object", list: "a list", str: "a string", int: "a number", float: "a number"}.get(
        type(v), type(v).__name__
    )


def _need(source: Any, where: str, value: Any, types: tuple, what: str) -> None:
    if isinstance(value, bool) and bool not in types or not isinstance(value, types):
        raise LeaderboardError(f"{source}: {where} is {_kind(value)}, expected {what} in {_EXPECTED}")


def _check_trial(source: Any, where: str, t: Any) -> None:
    _need(source, where, t, (dict,), "a trial object")
    for key in _SHOWN_TRIAL_KEYS:
        if key not in t:
            raise LeaderboardError(f"{source}: {where} has no {key!r} key; expected a trial in {_EXPECTED}")
    _need(source, f"{where}.number", t["number"], (int,), "an integer")
    if t["status"] not in STATUSES:
        raise LeaderboardError(
            f"{source}: {where}.status is {t['status']!r}, expected one of {list(STATUSES)} in {_EXPECTED}"
        )
    for key in ("value", "tiebreak_value"):
        if t[key] is not None:
            _need(source, f"{where}.{key}", t[key], _NUMBER, "a number or null")
    _need(source, f"{where}.seconds", t["seconds"], _NUMBER, "a number")
    _need(source, f"{where}.params", t["params"], (dict,), "an object")
    if t["repeat_of"] is not None:
        _need(source, f"{where}.repeat_of", t["repeat_of"], (int,), "a trial number or null")


def check_leaderboard(lb: Any, source: Any = "leaderboard") -> None:
    """Check the shape every reader relies on (no jsonschema needed); raise
    :class:`LeaderboardError` with one line naming ``source``, the key and what is
    expected. Looser than :func:`validate_leaderboard` (keys no reader uses may be
    absent, extra keys are kept), so files of older or newer writers still show."""
    _need(source, "the top level", lb, (dict,), "an object")
    missing = [k for k in ("run", "counts", "best", "trials") if k not in lb]
    if missing:
        raise LeaderboardError(f"{source}: no {missing[0]!r} key; expected {_EXPECTED}")
    run = lb["run"]
    _need(source, "run", run, (dict,), "an object")
    for key in ("name", "score", "direction", "seed", "budget"):
        if key not in run:
            raise LeaderboardError(f"{source}: run has no {key!r} key; expected {_EXPECTED}")
    for key in ("name", "score", "direction"):
        _need(source, f"run.{key}", run[key], (str,), "a string")
    for key in ("space", "optimizer"):
        block = run.get(key)
        _need(source, f"run.{key}", block, (dict,), "an object with a 'name'")
        if "name" not in block:
            raise LeaderboardError(f"{source}: run.{key} has no 'name' key; expected {_EXPECTED}")
    if run.get("tiebreak") is not None:
        _need(source, "run.tiebreak", run["tiebreak"], (str,), "a string or null")
    counts = lb["counts"]
    _need(source, "counts", counts, (dict,), "an object")
    for key in COUNT_KEYS:
        if key not in counts:
            raise LeaderboardError(f"{source}: counts has no {key!r} key; expected {_EXPECTED}")
        _need(source, f"counts.{key}", counts[key], (int,), "an integer")
    if lb["best"] is not None:
        _check_trial(source, "best", lb["best"])
    _need(source, "trials", lb["trials"], (list,), "a list of trial objects")
    for i, t in enumerate(lb["trials"]):
        _check_trial(source, f"trials[{i}]", t)


# ------------------------------------------------------------ the environment
def runtime_versions() -> dict[str, str | None]:
    """Installed versions (importlib.metadata; nothing is imported), None when absent."""
    out: dict[str, str | None] = {}
    for key, dists in _DISTRIBUTIONS.items():
        out[key] = None
        for d in dists:
            try:
                out[key] = metadata.version(d)
                break
            except metadata.PackageNotFoundError:
                continue
    out["python"] = platform.python_version()
    order = ("vprsearch", "python", "numpy", "torch", "nlopt", "emcee", "faiss", "scipy")
    return {k: out[k] for k in order}


def git_commit(path: str | Path, timeout: float = 5.0) -> str | None:
    """``git rev-parse HEAD`` in ``path``; None when not a repository, git is missing or slow."""
    try:
        res = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=timeout, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    sha = res.stdout.strip()
    if res.returncode != 0 or len(sha) != 40 or any(c not in "0123456789abcdef" for c in sha):
        return None
    return sha


def machine_info() -> dict:
    """``{"cores", "platform", "hostname"}`` of this machine."""
    return {"cores": int(os.cpu_count() or 1), "platform": platform.platform(), "hostname": socket.gethostname()}


# ------------------------------------------------------------------- schema
def load_schema() -> dict:
    """The JSON Schema (draft 2020-12) of ``leaderboard.json``, from the package data."""
    ref = resources.files("vprsearch").joinpath("schemas", "leaderboard.schema.json")
    return json.loads(ref.read_text(encoding="utf-8"))


def validate_leaderboard(lb: dict) -> None:
    """Raise :class:`LeaderboardError` listing every schema violation (and count/best mismatches).

    Needs ``jsonschema`` (in the ``test`` extra).
    """
    try:
        import jsonschema
    except ImportError:
        raise ImportError(
            "validate_leaderboard needs the 'jsonschema' package: "
            "pip install 'vprsearch[test]' (or pip install jsonschema)"
        ) from None
    validator = jsonschema.Draft202012Validator(load_schema())
    problems = [
        f"{'/'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}"
        for e in sorted(validator.iter_errors(lb), key=lambda e: list(map(str, e.path)))
    ]
    if not problems:
        # What a schema cannot say: the counts and the best agree with the trial list.
        trials = lb["trials"]
        if lb["counts"]["trials"] != len(trials):
            problems.append(f"counts/trials: {lb['counts']['trials']} but the list holds {len(trials)} trials")
        if lb["best"] is not None:
            if lb["best"]["number"] not in {t["number"] for t in trials}:
                problems.append(f"best: trial {lb['best']['number']} is not in the trial list")
            if lb["best"]["repeat_of"] is not None:
                problems.append(f"best: trial {lb['best']['number']} is a repeat")
    if problems:
        raise LeaderboardError("leaderboard breaks schema version 1:\n  " + "\n  ".join(problems))


# -------------------------------------------------------------------- table
def _fmt(v: Any, width: int = 0) -> str:
    if v is None:
        s = "-"
    elif isinstance(v, float):
        s = f"{v:.6g}"
    else:
        s = str(v)
    return s.rjust(width) if width else s


def _params_text(params: dict, limit: int = 70) -> str:
    s = " ".join(f"{k}={_fmt(v) if isinstance(v, float) else v}" for k, v in params.items())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _short(v: float, digits: int) -> str:
    """``v`` to ``digits`` significant digits in fixed-point (0.300, 4.67, 920), never exponent form."""
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(v))))
    return f"{v:.{decimals}f}"


def format_interval(value: Any, ci: Any = None) -> str:
    """``0.353 [0.28, 0.43]``: a value (3 significant digits) and its 95 % interval (2);
    a value without an interval as before (6 significant digits), None as ``-``."""
    v = _finite(value)
    if v is None:
        return _fmt(value)
    iv = _interval({"x_ci": ci}, "x")
    if iv is None:
        return _fmt(value)
    return f"{_short(v, 3)} [{_short(iv[0], 2)}, {_short(iv[1], 2)}]"


def format_mean_sd(mean: float, sd: float, n: int, ci: Any = None) -> str:
    """``0.510 ± 0.089 (n=3)``: a mean over n seeded runs and their sample SD (2
    significant digits), the mean to the SD's last decimal; with an interval,
    ``0.353 [0.28, 0.43] ± 0.021 (n=3)`` (:func:`format_interval`)."""
    if _interval({"x_ci": ci}, "x") is not None:
        head = format_interval(mean, ci)
    elif sd > 0:
        head = f"{mean:.{max(0, 1 - math.floor(math.log10(sd)))}f}"
    else:
        head = _fmt(float(mean))
    return f"{head} ± {_short(sd, 2)} (n={n})"


# shown beside the score and the tiebreak when the trials carry them
_EXTRA_COLUMNS = ("bcr", "recall@1", "mae")


def _metrics(t: dict) -> dict:
    """A trial's metrics, or {} when a (hand-edited) file holds something else there."""
    m = t.get("metrics")
    return m if isinstance(m, dict) else {}


def _cell(t: dict, key: str, score: str, tiebreak: str | None) -> str:
    """A table cell: ``key``'s value (the trial's value / tiebreak_value for the score /
    tiebreak, else ``metrics[key]``) with its interval, for a score averaged over seed
    repeats ``± SD (n=N)``, and for a saturated BCR ``*``."""
    m = _metrics(t)
    if key == score:
        v = t["value"]
    elif key == tiebreak:
        v = t["tiebreak_value"]
    else:
        v = m.get(key)
    spread = repeat_spread(m) if key == score and _finite(v) is not None else None
    if spread is not None:
        text = format_mean_sd(v, spread["sd"], spread["n"], m.get(f"{key}_ci"))
    else:
        text = format_interval(v, m.get(f"{key}_ci"))
    if key == "bcr" and _saturated(m):
        text += "*"
    return text


def _repeats_line(run: dict) -> str | None:
    """'objective.repeats N: ...' when the run scores every trial over N seeded runs."""
    obj = run.get("objective")
    n = _count(obj.get("repeats")) if isinstance(obj, dict) else None
    if n is None or n < 2:
        return None
    return (
        f"objective.repeats {n}: each trial's {run['score']} is the mean of {n} runs with "
        f"their own seeds, shown ± its sample SD"
    )


def _splits_text(splits: Any) -> str | None:
    if not isinstance(splits, dict) or not splits:
        return None
    parts = []
    if "train_images" in splits:
        parts.append(f"train {splits['train_images']} images")
    for sec in ("val", "test"):
        q, d = splits.get(f"{sec}_queries"), splits.get(f"{sec}_database")
        if q is not None or d is not None:
            parts.append(f"{sec} {_fmt(q)} queries / {_fmt(d)} database")
    return "splits: " + ", ".join(parts) if parts else None


def _baseline_line(trials: list) -> str | None:
    """'raw pixels recall@1 X on validation; median trial Y (k of n above)', when recorded."""
    rows = [_metrics(t) for t in trials if isinstance(t, dict) and t.get("status") == "ok"]
    pairs = [(_finite(m.get("recall@1")), _finite(m.get("raw_pixels_recall_at_1"))) for m in rows]
    pairs = [(r, b) for r, b in pairs if r is not None and b is not None]
    if not pairs:
        return None
    base = pairs[0][1]
    recalls = sorted(r for r, _ in pairs)
    median = (
        recalls[len(recalls) // 2]
        if len(recalls) % 2
        else 0.5 * (recalls[len(recalls) // 2 - 1] + recalls[len(recalls) // 2])
    )
    above = sum(r > b for r, b in pairs)
    return (
        f"raw-pixel baseline recall@1 {base:.3f} on the same validation split; median trial "
        f"{median:.3f}, {above} of {len(pairs)} trials above it"
    )


def format_table(lb: dict, top: int = 10) -> str:
    """A terminal table of the ``top`` first trials, under a header with run, counts, best.

    Recall@1, BCR and MAE are shown with their 95 % intervals where the trials carry
    them (``0.353 [0.28, 0.43]``), a score averaged over seed repeats with its sample
    SD (``0.353 ± 0.021 (n=3)``), a saturated BCR is marked ``*``; the header gives the
    repeats, the split sizes, the best's val-to-test gap and, when the top trials are
    indistinguishable, which ones (``top_indistinguishable``).
    """
    run, c, best = lb["run"], lb["counts"], lb["best"]
    score = run["score"]
    tb_name = run.get("tiebreak")
    lines = [
        f"run {run['name']}  space {run['space']['name']}  optimizer {run['optimizer']['name']}"
        f"  seed {run['seed']}  budget {run['budget']}",
        f"score {score} ({run['direction']})  tiebreak {tb_name or '-'}",
        "trials {trials}: ok {ok}, failed {failed}, timeout {timeout}, pruned {pruned}, "
        "repeats {repeats}, retries {retries}, running {running}".format(**c),
    ]
    for extra in (_repeats_line(run), _splits_text(run.get("splits"))):
        if extra:
            lines.append(extra)
    if best is None:
        lines.append("best: none yet")
    else:
        line = (
            f"best: trial {best['number']}  {score}={_cell(best, score, score, tb_name)}"
            f"  {tb_name or 'tiebreak'}={_cell(best, tb_name, score, tb_name)}"
        )
        test = _metrics(best).get("test")
        if isinstance(test, dict) and _finite(test.get("recall@1")) is not None:
            line += f"  test recall@1={format_interval(test['recall@1'], test.get('recall@1_ci'))}"
        gap = _finite(best.get("val_to_test_gap"))
        if gap is not None:
            line += f"  val-to-test gap {gap:+.3f}"
        lines.append(line + f"  {_params_text(best['params'], 200)}")
    floor = _baseline_line(lb["trials"])
    if floor:
        lines.append(floor)
    same = lb.get("top_indistinguishable")
    if isinstance(same, dict) and isinstance(same.get("n"), int) and same["n"] > 1:
        numbers = ", ".join(f"#{n}" for n in same.get("trials", []))
        lines.append(f"top {same['n']} trials indistinguishable at 95 % ({numbers}): {same.get('reason', '')}")
    shown = lb["trials"][: max(0, int(top))]
    cols = [score] + ([tb_name] if tb_name else [])
    cols += [k for k in _EXTRA_COLUMNS if k not in cols and any(k in _metrics(t) for t in shown)]
    cells = [[_cell(t, k, score, tb_name) for k in cols] for t in shown]
    widths = [max([10, len(k[:18])] + [len(row[j]) for row in cells]) for j, k in enumerate(cols)]
    if not tb_name:  # the old layout: an empty tiebreak column
        cols, widths, cells = cols + ["tiebreak"], widths + [10], [row + ["-"] for row in cells]
    head = (
        f"{'rank':>4} {'trial':>5} "
        + " ".join(f"{k[:18]:>{w}}" for k, w in zip(cols, widths))
        + f" {'status':<12} {'seconds':>8}  params"
    )
    lines += ["", head, "-" * len(head)]
    rank, saturated = 0, False
    for t, row in zip(shown, cells):
        if t["repeat_of"] is not None:
            r = "="  # a repeat shares its original's score and takes no rank
        elif t["status"] == "ok" and t["value"] is not None:
            rank += 1
            r = str(rank)
        else:
            r = "-"
        saturated = saturated or any(x.endswith("*") for x in row)
        status = t["status"] if t["repeat_of"] is None else f"{t['status']} =#{t['repeat_of']}"
        lines.append(
            f"{r:>4} {t['number']:>5} "
            + " ".join(x.rjust(w) for x, w in zip(row, widths))
            + f" {status:<12} {t['seconds']:>8.2f}  {_params_text(t['params'])}"
        )
    rest = len(lb["trials"]) - max(0, int(top))
    if rest > 0:
        lines.append(f"... {rest} more trial{'s' if rest > 1 else ''}")
    fid = lb.get("fidelity")
    if isinstance(fid, dict):  # a multi-fidelity run: the pruned trials apart
        lines += [
            "",
            f"fidelity {fid.get('scheduler')}: rungs {fid.get('rungs')} epochs, "
            f"{fid.get('epochs_trained')} epochs trained; {fid.get('complete')} complete, "
            f"{len(fid.get('pruned') or [])} pruned (ranked apart, by last rung, then score)",
        ]
        for r in (fid.get("pruned") or [])[: max(0, int(top))]:
            lines.append(
                f"  pruned trial {r['number']:>5} at {r['epochs']} epochs (rung "
                f"{r['rung']}): {score}={_fmt(r['value'])}"
            )
    if saturated:
        lines.append(
            f"* saturated BCR: within noise of (or better than) its full-precision twin; "
            f"ranked by {tb_name or 'the tiebreak'}"
        )
    return "\n".join(lines)
