"""The plots of one run, from its leaderboard (matplotlib, Agg canvas, no display).

Figures are built with ``matplotlib.figure.Figure`` and an Agg canvas, never with
``pyplot``: no GUI backend is touched, no global figure registry grows, and each
figure is released (``fig.clear()`` then dropped) once saved.

Written to ``<run_dir>/plots/`` (or ``out_dir``):

* ``score.png``: the score of each trial and the best-so-far, against the trial
  number (anytime curve) and against cumulative compute seconds (sum of ``seconds``
  in number order, as the run-folder contract says). Failed, timed-out and pruned
  trials are red crosses along the bottom of each panel; running trials are left out.
  Trials whose metrics carry the score's 95 % interval (``metrics[score + "_ci"]``,
  e.g. ``bcr_ci``, ``recall@1_ci``) get it as an error bar; saturated BCR trials
  (``bcr_saturated``) are drawn hollow (their BCR only says "no measurable loss").
* ``parallel.png``: parallel coordinates of the unit-cube ``x`` of each finished
  trial, axes named by parameter, coloured by score (the best end of the colour map
  is the best score in either direction); failed trials as thin grey lines.
  Parameters with few distinct values (categoricals, small ints) get their values
  written at their positions; float axes get their smallest and largest values seen.
* ``pareto.png``: Recall@1 against model size (MiB) of ok trials, with the Pareto
  front (smaller size and higher recall); only when trials have both metrics.
  Recall@1 gets its 95 % interval (``recall@1_ci``) as an error bar where present.
  Failed trials are left out.
* ``pr_curve.png``: the precision-recall curve of the best trial, read from
  ``<run_dir>/trials/<best>/pr_curve.csv`` (header ``recall,precision``); skipped
  when that file is absent.
* ``learning_curves.png``: a multi-fidelity run's learning curves, the score at each
  rung against epochs, one line per trial (``metrics.fidelity.curve``): complete
  trials in blue, pruned ones in grey, the best in orange; skipped without curves.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from ..fileio import atomic_path
from ..leaderboard.values import _finite, _interval, _saturated

__all__ = [
    "plot_run",
    "plot_scores",
    "plot_parallel",
    "plot_pareto",
    "plot_pr_curve",
    "plot_learning_curves",
    "pareto_front",
    "best_so_far",
    "error_bars",
    "read_pr_curve",
]

_DPI = 100
_MAX_LABELLED_VALUES = 8  # an axis with at most this many distinct values gets them as labels
_MAX_LABELLED_AXES = 16  # beyond this many parameters, only axis names are written
_MAX_LINES = 3000  # parallel coordinates: trials drawn at most (see _drawn)
_BEST_LEGEND_POINTS = 2000  # above this many points a legend goes in a fixed corner


# ------------------------------------------------------------------ helpers
def _new_figure(w: float, h: float, ncols: int = 1) -> tuple[Figure, Any]:
    fig = Figure(figsize=(w, h), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, ncols)
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    """Save ``fig`` as PNG at ``path`` atomically (never into a FIFO or device there);
    a file object (the HTML report's buffer) is written directly."""
    try:
        if isinstance(path, (str, os.PathLike)):
            with atomic_path(path, fsync=False) as tmp:
                fig.savefig(tmp, format="png")
        else:
            fig.savefig(path, format="png")
    finally:
        fig.clear()  # release artists now; the figure is not in any registry
    return path


def _by_number(lb: dict) -> list[dict]:
    return sorted(lb["trials"], key=lambda t: t["number"])


def error_bars(values: np.ndarray, intervals: list[tuple[float, float] | None]) -> np.ndarray:
    """``yerr`` [2, n] for ``Axes.errorbar``: distances from each value down to its interval's
    lower end and up to its upper end (0 where there is no interval; never negative)."""
    v = np.asarray(values, dtype=float)
    err = np.zeros((2, v.size))
    for i, ci in enumerate(intervals):
        if ci is not None and np.isfinite(v[i]):
            err[0, i] = max(0.0, v[i] - ci[0])
            err[1, i] = max(0.0, ci[1] - v[i])
    return err


def best_so_far(values: np.ndarray, direction: str) -> np.ndarray:
    """Running best of ``values`` [n] (NaN = no score yet), in the objective's direction."""
    v = np.asarray(values, dtype=float)
    fill = -np.inf if direction == "maximize" else np.inf
    acc = np.maximum.accumulate if direction == "maximize" else np.minimum.accumulate
    out = acc(np.where(np.isnan(v), fill, v))
    return np.where(np.isinf(out), np.nan, out)


def pareto_front(size: np.ndarray, recall: np.ndarray) -> np.ndarray:
    """Indices of the points not dominated for (smaller ``size``, larger ``recall``), by size.

    A point is on the front when no other point has size <= and recall >= with one
    of the two strict; equal duplicates keep the first index.
    """
    size, recall = np.asarray(size, float), np.asarray(recall, float)
    order = np.lexsort((-recall, size))  # by size ascending, then recall descending
    front, best = [], -np.inf
    for i in order:
        if recall[i] > best:
            front.append(int(i))
            best = recall[i]
    return np.asarray(front, dtype=int)


# --------------------------------------------------------------- (1) scores
@dataclass
class _ScoreSeries:
    """What the score plot draws, one entry per trial (number order, running trials left out)."""

    numbers: np.ndarray  # [n] trial numbers
    seconds: np.ndarray  # [n] cumulative compute seconds
    values: np.ndarray  # [n] scores, NaN where not ok
    bsf: np.ndarray  # [n] best so far
    ok: np.ndarray  # [n] bool: has a score
    failed: np.ndarray  # [n] bool: failed / timeout / pruned
    repeat: np.ndarray  # [n] bool: a repeat of an earlier trial
    saturated: np.ndarray  # [n] bool: saturated BCR (drawn hollow)
    has_ci: np.ndarray  # [n] bool: scored, with a 95 % interval
    yerr: np.ndarray  # [2, n] error-bar lengths
    ylim: tuple[float, float]


def _score_series(lb: dict) -> _ScoreSeries:
    """The arrays of :func:`plot_scores` from the leaderboard ``lb``."""
    run = lb["run"]
    trials = [t for t in _by_number(lb) if t["status"] != "running"]
    values = np.array(
        [np.nan if t["status"] != "ok" or _finite(t["value"]) is None else float(t["value"]) for t in trials]
    )
    ok = ~np.isnan(values)
    intervals = [_interval(t.get("metrics"), run["score"]) for t in trials]
    has_ci = np.array([ci is not None for ci in intervals], dtype=bool) & ok
    return _ScoreSeries(
        numbers=np.array([t["number"] for t in trials], dtype=float),
        seconds=np.cumsum([_finite(t["seconds"]) or 0.0 for t in trials]),
        values=values,
        bsf=best_so_far(values, run["direction"]),
        ok=ok,
        failed=np.array([t["status"] != "ok" for t in trials], dtype=bool),
        repeat=np.array([t["repeat_of"] is not None for t in trials], dtype=bool),
        saturated=np.array([run["score"] == "bcr" and _saturated(t.get("metrics")) for t in trials], dtype=bool),
        has_ci=has_ci,
        yerr=error_bars(values, intervals),
        ylim=_score_ylim(values, ok, intervals, has_ci),
    )


def _score_ylim(
    values: np.ndarray, ok: np.ndarray, intervals: list[tuple[float, float] | None], has_ci: np.ndarray
) -> tuple[float, float]:
    """The y range: the scores with 5 % padding (twice below, where the failed crosses sit),
    widened to hold the interval ends; (0, 1) without any score."""
    if ok.any():
        lo, hi = np.nanmin(values), np.nanmax(values)
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi) * 0.05, 1e-3)
        ylim = (lo - 2 * pad, hi + pad)
    else:
        ylim = (0.0, 1.0)
    if has_ci.any():  # the interval ends belong on the plot too
        ends = [e for ci, keep in zip(intervals, has_ci) if keep for e in ci]
        lo, hi = min(ylim[0], min(ends)), max(ylim[1], max(ends))
        pad = 0.05 * (hi - lo) if hi > lo else 1e-3
        ylim = (lo - pad, hi + pad)
    return ylim


