"""The ``dask`` executor: tasks on a Dask cluster, and the scheduler probe.

An existing scheduler (``tcp://HOST:PORT``) or a private ``LocalCluster`` on
127.0.0.1; see :mod:`vprsearch.executors` for what Dask can and cannot do about a
time-out or a dead worker. ``dask`` and ``distributed`` are imported only here, and
only when an executor is made or a scheduler probed.
"""
from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

from .base import (
    THREAD_ENV_VARS,
    Executor,
    ExecutorError,
    TaskOutcome,
    check_wait_timeout,
    format_exception,
    timeout_reason,
)

__all__ = ["DaskExecutor", "probe_scheduler"]

_DASK_CONNECT_TIMEOUT = 10.0


def _dask_task(fn: Callable, args: tuple, kwargs: dict) -> tuple:
    """Runs on a Dask worker: ``("ok", value, worker)`` or ``("failed", reason, worker)``.

    Exceptions are formatted here, where the traceback lives, in the same form as the
    other executors; a worker that dies never returns and Dask reports it.
    """
    try:
        from distributed import get_worker
        worker = f"{get_worker().address} (pid {os.getpid()})"
    except Exception:  # noqa: BLE001 - run outside a worker (tests)
        worker = f"pid {os.getpid()}"
    try:
        return ("ok", fn(*args, **kwargs), worker)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - sys.exit() fails the trial only
        return ("failed", format_exception(exc), worker)


