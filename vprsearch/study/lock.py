"""One driver per run folder: a lock that no file deletion can undo.

The lock is an exclusive ``flock`` on the run folder itself (its directory file
descriptor), taken before the journal is opened and held until the driver ends; the
kernel drops it when the driver exits, however it exits. A folder cannot be removed
while it holds a run, so ``rm R/driver.lock`` (or any other file) leaves the lock in
place: a second driver is refused whatever was deleted. The folder's lock has nothing
to do with SQLite's own locks on the journal (POSIX record locks on the journal and
its ``-shm`` file), so closing it never drops one of those, which closing a second
descriptor of the journal itself would do.

Who holds it: the driver writes its pid into ``driver.lock`` (for people and old
tools) and claims a *lease* in the journal (``meta.driver``: pid, process start time,
a random token; :meth:`vprsearch.journal.Journal.claim`), which every commit checks.
A refused driver names the pid from the lease (or, before the journal exists, from
``driver.lock``), so deleting that file does not hide the holder either.
"""

from __future__ import annotations

import fcntl
import json
import os
import sqlite3
import stat
import uuid
from pathlib import Path
from typing import Any

from .resume import LOCK_FILE
from .trial import StudyError

__all__ = ["DriverLock", "driver_identity", "lock_holder"]


def _start_time(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (``/proc/PID/stat`` field 22), or None."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def driver_identity() -> dict[str, Any]:
    """This driver as its lease names it: pid, process start time, a fresh random token."""
    pid = os.getpid()
    return {"pid": pid, "start": _start_time(pid), "token": uuid.uuid4().hex}


def lock_holder(run_dir: Path) -> str:
    """The pid of the driver that holds ``run_dir`` (its lease, else ``driver.lock``), or 'unknown'."""
    journal = run_dir / "journal.sqlite"
    if journal.is_file():
        try:
            db = sqlite3.connect(f"{journal.resolve().as_uri()}?mode=ro", uri=True, timeout=5)
            try:
                row = db.execute("SELECT value FROM meta WHERE key='driver'").fetchone()
            finally:
                db.close()
            pid = json.loads(row[0]).get("pid") if row else None
            if isinstance(pid, int):
                return str(pid)
        except (sqlite3.Error, ValueError, TypeError, AttributeError):
            pass  # no lease readable: the pid file is the next best witness
    try:
        return (run_dir / LOCK_FILE).read_text(encoding="ascii", errors="replace").strip()[:20] or "unknown"
    except OSError:
        return "unknown"


class DriverLock:
    """The exclusive lock of one run folder (see the module docstring). ``release()`` is safe twice."""

    def __init__(self, run_dir: Path):
        self.run_dir = Path(run_dir)
        self._fd: int | None = None

    def acquire(self) -> DriverLock:
        """Take the folder's lock (non-blocking); nothing is written (:meth:`record_pid` is).

        Raises :class:`StudyError` naming the holder's pid when another driver has it.
        """
        fd = os.open(self.run_dir, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StudyError(
                f"run folder {self.run_dir} is in use by another vprsearch driver "
                f"(pid {lock_holder(self.run_dir)}); wait for it to end or stop it, then resume with "
                f"--resume {self.run_dir}"
            ) from None
        self._fd = fd
        return self

    def record_pid(self) -> None:
        """Write our pid into ``driver.lock``, once the run is ours to write (a refused
        resume leaves the folder as it was)."""
        try:  # informational only (the lock is the folder's, the lease the journal's): never blocks
            flags = os.O_WRONLY | os.O_CREAT | os.O_NONBLOCK | os.O_NOFOLLOW
            pidfile = os.open(self.run_dir / LOCK_FILE, flags, 0o644)
            try:
                if stat.S_ISREG(os.fstat(pidfile).st_mode):  # a FIFO or device there is left alone
                    os.ftruncate(pidfile, 0)
                    os.write(pidfile, f"{os.getpid()}\n".encode("ascii"))
            finally:
                os.close(pidfile)
        except OSError:
            pass

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None
