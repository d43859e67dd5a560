"""The journal's open batch held in memory: trial rows and events written at the commit.

In batch mode (:meth:`vprsearch.journal.Journal.batch`) nothing reaches SQLite before
the batch is committed anyway, so the records of a batch are kept here and written
together just before the commit (:meth:`PendingTrials.write`): a trial asked,
started and finished in one batch (the serial executor's cheap trials) becomes one
``INSERT`` with its final fields instead of an insert and two updates, and the
events go in one ``executemany``. What a kill loses is unchanged (the uncommitted
batch, as before); what a reader sees is unchanged too, since the journal writes
the pending records before any read or any other write.

Updates to rows that were committed in an earlier batch (a trial that started in
one batch and finishes in a later one: parallel executors) are kept in their
order and run one by one, each checked to touch exactly its row.
"""

from __future__ import annotations

import sqlite3
import time
from typing import Any

from ..errors import VprsearchError
from .files import TRIAL_COLUMNS

__all__ = ["MissingRow", "PendingTrials"]

_COL = {c: i for i, c in enumerate(TRIAL_COLUMNS)}
_INSERT = f"INSERT INTO trials({', '.join(TRIAL_COLUMNS)}) VALUES ({','.join('?' * len(TRIAL_COLUMNS))})"
_EVENT = "INSERT INTO events(time, kind, trial, payload) VALUES (?,?,?,?)"
_START = "UPDATE trials SET status='running', started=?, attempts=attempts+1, worker=? WHERE number=?"
_FINISH = (
    "UPDATE trials SET status=?, value=?, loss=?, metrics=?, seconds=?, repeat_of=?,"
    " retry_of=?, reason=?, worker=COALESCE(?, worker), finished=?,"
    " started=COALESCE(started, ?) WHERE number=?"
)
# the finish fields a pending row takes, in _FINISH's order up to worker
_FINISH_FIELDS = ("status", "value", "loss", "metrics", "seconds", "repeat_of", "retry_of", "reason")


class MissingRow(LookupError, VprsearchError):
    """An update of a committed trial row found no row: ``args = (number, rowcount)``."""


class PendingTrials:
    """New trial rows, updates of older rows and events of the open batch, in order."""

    def __init__(self) -> None:
        self.rows: dict[int, list[Any]] = {}  # number -> the row, as TRIAL_COLUMNS
        self.updates: list[tuple[str, tuple, int]] = []  # (sql, args, number) for committed rows
        self.events: list[tuple[float, str, int | None, str | None]] = []

    def __bool__(self) -> bool:
        return bool(self.rows or self.updates or self.events)

    def event(self, kind: str, trial: int | None, payload: str | None) -> None:
        self.events.append((time.time(), kind, trial, payload))

    def ask(self, number: int, params: str, x: str, candidate: str, config_key: str, seed: int) -> None:
        row: list[Any] = [None] * len(TRIAL_COLUMNS)
        row[0:7] = (number, params, x, candidate, config_key, seed, "asked")
        row[_COL["attempts"]] = 0
        row[_COL["asked"]] = time.time()
        self.rows[number] = row

    def start(self, number: int, worker: str | None) -> None:
        now = time.time()
        row = self.rows.get(number)
        if row is None:
            self.updates.append((_START, (now, worker, number), number))
            return
        row[_COL["status"]] = "running"
        row[_COL["started"]] = now
        row[_COL["attempts"]] += 1
        row[_COL["worker"]] = worker

    def finish(self, t: dict[str, Any], metrics: str) -> None:
        """``t``: the cleaned finish fields (as :meth:`Journal.record_finish` takes them)."""
        now = time.time()
        values: tuple[Any, ...] = (t["status"], t.get("value"), t.get("loss"), metrics, t.get("seconds", 0.0))
        values += (t.get("repeat_of"), t.get("retry_of"), t.get("reason"))
        row = self.rows.get(t["number"])
        if row is None:
            self.updates.append((_FINISH, (*values, t.get("worker"), now, now, t["number"]), t["number"]))
            return
        for name, v in zip(_FINISH_FIELDS, values):
            row[_COL[name]] = v
        if t.get("worker") is not None:
            row[_COL["worker"]] = t["worker"]
        row[_COL["finished"]] = now
        if row[_COL["started"]] is None:
            row[_COL["started"]] = now

    def write(self, db: sqlite3.Connection) -> None:
        """Everything pending into ``db`` (inside the open transaction), then forget it.

        Raises :class:`MissingRow` when an update finds no row (the journal was
        changed by another process); the caller rolls the batch back.
        """
        rows, updates, events = self.rows, self.updates, self.events
        self.rows, self.updates, self.events = {}, [], []
        if rows:
            db.executemany(_INSERT, list(rows.values()))
        for sql, args, number in updates:
            cur = db.execute(sql, args)
            if cur.rowcount != 1:
                raise MissingRow(number, cur.rowcount)
        if events:
            db.executemany(_EVENT, events)