class DaskExecutor(Executor):
    """Tasks on a Dask cluster: an existing scheduler, or a private LocalCluster on 127.0.0.1."""

    kind = "dask"

    def __init__(self, workers: int = 1, scheduler: str | None = None,
                 threads_per_worker: int | None = None) -> None:
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if scheduler is not None and (not isinstance(scheduler, str) or "://" not in scheduler):
            raise ValueError(f"scheduler must be an address like 'tcp://HOST:PORT', got {scheduler!r}")
        import dask
        from distributed import Client, LocalCluster

        self.workers = workers
        self.scheduler = scheduler
        self._cluster = None
        self._futures: dict[int, tuple[Any, float, float | None, float | None]] = {}
        self._ready: list[TaskOutcome] = []
        self._closed = False
        if scheduler is None:
            if threads_per_worker is None:
                threads_per_worker = max(1, (os.cpu_count() or 1) // workers)
            # allowed-failures is read when the scheduler starts: 0 -> a task that
            # kills its worker fails at once with KilledWorker (no retry). Thread
            # counts go in pre-spawn-environ: set before the worker interpreter starts.
            config: dict[str, Any] = {"distributed.scheduler.allowed-failures": 0}
            config.update({f"distributed.nanny.pre-spawn-environ.{v}": str(threads_per_worker)
                           for v in THREAD_ENV_VARS})
            try:
                with dask.config.set(config):
                    self._cluster = LocalCluster(
                        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, silence_logs=logging.ERROR,
                        # no dashboard; its bare HTTP server on a free port of 127.0.0.1
                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
            except Exception as exc:
                msg = " ".join(str(exc).split()) or type(exc).__name__
                raise ExecutorError(f"cannot start a Dask LocalCluster on 127.0.0.1 with {workers} "
                                    f"workers: {msg}") from exc
            self._client = Client(self._cluster, set_as_default=False)
            self.address = self._cluster.scheduler_address
        else:
            try:
                self._client = Client(scheduler, timeout=_DASK_CONNECT_TIMEOUT, set_as_default=False)
            except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ...
                msg = " ".join(str(exc).split()) or type(exc).__name__
                raise ExecutorError(f"cannot reach Dask scheduler at {scheduler}: {msg}") from None
            self.address = scheduler

    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None,
               **kwargs: Any) -> None:
        limit = self._check_submit(key, self._futures, timeout)
        fut = self._client.submit(_dask_task, fn, args, kwargs, pure=False, retries=0,
                                  key=f"vprsearch-task-{key}-{uuid.uuid4().hex}")
        start = time.monotonic()
        self._futures[key] = (fut, start, None if limit is None else start + limit, limit)

    def _take(self, key: int) -> None:
        """Turn the finished future of task ``key`` into an outcome."""
        fut, start, _deadline, _limit = self._futures.pop(key)
        seconds = time.monotonic() - start
        if fut.status == "finished":
            try:
                status, payload, worker = fut.result()
            except Exception as exc:  # noqa: BLE001 - result cannot be fetched/unpickled
                self._ready.append(TaskOutcome(key, "failed", reason=format_exception(exc),
                                               seconds=seconds))
                return
            if status == "ok":
                self._ready.append(TaskOutcome(key, "ok", value=payload, seconds=seconds, worker=worker))
            else:
                self._ready.append(TaskOutcome(key, "failed", reason=payload, seconds=seconds,
                                               worker=worker))
        elif fut.status == "error":   # KilledWorker (the worker died), unpicklable task, ...
            exc = fut.exception()
            last = getattr(exc, "last_worker", None)   # KilledWorker names the worker
            worker = None if last is None else str(getattr(last, "address", last))
            self._ready.append(TaskOutcome(key, "failed", reason=format_exception(exc),
                                           seconds=seconds, worker=worker))
        else:   # cancelled by someone else, or lost
            self._ready.append(TaskOutcome(key, "failed", reason=f"dask future {fut.key} {fut.status}",
                                           seconds=seconds))

    def wait(self, timeout: float | None = None) -> list[TaskOutcome]:
        from distributed import wait as dask_wait

        timeout = check_wait_timeout(timeout)
        end = None if timeout is None else time.monotonic() + timeout
        while not self._ready and self._futures:
            now = time.monotonic()
            for key, (fut, _start, deadline, limit) in list(self._futures.items()):
                if deadline is not None and now >= deadline and not fut.done():
                    # Dask cannot stop a running task: stop waiting and cancel; the
                    # worker may still finish it in the background.
                    fut.cancel()
                    _, start, _, _ = self._futures.pop(key)
                    self._ready.append(TaskOutcome(key, "timeout", reason=timeout_reason(limit),
                                                   seconds=now - start))
            if self._ready:
                break
            limits = [d for (_f, _s, d, _l) in self._futures.values() if d is not None]
            if end is not None:
                limits.append(end)
            block = None if not limits else max(0.0, min(limits) - now)
            futs = [f for (f, _s, _d, _l) in self._futures.values()]
            try:
                with self._client.as_current():   # our client, not a global default
                    dask_wait(futs, timeout=block, return_when="FIRST_COMPLETED")
            except TimeoutError:
                pass
            except Exception:  # noqa: BLE001, S110 - FuturesCancelledError: handled per future below
                pass
            for key, (fut, _s, _d, _l) in list(self._futures.items()):
                if fut.done():
                    self._take(key)
            if end is not None and time.monotonic() >= end:
                break
        ready, self._ready = self._ready, []
        return ready

    @property
    def in_flight(self) -> int:
        return len(self._futures)

    def shutdown(self, cancel: bool = True) -> None:
        if self._closed:
            return
        if not cancel:
            kept: list[TaskOutcome] = []
            while self._futures:
                kept += self.wait()
            self._ready = kept + self._ready
        futs = [f for (f, _s, _d, _l) in self._futures.values()]
        self._futures.clear()
        try:
            if futs:
                self._client.cancel(futs)
            self._client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()
            self._closed = True


def probe_scheduler(address: str, timeout: float = _DASK_CONNECT_TIMEOUT) -> None:
    """Check that ``address`` is a Dask scheduler that answers within ``timeout`` seconds.

    Raises :class:`ExecutorError` (one line) otherwise. Something else listening
    there (an HTTP server, say) may make a Dask client hang or misread a reply as
    a huge message, so the attempt runs in a daemon thread and is abandoned at
    the overall limit, whatever the client does.
    """
    if not isinstance(address, str) or "://" not in address:
        raise ExecutorError(f"--scheduler {address!r}: expected an address like tcp://HOST:PORT")
    outcome: list[BaseException | None] = []

    def connect() -> None:
        try:
            from distributed import Client

            client = Client(address, timeout=timeout, set_as_default=False)
            try:
                client.scheduler_info()   # a real answer from the scheduler itself
            finally:
                client.close()
            outcome.append(None)
        except BaseException as exc:  # noqa: BLE001 - MemoryError on a garbled reply too
            outcome.append(exc)

    thread = threading.Thread(target=connect, name="vprsearch-probe-scheduler", daemon=True)
    thread.start()
    thread.join(timeout + 2.0)
    if not outcome:
        raise ExecutorError(f"cannot reach Dask scheduler at {address}: no Dask answer within "
                            f"{timeout:g} s (is it a Dask scheduler address?)")
    if outcome[0] is not None:
        exc = outcome[0]
        msg = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise ExecutorError(f"cannot reach Dask scheduler at {address}: {type(exc).__name__}: "
                            f"{msg} (is it a Dask scheduler address?)")

