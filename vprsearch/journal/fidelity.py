"""The multi-fidelity records of a journal: rungs and the loop's states.

A multi-fidelity run (:mod:`vprsearch.study.fidelity_loop`) adds the ``rungs`` and
``fidelity_states`` tables on first use; :class:`FidelityRecords` writes and reads them.
Every :class:`~vprsearch.journal.Journal` holds one, ``journal.fidelity``, made with the
journal's connection and the journal's own transaction, read and event functions, so a
rung joins the journal's open batch like any other record.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .codec import clean, dumps
from .files import FIDELITY_SCHEMA, FINISH_KEYS, KEEP_STATES, JournalError
from .transactions import BatchTx, Tx

__all__ = ["FidelityRecords"]


class FidelityRecords:
    """Rungs, the loop's states, and a trial's outcome without a tell, in one open journal.

    ``db`` and ``path``: the journal's connection and file; ``tx``: a transaction for one
    record (in batch mode the journal's open batch); ``read``: a query that sees the
    batch's pending records; ``event``: an event row written inside a transaction;
    ``flush``: commit the open batch (before a schema change).
    """

    def __init__(
        self,
        db: sqlite3.Connection,
        path: Path,
        *,
        tx: Callable[[], Tx | BatchTx],
        read: Callable[[str, tuple], sqlite3.Cursor],
        event: Callable[[str, int | None, Any], None],
        flush: Callable[[], None],
    ):
        self.db, self.path = db, path
        self._tx, self._read, self._event, self._flush = tx, read, event, flush

    def _has_fidelity_tables(self) -> bool:
        return (
            self.db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name='fidelity_states'").fetchone()
            is not None
        )

    def ensure_tables(self) -> None:
        """Make the ``rungs`` and ``fidelity_states`` tables if the journal has none."""
        if not self._has_fidelity_tables():
            self._flush()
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
        m = dumps(clean(metrics or {}))
        value, loss = clean(value), clean(loss)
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
        for row in self._read(f"SELECT {', '.join(cols)} FROM rungs ORDER BY id", ()):
            d = dict(zip(cols, row))
            d["metrics"] = json.loads(d["metrics"]) if d["metrics"] else {}
            out.append(d)
        return out

    def record_state(self, n: int, state: dict) -> None:
        """The loop's state after its ``n``-th rung result (the newest two are kept)."""
        blob = dumps(state)
        with self._tx():
            self.db.execute(
                "INSERT OR REPLACE INTO fidelity_states(n, time, state) VALUES (?,?,?)", (n, time.time(), blob)
            )
            self.db.execute(
                "DELETE FROM fidelity_states WHERE n NOT IN (SELECT n FROM fidelity_states ORDER BY n DESC LIMIT ?)",
                (KEEP_STATES,),
            )

    def latest_state(self) -> tuple[int, dict] | None:
        if not self._has_fidelity_tables():
            return None
        row = self._read("SELECT n, state FROM fidelity_states ORDER BY n DESC LIMIT 1", ()).fetchone()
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
        t = clean({k: trial.get(k) for k in FINISH_KEYS if k in trial})
        metrics = dumps(t.get("metrics") or {})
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
