"""The page of a comparison or a replay: :func:`render_comparison` of the JSON that
``vprsearch compare`` (``comparison.json``, :mod:`vprsearch.compare.runner`) or ``vprsearch
replay`` (:mod:`vprsearch.replay.report`, :mod:`vprsearch.replay.fidelity_report`) writes.

Warnings come first (a comparison's ``warnings``, a replay's ``budget_notes`` and
``warnings``), then one row per optimizer with its figures, the pairwise BEST
probabilities, the best-so-far curves drawn from the JSON's own numbers, and the
whole JSON at the end. A report of another shape still gets its warnings, a table of
the scalar figures of each entry of its ``optimizers`` and the JSON.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .figures import PageFigure
from .html import Row, cell, esc, fmt_num, json_script, page, table

__all__ = ["render_comparison", "report_kind"]


def report_kind(rep: dict) -> str:
    """``comparison``, ``replay``, ``fidelity-replay`` or ``other``, from the JSON's own keys."""
    schema = rep.get("schema")
    if schema == "vprsearch-replay-report":
        return "replay"
    if schema == "vprsearch-fidelity-replay-report":
        return "fidelity-replay"
    if rep.get("schema_version") == 1 and "runs" in rep and "anytime" in rep:
        return "comparison"
    return "other"


def _num_cell(v: Any, digits: int = 4) -> str:
    return cell(fmt_num(v, digits), v if isinstance(v, (int, float)) and not isinstance(v, bool) else None)


def _iqr(d: dict, mid: str = "median", lo: str = "q25", hi: str = "q75") -> str:
    return f"{fmt_num(d.get(mid))} ({fmt_num(d.get(lo))}–{fmt_num(d.get(hi))})"


def _comparison_rows(rep: dict) -> tuple[list[tuple[str, str]], list]:
    head = [("name", "optimizer"), ("runs", "runs"), ("median", "final median (IQR)"), ("mean", "mean ± sd")]
    head += [("reached", "reached target"), ("trials", "median trials"), ("seconds", "median seconds")]
    head += [("failed", "failed"), ("repeats", "repeats"), ("rank", "final avg rank")]
    rows: list[Row] = []
    for o in rep.get("optimizers", []):
        fi, re_, fa = o.get("final", {}), o.get("reach", {}), o.get("failures", {})
        rows.append(
            (
                {},
                [
                    cell(o.get("name", "?"), cls="text"),
                    _num_cell(o.get("n_runs")),
                    cell(_iqr(fi), fi.get("median")),
                    cell(f"{fmt_num(fi.get('mean'))} ± {fmt_num(fi.get('sd'))}", fi.get("mean")),
                    cell(f"{re_.get('n_reached', 0)}/{o.get('n_runs', '?')}", re_.get("fraction")),
                    _num_cell(re_.get("median_trials")),
                    _num_cell(re_.get("median_seconds")),
                    _num_cell(fa.get("failed", 0) + fa.get("timeout", 0)),
                    _num_cell(fa.get("repeats")),
                    _num_cell(o.get("final_rank"), 3),
                ],
            )
        )
    return head, rows


def _replay_rows(rep: dict) -> tuple[list[tuple[str, str]], list]:
    pl = (rep.get("bayes") or {}).get("plackett_luce") or {}
    head = [("name", "optimizer"), ("reached", "reached"), ("trials", "trials to reach: median (IQR)")]
    head += [("seconds", "seconds to reach"), ("regret", "final regret: median (IQR)"), ("mean", "mean ± se")]
    head += [("within", "final within noise"), ("evals", "evaluations (median)"), ("p_best", "P(best)")]
    rows: list[Row] = []
    for o in sorted(rep.get("optimizers", []), key=lambda o: (o["final_regret"]["mean"], -o["reach"]["fraction"])):
        r, fr = o["reach"], o["final_regret"]
        p_best = (pl.get("p_best") or {}).get(o["name"])
        rows.append(
            (
                {},
                [
                    cell(o["name"], cls="text"),
                    cell(f"{r['n_reached']}/{o['runs']}", r["fraction"]),
                    cell(
                        _iqr(r, "trials_median", "trials_q25", "trials_q75") if r["n_reached"] else "-",
                        r.get("trials_median"),
                    ),
                    _num_cell(r.get("seconds_median")),
                    cell(_iqr(fr), fr.get("median")),
                    cell(f"{fmt_num(fr.get('mean'))} ± {fmt_num(fr.get('se'), 2)}", fr.get("mean")),
                    _num_cell(o.get("final_within_noise"), 3),
                    _num_cell((o.get("evaluations") or {}).get("median"), 3),
                    _num_cell(p_best, 3),
                ],
            )
        )
    return head, rows


def _generic_rows(rep: dict) -> tuple[list[tuple[str, str]], list]:
    """Each optimizer's scalar figures (one level of nesting flattened) as columns."""
    flat = []
    for o in rep.get("optimizers") or []:
        if not isinstance(o, dict):
            continue
        row: dict[str, Any] = {}
        for k, v in o.items():
            for kk, vv in v.items() if isinstance(v, dict) else [("", v)]:
                if vv is None or isinstance(vv, (str, int, float)):
                    row[f"{k}.{kk}" if kk else k] = vv
        flat.append(row)
    keys = list(dict.fromkeys(k for r in flat for k in r))
    rows: list[Row] = [
        ({}, [_num_cell(r.get(k)) if not isinstance(r.get(k), str) else cell(r[k], cls="text") for k in keys])
        for r in flat
    ]
    return [(k, k) for k in keys], rows


