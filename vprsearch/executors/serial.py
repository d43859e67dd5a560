"""The ``serial`` executor: one task at a time, in the driver's own thread."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from .base import Executor, TaskOutcome, format_exception, timeout_reason

__all__ = ["SerialExecutor"]


class SerialExecutor(Executor):
    """One task at a time, run in the calling thread at :meth:`wait`; time-outs after the fact."""

    kind = "serial"

    def __init__(self) -> None:
        self.workers = 1
        self._queued: tuple | None = None
        self._ready: list[TaskOutcome] = []
        self._closed = False
        self._worker = f"serial (pid {os.getpid()})"

    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None, **kwargs: Any) -> None:
        if self._queued is None and timeout is None and not self._closed:  # the driver's usual call:
            limit = None  # nothing _check_submit would refuse (a free slot, no time limit)
        else:
            limit = self._check_submit(key, (self._queued[0],) if self._queued else (), timeout)
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {fn!r}")
        self._queued = (key, fn, args, kwargs, limit)

    def wait(self, timeout: float | None = None) -> list[TaskOutcome]:
        # `timeout` cannot shorten a task that runs in this thread; it is accepted
        # for the common interface.
        if self._queued is not None:
            key, fn, args, kwargs, limit = self._queued
            worker = self._worker
            t0 = time.perf_counter()
            try:
                value = fn(*args, **kwargs)
            except (Exception, SystemExit) as exc:  # noqa: BLE001 - a failed trial, the search
                # goes on; sys.exit() in an objective ends that trial, not the driver
                out = TaskOutcome(key, "failed", reason=format_exception(exc), worker=worker)
            else:
                out = TaskOutcome(key, "ok", value=value, worker=worker)
            out.seconds = time.perf_counter() - t0
            if limit is not None and out.seconds > limit:
                out = TaskOutcome(
                    key,
                    "timeout",
                    reason=timeout_reason(limit) + f" (serial executor: checked after the task ended, it took "
                    f"{out.seconds:.2f} s)",
                    seconds=out.seconds,
                    worker=worker,
                )
            self._queued = None
            self._ready.append(out)
        ready, self._ready = self._ready, []
        return ready

    @property
    def in_flight(self) -> int:
        return int(self._queued is not None)

    def shutdown(self, cancel: bool = True) -> None:
        if not cancel and self._queued is not None and not self._closed:
            self.wait()
        self._queued = None
        self._closed = True
