"""The report's figures, each a PNG as a ``data:`` URI (matplotlib's Agg canvas, no pyplot).

Reused from :mod:`vprsearch.report.plots` (drawn into memory instead of a file): the score
against trials and against compute seconds, Recall@1 against model size with the
Pareto front, and the best trial's precision-recall curve. Drawn here:

* parallel coordinates **in real units**: one axis per parameter, a trial's position
  on it its value mapped linearly (or logarithmically, for ``log: true``) between the
  parameter's bounds from the space, a categorical choice at its own evenly spaced
  place; ticks are values (``1e-4``, ``32``, ``"sign"``), not unit-cube coordinates;
* learning curves: the validation score per epoch of every trial that recorded
  ``val_curve`` (``fixed: {val_curve: true}``, epoch 1, 2, ...) or, in a
  multi-fidelity run, its score at each rung (``metrics.fidelity.curve``); the best
  trial in orange, complete trials in blue, pruned ones in grey.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from . import plots

__all__ = ["PageFigure", "run_figures", "axis_position", "curve_of"]

_DPI = 90
_MAX_TICKS = 8  # an axis with at most this many distinct values gets each as a tick


class PageFigure:
    """One figure of the page: its id, title, caption and image (PNG or SVG bytes)."""

    def __init__(self, key: str, title: str, caption: str, data: bytes, mime: str = "image/png"):
        self.key, self.title, self.caption, self.data, self.mime = key, title, caption, data, mime

    @property
    def data_uri(self) -> str:
        return f"data:{self.mime};base64," + base64.b64encode(self.data).decode("ascii")


def _render(draw: Callable[[io.BytesIO], Any]) -> bytes | None:
    """The image that ``draw(buffer)`` writes, None when it draws nothing (returns None)."""
    buf = io.BytesIO()
    if draw(buf) is None:
        return None
    return buf.getvalue()


def _new(w: float, h: float) -> tuple[Figure, Any]:
    fig = Figure(figsize=(w, h), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def _save(fig: Figure, buf: io.BytesIO) -> io.BytesIO:
    # vector: hundreds of coloured lines compress badly as PNG (600 kB for 50 trials
    # on 10 axes), as SVG they cost a few bytes a point
    fig.savefig(buf, format="svg", metadata={"Date": None})
    fig.clear()
    return buf


# ------------------------------------------------------------ real-unit axes
def axis_position(spec: dict | None, v: Any, seen: list) -> float | None:
    """Where value ``v`` sits on a parameter's axis, 0..1: linear or log between the
    space's ``low`` and ``high``, a categorical choice at ``index / (k - 1)``; without a
    spec, between the smallest and largest value ``seen`` (or by order for text)."""
    kind = (spec or {}).get("type")
    if kind == "categorical" or (kind is None and not all(_num(s) for s in seen)):
        choices = list((spec or {}).get("choices") or dict.fromkeys(map(str, seen)))
        keys = [str(c) for c in choices]
        if str(v) not in keys:
            return None
        return 0.5 if len(keys) == 1 else keys.index(str(v)) / (len(keys) - 1)
    if not _num(v):
        return None
    lo = float(spec["low"]) if spec else min(float(s) for s in seen)
    hi = float(spec["high"]) if spec else max(float(s) for s in seen)
    if spec and spec.get("log") and lo > 0 and v > 0:
        lo, hi, v = math.log(lo), math.log(hi), math.log(float(v))
    return 0.5 if hi == lo else (float(v) - lo) / (hi - lo)


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _ticks(spec: dict | None, seen: list) -> list[tuple[float, str]]:
    """(position, label) ticks of one axis, in the parameter's own units."""
    kind = (spec or {}).get("type")
    distinct = sorted({s for s in seen if _num(s)}) if all(_num(s) for s in seen) else None
    if kind == "categorical" or distinct is None or (kind == "int" and len(distinct) <= _MAX_TICKS):
        values = list((spec or {}).get("choices") or (distinct if distinct is not None else dict.fromkeys(seen)))
        return [(p, _label(c)) for c in values if (p := axis_position(spec, c, seen)) is not None]
    lo = float(spec["low"]) if spec else distinct[0]
    hi = float(spec["high"]) if spec else distinct[-1]
    if spec and spec.get("log") and lo > 0:
        marks = [10.0**e for e in range(math.ceil(math.log10(lo)), math.floor(math.log10(hi)) + 1)]
        marks = sorted({lo, *marks, hi}) if len(marks) < 5 else marks
    else:
        marks = list(np.linspace(lo, hi, 5))
    if kind == "int":
        marks = sorted({round(m) for m in marks})
    return [(p, _label(m)) for m in marks if (p := axis_position(spec, m, seen)) is not None]


