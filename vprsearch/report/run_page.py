"""A run's page: the answer first, then the sortable trial table, the plots, the space
and the command that reproduces the run (:func:`render_run_page`).

Order of the page, as a reader needs it: what was searched and how far it got; the
warnings; the best trial with its 95 % interval(s), how many trials cannot be told
apart from it (``top_indistinguishable``) and the baselines beside it; every trial;
the figures; a multi-fidelity run's pruned trials; the space file; the command and
the versions that reproduce it. The table and the page's JSON hold the leaderboard's
own values (:mod:`vprsearch.leaderboard.trials`'s columns).
"""

from __future__ import annotations

import datetime as _dt
from typing import Any

from ..leaderboard.rank import repeat_spread
from ..leaderboard.table import format_interval
from ..leaderboard.trials import trial_ranks
from .collect import RunPage, baselines
from .figures import PageFigure
from .html import Row, cell, esc, fmt_num, json_script, page, table

__all__ = ["render_run_page", "table_columns"]

_EXTRA = ("bcr", "recall@1", "mae", "size_mib", "test.recall@1")  # shown when trials carry them


def _metric(t: dict, key: str) -> Any:
    """``metrics[key]``, a dotted key looked up in nested mappings (``test.recall@1``)."""
    v: Any = t.get("metrics") or {}
    for part in key.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    return v


def _ci(t: dict, key: str) -> Any:
    head, _, last = key.rpartition(".")
    return _metric(t, f"{head}.{last}_ci" if head else f"{key}_ci")


def _score_text(t: dict, score: str) -> str:
    """The score as the leaderboard prints it: value [lo, hi], or mean ± SD (n) over repeats."""
    m = t.get("metrics") or {}
    spread = repeat_spread(m) if t.get("value") is not None else None
    text = format_interval(t.get("value"), m.get(f"{score}_ci"))
    if spread is not None:
        text += f" ± {spread['sd']:.2g} (n={spread['n']})"
    if score == "bcr" and m.get("bcr_saturated"):
        text += "*"
    return text


def _tiebreak(run: dict) -> str | None:
    """The run's tiebreak, None when there is none or it is the score itself."""
    tb = run.get("tiebreak")
    return None if tb == run["score"] else tb


def table_columns(lb: dict) -> list[tuple[str, str]]:
    """(key, label) of the trial table: rank, trial, score, tiebreak, the extra metrics
    some trial carries, status, seconds, every parameter, the failure reason."""
    run = lb["run"]
    score, tb = run["score"], _tiebreak(run)
    cols = [("rank", "rank"), ("number", "trial"), ("value", score)]
    if tb:
        cols.append(("tiebreak_value", tb))
    for k in _EXTRA:
        if k not in (score, tb) and any(_metric(t, k) is not None for t in lb["trials"]):
            cols.append((f"metrics.{k}", k.replace("test.", "test ")))
    cols += [("status", "status"), ("seconds", "seconds")]
    names: dict[str, None] = {}
    for t in lb["trials"]:
        names.update(dict.fromkeys(t.get("params") or {}))
    cols += [(f"params.{n}", n) for n in names]
    if any(t.get("reason") for t in lb["trials"]):
        cols.append(("reason", "reason"))
    return cols


def _row_value(t: dict, key: str, ranks: dict[int, int]) -> Any:
    if key == "rank":
        return ranks.get(t["number"])
    if key.startswith("params."):
        return (t.get("params") or {}).get(key[7:])
    if key.startswith("metrics."):
        return _metric(t, key[8:])
    return t.get(key)


def _cells(t: dict, cols: list[tuple[str, str]], lb: dict, ranks: dict[int, int]) -> list[str]:
    out = []
    for key, _label in cols:
        v = _row_value(t, key, ranks)
        if key == "value":
            out.append(cell(_score_text(t, lb["run"]["score"]), v))
        elif key == "rank" and t.get("repeat_of") is not None:
            out.append(cell(f"= #{t['repeat_of']}", None))
        elif key.startswith("metrics.") and _ci(t, key[8:]) is not None:
            out.append(cell(format_interval(v, _ci(t, key[8:])), v))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append(cell(fmt_num(v, 6 if key.startswith("params.") else 4), v))
        else:
            out.append(cell("-" if v is None else fmt_num(v), None if v is None else str(v), cls="text"))
    return out


MAX_TABLE_ROWS = 1000  # the page's table: the leaderboard's first rows (the full table: vprsearch trials)