def _draw_score_panel(ax: Any, xs: np.ndarray, xlabel: str, s: _ScoreSeries, run: dict) -> None:
    """One panel of the score plot: intervals, trials, repeats, best so far, failures."""
    orig = s.ok & ~s.repeat
    if s.has_ci.any():
        ax.errorbar(
            xs[s.has_ci],
            s.values[s.has_ci],
            yerr=s.yerr[:, s.has_ci],
            fmt="none",
            ecolor="tab:blue",
            alpha=0.4,
            elinewidth=1,
            capsize=2,
            label="95 % interval",
        )
    plain, hollow = orig & ~s.saturated, orig & s.saturated
    ax.scatter(xs[plain], s.values[plain], s=14, color="tab:blue", label="trial")
    if hollow.any():
        ax.scatter(xs[hollow], s.values[hollow], s=18, facecolors="none", edgecolors="tab:green", label="saturated BCR")
    again = s.ok & s.repeat
    if again.any():
        ax.scatter(xs[again], s.values[again], s=14, facecolors="none", edgecolors="tab:blue", label="repeat")
    ax.step(xs, s.bsf, where="post", color="tab:orange", label="best so far")
    lo, hi = s.ylim
    if s.failed.any():
        ax.scatter(
            xs[s.failed],
            np.full(s.failed.sum(), lo + 0.02 * (hi - lo)),
            marker="x",
            color="tab:red",
            s=18,
            label="failed/timeout/pruned",
        )
    ax.set_ylim(lo, hi)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{run['score']} ({run['direction']})")
    ax.grid(alpha=0.3)


