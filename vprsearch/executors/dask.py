"""The ``dask`` executor: tasks on a Dask cluster (the scheduler probe: :mod:`.dask_probe`).

An existing scheduler (``tcp://HOST:PORT``) or a private ``LocalCluster`` on
127.0.0.1; see :mod:`vprsearch.executors` for what Dask can and cannot do about a
time-out or a dead worker.

GPUs: with ``gpu_resource`` (a CUDA run) every task asks for ``resources={"GPU": 1}``,
so a worker runs one trial per GPU resource it declares. On a cluster of your own,
start one worker per GPU, each seeing only its GPU::

    CUDA_VISIBLE_DEVICES=0 dask worker tcp://HOST:PORT --nthreads 1 --resources GPU=1
    CUDA_VISIBLE_DEVICES=1 dask worker tcp://HOST:PORT --nthreads 1 --resources GPU=1

(a scheduler none of whose workers has a GPU resource is refused, since the tasks
would wait for ever). The private cluster of a CUDA run gets one worker per entry
of ``worker_env`` (its ``CUDA_VISIBLE_DEVICES``), each with one GPU resource. ``dask`` and ``distributed`` are imported only here and in
:mod:`.dask_probe`, and only when an executor is made or a scheduler probed.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ..counts import count_error
from .base import (
    THREAD_ENV_VARS,
    Executor,
    ExecutorError,
    ExecutorLost,
    TaskOutcome,
    check_wait_timeout,
    format_exception,
    timeout_reason,
)

__all__ = ["DaskExecutor"]

_DASK_CONNECT_TIMEOUT = 10.0
NO_WORKER_TIMEOUT = 60.0  # s with tasks in flight and no live worker before the run is stopped
_WORKER_POLL = 2.0  # s between two looks at the scheduler's worker list while waiting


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


def _check_settings(
    workers: int, scheduler: str | None, worker_env: Sequence[Mapping[str, str]] | None, gpu_resource: bool
) -> None:
    """:class:`DaskExecutor`'s arguments that cannot work together (ValueError, one line)."""
    if problem := count_error("workers", workers):
        raise ValueError(problem)
    if worker_env is not None and (scheduler is not None or len(worker_env) != workers):
        raise ValueError(
            "worker_env is for a private cluster, one environment per worker "
            f"({workers}); an existing scheduler's workers keep their own"
        )
    if gpu_resource and scheduler is None and worker_env is None:
        raise ValueError(
            "gpu_resource on a private cluster needs worker_env (each worker's "
            "GPU): its workers would declare no GPU resource"
        )
    if scheduler is not None and (not isinstance(scheduler, str) or "://" not in scheduler):
        raise ValueError(f"scheduler must be an address like 'tcp://HOST:PORT', got {scheduler!r}")