def _label(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    text = str(v)
    return text if len(text) <= 14 else text[:13] + "…"


MAX_PARALLEL_LINES = 1000  # an SVG line per trial: beyond this the picture shows nothing more, the file grows
MAX_CURVES = 300


def drawn_trials(trials: list[dict], cap: int, direction: str) -> list[dict]:
    """At most ``cap`` of ``trials`` (kept in their order): the best fifth of ``cap`` by value
    among the scored ok trials, the rest a uniform sample (seed 0, so a page is redrawn the
    same). All of them when there are no more than ``cap``."""
    if len(trials) <= cap:
        return trials
    scored = [i for i, t in enumerate(trials) if t["status"] == "ok" and _num(t["value"])]
    vals = np.array([float(trials[i]["value"]) for i in scored])
    order = np.argsort(-vals if direction == "maximize" else vals, kind="stable")
    keep = np.array(scored, dtype=int)[order[: cap // 5]]
    rest = np.setdiff1d(np.arange(len(trials)), keep)
    sample = np.random.default_rng(0).choice(rest, cap - len(keep), replace=False)
    return [trials[i] for i in np.sort(np.concatenate([keep, sample]))]


def _draw_parallel(lb: dict, specs: dict[str, dict], buf: io.BytesIO) -> io.BytesIO | None:
    run = lb["run"]
    every = [t for t in sorted(lb["trials"], key=lambda t: t["number"]) if t["status"] != "running" and t["params"]]
    names = [n for n in specs if any(n in t["params"] for t in every[:1000])] or list(
        every[0]["params"] if every else []
    )
    if not every or not names:
        return None
    seen = {n: [t["params"][n] for t in every if n in t["params"]] for n in names}  # the axes span every trial
    trials = drawn_trials(every, MAX_PARALLEL_LINES, run["direction"])

    def line(t: dict) -> np.ndarray:
        ys = [axis_position(specs.get(n), t["params"].get(n), seen[n]) for n in names]
        return np.column_stack([np.arange(len(names)), [np.nan if y is None else y for y in ys]])

    is_good = [t["status"] == "ok" and _num(t["value"]) for t in trials]
    good = [t for t, g in zip(trials, is_good) if g]
    bad = [t for t, g in zip(trials, is_good) if not g]
    fig, ax = _new(max(6.0, 1.3 * len(names) + 2), 4.4)
    if bad:
        ax.add_collection(LineCollection([line(t) for t in bad], colors="0.6", linewidths=0.6, linestyles=":"))
    if good:
        vals = np.array([float(t["value"]) for t in good])
        order = np.argsort(vals if run["direction"] == "maximize" else -vals)  # the best drawn last
        cmap = "viridis" if run["direction"] == "maximize" else "viridis_r"
        lc = LineCollection([line(good[i]) for i in order], array=vals[order], cmap=cmap, linewidths=1.2, alpha=0.85)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label=f"{run['score']} ({run['direction']})")
    for j, n in enumerate(names):
        ax.axvline(j, color="k", linewidth=0.8)
        for pos, text in _ticks(specs.get(n), seen[n]):
            ax.plot([j - 0.03, j], [pos, pos], color="k", linewidth=0.8)
            ax.text(j + 0.04, pos, text, fontsize=7, va="center", ha="left")
    ax.set_xlim(-0.2, len(names) - 1 + 0.7 if len(names) > 1 else 0.9)
    ax.set_ylim(-0.04, 1.04)
    ax.set_yticks([])
    labels = [n + (" (log)" if (specs.get(n) or {}).get("log") else "") for n in names]
    ax.set_xticks(range(len(names)), labels, rotation=30 if len(names) > 6 else 0, fontsize=8)
    n_good = sum(t["status"] == "ok" and _num(t["value"]) for t in every)
    drawn = "" if len(trials) == len(every) else f"; {len(trials)} drawn: the best and a sample"
    ax.set_title(
        f"parameters in their own units ({n_good} scored, {len(every) - n_good} failed or pruned{drawn})", fontsize=10
    )
    return _save(fig, buf)


# ------------------------------------------------------------ learning curves
def curve_of(t: dict) -> tuple[list[tuple[float, float]], str] | None:
    """A trial's learning curve as (epoch, score) points and what it is: the rungs of a
    multi-fidelity run, else its ``val_curve`` (epochs 1, 2, ...); None without one."""
    m: dict = t["metrics"] if isinstance(t.get("metrics"), dict) else {}
    fid: dict = m["fidelity"] if isinstance(m.get("fidelity"), dict) else {}
    rungs = [(float(p[0]), float(p[1])) for p in fid.get("curve") or [] if len(p) == 2 and _num(p[0]) and _num(p[1])]
    if rungs:
        return rungs, "rungs"
    val = m.get("val_curve")
    if isinstance(val, list) and val and all(_num(v) for v in val):
        return [(float(i + 1), float(v)) for i, v in enumerate(val)], "val_curve"
    return None


def _draw_curves(lb: dict, buf: io.BytesIO) -> io.BytesIO | None:
    best = (lb.get("best") or {}).get("number")
    every = [(t, c) for t in sorted(lb["trials"], key=lambda t: t["number"]) if (c := curve_of(t))]
    if not every:
        return None
    kept = {id(t) for t in drawn_trials([t for t, _ in every], MAX_CURVES, lb["run"]["direction"])}
    kept.add(next((id(t) for t, _ in every if t["number"] == best), 0))  # the best's curve always
    curves = [(t, c) for t, c in every if id(t) in kept]
    fig, ax = _new(7, 4.2)
    for t, (pts, _kind) in curves:
        e, v = zip(*pts)
        if t["number"] == best:
            style: dict[str, Any] = {"color": "tab:orange", "lw": 2.2, "zorder": 3}
        elif t["status"] == "ok":
            style = {"color": "tab:blue", "lw": 1, "alpha": 0.6}
        else:
            style = {"color": "0.55", "lw": 0.8, "alpha": 0.6, "ls": "--"}
        ax.plot(e, v, marker="o", ms=2.5, **style)
    kinds = {k for _, (_, k) in curves}
    ax.set_xlabel("epochs")
    ax.set_ylabel("validation recall@1 per epoch" if kinds == {"val_curve"} else f"{lb['run']['score']} at each rung")
    ax.grid(alpha=0.3)
    shown = f"learning curves of {len(curves)} trials" + (f" (of {len(every)})" if len(curves) < len(every) else "")
    ax.set_title(f"{shown} (orange: best, blue: complete, grey: pruned)", fontsize=10)
    return _save(fig, buf)


# ------------------------------------------------------------------- all
def _as_path(buf: io.BytesIO) -> Any:
    """A buffer where :mod:`vprsearch.report.plots` takes a path: it only hands it to ``savefig``."""
    return buf


def run_figures(lb: dict, run_dir: Path, specs: dict[str, dict]) -> list[PageFigure]:
    """Every figure the run has data for, in page order."""
    score = lb["run"]["score"]
    scored = any(t["status"] != "running" for t in lb["trials"])
    # (key, title, caption, draw, format): plots.py writes PNG, this module SVG
    candidates: list[tuple[str, str, str, Callable[[io.BytesIO], Any], str]] = [
        (
            "score",
            "Score over trials and over time",
            f"{score} of each trial (dots, with its 95 % interval where recorded) and the best so far (orange), "
            "against the trial number and against cumulative compute seconds; red crosses: failed, timed-out "
            "or pruned trials.",
            (lambda b: plots.plot_scores(lb, _as_path(b))) if scored else (lambda b: None),
            "image/png",
        ),
        (
            "parallel",
            "Parameters (parallel coordinates)",
            "Each line is a trial, coloured by its score; axes in the parameters' own units (log axes for "
            "log: true); dotted grey lines: trials without a score.",
            lambda b: _draw_parallel(lb, specs, b),
            "image/svg+xml",
        ),
        (
            "pareto",
            "Recall@1 against model size",
            "Each trial's validation Recall@1 (with its 95 % interval) against its deployed size; orange: the "
            "Pareto front (no trial is both smaller and better); star: the best trial by the run's score.",
            lambda b: plots.plot_pareto(lb, _as_path(b)),
            "image/png",
        ),
        (
            "curves",
            "Learning curves",
            "Validation score per epoch (val_curve) or at each rung of a multi-fidelity run.",
            lambda b: _draw_curves(lb, b),
            "image/svg+xml",
        ),
        (
            "pr",
            "Precision-recall curve of the best trial",
            "From the best trial's top-1 match scores on the validation split.",
            lambda b: plots.plot_pr_curve(lb, run_dir, _as_path(b)),
            "image/png",
        ),
    ]
    out = []
    for key, title, caption, draw, mime in candidates:
        data = _render(draw)
        if data:
            out.append(PageFigure(key, title, caption, data, mime))
    return out