def plot_scores(lb: dict, path: Path) -> Path:
    """Score and best-so-far against trial number and against cumulative compute seconds."""
    run = lb["run"]
    series = _score_series(lb)
    fig, axes = _new_figure(11, 4, ncols=2)
    for ax, xs, xlabel in (
        (axes[0], series.numbers, "trial number"),
        (axes[1], series.seconds, "cumulative compute seconds"),
    ):
        _draw_score_panel(ax, xs, xlabel, series, run)
    # "best" tests the legend's box against every point: minutes at 10^5 trials
    axes[0].legend(fontsize=8, loc="best" if len(lb["trials"]) <= _BEST_LEGEND_POINTS else "upper right")
    fig.suptitle(f"{run['name']}: {run['optimizer']['name']}")
    return _save(fig, path)


# ------------------------------------------------------- (2) parallel coords
def _axis_labels(trials: list[dict], j: int, name: str, column: np.ndarray | None = None) -> list[tuple[float, str]]:
    """(position, text) labels for axis ``j``: each value when few, else min and max.

    ``column``: the trials' ``x[j]`` (read from them when not given). A float parameter (its values decode to floats in
    every trial) gets its smallest and largest positions from the column alone, without
    a pass over the trials in Python (10^5 trials, 10 axes: seconds).
    """
    fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)
    if not trials or name not in trials[0]["params"]:
        return []
    if column is None:
        column = np.array([t["x"][j] for t in trials], dtype=float)
    if isinstance(trials[0]["params"][name], float):
        lo, hi = int(np.argmin(column)), int(np.argmax(column))  # the first of ties
        return [
            (float(column[lo]), fmt(trials[lo]["params"].get(name))),
            (float(column[hi]), fmt(trials[hi]["params"].get(name))),
        ]
    distinct: dict[str, list[float]] = {}
    for xj, t in zip(column, trials):
        if name in t["params"]:
            distinct.setdefault(fmt(t["params"][name]), []).append(float(xj))
    if len(distinct) <= _MAX_LABELLED_VALUES:
        return [(float(np.mean(p)), k) for k, p in distinct.items()]
    lo, hi = int(np.argmin(column)), int(np.argmax(column))
    return [
        (float(column[lo]), fmt(trials[lo]["params"].get(name))),
        (float(column[hi]), fmt(trials[hi]["params"].get(name))),
    ]