class DaskExecutor(Executor):
    """Tasks on a Dask cluster: an existing scheduler, or a private LocalCluster on 127.0.0.1."""

    kind = "dask"

    def __init__(
        self,
        workers: int = 1,
        scheduler: str | None = None,
        threads_per_worker: int | None = None,
        worker_env: Sequence[Mapping[str, str]] | None = None,
        gpu_resource: bool = False,
        no_worker_timeout: float | None = None,
    ) -> None:
        _check_settings(workers, scheduler, worker_env, gpu_resource)
        self.workers = workers
        # seconds with tasks in flight and no live worker before wait() gives up (ExecutorLost)
        self.no_worker_timeout = NO_WORKER_TIMEOUT if no_worker_timeout is None else float(no_worker_timeout)
        self._no_worker_since: float | None = None  # monotonic time the worker list went empty
        self._polled = -float("inf")
        self.scheduler = scheduler
        # model trials on CUDA: each task takes one "GPU" resource of a worker
        self.gpu_resource = bool(gpu_resource)
        self._cluster = None
        self._futures: dict[int, tuple[Any, float, float | None, float | None]] = {}
        self._ready: list[TaskOutcome] = []
        self._closed = False
        if scheduler is None:
            if threads_per_worker is None:
                threads_per_worker = max(1, (os.cpu_count() or 1) // workers)
            self._start_local_cluster(threads_per_worker, worker_env)
            self.address = self._cluster.scheduler_address
        else:
            from distributed import Client

            try:
                self._client = Client(scheduler, timeout=_DASK_CONNECT_TIMEOUT, set_as_default=False)
            except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ...
                msg = " ".join(str(exc).split()) or type(exc).__name__
                raise ExecutorError(f"cannot reach Dask scheduler at {scheduler}: {msg}") from None
            self.address = scheduler
            if self.gpu_resource:
                self._check_gpu_workers()

    def _start_local_cluster(self, threads_per_worker: int, worker_env: Sequence[Mapping[str, str]] | None) -> None:
        """The private LocalCluster on 127.0.0.1 and its client (ExecutorError, one line, if
        it cannot start; a cluster half started is closed)."""
        import dask
        from distributed import Client, LocalCluster

        # allowed-failures is read when the scheduler starts: 0 -> a task that
        # kills its worker fails at once with KilledWorker (no retry). Thread
        # counts go in pre-spawn-environ: set before the worker interpreter starts.
        config: dict[str, Any] = {"distributed.scheduler.allowed-failures": 0}
        config.update({f"distributed.nanny.pre-spawn-environ.{v}": str(threads_per_worker) for v in THREAD_ENV_VARS})
        try:
            with dask.config.set(config):
                self._cluster = LocalCluster(
                    n_workers=0 if worker_env is not None else self.workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                    # no dashboard; its bare HTTP server on a free port of 127.0.0.1
                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                )
                self._client = Client(self._cluster, set_as_default=False)
                if worker_env is not None:
                    self._start_pinned_workers(worker_env, threads_per_worker)
        except Exception as exc:
            msg = " ".join(str(exc).split()) or type(exc).__name__
            if self._cluster is not None:
                self._cluster.close()
            raise ExecutorError(
                f"cannot start a Dask LocalCluster on 127.0.0.1 with {self.workers} workers: {msg}"
            ) from exc

    def _start_pinned_workers(self, worker_env: Sequence[Mapping[str, str]], threads_per_worker: int) -> None:
        """The private cluster's workers, each with its own variables (its GPU) and, for
        CUDA trials, one ``GPU`` resource; set in the worker before it runs anything."""
        from distributed.system import MEMORY_LIMIT

        spec = self._cluster.new_spec
        threads = {v: str(threads_per_worker) for v in THREAD_ENV_VARS}
        for i, extra in enumerate(worker_env):
            options = dict(spec["options"], env={**threads, **extra}, memory_limit=MEMORY_LIMIT // len(worker_env))
            if self.gpu_resource:
                options["resources"] = {"GPU": 1}
            self._cluster.worker_spec[i] = {"cls": spec["cls"], "options": options}
        self._cluster.scale(len(worker_env))
        self._client.wait_for_workers(len(worker_env), timeout=120)

    def _check_gpu_workers(self) -> None:
        """CUDA tasks need a worker with a ``GPU`` resource, or they would wait for ever."""
        try:
            info = self._client.scheduler_info(n_workers=-1).get("workers", {})
        except Exception:  # noqa: BLE001 - the scheduler answered before; let the run go on
            return
        if info and not any((w.get("resources") or {}).get("GPU") for w in info.values()):
            self._client.close()
            raise ExecutorError(
                f"Dask scheduler at {self.address}: CUDA trials ask each worker "
                f"for a GPU resource and none of its {len(info)} worker(s) has one; "
                f"start one worker per GPU with CUDA_VISIBLE_DEVICES=<gpu> dask "
                f"worker {self.address} --nthreads 1 --resources GPU=1"
            )

    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None, **kwargs: Any) -> None:
        limit = self._check_submit(key, self._futures, timeout)
        self._raise_if_lost()
        try:
            fut = self._client.submit(
                _dask_task,
                fn,
                args,
                kwargs,
                pure=False,
                retries=0,
                key=f"vprsearch-task-{key}-{uuid.uuid4().hex}",
                resources={"GPU": 1} if self.gpu_resource else None,
            )
        except Exception as exc:  # noqa: BLE001 - ClosedClientError, CommClosedError, OSError, ...
            if self._lost_reason() is None:
                raise
            self._raise_if_lost(extra=[key])
            raise ExecutorLost(f"Dask scheduler at {self.address}: {type(exc).__name__}: {exc}", [key]) from None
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
                self._ready.append(TaskOutcome(key, "failed", reason=format_exception(exc), seconds=seconds))
                return
            if status == "ok":
                self._ready.append(TaskOutcome(key, "ok", value=payload, seconds=seconds, worker=worker))
            else:
                self._ready.append(TaskOutcome(key, "failed", reason=payload, seconds=seconds, worker=worker))
        elif fut.status == "error":  # KilledWorker (the worker died), unpicklable task, ...
            exc = fut.exception()
            last = getattr(exc, "last_worker", None)  # KilledWorker names the worker
            worker = None if last is None else str(getattr(last, "address", last))
            self._ready.append(TaskOutcome(key, "failed", reason=format_exception(exc), seconds=seconds, worker=worker))
        else:  # cancelled by someone else, or lost
            self._ready.append(
                TaskOutcome(key, "failed", reason=f"dask future {fut.key} {fut.status}", seconds=seconds)
            )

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
                    self._ready.append(TaskOutcome(key, "timeout", reason=timeout_reason(limit), seconds=now - start))
            if self._ready:
                break
            limits = [d for (_f, _s, d, _l) in self._futures.values() if d is not None]
            if end is not None:
                limits.append(end)
            block = None if not limits else max(0.0, min(limits) - now)
            futs = [f for (f, _s, _d, _l) in self._futures.values()]
            try:
                with self._client.as_current():  # our client, not a global default
                    dask_wait(futs, timeout=block, return_when="FIRST_COMPLETED")
            except TimeoutError:
                pass
            except Exception:  # noqa: BLE001, S110 - FuturesCancelledError: handled per future below
                pass
            if any(f.status == "cancelled" for f in futs):
                self._raise_if_lost()  # cancelled by a lost connection: no outcome for any of them
            for key, (fut, _s, _d, _l) in list(self._futures.items()):
                if fut.done():
                    self._take(key)
            if not self._ready:
                self._check_workers()
            if end is not None and time.monotonic() >= end:
                break
        ready, self._ready = self._ready, []
        return ready

    # ------------------------------------------------------------- faults
    def _lost_reason(self) -> str | None:
        """Why the scheduler cannot be used any more (None while the client is connected)."""
        status = getattr(self._client, "status", "running")
        if status in ("running", "newly-created"):
            return None
        return f"lost the connection to the Dask scheduler at {self.address} (client {status})"

    def _raise_if_lost(self, extra: list[int] | None = None) -> None:
        """:class:`ExecutorLost` with every task in flight, if the scheduler is gone."""
        reason = self._lost_reason()
        if reason is not None:
            self._fail_lost(reason, extra)

    def _fail_lost(self, reason: str, extra: list[int] | None = None) -> None:
        keys = sorted(self._futures) + list(extra or [])
        self._futures.clear()  # their futures died with the connection (or wait on no worker)
        raise ExecutorLost(reason, keys)

    def _check_workers(self) -> None:
        """Stop waiting on a cluster with no live worker for :attr:`no_worker_timeout` seconds."""
        now = time.monotonic()
        if not self._futures or now - self._polled < _WORKER_POLL:
            return
        self._polled = now
        try:
            n = len(self._client.scheduler_info(n_workers=-1).get("workers", {}))
        except Exception:  # noqa: BLE001 - the scheduler itself is gone: said by _raise_if_lost
            self._raise_if_lost()
            return
        if n:
            self._no_worker_since = None
            return
        if self._no_worker_since is None:
            self._no_worker_since = now
        elif now - self._no_worker_since >= self.no_worker_timeout:
            self._fail_lost(
                f"the Dask scheduler at {self.address} has had no live worker for "
                f"{now - self._no_worker_since:.0f} s (start workers with: dask worker {self.address})"
            )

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
            if self._lost_reason() is None:
                if futs:
                    self._client.cancel(futs)
                self._client.close()
            else:  # a lost scheduler: close without a word (the run has said what happened)
                logging.getLogger("distributed.client").addFilter(_quiet_reconnect)
                self._client.close()
        except Exception:  # noqa: BLE001, S110 - a client whose scheduler died may fail to close cleanly
            pass
        finally:
            if self._cluster is not None:
                self._cluster.close()
            self._closed = True


def _quiet_reconnect(record: logging.LogRecord) -> bool:
    """A log filter for ``distributed.client`` once a scheduler is lost: drop the client's
    "Failed to reconnect" error and the ``CancelledError`` tracebacks of its reconnect loop
    and our close racing each other (the study has told the loss in its own line)."""
    if str(record.msg).startswith("Failed to reconnect to scheduler"):
        return False
    exc = record.exc_info[1] if record.exc_info else None
    return not isinstance(exc, asyncio.CancelledError)
