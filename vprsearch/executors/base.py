"""What every executor shares: the interface, a task's outcome, the errors, the limits.

See :mod:`vprsearch.executors` for the three kinds and the capacity rule.
"""

from __future__ import annotations

import math
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..errors import VprsearchError

__all__ = [
    "EXECUTOR_KINDS",
    "THREAD_ENV_VARS",
    "Executor",
    "ExecutorError",
    "ExecutorFull",
    "ExecutorLost",
    "TaskOutcome",
    "check_wait_timeout",
    "format_exception",
    "timeout_reason",
]

EXECUTOR_KINDS = ("serial", "process", "dask")
# Set in each worker's environment before it imports anything (BLAS/OpenMP read
# them once, at load time); VPRSEARCH_THREADS is read by study.execute_trial.
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "VPRSEARCH_THREADS")
_TRACEBACK_LINES = 15  # traceback excerpt: its last lines ...
_REASON_CHARS = 2000  # ... and at most this many characters in all


class ExecutorError(RuntimeError, VprsearchError):
    """An executor cannot run tasks (e.g. unreachable Dask scheduler); one-line message."""


class ExecutorLost(ExecutorError):
    """The executor can run nothing more (its Dask scheduler is gone, or no worker is left).

    ``keys``: the tasks that were in flight; none of them has an outcome (they were
    never evaluated to the end), so the driver leaves them unfinished in its journal
    and a resume runs them again.
    """

    def __init__(self, message: str, keys: list[int] | None = None) -> None:
        super().__init__(message)
        self.keys = list(keys or [])


class ExecutorFull(ExecutorError):
    """``submit`` beyond ``capacity``: the caller must ``wait`` for a slot first."""


@dataclass
class TaskOutcome:
    """The end of one task.

    ``status``: ``"ok"`` (fn returned ``value``), ``"failed"`` (fn raised, or its worker
    died) or ``"timeout"``; ``reason`` says why for the last two; ``seconds`` is the
    task's wall time as seen by the driver; ``worker`` names where it ran.
    """

    key: int
    status: str
    value: Any = None
    reason: str | None = None
    seconds: float = 0.0
    worker: str | None = None


def format_exception(exc: BaseException) -> str:
    """``"Type: message\\n<last ~15 traceback lines>"``, at most 2000 characters.

    The head line is kept whole (up to the limit); the traceback keeps its tail,
    the frames nearest the error.
    """
    head = f"{type(exc).__name__}: {exc}".rstrip()
    if exc.__traceback__ is None:  # e.g. Dask's KilledWorker: no frames to show
        return head if len(head) <= _REASON_CHARS else head[: _REASON_CHARS - 3] + "..."
    lines = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)).splitlines()
    tail = "\n".join(lines[-_TRACEBACK_LINES:])
    if len(head) >= _REASON_CHARS:
        return head[: _REASON_CHARS - 3] + "..."
    room = _REASON_CHARS - len(head) - 1
    if len(tail) > room:
        tail = "..." + tail[-(room - 3) :]
    return f"{head}\n{tail}"


def timeout_reason(limit: float) -> str:
    """The reason a timed-out task gives."""
    return f"timed out after {limit:g} s"


def _check_timeout(timeout: float | None) -> float | None:
    """A task's time limit, checked: None or a positive finite number of seconds."""
    if timeout is None:
        return None
    if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"timeout must be a positive number of seconds or None, got {timeout!r}")
    return float(timeout)


def check_wait_timeout(timeout: float | None) -> float | None:
    """A ``wait`` timeout, checked: None or a finite number of seconds >= 0."""
    if timeout is None:
        return None
    if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout >= 0):
        raise ValueError(f"wait timeout must be a number of seconds >= 0 or None, got {timeout!r}")
    return float(timeout)


class Executor(ABC):
    """Runs the driver's tasks; at most ``capacity`` at once (see the module docstring)."""

    kind: str = ""
    workers: int = 1

    @abstractmethod
    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None, **kwargs: Any) -> None:
        """Start ``fn(*args, **kwargs)`` as task ``key`` (a trial number, unique while in
        flight), limited to ``timeout`` seconds. Raises :class:`ExecutorFull` when
        ``in_flight == capacity``."""

    @abstractmethod
    def wait(self, timeout: float | None = None) -> list[TaskOutcome]:
        """Block until at least one task ends (or ``timeout`` s pass: ``[]``); return every
        outcome that is ready. ``[]`` at once when nothing is in flight."""

    @property
    @abstractmethod
    def in_flight(self) -> int:
        """Tasks submitted and not yet returned by :meth:`wait`."""

    @property
    def capacity(self) -> int:
        """How many tasks may run at once (= ``workers``)."""
        return self.workers

    @abstractmethod
    def shutdown(self, cancel: bool = True) -> None:
        """Stop everything; no process or thread is left behind. ``cancel=True`` kills
        running tasks (their outcomes are lost); ``cancel=False`` first lets them finish
        (their outcomes stay available to :meth:`wait`). Safe to call twice."""

    def _check_submit(self, key: int, keys: Any, timeout: float | None) -> float | None:
        if getattr(self, "_closed", False):
            raise ExecutorError(f"{self.kind} executor is shut down; cannot submit task {key}")
        if key in keys:
            raise ValueError(f"task key {key!r} is already in flight")
        if self.in_flight >= self.capacity:
            raise ExecutorFull(
                f"{self.kind} executor is full ({self.in_flight} of {self.capacity} "
                f"in flight); wait() for a slot before submitting task {key}"
            )
        return _check_timeout(timeout)

    def __enter__(self) -> Executor:  # noqa: PYI034 - Self needs Python 3.11
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown(cancel=True)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} workers={self.workers} in_flight={self.in_flight}>"