def _trial_table(lb: dict) -> tuple[str, list[dict[str, Any]]]:
    """The sortable table (leaderboard order, its first :data:`MAX_TABLE_ROWS` rows) and the
    rows the page's JSON holds."""
    cols, ranks = table_columns(lb), trial_ranks(lb)
    best = (lb.get("best") or {}).get("number")
    same = set((lb.get("top_indistinguishable") or {}).get("trials") or [])
    rows, data = [], []
    for t in lb["trials"][:MAX_TABLE_ROWS]:
        cls = "best" if t["number"] == best else "same" if t["number"] in same else ""
        if t.get("status") not in ("ok", "running"):
            cls = "bad"
        attrs = {"id": f"trial-{t['number']}", "data-n": str(t["number"])} | ({"class": cls} if cls else {})
        rows.append((attrs, _cells(t, cols, lb, ranks)))
        data.append({k: _row_value(t, k, ranks) for k, _ in cols})
    return table(cols, rows, "trials"), data


def _cut_note(lb: dict) -> str:
    """A line saying the table holds only the leaderboard's first rows, when it does."""
    n = len(lb["trials"])
    if n <= MAX_TABLE_ROWS:
        return ""
    return (
        f"<p class=meta id=table-cut>The first {MAX_TABLE_ROWS} of {n} trials in leaderboard order; every trial: "
        "<code>vprsearch trials RUN --format csv</code>.</p>"
    )


