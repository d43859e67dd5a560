"""One row per trial of a leaderboard: params and metrics as columns, in the leaderboard's units.

The rows are the leaderboard's own numbers, not a re-computation: a recall is the
fraction ``leaderboard.json`` holds, a size its MiB, a score the trial's ``value``.
Column names follow ``pandas.json_normalize`` (dotted paths):

* the trial: ``number``, ``rank`` (1, 2, ... in leaderboard order over the ranked
  trials; empty for a repeat, which shares its original's score, and for a trial
  without a score), ``status``, ``value`` (the run's score), ``tiebreak_value``,
  ``loss``, ``seconds``, ``seed``, ``started``, ``finished``, ``repeat_of``,
  ``retry_of``, ``attempts``, ``reason``, ``worker``;
* ``params.<name>`` for every parameter;
* ``metrics.<name>`` for every metric: a nested mapping is flattened
  (``metrics.test.recall@1``, ``metrics.precision_at_recall.100``), a 95 % interval
  ``<key>_ci = [lo, hi]`` becomes ``metrics.<key>_ci_lo`` and ``metrics.<key>_ci_hi``;
  other lists (``val_curve``, ``epoch_losses``) stay lists.

Rows come in trial-number order. :func:`write_trials` writes them as CSV (a list or
mapping cell as its JSON text, floats to full precision), JSON (a list of objects)
or Parquet (through pandas and pyarrow, optional; lists as JSON text, since a
Parquet column has one type).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..errors import VprsearchError
from ..fileio import atomic_path, atomic_write_text, json_clean

__all__ = ["TRIAL_FIELDS", "TABLE_FORMATS", "TrialsTableError", "trial_ranks", "trial_rows", "columns", "write_trials"]

# the leaderboard trial's own keys, in the order the table shows them ("rank" is derived)
TRIAL_FIELDS = (
    "number",
    "rank",
    "status",
    "value",
    "tiebreak_value",
    "loss",
    "seconds",
    "seed",
    "started",
    "finished",
    "repeat_of",
    "retry_of",
    "attempts",
    "reason",
    "worker",
)
TABLE_FORMATS = ("csv", "json", "parquet")  # what ``vprsearch trials --format`` writes


class TrialsTableError(ValueError, VprsearchError):
    """A trials table that cannot be written (unknown format, missing optional package)."""


def trial_ranks(lb: dict) -> dict[int, int]:
    """number -> rank, as the leaderboard's table counts it: in leaderboard order, one rank
    per trial with a score that is not a repeat (a repeat shares its original's score)."""
    ranks: dict[int, int] = {}
    for t in lb.get("trials", []):
        if t.get("repeat_of") is None and t.get("status") == "ok" and t.get("value") is not None:
            ranks[int(t["number"])] = len(ranks) + 1
    return ranks


def _is_interval(key: str, v: Any) -> bool:
    return (
        key.endswith("_ci")
        and isinstance(v, list)
        and len(v) == 2
        and all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in v)
    )


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """``value`` under ``prefix``: mappings by dotted key, intervals as ``_lo``/``_hi``."""
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}", v, out)
    elif _is_interval(prefix, value):
        out[f"{prefix}_lo"], out[f"{prefix}_hi"] = value
    elif isinstance(value, list) and prefix.endswith("_ci") and not value:
        out[f"{prefix}_lo"] = out[f"{prefix}_hi"] = None
    else:
        out[prefix] = value


def trial_row(t: dict, rank: int | None = None) -> dict[str, Any]:
    """One trial of a leaderboard as a flat row (the module doc's columns)."""
    row: dict[str, Any] = {k: t.get(k) for k in TRIAL_FIELDS}
    row["rank"] = rank
    for k, v in (t.get("params") or {}).items():
        row[f"params.{k}"] = v
    metrics = t.get("metrics") or {}
    for k in sorted(metrics):
        _flatten(f"metrics.{k}", metrics[k], row)
    return row


def trial_rows(lb: dict) -> list[dict[str, Any]]:
    """Every trial of the leaderboard ``lb`` as a row, in trial-number order."""
    ranks = trial_ranks(lb)
    trials = sorted(lb.get("trials", []), key=lambda t: int(t["number"]))
    return [trial_row(t, ranks.get(int(t["number"]))) for t in trials]


def columns(rows: Iterable[dict[str, Any]]) -> list[str]:
    """Every column of ``rows``: the trial's fields, then params and then metrics, each in
    order of first appearance (a column some trials lack is empty for them)."""
    seen: dict[str, None] = dict.fromkeys(TRIAL_FIELDS)
    params: dict[str, None] = {}
    metrics: dict[str, None] = {}
    for r in rows:
        for k in r:
            if k in seen:
                continue
            (params if k.startswith("params.") else metrics)[k] = None
    return [*seen, *params, *metrics]


def _text_cell(v: Any) -> Any:
    """A cell for CSV/Parquet: lists and mappings as JSON text, NaN/inf as empty."""
    if isinstance(v, (list, dict)):
        return json.dumps(json_clean(v), separators=(",", ":"))
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_csv(rows: list[dict[str, Any]]) -> str:
    """The rows as CSV text: a header of :func:`columns`, an empty cell for a missing value."""
    cols = columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        # str(float) is the shortest text that reads back as the same float
        w.writerow(["" if (c := _text_cell(r.get(k))) is None else c for k in cols])
    return buf.getvalue()


def to_json(rows: list[dict[str, Any]]) -> str:
    """The rows as a JSON list of objects (strict JSON: a NaN is ``null``)."""
    return json.dumps(json_clean(rows), indent=1, allow_nan=False) + "\n"


def to_dataframe(rows: list[dict[str, Any]], text_lists: bool = False) -> Any:
    """A ``pandas.DataFrame`` of the rows, columns as :func:`columns` (pandas, optional).

    ``text_lists``: lists and mappings as JSON text (for Parquet, whose columns have one type).
    """
    try:
        import pandas as pd
    except ImportError:
        raise TrialsTableError(
            "a dataframe needs pandas: pip install 'vprsearch[pandas]' (or pip install pandas)"
        ) from None
    cols = columns(rows)
    data = [{k: (_text_cell(r.get(k)) if text_lists else r.get(k)) for k in cols} for r in rows]
    return pd.DataFrame(data, columns=cols)


def write_trials(rows: list[dict[str, Any]], fmt: str, out: str | os.PathLike | None = None) -> str | None:
    """Write ``rows`` as ``fmt`` (csv, json or parquet) to ``out`` (atomically), or return
    the text when ``out`` is None (csv and json only: Parquet is binary)."""
    if fmt not in TABLE_FORMATS:
        raise TrialsTableError(f"--format {fmt!r}: expected one of {', '.join(TABLE_FORMATS)}")
    if fmt == "parquet":
        if out is None:
            raise TrialsTableError("--format parquet writes a binary file: give --out FILE")
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise TrialsTableError(
                "--format parquet needs pyarrow: pip install 'vprsearch[pandas]' (or pip install pandas pyarrow)"
            ) from None
        frame = to_dataframe(rows, text_lists=True)
        with atomic_path(Path(out)) as tmp:
            frame.to_parquet(tmp, index=False)
        return None
    text = to_csv(rows) if fmt == "csv" else to_json(rows)
    if out is None:
        return text
    atomic_write_text(Path(out), text)
    return None
