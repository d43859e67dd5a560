"""The :class:`Journal`: one open journal file, its batch, and the trial records (a
multi-fidelity run's rungs are its :class:`~.fidelity.FidelityRecords`, ``journal.fidelity``)."""

from __future__ import annotations

import json
import math
import sqlite3
import time
from pathlib import Path
from typing import Any

from .codec import clean, dumps, dumps_ordered, number_list_text, scalar
from .fidelity import FidelityRecords
from .files import (
    CANDIDATE_KEYS,
    FINISH_KEYS,
    KEEP_STATES,
    SCHEMA,
    TRIAL_ROW_COLUMNS,
    TRIAL_TEXT_COLUMNS,
    JournalError,
    check_tables,
    sqlite_problem,
)
from .lease import LEASE_KEY, Lease
from .pending import MissingRow, PendingTrials
from .transactions import BatchTx, Tx

__all__ = ["Journal"]


class Journal:
    """An open journal. ``create=True`` makes a new file; else it must exist.

    :attr:`fidelity`: its multi-fidelity records (rungs and the loop's states,
    :class:`~.fidelity.FidelityRecords`), written through this journal's transactions.
    """

    def __init__(self, path: str | Path, *, create: bool = False):
        self.path = Path(path)
        if not create:
            check_tables(self.path)  # read-only: a foreign database stays untouched
        try:
            self.db = sqlite3.connect(str(self.path), isolation_level=None, timeout=30)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable at checkpoints,
            # never corrupt; a power cut may lose the last commits, a killed process loses nothing.
            if create:
                self.db.executescript(SCHEMA)
        except sqlite3.Error as e:
            raise JournalError(sqlite_problem(self.path, e)) from None
        self._batching = False
        self._lease: Lease | None = None  # set by claim(): every commit checks it
        self._pending = PendingTrials()  # batch mode's trial records, written at the commit
        self._revised: set[int] = set()  # finished rows changed since take_revised()

    @property
    def fidelity(self) -> FidelityRecords:
        """The multi-fidelity records (rungs, the loop's states) over this journal's
        connection and transactions. Made on each use rather than kept: a kept one would
        hold the journal's bound methods, a reference cycle that leaves the connection
        open until the garbage collector runs instead of when the journal is dropped."""
        return FidelityRecords(self.db, self.path, tx=self._tx, read=self._read, event=self._event, flush=self.flush)

    # ----------------------------------------------------------- plumbing
    def _tx(self) -> Tx | BatchTx:
        """A transaction for one record; in batch mode the open batch, pending records first."""
        if not self._batching:
            return Tx(self.db, None if self._lease is None else self._check_lease)
        self._write_pending()
        return BatchTx(self.db)

    def _write_pending(self) -> None:
        """The batch's pending trial records into the open batch (a no-op without any)."""
        if not self._pending:
            return
        try:
            with BatchTx(self.db):  # rolls the batch back on an error
                self._pending.write(self.db)
        except MissingRow as e:
            raise JournalError(
                f"{self.path}: updating trial {e.args[0]} updated {e.args[1]} rows, not 1 "
                f"(its row is gone: was the journal changed by another process?)"
            ) from None

    def _read(self, sql: str, args: tuple = ()) -> sqlite3.Cursor:
        """A query that sees the pending records too (they are written first)."""
        self._write_pending()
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
        """Commit the open batch, if any (its pending records written first).

        With a lease (:meth:`claim`) it is checked first; if it is lost, the batch is
        rolled back and :class:`~.lease.LeaseLost` raised.
        """
        self._write_pending()
        if self.db.in_transaction:
            if self._lease is not None:
                try:
                    self._check_lease()
                except BaseException:
                    self.db.execute("ROLLBACK")
                    raise
            self.db.execute("COMMIT")

    def claim(self, holder: dict[str, Any]) -> None:
        """Take the journal for this driver: ``holder`` (pid, start, token) becomes
        ``meta.driver``, and from now on every commit checks that the file is still
        the one opened and the lease still ours (:mod:`.lease`)."""
        with Tx(self.db):
            self.db.execute(
                "INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (LEASE_KEY, dumps_ordered(clean(holder)))
            )
        self._lease = Lease(self.path, holder)

    def _check_lease(self) -> None:
        assert self._lease is not None
        self._lease.check(self.db)

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _event(self, kind: str, trial: int | None, payload: Any = None) -> None:
        self._event_json(kind, trial, None if payload is None else dumps(clean(payload)))

    def _event_json(self, kind: str, trial: int | None, payload: str | None) -> None:
        self.db.execute(
            "INSERT INTO events(time, kind, trial, payload) VALUES (?,?,?,?)", (time.time(), kind, trial, payload)
        )

    # --------------------------------------------------------------- meta
    def set_meta(self, **items: Any) -> None:
        with self._tx():
            for k, v in items.items():
                self.db.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (k, dumps_ordered(clean(v))))

    def meta(self) -> dict[str, Any]:
        return {k: json.loads(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    # ------------------------------------------------------------- trials
    def record_ask(
        self, number: int, candidate: dict, config_key: str, seed: int, *, params_json: str | None = None
    ) -> None:
        """A new trial number: the optimizer asked this candidate.

        ``params_json``: ``dumps(candidate["params"])``, when the caller has made it
        already (the driver makes the config key from the same text,
        :func:`vprsearch.study.seeds.ask_texts`).
        """
        # Float reprs dominate this record: params and x are encoded once and the
        # candidate and the event payload are spelled around them, byte for byte what
        # _dumps gives (sorted keys, json's default separators; the event's _clean is
        # a no-op, since dumps(params) has already refused any non-finite value).
        params = dumps(candidate["params"]) if params_json is None else params_json
        x = number_list_text(candidate["x"]) if type(candidate["x"]) is list else dumps(candidate["x"])
        if candidate.keys() == CANDIDATE_KEYS:
            tag = dumps(candidate["tag"]) if candidate["tag"] else "{}"
            cand = f'{{"id": {scalar(candidate["id"])}, "params": {params}, "tag": {tag}, "x": {x}}}'
        else:
            cand = dumps(candidate)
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
            self._pending.event("retry" if retry else "start", number, f'{{"worker": {scalar(worker)}}}')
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
        t = _clean_finish(trial)
        # everything encoded before the first write, so an encoding error writes nothing
        metrics = dumps(t["metrics"]) if t.get("metrics") else "{}"
        state = None if optimizer_state is None else dumps(optimizer_state)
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
            for kind, number, payload in _finish_events(t, n_told):
                self._event_json(kind, number, payload)
            if state is not None:
                self._write_state(n_told, state)

    def _finish_pending(self, t: dict[str, Any], metrics: str, n_told: int) -> None:
        """record_finish in batch mode: the row and its events wait for the commit."""
        self._pending.finish(t, metrics)
        for kind, number, payload in _finish_events(t, n_told):
            self._pending.event(kind, number, payload)

    def record_state(self, n_told: int, optimizer_state: dict | None = None, *, state_json: str | None = None) -> None:
        """The optimizer's state after ``n_told`` tells, on its own (``state_json``: its
        ``dumps``, when the caller has made it already: the driver times it).

        The driver's loop in batch mode finishes trials without a state and saves
        the state once, just before the batch is committed: serialising it per trial
        would cost more than a cheap trial (an ROA population, a bridged optimizer's
        answer log), and only a committed state can ever be read back.
        """
        if state_json is None:
            if optimizer_state is None:
                raise TypeError("record_state needs the optimizer's state or its JSON")
            state_json = dumps(optimizer_state)
        with self._tx():
            self._write_state(n_told, state_json)

    def _write_state(self, n_told: int, state: str) -> None:
        self.db.execute(
            "INSERT OR REPLACE INTO states(n_told, time, state) VALUES (?,?,?)", (n_told, time.time(), state)
        )
        self.db.execute(
            "DELETE FROM states WHERE n_told NOT IN (SELECT n_told FROM states ORDER BY n_told DESC LIMIT ?)",
            (KEEP_STATES,),
        )

    def update_metrics(self, number: int, extra: dict) -> None:
        """Merge ``extra`` into a finished trial's metrics (e.g. its test-split figures)."""
        with self._tx():
            row = self.db.execute("SELECT metrics FROM trials WHERE number=?", (number,)).fetchone()
            metrics = json.loads(row[0]) if row and row[0] else {}
            metrics.update(clean(extra))
            self.db.execute("UPDATE trials SET metrics=? WHERE number=?", (dumps(metrics), number))
            self._event("metrics", number, {"keys": sorted(extra)})
        self._revised.add(number)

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

    def trial_texts(self, since: int = 0) -> list[tuple]:
        """The trials numbered ``since`` and up, in number order, as tuples of
        :data:`~.files.TRIAL_TEXT_COLUMNS`: params, x and metrics as the JSON texts
        stored (metrics ``'{}'`` when empty), not decoded.

        For a reader that keeps what it made of each row (the run's leaderboard, which
        splices these texts into its lines): it reads only the rows it has not kept.
        """
        cols = ", ".join(TRIAL_TEXT_COLUMNS[:-1])
        return self._read(
            f"SELECT {cols}, COALESCE(NULLIF(metrics, ''), '{{}}') FROM trials WHERE number >= ? ORDER BY number",
            (since,),
        ).fetchall()

    def take_revised(self) -> set[int]:
        """The numbers of the trials whose rows this journal changed after their finish
        (:meth:`update_metrics`) since the last call, and forget them: a reader that
        keeps finished rows (:meth:`trial_texts`) reads these again."""
        revised, self._revised = self._revised, set()
        return revised

    def trials(self, candidates: bool = True) -> list[dict[str, Any]]:
        """Every trial, in number order, as <trial> dicts (status 'asked' shown as 'running').

        ``candidates=False`` leaves the ``candidate`` column out (the leaderboard does
        not need it). params, x and metrics come as one JSON array a row, built by
        SQLite, so a row costs one ``json.loads`` instead of three.
        """
        cols = TRIAL_ROW_COLUMNS + (("candidate",) if candidates else ())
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


_PLAIN_SCALARS = (str, int, bool, type(None))


def _clean_finish(trial: dict) -> dict[str, Any]:
    """``clean`` of the finish fields of ``trial``; a trial of plain scalars and empty
    metrics (a cheap objective's, the common case at many trials a second) is copied
    as it is, which is what clean gives for it (finite floats, str, int, bool, None)."""
    t = {k: trial[k] for k in FINISH_KEYS if k in trial}
    for k, v in t.items():
        tv = type(v)
        if tv is float:
            if not math.isfinite(v):
                return clean(t)
        elif tv not in _PLAIN_SCALARS and not (k == "metrics" and tv is dict and not v):
            return clean(t)
    return t


def _finish_events(t: dict[str, Any], n_told: int) -> list[tuple[str, int, str]]:
    """The events of a finished trial (its outcome, then its tell), payloads as JSON:
    what ``dumps`` gives for {"status", "value", "reason"} and {"n_told"}, spelled out."""
    kind = "repeat" if t.get("repeat_of") is not None else ("finish" if t["status"] == "ok" else "failure")
    reason = (t.get("reason") or "")[:500] or None
    outcome = f'{{"reason": {scalar(reason)}, "status": {scalar(t["status"])}, "value": {scalar(t.get("value"))}}}'
    return [(kind, t["number"], outcome), ("tell", t["number"], f'{{"n_told": {scalar(n_told)}}}')]
