"""The run journal: SQLite in WAL mode, written only by the driver, the run's source of truth.

Tables:

* ``meta(key, value)`` — JSON values: the resolved space, its fingerprint, the
  optimizer and its options, seed, budget, executor, workers, start time.
* ``trials(number, ...)`` — one row per trial number (= the optimizer's candidate
  id, so a resumed optimizer regenerates the same numbers). ``status`` moves
  ``asked -> running -> ok | failed | timeout | pruned``.
* ``events(id, time, kind, trial, payload)`` — every ask, start, finish, failure,
  repeat, retry and tell, in order.
* ``states(n_told, state)`` — the optimizer's ``state_dict`` after each tell. Only
  the newest two are kept: a state restores everything, and bridged optimizers
  (nlopt, mcmc) carry their whole answer log, so keeping all would grow
  quadratically.

A multi-fidelity run (:mod:`vprsearch.study.fidelity_loop`) adds two tables, made on
first use (a journal without them is an ordinary one):

* ``rungs(id, number, rung, epochs, from_epoch, status, value, loss, seconds, metrics,
  reason, worker, time)`` — every rung result, the trial's intermediate values, in order;
* ``fidelity_states(n, state)`` — after each rung result, the scheduler's and the
  optimizer's states and the loop's counters together (newest two kept), written in
  the same transaction as the rung, so a resume starts from a consistent point.

Each finish is written with its tell and the optimizer state that follows it, in
one transaction: a crash leaves the journal at a consistent point. In batch mode
(:meth:`Journal.batch`, the driver's loop) the records since the last
:meth:`Journal.flush` share one transaction, committed before the driver waits for
trials: a kill loses at most the records of that batch (never half a record), and
the journal is still one the resume logic reads as before.

Meta values keep their key order (no ``sort_keys``): the space's parameter order
is what maps the optimizer's unit-cube dimensions to parameters. Opening an
existing journal (or :func:`read_meta`) first checks that the file is a vprsearch
journal, read-only, so a foreign SQLite database is never given vprsearch tables.
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from json.encoder import encode_basestring_ascii
from pathlib import Path
from typing import Any

from .errors import VprsearchError
from .fileio import json_clean, json_default
from .journal_pending import MissingRow, PendingTrials

__all__ = ["Journal", "JournalError", "read_meta", "REQUIRED_META"]

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS trials (
    number INTEGER PRIMARY KEY, params TEXT NOT NULL, x TEXT NOT NULL, candidate TEXT NOT NULL,
    config_key TEXT NOT NULL, seed INTEGER NOT NULL, status TEXT NOT NULL,
    value REAL, loss REAL, metrics TEXT, seconds REAL, repeat_of INTEGER, retry_of INTEGER,
    attempts INTEGER NOT NULL DEFAULT 0, reason TEXT, worker TEXT,
    asked REAL, started REAL, finished REAL);
CREATE INDEX IF NOT EXISTS trials_key ON trials(config_key);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, time REAL NOT NULL, kind TEXT NOT NULL,
    trial INTEGER, payload TEXT);
CREATE TABLE IF NOT EXISTS states (n_told INTEGER PRIMARY KEY, time REAL, state TEXT NOT NULL);
"""
_KEEP_STATES = 2
FIDELITY_SCHEMA = """
CREATE TABLE IF NOT EXISTS rungs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, number INTEGER NOT NULL, rung INTEGER NOT NULL,
    epochs INTEGER NOT NULL, from_epoch INTEGER NOT NULL, status TEXT NOT NULL, value REAL,
    loss REAL, seconds REAL, metrics TEXT, reason TEXT, worker TEXT, time REAL NOT NULL);
CREATE INDEX IF NOT EXISTS rungs_number ON rungs(number);
CREATE TABLE IF NOT EXISTS fidelity_states (n INTEGER PRIMARY KEY, time REAL, state TEXT NOT NULL);
"""
_TABLES = ("meta", "trials", "events", "states")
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


def _dumps(v: Any) -> str:
    return json.dumps(v, sort_keys=True, default=json_default, allow_nan=False)


def _dumps_ordered(v: Any) -> str:
    """JSON keeping dict order: the space's parameter order must survive a resume."""
    return json.dumps(v, default=json_default, allow_nan=False)


