"""The journal's tables and files: the schema, the error, and the read-only checks.

A journal is opened only after :func:`check_tables` has read it read-only, so a
foreign SQLite database is never given vprsearch tables; :func:`read_meta` checks
the keys a resume needs before a resume writes anything.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

from ..errors import VprsearchError

__all__ = [
    "CANDIDATE_KEYS",
    "FIDELITY_SCHEMA",
    "FINISH_KEYS",
    "KEEP_STATES",
    "REQUIRED_META",
    "SCHEMA",
    "TABLES",
    "TRIAL_COLUMNS",
    "TRIAL_ROW_COLUMNS",
    "TRIAL_TEXT_COLUMNS",
    "JournalError",
    "check_tables",
    "is_damage",
    "read_meta",
    "sqlite_problem",
]

# No index on trials.config_key: the study de-duplicates in memory (study/seeds.py), and
# an index's inserts at random places made every commit dearer as the run grew.
SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS trials (
    number INTEGER PRIMARY KEY, params TEXT NOT NULL, x TEXT NOT NULL, candidate TEXT NOT NULL,
    config_key TEXT NOT NULL, seed INTEGER NOT NULL, status TEXT NOT NULL,
    value REAL, loss REAL, metrics TEXT, seconds REAL, repeat_of INTEGER, retry_of INTEGER,
    attempts INTEGER NOT NULL DEFAULT 0, reason TEXT, worker TEXT,
    asked REAL, started REAL, finished REAL);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, time REAL NOT NULL, kind TEXT NOT NULL,
    trial INTEGER, payload TEXT);
CREATE TABLE IF NOT EXISTS states (n_told INTEGER PRIMARY KEY, time REAL, state TEXT NOT NULL);
"""
KEEP_STATES = 2
FIDELITY_SCHEMA = """
CREATE TABLE IF NOT EXISTS rungs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, number INTEGER NOT NULL, rung INTEGER NOT NULL,
    epochs INTEGER NOT NULL, from_epoch INTEGER NOT NULL, status TEXT NOT NULL, value REAL,
    loss REAL, seconds REAL, metrics TEXT, reason TEXT, worker TEXT, time REAL NOT NULL);
CREATE INDEX IF NOT EXISTS rungs_number ON rungs(number);
CREATE TABLE IF NOT EXISTS fidelity_states (n INTEGER PRIMARY KEY, time REAL, state TEXT NOT NULL);
"""
TABLES = ("meta", "trials", "events", "states")
# meta keys a run cannot be resumed without, with the JSON type each must have
REQUIRED_META: dict[str, type | tuple[type, ...]] = {
    "space": dict,
    "optimizer": str,
    "optimizer_options": dict,
    "seed": int,
    "budget": int,
}


class JournalError(RuntimeError, VprsearchError):
    """The journal file is missing, locked or not a vprsearch journal."""


# SQLite's primary result codes, by what they mean for the user (sqlite3.Error.sqlite_errorcode & 0xFF)
_DAMAGED = {11: "SQLITE_CORRUPT", 26: "SQLITE_NOTADB"}
_NO_SPACE = {13: "SQLITE_FULL"}
_IO = {10: "SQLITE_IOERR"}


def is_damage(e: BaseException) -> bool:
    """Whether an SQLite error says the file is damaged (not full, not unwritable)."""
    code = getattr(e, "sqlite_errorcode", None)
    text = str(e)
    return (code is not None and code & 0xFF in _DAMAGED) or "malformed" in text or "not a database" in text


