"""The journal's JSON: sorted-key dumps for records, ordered dumps for meta, scalars by hand;
the per-trial texts of plain numbers through orjson, byte for byte what json writes."""

from __future__ import annotations

import json
import math
from json.encoder import encode_basestring_ascii
from typing import Any

from ..fileio import json_clean, json_default

try:
    import orjson as _orjson
except ImportError:  # pragma: no cover - a declared dependency; without it json writes the same texts
    _orjson = None  # type: ignore[assignment]

__all__ = ["clean", "dumps", "dumps_ordered", "loads", "number_dict_texts", "number_list_text", "scalar"]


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


# orjson writes a float as json does (repr: the shortest text that reads back) except
# outside [1e-4, 1e16), where repr uses an exponent ("1e-05") and orjson another
# spelling ("0.00001", "1e-5"): checked on 2.4 million floats of every magnitude.
_PLAIN_LOW, _PLAIN_HIGH = 1e-4, 1e16
_I64 = 2**63


def _plain(v: Any) -> bool:
    """Whether json and orjson spell ``v`` alike: a finite float in [1e-4, 1e16) in
    magnitude or zero, a 64-bit int, a bool or None (NaN and inf are not: json refuses
    them, orjson would write null)."""
    t = type(v)
    if t is float:
        return v == 0.0 or _PLAIN_LOW <= abs(v) < _PLAIN_HIGH
    if t is int:
        return -_I64 <= v < _I64
    return t is bool or v is None


def number_list_text(xs: list[Any]) -> str:
    """``dumps(xs)`` for a list (a candidate's point): through orjson when every item
    is :func:`_plain`, json's ``", "`` put back between the items; else ``dumps``."""
    if _orjson is not None and all(map(_plain, xs)):
        return _orjson.dumps(xs).decode().replace(",", ", ")
    return dumps(xs)


def number_dict_texts(d: dict[str, Any]) -> tuple[str, str] | None:
    """``(dumps(d), compact)`` for a dict of ASCII identifier keys and :func:`_plain`
    values (a decoded point), from one orjson encoding with sorted keys: ``compact``
    has no spaces (``json.dumps(d, sort_keys=True, separators=(",", ":"))``), ``dumps``
    puts json's ``", "`` and ``": "`` back (no key or value holds a ``,`` or ``:``).
    None for any other dict (or without orjson): the caller encodes it with json.
    """
    if _orjson is None or not all(map(_plain, d.values())):
        return None
    for k in d:
        if type(k) is not str or not (k.isascii() and k.isidentifier()):
            return None
    compact = _orjson.dumps(d, option=_orjson.OPT_SORT_KEYS).decode()
    return compact.replace(",", ", ").replace(":", ": "), compact


# orjson reads an integer beyond 64 bits as a float (json: an int); such an integer has
# 19 digits or more in a row, and so may a float's text: either way json reads that
# text. (Digits mapped to "0" and a str search: several times faster than a regex.)
_DIGITS_AS_ZERO = str.maketrans("123456789", "000000000")
_LONG_RUN = "0" * 19


def loads(text: str) -> Any:
    """``json.loads(text)``, through orjson when it gives the same values: both read
    floats correctly rounded and keep a dict's order; a text with a run of 19 digits
    (an integer beyond 64 bits) or one orjson refuses (NaN, a lone surrogate) is read
    by json, whose reading is the definition."""
    if _orjson is not None and _LONG_RUN not in text.translate(_DIGITS_AS_ZERO):
        try:
            return _orjson.loads(text)
        except ValueError:
            pass
    return json.loads(text)
