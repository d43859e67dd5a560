"""The journal's JSON: sorted-key dumps for records, ordered dumps for meta, scalars by hand."""

from __future__ import annotations

import json
import math
from json.encoder import encode_basestring_ascii
from typing import Any

from ..fileio import json_clean, json_default

__all__ = ["clean", "dumps", "dumps_ordered", "scalar"]


# json.dumps with any keyword builds a JSONEncoder per call; these are built once
# (an encoder keeps no state between encode calls), the output is the same
_SORTED = json.JSONEncoder(sort_keys=True, default=json_default, allow_nan=False)
_ORDERED = json.JSONEncoder(default=json_default, allow_nan=False)


def dumps(v: Any) -> str:
    """JSON with sorted keys (the records: canonical, comparable byte for byte):
    ``json.dumps(v, sort_keys=True, default=json_default, allow_nan=False)``."""
    return _SORTED.encode(v)


def dumps_ordered(v: Any) -> str:
    """JSON keeping dict order: the space's parameter order must survive a resume."""
    return _ORDERED.encode(v)


def scalar(v: Any) -> str:
    """``dumps(clean(v))`` for one value, spelled directly for the plain scalars
    (the journal's per-trial payloads are made of them; json costs ~10 us a call)."""
    t = type(v)
    if t is str:
        return encode_basestring_ascii(v)
    if v is None:
        return "null"
    if t is float:
        return float.__repr__(v) if math.isfinite(v) else "null"
    if t is int:
        return int.__repr__(v)
    if t is bool:
        return "true" if v else "false"
    return dumps(clean(v))


def clean(v: Any) -> Any:
    """Non-finite floats become None so the journal stays strict JSON (numpy values too)."""
    return json_clean(v, unknown="keep")
