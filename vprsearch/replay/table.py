"""Replay lookup tables: every grid point of a space with one or more seeded results (the file).

A table maps every grid point of a space (``Space.grid_levels()``, full factorial) to a
:class:`ConfigEntry`: the configuration and its seeded results (:class:`SeedEntry`),
so the table carries its own noise estimate (as NAS-Bench-201 and HPOBench tables do).

**Table file, version 2** (JSON, written by :func:`export_table`)::

    {"format": "vprsearch-table", "version": 2,
     "space": <resolved space dict>, "fingerprint": <space fingerprint>,
     "score": str, "direction": "minimize" | "maximize", "source": str,
     "provenance": {...},                       # optional: command, commit, runs
     "noise": {...},                            # written for readers, ignored on load
     "configs": [
       {"params": {name: level, ...},
        "seeds": [{"seed": int | null,          # required
                   "value": float,              # required: final validation score
                   "seconds": float,            # required: compute seconds of the trial
                   "interval": [lo, hi] | null, # 95 % interval of value, when the trial gives one
                   "size_mib": float | null,    # model size
                   "metrics": {...},            # other validation metrics
                   "test": {...},               # test-section metrics, stored apart
                   "curve": [float, ...] | null # per-epoch validation score
                  }, ...]}, ...]}

A missing or malformed required field is a ``ValueError`` of one line naming the file,
the config index (and seed index) and the field. **Version 1** files (``entries``: one
``{"params", "value", "metrics", "seconds"}`` per grid point) load as one seed per
config; their fingerprint may be the one computed before the fingerprint covered the
parameter order (the stored space's key order is the order).

The table in memory (:class:`Table`, its noise and "within noise of the best"):
:mod:`vprsearch.replay.table_model`, re-exported here.

Sources of a table: a file as above (a bare ``NAME`` is ``search_spaces/tables/NAME.json``)
or finished run folders (:mod:`vprsearch.replay.build`, which writes version-2 files).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from pathlib import Path
from typing import Any

from ..space.core import Space
from ..space.file import SpaceError
from ..space.shipped import table_path
from .table_model import TABLE_FORMAT, TABLE_VERSION, ConfigEntry, SeedEntry, Table

__all__ = ["TABLE_DIR"]

TABLE_DIR = Path("search_spaces") / "tables"
_SHOW_MISSING = 5


# ------------------------------------------------------------------ parsing
def _need(d: Any, name: str, where: str, kind: str = "number", nullable: bool = False) -> Any:
    """Field ``name`` of dict ``d``: present, and a finite number / dict / list / seed."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")  # noqa: TRY004
    if name not in d:
        raise ValueError(f"{where}: missing field {name!r}")
    v = d[name]
    if v is None and nullable:
        return None
    ok = {
        "number": isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
        "seed": isinstance(v, int) and not isinstance(v, bool),
        "dict": isinstance(v, dict),
        "list": isinstance(v, list) and len(v) > 0,
    }[kind]
    if not ok:
        want = {"number": "a finite number", "seed": "an integer", "dict": "an object", "list": "a non-empty list"}[
            kind
        ]
        raise ValueError(f"{where}: field {name!r} must be {want}{' or null' if nullable else ''}, got {v!r}"[:300])
    return v


def _opt(d: dict, name: str, where: str, kind: str) -> Any:
    """An optional field: absent or null -> None, else checked like :func:`_need`."""
    return _need(d, name, where, kind, nullable=True) if d.get(name) is not None else None


def _seed_entry(d: Any, where: str) -> SeedEntry:
    """A version-2 seed entry, every field checked (errors name ``where`` and the field)."""
    seed = _need(d, "seed", where, "seed", nullable=True)
    value = float(_need(d, "value", where))
    seconds = float(_need(d, "seconds", where))
    iv = _opt(d, "interval", where, "list")
    if iv is not None:
        if len(iv) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in iv):
            raise ValueError(f"{where}: field 'interval' must be [lo, hi], got {iv!r}"[:300])
        iv = (float(iv[0]), float(iv[1]))
    size = _opt(d, "size_mib", where, "number")
    curve = _opt(d, "curve", where, "list")
    if curve is not None and not all(isinstance(v, (int, float)) for v in curve):
        raise ValueError(f"{where}: field 'curve' must be a list of numbers"[:300])
    return SeedEntry(
        seed=seed,
        value=value,
        seconds=seconds,
        interval=iv,
        size_mib=None if size is None else float(size),
        metrics=dict(_opt(d, "metrics", where, "dict") or {}),
        test=dict(_opt(d, "test", where, "dict") or {}),
        curve=None if curve is None else [float(v) for v in curve],
    )


