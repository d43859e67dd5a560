"""The page's HTML: escaping, the embedded JSON, tables, and the one-file shell (CSS and JS inline).

Every string that comes from a space, a run or a trial goes through :func:`esc`
(``html.escape`` with quotes, so it is safe as text and inside a quoted attribute);
data for the page's script goes into ``<script type="application/json">`` through
:func:`json_script`, which writes ``<``, ``>`` and ``&`` as ``\\u003c``, ``\\u003e`` and
``\\u0026``: a string holding ``</script>`` cannot close the element. The page loads
nothing: no CDN, no font, no stylesheet; images are ``data:`` URIs.

The sorting script is plain JavaScript that works from ``file://``: a click on a
column head of a ``table.sortable`` sorts its rows by that column (again: the other
way) and records it in the address as ``#sort=KEY`` / ``#sort=-KEY``; on load and on
a change of the address the table is sorted by the hash's key (a name without its
``params.`` / ``metrics.`` prefix is found too, so ``#sort=lr`` works). Sort values
come from each cell's ``data-v`` (a number, or text); empty cells go last.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Iterable, Sequence
from typing import Any

from ..fileio import json_clean

__all__ = ["Row", "esc", "json_script", "page", "table", "cell", "fmt_num", "SORT_JS", "CSS"]


Row = tuple[dict[str, str], list[str]]  # a table row: its <tr> attributes and its <td> cells


def esc(text: Any) -> str:
    """``text`` (anything, through ``str``) escaped for HTML text and quoted attributes."""
    return html.escape(str(text), quote=True)


def json_script(element_id: str, data: Any) -> str:
    """``<script type="application/json" id=...>`` holding ``data`` as strict JSON, with
    ``<``, ``>``, ``&`` escaped as ``\\u003c`` etc. (still the same JSON when parsed)."""
    text = json.dumps(json_clean(data), allow_nan=False, separators=(",", ":"))
    text = text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    return f'<script type="application/json" id="{esc(element_id)}">{text}</script>'


def fmt_num(v: Any, digits: int = 4) -> str:
    """A number for a cell: a float to ``digits`` significant digits, ``-`` for None/NaN."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def cell(text: str, sort_value: Any = None, cls: str | None = None, raw: bool = False) -> str:
    """A ``<td>``: ``text`` escaped (``raw``: already HTML), its sort value in ``data-v``."""
    attrs = ""
    if sort_value is not None and not (isinstance(sort_value, float) and not math.isfinite(sort_value)):
        attrs += f' data-v="{esc(sort_value)}"'
    if cls:
        attrs += f' class="{esc(cls)}"'
    return f"<td{attrs}>{text if raw else esc(text)}</td>"


def table(
    head: Sequence[tuple[str, str]],
    rows: Iterable[Row],
    table_id: str,
    sortable: bool = True,
) -> str:
    """A table: ``head`` as (key, label) pairs, each row as (``<tr>`` attributes, cells)."""
    ths = "".join(
        f'<th data-key="{esc(k)}" title="sort by {esc(label)}">{esc(label)}</th>'
        if sortable
        else f"<th>{esc(label)}</th>"
        for k, label in head
    )
    trs = []
    for attrs, cells in rows:
        a = "".join(f' {esc(k)}="{esc(v)}"' for k, v in attrs.items())
        trs.append(f"<tr{a}>{''.join(cells)}</tr>")
    cls = ' class="sortable"' if sortable else ""
    return (
        f'<div class="scroll"><table id="{esc(table_id)}"{cls}><thead><tr>{ths}</tr></thead>'
        f"<tbody>{''.join(trs)}</tbody></table></div>"
    )


CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1200px;
padding:1em 1.5em;color:#1b1b1b;line-height:1.4}
h1{font-size:1.5em;margin:.2em 0}h2{font-size:1.2em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}
.meta{color:#555;font-size:.9em}.answer{background:#f3f7ff;border:1px solid #c9d8f5;border-radius:6px;padding:.6em 1em}
.answer .big{font-size:1.25em;font-weight:600}.warn{background:#fff6e0;border:1px solid #f0d48a;border-radius:6px;
padding:.4em 1em;margin:.6em 0}.warn li{margin:.2em 0}
table{border-collapse:collapse;font-size:.85em}th,td{border:1px solid #ddd;padding:.2em .5em;text-align:right;
white-space:nowrap}th{background:#f4f4f4;position:sticky;top:0}table.sortable th{cursor:pointer;user-select:none}
th.asc::after{content:" \\25B2"}th.desc::after{content:" \\25BC"}td.text{text-align:left}
tr.best td{background:#fff3c4;font-weight:600}tr.same td{background:#fbf8e8}tr.bad td{color:#a33}
.scroll{max-height:70vh;overflow:auto;border:1px solid #eee}figure{margin:1em 0}figure img{max-width:100%;
border:1px solid #eee}figcaption{color:#555;font-size:.9em}pre{background:#f7f7f7;padding:.6em;overflow:auto;
font-size:.85em}code{font-size:.9em}dl.kv{display:grid;grid-template-columns:max-content auto;gap:.1em 1em}
dl.kv dt{color:#555}dl.kv dd{margin:0}
"""

SORT_JS = r"""
(function () {
  "use strict";
  function val(td) {
    if (!td) return null;
    var v = td.getAttribute("data-v");
    if (v === null) v = td.textContent;
    if (v === "" || v === "-") return null;
    var n = Number(v);
    return isNaN(n) ? v.toLowerCase() : n;
  }
  function sortTable(tbl, key, desc) {
    var ths = tbl.tHead.rows[0].cells, col = -1, i;
    for (i = 0; i < ths.length; i++) {
      var k = ths[i].getAttribute("data-key");
      if (k === key || k === "params." + key || k === "metrics." + key) { col = i; break; }
    }
    if (col < 0) return false;
    var body = tbl.tBodies[0], rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = val(a.cells[col]), y = val(b.cells[col]);
      if (x === null && y === null) return 0;
      if (x === null) return 1;
      if (y === null) return -1;
      if (typeof x !== typeof y) { x = String(x); y = String(y); }
      var c = x < y ? -1 : x > y ? 1 : 0;
      return desc ? -c : c;
    });
    rows.forEach(function (r) { body.appendChild(r); });
    for (i = 0; i < ths.length; i++) ths[i].className = i === col ? (desc ? "desc" : "asc") : "";
    tbl.setAttribute("data-sorted", (desc ? "-" : "") + ths[col].getAttribute("data-key"));
    return true;
  }
  function fromHash() {
    var m = /(?:^#|&)sort=([^&]*)/.exec(location.hash);
    if (!m) return;
    var key = decodeURIComponent(m[1]), desc = key.charAt(0) === "-";
    if (desc) key = key.slice(1);
    document.querySelectorAll("table.sortable").forEach(function (t) { sortTable(t, key, desc); });
  }
  document.querySelectorAll("table.sortable").forEach(function (tbl) {
    Array.prototype.forEach.call(tbl.tHead.rows[0].cells, function (th) {
      th.addEventListener("click", function () {
        var key = th.getAttribute("data-key"), desc = th.className === "asc";
        if (tbl.id === "trials") {
          history.replaceState(null, "", "#sort=" + (desc ? "-" : "") + encodeURIComponent(key));
        }
        sortTable(tbl, key, desc);
      });
    });
  });
  window.addEventListener("hashchange", fromHash);
  fromHash();
})();
"""


def page(title: str, body: str) -> str:
    """The whole document: ``title`` (escaped here), ``body`` (HTML), the CSS and the sort script."""
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        # nothing from the network, even if a string slipped through unescaped
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; img-src data:; '
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'\">"
        f"<title>{esc(title)}</title><style>{CSS}</style></head>\n<body>\n{body}\n"
        f"<script>{SORT_JS}</script>\n</body></html>\n"
    )
