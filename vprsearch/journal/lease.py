"""The driver's lease on a journal, checked at every commit.

The run folder's lock (:mod:`vprsearch.study.lock`) keeps a second vprsearch driver
out. The lease is what lets a driver *notice* that the run was taken from under it
anyway: the journal file deleted, moved or replaced (a driver would go on writing
into a file no one will ever read), or its ``meta.driver`` row overwritten by
another process. :meth:`Lease.check` runs inside each commit's transaction, just
before ``COMMIT`` (``BEGIN IMMEDIATE`` holds the write lock, so nobody can change the
row between the check and the commit); on a failure the batch is rolled back and
:class:`LeaseLost` says what happened: nothing more is written by this driver, and
what it committed before stays in the journal.

Cost: one ``stat`` and one primary-key read of ``meta`` per commit (a few µs; the
driver commits at most every 50 ms while trials are cheap, less often when its
optimizer's state is slow to encode).
"""

from __future__ import annotations

import json
import os
import sqlite3
from pathlib import Path
from typing import Any

from .files import JournalError

__all__ = ["LEASE_KEY", "Lease", "LeaseLost"]

LEASE_KEY = "driver"  # the meta key of the lease: {"pid", "start", "token"}


class LeaseLost(JournalError):
    """The journal this driver writes is no longer its own (deleted, replaced, taken)."""


class Lease:
    """This driver's claim on the journal at ``path``: its token and the file's identity."""

    def __init__(self, path: Path, holder: dict[str, Any]):
        self.path = Path(path)
        self.holder = dict(holder)
        st = os.stat(self.path)
        self.ident = (st.st_dev, st.st_ino)

    def check(self, db: sqlite3.Connection) -> None:
        """Raise :class:`LeaseLost` unless the file and the lease row are still ours."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            raise LeaseLost(self._lost("was deleted or moved away while this driver ran")) from None
        if (st.st_dev, st.st_ino) != self.ident:
            raise LeaseLost(self._lost("was replaced by another file while this driver ran"))
        row = db.execute("SELECT value FROM meta WHERE key=?", (LEASE_KEY,)).fetchone()
        try:
            other = json.loads(row[0]) if row else None
        except (TypeError, ValueError):
            other = None
        if not isinstance(other, dict) or other.get("token") != self.holder["token"]:
            who = other.get("pid") if isinstance(other, dict) else None
            by = f"by pid {who}" if who is not None else "by another process"
            raise LeaseLost(self._lost(f"was taken over {by} (its lease in the journal is no longer this driver's)"))

    def _lost(self, what: str) -> str:
        return (
            f"{self.path} {what}; this driver (pid {self.holder.get('pid')}) stopped without writing more: "
            f"the trials it had committed are in the journal, its last uncommitted records were dropped"
        )