def _assemble(
    space: Space,
    results: list[tuple[dict, SeedEntry]],
    score: str,
    direction: str,
    source: str,
    version: int = TABLE_VERSION,
    provenance: dict | None = None,
) -> Table:
    """Group (params, seed entry) pairs into grid configs; check full grid coverage."""
    if space.objective.get("score", "value") != score or space.direction != direction:
        raise ValueError(
            f"{source}: score/direction {score!r}/{direction!r} disagree with the space's objective {space.objective}"
        )
    levels = space.grid_levels()
    table = Table(space, levels, {}, score, direction, source, version, dict(provenance or {}))
    for params, entry in results:
        k = table.key(params)
        if k is None:
            table.off_grid += 1
            continue
        conf = table.configs.setdefault(k, ConfigEntry(params, []))
        if entry.seed is not None and any(s.seed == entry.seed for s in conf.seeds):
            table.duplicates += 1
            continue
        conf.seeds.append(entry)
    size = space.grid_size
    if len(table.configs) < size:
        missing = []
        for idx in itertools.product(*(range(len(lv)) for lv in levels)):
            if idx not in table.configs:
                missing.append({n: lv[j] for n, lv, j in zip(space.names, levels, idx)})
                if len(missing) == _SHOW_MISSING:
                    break
        raise ValueError(
            f"{source}: the table does not cover the grid of space "
            f"{space.name!r}: {size - len(table.configs)} of {size} grid points "
            f"missing, first: {missing}"
        )
    return table


def _legacy_fingerprint(space: Space) -> str:
    """The fingerprint before it covered the parameter order (version-1 tables)."""
    d = space.to_dict()
    d.pop("description", None)
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _resolve(table: str | Path) -> Path:
    p = Path(table)
    if p.exists():
        return p
    cand = Path.cwd() / TABLE_DIR / f"{table}.json"
    if cand.is_file():
        return cand
    shipped = table_path(table)  # the tables installed with the package (vprsearch.space.shipped)
    if shipped is not None:
        return shipped
    raise ValueError(f"table {str(table)!r}: no such run folder or table file (nor {TABLE_DIR}/{table}.json)")


def _parse_file(path: Path) -> Table:
    """A table file (version 1 or 2, module doc), every field checked; ValueError of one
    line naming the file (and the config, seed and field) otherwise."""
    src = str(path)
    raw, version = _read_header(path)
    space = _table_space(raw, version, src)
    results = _v1_results(raw["entries"], src) if version == 1 else _v2_results(raw["configs"], src)
    return _assemble(
        space,
        results,
        raw["score"],
        raw["direction"],
        src,
        version,
        raw.get("provenance") if isinstance(raw.get("provenance"), dict) else None,
    )


def _read_header(path: Path) -> tuple[dict, int]:
    """The file's JSON object and its version, with the format and the top-level fields checked."""
    src = str(path)
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{src}: not a readable JSON table ({type(e).__name__}: {e})") from None
    if not isinstance(raw, dict) or raw.get("format", TABLE_FORMAT) != TABLE_FORMAT:
        got = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise ValueError(f"{src}: format {got!r}, expected {TABLE_FORMAT!r}")
    version = raw.get("version", 1)
    if version not in (1, 2):
        raise ValueError(f"{src}: table version {version!r} is not supported (1 or 2)")
    for k in ("space", "fingerprint", "score", "direction", "configs" if version == 2 else "entries"):
        if k not in raw:
            raise ValueError(f"{src}: missing field {k!r}")
    return raw, version


def _table_space(raw: dict, version: int, src: str) -> Space:
    """The table's space, checked against the stored fingerprint (version 1: the legacy one too)."""
    try:
        space = Space.from_dict(raw["space"], source=src)
    except (SpaceError, TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"{src}: field 'space' is not a valid space ({e})") from None
    fps = {space.fingerprint()} | ({_legacy_fingerprint(space)} if version == 1 else set())
    if raw["fingerprint"] not in fps:
        raise ValueError(
            f"{src}: fingerprint {raw['fingerprint']!r} does not match its "
            f"space ({space.fingerprint()}): the table was edited or is corrupt"
        )
    return space


def _v1_results(entries: Any, src: str) -> list[tuple[dict, SeedEntry]]:
    """Version 1: one unseeded result per entry; ``size_mib`` and ``test`` read from its metrics."""
    results = []
    for i, e in enumerate(entries):
        where = f"{src}: entry {i}"
        params = _need(e, "params", where, "dict")
        value = float(_need(e, "value", where))
        m = dict(_opt(e, "metrics", where, "dict") or {})
        size = m.get("size_mib")
        entry = SeedEntry(
            seed=None,
            value=value,
            seconds=float(_opt(e, "seconds", where, "number") or 0),
            size_mib=float(size) if isinstance(size, (int, float)) else None,
            metrics=m,
            test=dict(m.pop("test", None) or {}),
        )
        results.append((params, entry))
    return results


def _v2_results(configs: Any, src: str) -> list[tuple[dict, SeedEntry]]:
    """Version 2: every seed entry of every config, each checked (:func:`_seed_entry`)."""
    if not isinstance(configs, list):
        raise ValueError(f"{src}: field 'configs' must be a list")
    results = []
    for i, c in enumerate(configs):
        where = f"{src}: config {i}"
        params = _need(c, "params", where, "dict")
        for j, s in enumerate(_need(c, "seeds", where, "list")):
            results.append((params, _seed_entry(s, f"{where} seed {j}")))
    return results
