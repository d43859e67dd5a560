"""What vprsearch tells a person while it works: the ``vprsearch`` logger, the command's
console handler, a run folder's ``run.log``, and the texts of a trial's line and of the
heartbeat.

Loggers (standard :mod:`logging`): everything is under ``vprsearch``; the lines about
trials (one per finished trial, the heartbeat, a study's end) under
``vprsearch.progress``. A library that is imported prints nothing of its own: without
a handler, Python shows warnings only. The command (:func:`console`) puts one
handler on ``vprsearch`` that writes to stderr at ``--log-level`` (``--quiet``: warnings
and errors only). A record with ``extra={"console": False}`` goes to ``run.log`` but not
to the console: the lines a tqdm bar already shows on a terminal, or a run's lines with
progress off.

``run.log`` (:func:`run_log`): a file handler on ``vprsearch`` for as long as a run
folder is driven, at INFO (DEBUG when the logger is at DEBUG, ``--log-level debug``),
opened for appending, so a resume adds to the same file. The command and the study both
open it; the second opening of one folder shares the first's handler, so each line is
written once.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = [
    "LEVELS",
    "LOGGER",
    "PROGRESS_LOGGER",
    "RUN_LOG",
    "console",
    "duration",
    "heartbeat_text",
    "run_log",
    "run_log_key",
    "stage",
]

LOGGER = "vprsearch"
PROGRESS_LOGGER = "vprsearch.progress"
RUN_LOG = "run.log"
LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}
_FILE_FORMAT = "%(asctime)s %(levelname)-7s %(message)s"

# the tqdm bar on screen, if any: console lines are written above it (tqdm.write)
_bar_active = False


def set_bar_active(active: bool) -> None:
    """Tell the console handler that a tqdm bar is (or no longer is) on stderr."""
    global _bar_active
    _bar_active = active


class _Console(logging.Handler):
    """stderr as it is when a line is written (a test's capture, a redirect made later),
    above a tqdm bar when one is drawn; records marked ``console=False`` are left out."""

    def filter(self, record: logging.LogRecord) -> bool:
        return getattr(record, "console", True) is not False and super().filter(record)

    broken = False  # stderr's reader went away (``2>&1 | head``): the run goes on, silent

    def emit(self, record: logging.LogRecord) -> None:
        if self.broken:
            return
        try:
            text = self.format(record)
            if _bar_active:
                from tqdm import tqdm

                tqdm.write(text, file=sys.stderr)
            else:
                sys.stderr.write(text + "\n")
                sys.stderr.flush()
        except BrokenPipeError:
            self.broken = True  # run.log still gets every line
        except Exception:  # logging's rule: a handler never breaks the program
            self.handleError(record)


class _ConsoleFormat(logging.Formatter):
    """``12:03:04 trial 3 ok ...`` for progress, ``vprsearch: warning: ...`` otherwise."""

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.name.startswith(PROGRESS_LOGGER):
            return f"{self.formatTime(record, '%H:%M:%S')} {msg}"
        if record.levelno >= logging.WARNING:
            return f"vprsearch: {record.levelname.lower()}: {msg}"
        return f"vprsearch: {msg}"


@contextmanager
def console(level: str = "info", quiet: bool = False) -> Iterator[logging.Handler]:
    """The command's stderr handler on the ``vprsearch`` logger while the block runs;
    the logging set-up is put back after (a test, or a program that calls ``main``,
    keeps its own).

    ``level``: a :data:`LEVELS` name; ``quiet``: no progress (the console at WARNING at
    least). The logger itself is at DEBUG for ``debug``, else INFO, so that ``run.log``
    gets its INFO lines whatever the console shows; ``warnings.warn`` is routed through
    logging (``py.warnings``) to the console and ``run.log`` alike.
    """
    if level not in LEVELS:
        raise ValueError(f"--log-level {level!r}: expected one of {', '.join(LEVELS)}")
    logger, pywarn = logging.getLogger(LOGGER), logging.getLogger("py.warnings")
    handler = _Console(level=max(LEVELS[level], logging.WARNING) if quiet else LEVELS[level])
    handler.setFormatter(_ConsoleFormat())
    old_level = logger.level
    captured = getattr(logging, "_warnings_showwarning", None) is not None  # already routed by the program
    logger.addHandler(handler)
    pywarn.addHandler(handler)
    logger.setLevel(min(LEVELS[level], logging.INFO))
    logging.captureWarnings(True)
    try:
        yield handler
    finally:
        if not captured:
            logging.captureWarnings(False)
        logger.setLevel(old_level)
        logger.removeHandler(handler)
        pywarn.removeHandler(handler)


def console_level() -> int:
    """The level of the command's console handler (WARNING when there is none: a library)."""
    for h in logging.getLogger(LOGGER).handlers:
        if isinstance(h, _Console):
            return h.level
    return logging.WARNING


# ------------------------------------------------------------------ run.log
_open: dict[str, list[Any]] = {}  # resolved path -> [handler, openings]
_saved_level: list[int] = []  # the logger's level before the first run.log was opened


class _OwnLines(logging.Filter):
    """A run.log's filter: a record that names a run.log (``extra={"run_log": key}``) goes
    to that one only."""

    def __init__(self, key: str):
        super().__init__()
        self.key = key

    def filter(self, record: logging.LogRecord) -> bool:
        return getattr(record, "run_log", self.key) == self.key


def run_log_key(run_dir: str | Path) -> str:
    """The key of a run folder's run.log: a record with ``extra={"run_log": key}`` goes to
    that file only (records without one go to every run.log open)."""
    return str((Path(run_dir) / RUN_LOG).resolve())


@contextmanager
def run_log(run_dir: str | Path | None) -> Iterator[Path | None]:
    """``run_dir/run.log`` written through the ``vprsearch`` logger while the block runs.

    Appends (a resume continues the file); INFO, or DEBUG when the logger is at DEBUG.
    While any run.log is open the logger passes INFO at least (put back when the last
    closes), so the file gets its lines even where the console shows only warnings.
    ``None``: nothing.
    """
    if run_dir is None:
        yield None
        return
    path = Path(run_dir) / RUN_LOG
    key = run_log_key(run_dir)
    logger = logging.getLogger(LOGGER)
    entry = _open.get(key)
    if not _open:  # the first run.log open: the logger to INFO at least, put back by the last
        _saved_level[:] = [logger.level]
        if logger.getEffectiveLevel() > logging.INFO:
            logger.setLevel(logging.INFO)
    if entry is None:
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(path, mode="a", encoding="utf-8")
        handler.setLevel(logging.DEBUG if logger.getEffectiveLevel() <= logging.DEBUG else logging.INFO)
        handler.setFormatter(logging.Formatter(_FILE_FORMAT))
        # a study's own lines carry the key of its run.log: two studies driven at once in
        # one process (threads) do not write into each other's files
        handler.addFilter(_OwnLines(key))
        entry = _open[key] = [handler, 0]
        logger.addHandler(handler)
        warnings_logger = logging.getLogger("py.warnings")
        warnings_logger.addHandler(handler)
    entry[1] += 1
    try:
        yield path
    finally:
        entry[1] -= 1
        if entry[1] == 0:
            del _open[key]
            logger.removeHandler(entry[0])
            logging.getLogger("py.warnings").removeHandler(entry[0])
            entry[0].close()
            if not _open and _saved_level:
                logger.setLevel(_saved_level.pop())


STAGE_DELAY = 5.0  # s: a step shorter than this says nothing (a bad flag stays a one-line error)


@contextmanager
def stage(text: str) -> Iterator[None]:
    """``text ...`` once a long step has run :data:`STAGE_DELAY` seconds, and then
    ``text: done in 38 s`` when it ends (INFO, ``vprsearch.progress``), so that a log
    shows a command that is working, not hanging; a short step, or one that fails
    before the delay (a refused flag), prints nothing of its own."""
    log = logging.getLogger(PROGRESS_LOGGER)
    t0 = time.monotonic()
    started = threading.Event()

    def say() -> None:
        started.set()
        log.info("%s ... (%s so far)", text, duration(time.monotonic() - t0))

    timer = threading.Timer(STAGE_DELAY, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        timer.join()
    if started.is_set():
        log.info("%s: done in %s", text, duration(time.monotonic() - t0))


# ------------------------------------------------------------------ texts
def duration(seconds: float) -> str:
    """``0.4 s``, ``42 s``, ``4 min 05 s``, ``2 h 07 min``: a span as a person says it."""
    s = max(0.0, float(seconds))
    if s < 10:
        return f"{s:.1f} s"
    if s < 60:
        return f"{s:.0f} s"
    m, sec = divmod(int(round(s)), 60)
    if m < 60:
        return f"{m} min {sec:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


def heartbeat_text(ages: dict[int, float], what: str = "trial") -> str:
    """``3 trials running, longest 4 min 05 s (trial 7)``: ``ages`` maps each running
    trial (or job) to the seconds since it started."""
    n = len(ages)
    if n == 0:
        return f"no {what}s running"
    key, age = max(ages.items(), key=lambda kv: kv[1])
    plural = "s" if n > 1 else ""
    return f"{n} {what}{plural} running, longest {duration(age)} ({what} {key})"