def sqlite_problem(path: Path, e: BaseException) -> str:
    """One line for an SQLite error on the journal at ``path``, saying what the user can do.

    A damaged file (corrupt page, not a database) is told as damage, never as a full
    disk; a full disk or an I/O error as that, never as "not a vprsearch journal".
    """
    code = getattr(e, "sqlite_errorcode", None)
    primary = None if code is None else code & 0xFF
    text = " ".join(str(e).split()) or type(e).__name__
    if is_damage(e):
        return (
            f"{path}: the journal is damaged ({text}); it cannot be trusted: start a new run, or "
            f"recover its rows with `sqlite3 {path} .recover` into a copy"
        )
    if primary in _NO_SPACE or "disk is full" in text:
        return f"{path}: the disk is full ({text}); free space, then run the command again"
    if primary in _IO or "disk I/O error" in text:
        return f"{path}: disk I/O error ({text}); check the disk (full? removed? read-only?), then run it again"
    return f"{path}: cannot use the journal ({text}); check that it is a readable file in a writable folder"


def check_tables(path: Path) -> None:
    """Raise :class:`JournalError` unless ``path`` is a SQLite file with vprsearch's tables.

    Opened read-only (``mode=ro``), so nothing is written to a file that turns out
    not to be a journal.
    """
    if not path.is_file():
        raise JournalError(f"{path}: no journal here (is this a vprsearch run folder?)")
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
        try:
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        finally:
            db.close()
    except sqlite3.Error as e:
        raise JournalError(sqlite_problem(path, e)) from None
    missing = [t for t in TABLES if t not in tables]
    if missing:
        raise JournalError(
            f"{path}: not a vprsearch journal (no {', '.join(missing)} table); give the folder of a vprsearch run"
        )


def read_meta(path: str | Path) -> dict[str, Any]:
    """The meta of the journal at ``path``, read-only and validated; :class:`JournalError` else.

    Every value must be JSON and the keys a resume needs (:data:`REQUIRED_META`) must
    be there with the right types: checked before a resume writes anything.
    """
    path = Path(path)
    check_tables(path)
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
        try:
            rows = db.execute("SELECT key, value FROM meta").fetchall()
        finally:
            db.close()
    except sqlite3.Error as e:
        raise JournalError(sqlite_problem(path, e)) from None
    meta: dict[str, Any] = {}
    for key, value in rows:
        try:
            meta[key] = json.loads(value)
        except (TypeError, ValueError):
            raise JournalError(
                f"{path}: meta {key!r} is not JSON: the journal is damaged and cannot be resumed; start a new run"
            ) from None
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise JournalError(
            f"{path}: the journal's meta lacks {missing} (the run never started "
            f"properly, or this is not a vprsearch journal); start a new run"
        )
    for key, kind in REQUIRED_META.items():
        v = meta[key]
        if not isinstance(v, kind) or isinstance(v, bool):
            raise JournalError(
                f"{path}: meta {key!r} is {type(v).__name__} {v!r:.60}, not "
                f"{getattr(kind, '__name__', kind)}: the journal is damaged"
            )
    return meta


# the trials table's columns, in the order of SCHEMA
TRIAL_COLUMNS = (
    "number",
    "params",
    "x",
    "candidate",
    "config_key",
    "seed",
    "status",
    "value",
    "loss",
    "metrics",
    "seconds",
    "repeat_of",
    "retry_of",
    "attempts",
    "reason",
    "worker",
    "asked",
    "started",
    "finished",
)
# Journal.trials' plain columns (params, x and metrics are decoded from one array)
TRIAL_ROW_COLUMNS = tuple(c for c in TRIAL_COLUMNS if c not in ("params", "x", "candidate", "metrics", "asked"))
# Journal.trial_texts' columns: the leaderboard's plain fields, then params, x and metrics as JSON text
TRIAL_TEXT_COLUMNS = (
    "number",
    "seed",
    "status",
    "value",
    "loss",
    "seconds",
    "started",
    "finished",
    "repeat_of",
    "retry_of",
    "attempts",
    "reason",
    "worker",
    "params",
    "x",
    "metrics",
)
CANDIDATE_KEYS = frozenset(("x", "params", "id", "tag"))  # Candidate.to_dict()
FINISH_KEYS = ("number", "status", "value", "loss", "metrics", "seconds", "repeat_of", "retry_of", "reason", "worker")