def _scalar(v: Any) -> str:
    """``_dumps(_clean(v))`` for one value, spelled directly for the plain scalars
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
    return _dumps(_clean(v))


def _clean(v: Any) -> Any:
    """Non-finite floats become None so the journal stays strict JSON (numpy values too)."""
    return json_clean(v, unknown="keep")


class Journal:
    """An open journal. ``create=True`` makes a new file; else it must exist."""

    def __init__(self, path: str | Path, *, create: bool = False):
        self.path = Path(path)
        if not create:
            _check_tables(self.path)  # read-only: a foreign database stays untouched
        try:
            self.db = sqlite3.connect(str(self.path), isolation_level=None, timeout=30)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable at checkpoints,
            # never corrupt; a power cut may lose the last commits, a killed process loses nothing.
            if create:
                self.db.executescript(SCHEMA)
        except sqlite3.DatabaseError as e:
            raise JournalError(f"{self.path}: not a vprsearch journal ({e})") from None
        self._batching = False
        self._pending = PendingTrials()  # batch mode's trial records, written at the commit

    # ----------------------------------------------------------- plumbing
    def _tx(self) -> _Tx | _BatchTx:
        """A transaction for one record; in batch mode the open batch, pending records first."""
        if not self._batching:
            return _Tx(self.db)
        tx = _BatchTx(self.db)
        if self._pending:
            with tx:
                self._write_pending()
        return tx

    def _write_pending(self) -> None:
        """The batch's pending trial records into the open transaction (batch mode)."""
        try:
            self._pending.write(self.db)
        except MissingRow as e:
            raise JournalError(
                f"{self.path}: updating trial {e.args[0]} updated {e.args[1]} rows, not 1 "
                f"(its row is gone: was the journal changed by another process?)"
            ) from None

    def _read(self, sql: str, args: tuple = ()) -> sqlite3.Cursor:
        """A query that sees the pending records too (they are written first)."""
        if self._pending:
            with self._tx():
                pass
        return self.db.execute(sql, args)

    def batch(self, on: bool) -> None:
        """Batch mode on: records join one open transaction until :meth:`flush`.

        A commit costs more than the records of a fast trial; the driver flushes
        before it waits for trials, so every record still reaches the disk before
        anything slow happens. Off: flushes, then one transaction per record again.
        """
        if not on:
            self.flush()
        self._batching = on

    def flush(self) -> None:
        """Commit the open batch, if any (its pending records written first)."""
        if self._pending:
            with _BatchTx(self.db):
                self._write_pending()
        if self.db.in_transaction:
            self.db.execute("COMMIT")

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _event(self, kind: str, trial: int | None, payload: Any = None) -> None:
        self._event_json(kind, trial, None if payload is None else _dumps(_clean(payload)))

    def _event_json(self, kind: str, trial: int | None, payload: str | None) -> None:
        self.db.execute(
            "INSERT INTO events(time, kind, trial, payload) VALUES (?,?,?,?)", (time.time(), kind, trial, payload)
        )

    # --------------------------------------------------------------- meta
    def set_meta(self, **items: Any) -> None:
        with self._tx():
            for k, v in items.items():
                self.db.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (k, _dumps_ordered(_clean(v))))

    def meta(self) -> dict[str, Any]:
        return {k: json.loads(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    # ------------------------------------------------------------- trials
    def record_ask(self, number: int, candidate: dict, config_key: str, seed: int) -> None:
        """A new trial number: the optimizer asked this candidate."""
        # Float reprs dominate this record: params and x are encoded once and the
        # candidate and the event payload are spelled around them, byte for byte what
        # _dumps gives (sorted keys, json's default separators; the event's _clean is
        # a no-op, since _dumps(params) has already refused any non-finite value).
        params, x = _dumps(candidate["params"]), _dumps(candidate["x"])
        if candidate.keys() == _CANDIDATE_KEYS:
            tag = _dumps(candidate["tag"]) if candidate["tag"] else "{}"
            cand = f'{{"id": {_scalar(candidate["id"])}, "params": {params}, "tag": {tag}, "x": {x}}}'
        else:
            cand = _dumps(candidate)
        if self._batching:
            self._pending.ask(number, params, x, cand, config_key, seed)
            self._pending.event("ask", number, f'{{"params": {params}}}')
            return
        with self._tx():
            self.db.execute(
                "INSERT INTO trials(number, params, x, candidate, config_key, seed, status, asked)"
                " VALUES (?,?,?,?,?,?,?,?)",
                (number, params, x, cand, config_key, seed, "asked", time.time()),
            )
            self._event_json("ask", number, f'{{"params": {params}}}')

    def record_start(self, number: int, worker: str | None = None, retry: bool = False) -> None:
        if self._batching:
            self._pending.start(number, worker)
            self._pending.event("retry" if retry else "start", number, f'{{"worker": {_scalar(worker)}}}')
            return
        with self._tx():
            self.db.execute(
                "UPDATE trials SET status='running', started=?, attempts=attempts+1, worker=? WHERE number=?",
                (time.time(), worker, number),
            )
            self._event("retry" if retry else "start", number, {"worker": worker})

    def record_finish(self, trial: dict, optimizer_state: dict | None, n_told: int) -> None:
        """A trial's outcome, its tell, and the optimizer state after it: one transaction.

        ``trial``: the fields of a <trial> dict it stores (number, status, value, loss,
        metrics, seconds, repeat_of, retry_of, reason, worker); others are ignored.
        """
        t = _clean({k: trial.get(k) for k in _FINISH_KEYS if k in trial})
        # everything encoded before the first write, so an encoding error writes nothing
        metrics = _dumps(t["metrics"]) if t.get("metrics") else "{}"
        state = None if optimizer_state is None else _dumps(optimizer_state)
        if self._batching and state is None:
            self._finish_pending(t, metrics, n_told)
            return
        with self._tx():
            cur = self.db.execute(
                "UPDATE trials SET status=?, value=?, loss=?, metrics=?, seconds=?, repeat_of=?,"
                " retry_of=?, reason=?, worker=COALESCE(?, worker), finished=?,"
                " started=COALESCE(started, ?) WHERE number=?",
                (
                    t["status"],
                    t.get("value"),
                    t.get("loss"),
                    metrics,
                    t.get("seconds", 0.0),
                    t.get("repeat_of"),
                    t.get("retry_of"),
                    t.get("reason"),
                    t.get("worker"),
                    time.time(),
                    time.time(),
                    t["number"],
                ),
            )
            if cur.rowcount != 1:  # raising here rolls the whole finish back
                raise JournalError(
                    f"{self.path}: finishing trial {t['number']} updated {cur.rowcount} rows, not 1 "
                    f"(its row is gone: was the journal changed by another process?)"
                )
            kind = "repeat" if t.get("repeat_of") is not None else ("finish" if t["status"] == "ok" else "failure")
            self._event(
                kind,
                t["number"],
                {"status": t["status"], "value": t.get("value"), "reason": (t.get("reason") or "")[:500] or None},
            )
            self._event("tell", t["number"], {"n_told": n_told})
            if state is not None:
                self._write_state(n_told, state)

    def _finish_pending(self, t: dict[str, Any], metrics: str, n_told: int) -> None:
        """record_finish in batch mode: the row and its events wait for the commit."""
        self._pending.finish(t, metrics)
        kind = "repeat" if t.get("repeat_of") is not None else ("finish" if t["status"] == "ok" else "failure")
        reason = (t.get("reason") or "")[:500] or None
        # _dumps of {"status", "value", "reason"} (sorted keys) and of {"n_told"}, spelled out
        payload = (
            f'{{"reason": {_scalar(reason)}, "status": {_scalar(t["status"])}, "value": {_scalar(t.get("value"))}}}'
        )
        self._pending.event(kind, t["number"], payload)
        self._pending.event("tell", t["number"], f'{{"n_told": {_scalar(n_told)}}}')

    def record_state(self, n_told: int, optimizer_state: dict) -> None:
        """The optimizer's state after ``n_told`` tells, on its own.

        The driver's loop in batch mode finishes trials without a state and saves
        the state once, just before the batch is committed: serialising it per trial
        would cost more than a cheap trial (an ROA population, a bridged optimizer's
        answer log), and only a committed state can ever be read back.
        """
        state = _dumps(optimizer_state)
        with self._tx():
            self._write_state(n_told, state)

    def _write_state(self, n_told: int, state: str) -> None:
        self.db.execute(
            "INSERT OR REPLACE INTO states(n_told, time, state) VALUES (?,?,?)", (n_told, time.time(), state)
        )
        self.db.execute(
            "DELETE FROM states WHERE n_told NOT IN (SELECT n_told FROM states ORDER BY n_told DESC LIMIT ?)",
            (_KEEP_STATES,),
        )

    def update_metrics(self, number: int, extra: dict) -> None:
        """Merge ``extra`` into a finished trial's metrics (e.g. its test-split figures)."""
        with self._tx():
            row = self.db.execute("SELECT metrics FROM trials WHERE number=?", (number,)).fetchone()
            metrics = json.loads(row[0]) if row and row[0] else {}
            metrics.update(_clean(extra))
            self.db.execute("UPDATE trials SET metrics=? WHERE number=?", (_dumps(metrics), number))
            self._event("metrics", number, {"keys": sorted(extra)})

    def forget_unfinished_after(self, next_id: int) -> list[int]:
        """Drop asked/running trials the restored optimizer will ask again (number >= next_id)."""
        with self._tx():
            rows = [
                r[0]
                for r in self.db.execute(
                    "SELECT number FROM trials WHERE number >= ? AND status IN ('asked','running')", (next_id,)
                )
            ]
            self.db.execute("DELETE FROM trials WHERE number >= ? AND status IN ('asked','running')", (next_id,))
            for n in rows:
                self._event(
                    "forget",
                    n,
                    {"reason": "asked after the last saved optimizer state; the resumed optimizer asks it again"},
                )
        return rows

    def trials(self, candidates: bool = True) -> list[dict[str, Any]]:
        """Every trial, in number order, as <trial> dicts (status 'asked' shown as 'running').

        ``candidates=False`` leaves the ``candidate`` column out (the leaderboard does
        not need it). params, x and metrics come as one JSON array a row, built by
        SQLite, so a row costs one ``json.loads`` instead of three.
        """
        cols = _TRIAL_ROW_COLUMNS + (("candidate",) if candidates else ())
        blob = "'[' || params || ',' || x || ',' || COALESCE(NULLIF(metrics, ''), '{}') || ']'"
        out = []
        loads = json.loads
        for row in self._read(f"SELECT {', '.join(cols)}, {blob} FROM trials ORDER BY number"):
            d = dict(zip(cols, row))
            d["params"], d["x"], d["metrics"] = loads(row[-1])
            if candidates:
                d["candidate"] = loads(d["candidate"])
            out.append(d)
        return out

    def latest_state(self) -> tuple[int, dict] | None:
        row = self._read("SELECT n_told, state FROM states ORDER BY n_told DESC LIMIT 1").fetchone()
        return None if row is None else (row[0], json.loads(row[1]))

    def log(self, kind: str, payload: Any = None) -> None:
        with self._tx():
            self._event(kind, None, payload)

    # ------------------------------------------------------ multi-fidelity
    def _has_fidelity_tables(self) -> bool:
        return (
            self.db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name='fidelity_states'").fetchone()
            is not None
        )

    def ensure_fidelity_tables(self) -> None:
        """Make the ``rungs`` and ``fidelity_states`` tables if the journal has none."""
        if not self._has_fidelity_tables():
            self.flush()
            self.db.executescript(FIDELITY_SCHEMA)

    def record_rung(
        self,
        number: int,
        rung: int,
        epochs: int,
        from_epoch: int,
        status: str,
        value: float | None,
        loss: float | None,
        seconds: float,
        metrics: dict,
        reason: str | None = None,
        worker: str | None = None,
    ) -> None:
        """One rung result of trial ``number`` (its intermediate value at ``epochs``)."""
        m = _dumps(_clean(metrics or {}))
        value, loss = _clean(value), _clean(loss)
        with self._tx():
            self.db.execute(
                "INSERT INTO rungs(number, rung, epochs, from_epoch, status, value, loss, seconds,"
                " metrics, reason, worker, time) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                (
                    number,
                    rung,
                    epochs,
                    from_epoch,
                    status,
                    value,
                    loss,
                    seconds,
                    m,
                    (reason or "")[:2000] or None,
                    worker,
                    time.time(),
                ),
            )
            self._event("rung", number, {"rung": rung, "epochs": epochs, "status": status, "value": value})

    def rungs(self) -> list[dict[str, Any]]:
        """Every rung result in order (none in a journal without the table)."""
        if not self._has_fidelity_tables():
            return []
        cols = (
            "id",
            "number",
            "rung",
            "epochs",
            "from_epoch",
            "status",
            "value",
            "loss",
            "seconds",
            "metrics",
            "reason",
            "worker",
            "time",
        )
        out = []
        for row in self._read(f"SELECT {', '.join(cols)} FROM rungs ORDER BY id"):
            d = dict(zip(cols, row))
            d["metrics"] = json.loads(d["metrics"]) if d["metrics"] else {}
            out.append(d)
        return out

    def record_fidelity_state(self, n: int, state: dict) -> None:
        """The loop's state after its ``n``-th rung result (the newest two are kept)."""
        blob = _dumps(state)
        with self._tx():
            self.db.execute(
                "INSERT OR REPLACE INTO fidelity_states(n, time, state) VALUES (?,?,?)", (n, time.time(), blob)
            )
            self.db.execute(
                "DELETE FROM fidelity_states WHERE n NOT IN (SELECT n FROM fidelity_states ORDER BY n DESC LIMIT ?)",
                (_KEEP_STATES,),
            )

    def latest_fidelity_state(self) -> tuple[int, dict] | None:
        if not self._has_fidelity_tables():
            return None
        row = self._read("SELECT n, state FROM fidelity_states ORDER BY n DESC LIMIT 1").fetchone()
        return None if row is None else (row[0], json.loads(row[1]))

    def drop_rungs_after(self, n: int) -> int:
        """Delete the rung rows after the first ``n`` (not covered by the newest
        ``fidelity_states`` row); how many went."""
        if not self._has_fidelity_tables():
            return 0
        with self._tx():
            ids = [r[0] for r in self.db.execute("SELECT id FROM rungs ORDER BY id LIMIT -1 OFFSET ?", (n,))]
            for i in ids:
                self.db.execute("DELETE FROM rungs WHERE id=?", (i,))
        return len(ids)

    def record_trial_state(self, trial: dict, event: str | None, payload: Any = None) -> None:
        """Set a trial row's outcome fields (status, value, loss, metrics, seconds, reason,
        worker; ``finished`` when the status is final) without a tell or an optimizer
        state, and log ``event`` (None: no event): how the multi-fidelity loop records a
        trial whose rungs go on, stop or end."""
        t = _clean({k: trial.get(k) for k in _FINISH_KEYS if k in trial})
        metrics = _dumps(t.get("metrics") or {})
        final = t["status"] not in ("asked", "running")
        with self._tx():
            cur = self.db.execute(
                "UPDATE trials SET status=?, value=?, loss=?, metrics=?, seconds=?, reason=?,"
                " worker=COALESCE(?, worker), finished=?, started=COALESCE(started, ?)"
                " WHERE number=?",
                (
                    t["status"],
                    t.get("value"),
                    t.get("loss"),
                    metrics,
                    t.get("seconds", 0.0),
                    t.get("reason"),
                    t.get("worker"),
                    time.time() if final else None,
                    time.time(),
                    t["number"],
                ),
            )
            if cur.rowcount != 1:
                raise JournalError(f"{self.path}: updating trial {t['number']} updated {cur.rowcount} rows, not 1")
            if event is not None:
                self._event(event, t["number"], payload)


def _check_tables(path: Path) -> None:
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
        raise JournalError(f"{path}: not a readable vprsearch journal ({e})") from None
    missing = [t for t in _TABLES if t not in tables]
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
    _check_tables(path)
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
        try:
            rows = db.execute("SELECT key, value FROM meta").fetchall()
        finally:
            db.close()
    except sqlite3.Error as e:
        raise JournalError(f"{path}: cannot read the journal's meta ({e})") from None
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


# Journal.trials' plain columns (params, x and metrics are decoded from one array)
_TRIAL_ROW_COLUMNS = (
    "number",
    "seed",
    "status",
    "value",
    "loss",
    "seconds",
    "repeat_of",
    "retry_of",
    "attempts",
    "reason",
    "worker",
    "started",
    "finished",
    "config_key",
)
_CANDIDATE_KEYS = frozenset(("x", "params", "id", "tag"))  # Candidate.to_dict()
_FINISH_KEYS = ("number", "status", "value", "loss", "metrics", "seconds", "repeat_of", "retry_of", "reason", "worker")


class _BatchTx:
    """One record inside the open batch: BEGIN IMMEDIATE if none is open, no commit.

    On an error the whole batch is rolled back, so the journal stays at its last
    commit (what a kill at that moment would leave) and never holds half a record.
    """

    def __init__(self, db: sqlite3.Connection):
        self.db = db

    def __enter__(self) -> None:
        if not self.db.in_transaction:
            self.db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is not None and self.db.in_transaction:
            self.db.execute("ROLLBACK")


class _Tx:
    """BEGIN IMMEDIATE ... COMMIT (ROLLBACK on error) on an autocommit connection."""

    def __init__(self, db: sqlite3.Connection):
        self.db = db

    def __enter__(self) -> None:
        self.db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        self.db.execute("ROLLBACK" if exc_type else "COMMIT")