def plot_parallel(lb: dict, path: Path) -> Path | None:
    """Parallel coordinates of the trials' unit-cube points, coloured by score."""
    run = lb["run"]
    trials = [t for t in _by_number(lb) if t["status"] != "running" and t["x"]]
    if not trials:
        return None
    d = len(trials[0]["x"])
    trials = [t for t in trials if len(t["x"]) == d]
    names = list(trials[0]["params"])
    if len(names) != d:  # x and params disagree: fall back to cube coordinates
        names = [f"x{j}" for j in range(d)]
    # one pass (a `not in good` test over a list made this quadratic: 193 s at 30 000 trials)
    good: list[dict] = []
    bad: list[dict] = []
    for t in trials:
        (good if t["status"] == "ok" and _finite(t["value"]) is not None else bad).append(t)
    n_good, n_bad = len(good), len(bad)
    good, bad = _drawn(good, run["direction"]), _drawn(bad, run["direction"])
    fig, ax = _new_figure(max(6.0, 1.1 * d + 2), 4.5)
    axis_x = np.arange(d, dtype=float)
    if bad:
        segs = [np.column_stack([axis_x, t["x"]]) for t in bad]  # [d, 2] each
        ax.add_collection(LineCollection(segs, colors="0.6", linewidths=0.6, linestyles=":", label="failed"))
    if good:
        vals = np.array([float(t["value"]) for t in good])
        order = np.argsort(vals if run["direction"] == "maximize" else -vals)  # best drawn last
        segs = [np.column_stack([axis_x, good[i]["x"]]) for i in order]
        cmap = "viridis" if run["direction"] == "maximize" else "viridis_r"
        lc = LineCollection(segs, array=vals[order], cmap=cmap, linewidths=1.2, alpha=0.85)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label=f"{run['score']} ({run['direction']})")
    X = np.array([t["x"] for t in trials], dtype=float)  # [n, d], once for every axis's labels
    for j in range(d):
        ax.axvline(j, color="k", linewidth=0.8)
        if d <= _MAX_LABELLED_AXES:
            for pos, text in _axis_labels(trials, j, names[j], X[:, j]):
                ax.text(j + 0.04, pos, text, fontsize=7, va="center", ha="left")
    ax.set_xlim(-0.2, d - 1 + 0.6 if d > 1 else 0.8)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xticks(axis_x, names, rotation=30 if d > 6 else 0, fontsize=8)
    ax.set_ylabel("unit-cube coordinate")
    drawn = "" if (len(good), len(bad)) == (n_good, n_bad) else f"; {len(good) + len(bad)} drawn: the best and a sample"
    ax.set_title(f"{run['name']}: parameters ({n_good} ok, {n_bad} failed{drawn})")
    return _save(fig, path)