def _best_block(lb: dict) -> str:
    """The answer: the best trial, its score and tiebreak with intervals, test figures, params."""
    best, run = lb.get("best"), lb["run"]
    if not best:
        return '<div class="answer"><p class="big">No trial has a score yet.</p></div>'
    score, tb = run["score"], _tiebreak(run)
    parts = [f'<p class="big">Best: trial {esc(best["number"])}, {esc(score)} = {esc(_score_text(best, score))}</p>']
    facts = []
    if tb and best.get("tiebreak_value") is not None:
        facts.append((tb, format_interval(best["tiebreak_value"], (best.get("metrics") or {}).get(f"{tb}_ci"))))
    for key in ("recall@1", "size_mib", "mae", "bcr"):
        if key not in (score, tb) and _metric(best, key) is not None:
            facts.append((key, format_interval(_metric(best, key), _ci(best, key))))
    if _metric(best, "test.recall@1") is not None:
        facts.append(("test recall@1", format_interval(_metric(best, "test.recall@1"), _ci(best, "test.recall@1"))))
    if best.get("val_to_test_gap") is not None:
        facts.append(("val-to-test gap (recall@1)", f"{best['val_to_test_gap']:+.3f}"))
    facts += [(f"param {k}", fmt_num(v, 6)) for k, v in (best.get("params") or {}).items()]
    parts.append("<dl class=kv>" + "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in facts) + "</dl>")
    parts.append(f"<p>{esc(_same_text(lb))}</p>")
    return '<div class="answer" id="answer">' + "".join(parts) + "</div>"


def _same_text(lb: dict) -> str:
    """How many trials cannot be told apart from the best (``top_indistinguishable``)."""
    same = lb.get("top_indistinguishable")
    if not isinstance(same, dict):
        return "The trials carry no 95 % intervals: whether the best is distinguishable from the rest is not known."
    n = int(same.get("n") or 1)
    if n <= 1:
        return "No other trial's 95 % interval overlaps the best's: it is distinguishable from the rest."
    others = ", ".join(f"#{x}" for x in same.get("trials", []))
    return f"{n} trials are indistinguishable from it at 95 % ({others}): {same.get('reason', '')}."


def _baselines_block(lb: dict) -> str:
    rows = baselines(lb)
    if not rows:
        return ""
    body: list[Row] = [
        (
            {},
            [cell(b["name"], cls="text"), cell(format_interval(b["recall@1"], b["ci"])), cell(b["note"], cls="text")],
        )
        for b in rows
    ]
    head = [("name", "baseline"), ("recall@1", "recall@1 (val)"), ("note", "")]
    return "<h3>Baselines on the same validation split</h3>" + table(head, body, "baselines", sortable=False)


def _warnings_block(warnings: list[str]) -> str:
    if not warnings:
        return ""
    return '<div class="warn" id="warnings"><ul>' + "".join(f"<li>{esc(w)}</li>" for w in warnings) + "</ul></div>"


def _figures_block(figures: list[PageFigure]) -> str:
    return "".join(
        f'<figure id="fig-{esc(f.key)}"><img alt="{esc(f.title)}" src="{f.data_uri}">'
        f"<figcaption><b>{esc(f.title)}.</b> {esc(f.caption)}</figcaption></figure>"
        for f in figures
    )


def _pruned_block(lb: dict) -> str:
    fid = lb.get("fidelity")
    if not isinstance(fid, dict):
        return ""
    head = f"{fid.get('scheduler')}: rungs {fid.get('rungs')} epochs, {fid.get('epochs_trained')} epochs trained, "
    head += f"{fid.get('complete')} complete, {len(fid.get('pruned') or [])} pruned (ranked apart)."
    body: list[Row] = [
        ({}, [cell(str(r.get("number")), r.get("number")), cell(fmt_num(r.get("rung")), r.get("rung"))])
        for r in fid.get("pruned") or []
    ]
    body = [
        (a, c + [cell(fmt_num(r.get("epochs")), r.get("epochs")), cell(fmt_num(r.get("value")), r.get("value"))])
        for (a, c), r in zip(body, fid.get("pruned") or [])
    ]
    cols = [("number", "trial"), ("rung", "rung"), ("epochs", "epochs"), ("value", lb["run"]["score"])]
    return f'<h2 id="pruned">Pruned trials</h2><p>{esc(head)}</p>' + table(cols, body, "pruned-trials")


def _provenance(lb: dict) -> str:
    run = lb["run"]
    items = [("git commit", run.get("git_commit") or "unknown")]
    items += [(k, v) for k, v in (run.get("versions") or {}).items() if v]
    m = run.get("machine") or {}
    items.append(("machine", f"{m.get('hostname', '?')}, {m.get('cores', '?')} cores, {m.get('platform', '?')}"))
    return "<dl class=kv>" + "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in items) + "</dl>"


def _header(p: RunPage) -> str:
    run, c = p.lb["run"], p.lb["counts"]
    opts = ", ".join(f"{k}={v}" for k, v in (run["optimizer"].get("options") or {}).items())
    line = (
        f"space {run['space']['name']} ({run['space']['fingerprint']}), optimizer {run['optimizer']['name']}"
        f"{f' ({opts})' if opts else ''}, seed {run['seed']}, budget {run['budget']}; score {run['score']} "
        f"({run['direction']}), tiebreak {run.get('tiebreak') or '-'}"
    )
    counts = (
        f"{c['trials']} trials: {c['ok']} ok, {c['failed']} failed, {c['timeout']} timed out, {c['pruned']} pruned, "
        f"{c['repeats']} repeats, {c['running']} running; {run['wall_seconds']:.1f} s wall, started "
        f"{run['started']}, {'finished' if run.get('finished') else 'not finished'}"
    )
    out = f"<h1>{esc(run['name'])}</h1><p class=meta>{esc(line)}<br>{esc(counts)}</p>"
    if p.description:
        out += f"<p>{esc(p.description)}</p>"
    return out


def render_run_page(p: RunPage, figures: list[PageFigure]) -> str:
    """The run's page as one self-contained HTML document (see the module doc)."""
    lb = p.lb
    trials_html, data = _trial_table(lb)
    sections = [
        _header(p),
        _warnings_block(p.warnings),
        _best_block(lb),
        _baselines_block(lb),
        "<h2 id=trials-head>Trials</h2><p class=meta>Leaderboard order; click a column head to sort "
        "(or open the page with #sort=COLUMN, #sort=-COLUMN for descending). Highlighted: the best trial, "
        "then the trials indistinguishable from it.</p>" + _cut_note(lb) + trials_html,
        "<h2 id=plots>Plots</h2>" + _figures_block(figures),
        _pruned_block(lb),
        "<h2 id=space>Space</h2>"
        + (f"<pre>{esc(p.space_text)}</pre>" if p.space_text is not None else "<p>space.yaml is missing.</p>"),
        f"<h2 id=reproduce>Reproduce</h2><pre id=command>{esc(p.command)}</pre>" + _provenance(lb),
        f"<p class=meta>Written {esc(_dt.datetime.now().astimezone().isoformat(timespec='seconds'))} by "
        f"vprsearch from {esc(p.dir / 'leaderboard.json')}.</p>",
        json_script(
            "report-data", {"run": lb["run"]["name"], "best": (lb.get("best") or {}).get("number"), "rows": data}
        ),
    ]
    return page(f"{lb['run']['name']}: vprsearch report", "\n".join(s for s in sections if s))
