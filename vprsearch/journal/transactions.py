"""The journal's two transaction kinds on an autocommit connection."""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from typing import Any

__all__ = ["BatchTx", "Tx"]


class BatchTx:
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


class Tx:
    """BEGIN IMMEDIATE ... COMMIT (ROLLBACK on error) on an autocommit connection.

    ``check``: called inside the transaction just before its COMMIT (the journal's
    lease check); if it raises, the transaction is rolled back and the error goes on.
    """

    def __init__(self, db: sqlite3.Connection, check: Callable[[], None] | None = None):
        self.db = db
        self.check = check

    def __enter__(self) -> None:
        self.db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is None and self.check is not None:
            try:
                self.check()
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
        self.db.execute("ROLLBACK" if exc_type else "COMMIT")