def _pairwise(rep: dict) -> str:
    pw = (rep.get("bayes") or {}).get("pairwise") or []
    if not pw:
        return ""
    head = [("a", "A"), ("b", "B"), ("pa", "P(A better)"), ("pe", "P(equal within ROPE)"), ("pb", "P(B better)")]
    head += [("d", "diff mean (A-B)"), ("hdi", "95 % HDI")]
    rows: list[Row] = [
        (
            {},
            [
                cell(p.get("a"), cls="text"),
                cell(p.get("b"), cls="text"),
                _num_cell(p.get("p_a_better"), 3),
                _num_cell(p.get("p_equal"), 3),
                _num_cell(p.get("p_b_better"), 3),
                _num_cell(p.get("diff_mean")),
                cell("[" + ", ".join(fmt_num(v) for v in p.get("diff_hdi95") or []) + "]"),
            ],
        )
        for p in pw
    ]
    return "<h2>Pairwise (BEST, Kruschke 2013)</h2>" + table(head, rows, "pairwise")


def _curves_figure(rep: dict, kind: str) -> PageFigure | None:
    """Best-so-far medians with quartile bands (compare) or median anytime regret (replay)."""
    fig = Figure(figsize=(7, 4), dpi=90, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    drawn = 0
    if kind == "comparison":
        block = (rep.get("anytime") or {}).get("trials") or {}
        x = np.asarray(block.get("grid") or [], dtype=float)
        for name, c in (block.get("curves") or {}).items():
            med, lo, hi = (
                np.array([np.nan if v is None else v for v in c[k]], float) for k in ("median", "q25", "q75")
            )
            if med.size == x.size and x.size:
                (line,) = ax.step(x, med, where="post", label=name)
                ax.fill_between(x, lo, hi, step="post", alpha=0.2, color=line.get_color())
                drawn += 1
        ax.set_ylabel(f"best-so-far {rep.get('score')} ({rep.get('direction')})")
    else:
        for o in rep.get("optimizers") or []:
            curve = [np.nan if v is None else v for v in o.get("anytime_regret_median") or []]
            if curve:
                ax.step(np.arange(1, len(curve) + 1), curve, where="post", label=o.get("name"))
                drawn += 1
        ax.set_ylabel("median regret of the reported config (lower is better)")
    if not drawn:
        return None
    ax.set_xlabel("trials")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    caption = "median over seeds" + (" with the 25-75 % band" if kind == "comparison" else "")
    return PageFigure("anytime", "Best so far against trials", caption, buf.getvalue(), "image/png")


def _title_and_facts(rep: dict, kind: str) -> tuple[str, str]:
    if kind == "comparison":
        sp = rep.get("space") or {}
        title = f"Comparison on {sp.get('name')} ({sp.get('fingerprint')})"
        t, rope = rep.get("target") or {}, rep.get("rope") or {}
        facts = (
            f"score {rep.get('score')} ({rep.get('direction')}); target {fmt_num(t.get('value'))} ({t.get('source')}); "
            f"ROPE {fmt_num(rope.get('value'))} ({rope.get('source')}); {len(rep.get('runs') or [])} runs"
        )
        return title, facts
    t, tg = rep.get("table") or {}, rep.get("target") or {}
    title = f"{'Fidelity replay' if kind == 'fidelity-replay' else 'Replay'} on {t.get('space', '?')}"
    facts = (
        f"table {t.get('source', '?')} ({t.get('configs', '?')} configurations), score {t.get('score')} "
        f"({t.get('direction')}); within noise = regret <= {fmt_num(tg.get('tolerance'))}; budget "
        f"{rep.get('budget', rep.get('epoch_budget'))}, {rep.get('seeds')} replay seeds per optimizer"
    )
    return title, facts


def render_comparison(report: dict) -> str:
    """A comparison's or replay's report dict (the JSON the command writes) as one self-contained page."""
    kind = report_kind(report)
    title, facts = _title_and_facts(report, kind)
    warnings = [str(w) for w in (report.get("budget_notes") or []) + (report.get("warnings") or [])]
    parts = [f"<h1>{esc(title)}</h1><p class=meta>{esc(facts)}; created {esc(report.get('created', '?'))}</p>"]
    if warnings:
        parts.append(
            '<div class="warn" id="warnings"><ul>' + "".join(f"<li>{esc(w)}</li>" for w in warnings) + "</ul></div>"
        )
    rows_of = {"comparison": _comparison_rows, "replay": _replay_rows}.get(kind, _generic_rows)
    head, rows = rows_of(report)
    parts.append("<h2>Optimizers</h2>" + table(head, rows, "optimizers"))
    parts.append(_pairwise(report))
    fig = _curves_figure(report, kind) if kind in ("comparison", "replay") else None
    if fig is not None:
        parts.append(
            f'<figure id="fig-{fig.key}"><img alt="{esc(fig.title)}" src="{fig.data_uri}">'
            f"<figcaption><b>{esc(fig.title)}.</b> {esc(fig.caption)}</figcaption></figure>"
        )
    parts.append(
        f"<h2>The report's JSON</h2><details><summary>show</summary><pre>{esc(json.dumps(report, indent=1))}</pre></details>"
    )
    parts.append(json_script("report-data", report))
    return page(title, "\n".join(p for p in parts if p))
