"""The leaderboard of a run: build it from trials, write it atomically, read it back.

``leaderboard.json`` (schema version 1, the shared run-folder contract) is derived
from the journal; the JSON Schema ships in ``vprsearch/schemas/leaderboard.schema.json``.
The work is shared out, and every name is importable from here as before:

- :mod:`vprsearch.leaderboard.rank`: the order of the trials (docs/architecture.md,
  "Ranking trials") and which of them the best cannot be told apart from;
- :mod:`vprsearch.leaderboard.checks`: the shape check every reader runs and the
  full schema check;
- :mod:`vprsearch.leaderboard.table`: the terminal table;
- :mod:`vprsearch.leaderboard.values`: the error, the constants and the tolerant
  readers of a trial's numbers that they share.

Repeats (``repeat_of`` set) are listed in leaderboard order but never chosen as
``best``: the original, which has the same score and a smaller number, is.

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

import math
import os
import platform
import socket
import subprocess
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from ..fileio import json_clean
from ..space.file import DIRECTIONS
from ..status import FINISHED, LISTED
from .rank import (
    _ranked,
    indistinguishable_from_best,
    repeat_spread,
    sort_trials,
)
from .values import (
    EXECUTORS,
    SCHEMA_VERSION,
    LeaderboardError,
    _count,
    _finite,
    _metrics,
)

__all__ = [
    "add_fidelity",
    "build_leaderboard",
    "split_sizes",
    "val_to_test_gap",
    "runtime_versions",
    "git_commit",
    "machine_info",
]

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


# ------------------------------------------------------------------ the trials
def _now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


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
    if status not in LISTED:
        raise LeaderboardError(f"trial {number}: status {status!r} is not one of {list(LISTED)}")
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


def split_sizes(trials: list[dict]) -> dict | None:
    """``{train_images, val_queries, val_database, test_queries, test_database}`` (those
    known) from the trials' metrics, each from the first trial in number order that has it.

    The test sizes may also sit in ``metrics.test`` (as ``test_queries`` or
    ``queries``). None when no trial records any size.
    """
    out: dict[str, int] = {}
    for t in sorted(trials, key=lambda t: t["number"]):
        m = _metrics(t)
        if not m:  # nothing to find (a cheap objective's trials): skipped, not searched
            continue
        test: dict = m["test"] if isinstance(m.get("test"), dict) else {}
        for k in SPLIT_KEYS:
            v = _count(m.get(k))
            if v is None and k.startswith("test_"):
                v = _count(test.get(k))
                v = _count(test.get(k[len("test_") :])) if v is None else v
            if v is not None:
                out.setdefault(k, v)
        if len(out) == len(SPLIT_KEYS):  # every size found: later trials change nothing
            break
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


# --------------------------------------------------------------------- the run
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


def build_leaderboard(
    meta: dict, trials: list[dict], references: list[dict], *, clean: bool = True, normalised: bool = False
) -> dict:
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
    ``clean=False`` skips the final strict-JSON copy (trials read back from the journal).
    ``normalised=True``: the trials are normalised already (every contract key, the
    tiebreak value filled in, as :func:`_normalise_trial` makes them: the run's board
    keeps them so between rewrites) and are listed as they are, not copied.
    """
    run = _run_block(meta)
    if normalised:
        norm = trials
    else:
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
    return json_clean(lb) if clean else lb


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


# ------------------------------------------------------------- the environment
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