def _drawn(trials: list[dict], direction: str) -> list[dict]:
    """At most :data:`_MAX_LINES` of ``trials`` (in number order): the best fifth of that by
    value (ok trials), the rest a seeded uniform sample. Beyond a few thousand lines a
    parallel-coordinates plot shows nothing more, and drawing 10^5 of them takes minutes."""
    if len(trials) <= _MAX_LINES:
        return trials
    idx = np.arange(len(trials))
    keep: np.ndarray = np.array([], dtype=int)
    if all(t["status"] == "ok" for t in trials[:1]):
        vals = np.array([float(t["value"]) for t in trials])
        order = np.argsort(-vals if direction == "maximize" else vals, kind="stable")
        keep = order[: _MAX_LINES // 5]
    rest = np.setdiff1d(idx, keep)
    sample = np.random.default_rng(0).choice(rest, _MAX_LINES - len(keep), replace=False)
    return [trials[i] for i in np.sort(np.concatenate([keep, sample]))]


# --------------------------------------------------------------- (3) Pareto
def plot_pareto(lb: dict, path: Path) -> Path | None:
    """Recall@1 against size MiB with the Pareto front; None when no trial has both."""
    pts = []
    for t in lb["trials"]:
        if t["status"] != "ok" or t["repeat_of"] is not None:
            continue
        r, s = _finite(t["metrics"].get("recall@1")), _finite(t["metrics"].get("size_mib"))
        if r is not None and s is not None:
            pts.append((s, r, t["number"], _interval(t["metrics"], "recall@1")))
    if not pts:
        return None
    size, recall = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
    front = pareto_front(size, recall)
    fig, ax = _new_figure(6, 4.5)
    has_ci = np.array([p[3] is not None for p in pts], dtype=bool)
    if has_ci.any():
        yerr = error_bars(recall, [p[3] for p in pts])
        ax.errorbar(
            size[has_ci],
            recall[has_ci],
            yerr=yerr[:, has_ci],
            fmt="none",
            ecolor="tab:blue",
            alpha=0.35,
            elinewidth=1,
            capsize=2,
            label="95 % interval",
        )
    ax.scatter(size, recall, s=16, color="tab:blue", alpha=0.7, label="trial")
    ax.step(
        size[front], recall[front], where="post", color="tab:orange", marker="o", markersize=4, label="Pareto front"
    )
    best = lb.get("best")
    if best is not None:
        for s, r, n, _ci in pts:
            if n == best["number"]:
                ax.scatter(
                    [s],
                    [r],
                    marker="*",
                    s=160,
                    color="tab:red",
                    zorder=5,
                    label=f"best {lb['run']['score']} (trial {n})",
                )
    ax.set_xlabel("model size (MiB)")
    ax.set_ylabel("Recall@1")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best" if len(pts) <= _BEST_LEGEND_POINTS else "upper right")
    ax.set_title(f"{lb['run']['name']}: Recall@1 vs size")
    return _save(fig, path)


# ------------------------------------------------------------- (4) PR curve
def read_pr_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(recall [n], precision [n]) from a CSV with header ``recall,precision``."""
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    names = data.dtype.names or ()
    if "recall" not in names or "precision" not in names:
        raise ValueError(f"{path}: header must name the columns 'recall' and 'precision', got {list(names)}")
    return np.atleast_1d(data["recall"]), np.atleast_1d(data["precision"])


def plot_pr_curve(lb: dict, run_dir: Path, path: Path) -> Path | None:
    """The best trial's precision-recall curve; None when there is no best or no CSV."""
    best = lb.get("best")
    if best is None:
        return None
    csv = Path(run_dir) / "trials" / str(best["number"]) / "pr_curve.csv"
    if not csv.is_file():
        return None
    recall, precision = read_pr_curve(csv)
    fig, ax = _new_figure(5.5, 4.5)
    ax.plot(recall, precision, color="tab:blue")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.grid(alpha=0.3)
    auc = _finite(best["metrics"].get("auc_pr"))
    ax.set_title(f"trial {best['number']} precision-recall" + (f" (AUC-PR {auc:.3f})" if auc is not None else ""))
    return _save(fig, path)


# ------------------------------------------------------- (5) learning curves
def plot_learning_curves(lb: dict, path: Path) -> Path | None:
    """Score against epochs per trial of a multi-fidelity run (None without curves)."""
    run, best = lb["run"], (lb.get("best") or {}).get("number")
    fig, ax = None, None
    for t in _by_number(lb):
        fid = t.get("metrics", {}).get("fidelity") if isinstance(t.get("metrics"), dict) else None
        curve = [p for p in (fid or {}).get("curve") or [] if _finite(p[1]) is not None]
        if not curve:
            continue
        if fig is None:
            fig, ax = _new_figure(7, 4.5)
        e, v = zip(*curve)
        style = (
            {"color": "tab:orange", "lw": 2, "zorder": 3}
            if t["number"] == best
            else {"color": "tab:blue", "lw": 1, "alpha": 0.7}
            if t["status"] == "ok"
            else {"color": "0.6", "lw": 0.8, "alpha": 0.6}
        )
        ax.plot(e, v, marker="o", ms=2.5, **style)
    if fig is None:
        return None
    ax.set_xlabel("epochs")
    ax.set_ylabel(f"{run['score']} ({run['direction']})")
    ax.grid(alpha=0.3)
    ax.set_title(f"{run['name']}: learning curves (orange best, blue complete, grey pruned)")
    return _save(fig, path)


# ------------------------------------------------------------------- entry
def plot_run(leaderboard: dict, run_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Write the run's plots (see the module docstring) and return the paths written."""
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if any(t["status"] != "running" for t in leaderboard["trials"]):
        written.append(plot_scores(leaderboard, out / "score.png"))
    for p in (
        plot_parallel(leaderboard, out / "parallel.png"),
        plot_pareto(leaderboard, out / "pareto.png"),
        plot_pr_curve(leaderboard, run_dir, out / "pr_curve.png"),
        plot_learning_curves(leaderboard, out / "learning_curves.png"),
    ):
        if p is not None:
            written.append(p)
    return written
