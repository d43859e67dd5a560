"""The ``process`` executor: long-lived spawned workers, one task each, hard time limits.

See :mod:`vprsearch.executors` for what a worker gets (threads, stdout, dying with
the driver) and how a time-out or a dead worker is reported.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection as mpc
import multiprocessing.util as mpu
import os
import pickle
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..counts import count_error
from .base import (
    THREAD_ENV_VARS,
    Executor,
    ExecutorError,
    TaskOutcome,
    check_wait_timeout,
    format_exception,
    timeout_reason,
)

__all__ = ["ProcessExecutor"]

_PARENT_POLL = 0.5  # s between a worker's checks that its driver is alive
_ENV_LOCK = threading.Lock()  # os.environ is patched around a worker's start
_STARTUP_GRACE = 120.0  # s a (fresh) worker may take to pick a task up, on top of its limit


def _died_reason(exitcode: int | None) -> str:
    """``"worker process died (exit code -9, SIGKILL)"`` or ``"... (exit code 3)"``."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"worker process died (exit code {exitcode}, {name})"
    return f"worker process died (exit code {exitcode})"


def _die_with_parent(parent_pid: int) -> None:
    """End this worker as soon as the driver ``parent_pid`` is gone.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, so the kernel kills us the moment
    the driver dies (even by SIGKILL). Everywhere: a daemon thread that polls the
    parent pid (re-parenting changes it) and exits at once. A driver that died
    before prctl took effect is caught by the first check.
    """
    if os.uname().sysname == "Linux":
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass  # the watchdog below still covers it
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)  # no clean-up: nothing more may reach the run folder
            time.sleep(_PARENT_POLL)

    threading.Thread(target=watch, name="vprsearch-parent-watch", daemon=True).start()


def _worker_main(conn: mpc.Connection, parent_pid: int | None = None) -> None:
    """A process worker's loop: receive a pickled task, run it, send the outcome.

    Runs in the spawned child. In: ``pickle((key, fn, args, kwargs))`` or ``None``
    (stop). Out, per task: ``("start",)`` when it begins (the time limit counts
    from here, not from a fresh worker's start-up), then ``("ok", value, seconds)``
    or ``("failed", reason, seconds)``. ``parent_pid``: the driver; the worker ends
    when it is gone (:func:`_die_with_parent`).
    """
    import sys

    if parent_pid is not None:
        _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the driver, which stops us
    try:  # keep the driver's stdout for its own output
        os.dup2(2, 1)
    except OSError:
        pass
    sys.stdout = sys.stderr
    while True:
        try:
            msg = conn.recv_bytes()
        except (EOFError, OSError):
            return  # the driver went away
        t0 = time.perf_counter()
        try:
            task = pickle.loads(msg)
        except Exception as exc:  # noqa: BLE001 - e.g. fn's module not importable here
            conn.send_bytes(pickle.dumps(("start",)))
            reply: tuple = ("failed", "cannot load the task in the worker: " + format_exception(exc))
        else:
            if task is None:
                return
            if parent_pid is not None and os.getppid() != parent_pid:
                os._exit(1)  # the driver is gone: never start writing into its run
            conn.send_bytes(pickle.dumps(("start",)))
            _key, fn, args, kwargs = task
            try:
                reply = ("ok", fn(*args, **kwargs))
            except BaseException as exc:  # noqa: BLE001 - SystemExit too: the worker survives
                reply = ("failed", format_exception(exc))
        reply += (time.perf_counter() - t0,)
        try:
            data = pickle.dumps(reply)
        except Exception as exc:  # noqa: BLE001
            data = pickle.dumps(
                ("failed", "the task's return value cannot be pickled: " + format_exception(exc), reply[-1])
            )
        sys.stdout.flush()
        conn.send_bytes(data)


def _kill_processes(procs: list) -> None:
    """Terminate, then kill, every process in ``procs`` and reap it (also run at exit)."""
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 2.0
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(5.0)
    procs.clear()


@dataclass
class _Task:
    """A task on a process worker: sent at ``sent``; ``started`` once the worker says so."""

    key: int
    limit: float | None
    sent: float
    started: float | None = None

    @property
    def deadline(self) -> float | None:
        if self.limit is None:
            return None
        if self.started is None:
            return self.sent + self.limit + _STARTUP_GRACE
        return self.started + self.limit


class _Slot:
    """One worker process and its pipe; ``task`` while it is busy."""

    def __init__(self, index: int, proc: Any, conn: mpc.Connection) -> None:
        self.index = index
        self.proc = proc
        self.conn = conn
        self.task: _Task | None = None

    @property
    def name(self) -> str:
        return f"process-{self.index} (pid {self.proc.pid})"


class ProcessExecutor(Executor):
    """``workers`` long-lived spawned processes, one task each at a time; hard time limits."""

    kind = "process"

    def __init__(
        self,
        workers: int = 1,
        threads_per_worker: int | None = None,
        worker_env: Sequence[Mapping[str, str]] | None = None,
    ) -> None:
        if problem := count_error("workers", workers):
            raise ValueError(problem)
        if worker_env is not None and len(worker_env) != workers:
            raise ValueError(f"worker_env must hold one environment per worker ({workers}), got {len(worker_env)}")
        if threads_per_worker is None:
            threads_per_worker = max(1, (os.cpu_count() or 1) // workers)
        if problem := count_error("threads_per_worker", threads_per_worker):
            raise ValueError(problem)
        self.workers = workers
        self.threads_per_worker = threads_per_worker
        # worker i's own variables (its GPU: CUDA_VISIBLE_DEVICES), kept by its slot
        self.worker_env = None if worker_env is None else [dict(e) for e in worker_env]
        self._ctx = mp.get_context("spawn")
        self._procs: list = []  # every live child, for the at-exit finalizer
        self._ready: list[TaskOutcome] = []
        self._closed = False
        # Runs before multiprocessing's own at-exit join of non-daemon children
        # (which would wait for ever on an idle worker). Workers are not daemonic so
        # trial code may start processes of its own (e.g. DataLoader workers).
        self._finalizer = mpu.Finalize(self, _kill_processes, args=(self._procs,), exitpriority=10)
        self._slots = [self._start_worker(i + 1) for i in range(workers)]

    def _start_worker(self, index: int) -> _Slot:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, os.getpid()), name=f"vprsearch-process-{index}")
        env = {v: str(self.threads_per_worker) for v in THREAD_ENV_VARS}
        if self.worker_env is not None:  # a replaced worker keeps its slot's GPU
            env.update(self.worker_env[index - 1])
        # The spawned interpreter inherits os.environ at exec time, i.e. before it
        # imports anything: the only point where BLAS/OpenMP thread counts are read.
        with _ENV_LOCK:
            saved = {v: os.environ.get(v) for v in env}
            os.environ.update(env)
            try:
                proc.start()
            finally:
                for v, old in saved.items():
                    if old is None:
                        os.environ.pop(v, None)
                    else:
                        os.environ[v] = old
        child.close()
        self._procs.append(proc)
        return _Slot(index, proc, parent)

    def _replace(self, slot: _Slot) -> _Slot:
        """Kill ``slot``'s worker (if alive) and put a fresh one in its place."""
        _kill_processes([slot.proc])
        if slot.proc in self._procs:
            self._procs.remove(slot.proc)
        slot.conn.close()
        fresh = self._start_worker(slot.index)
        self._slots[self._slots.index(slot)] = fresh
        return fresh

    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None, **kwargs: Any) -> None:
        limit = self._check_submit(key, {s.task.key for s in self._slots if s.task}, timeout)
        try:
            data = pickle.dumps((key, fn, args, kwargs))
        except Exception as exc:
            raise TypeError(
                f"process executor: task {key}: fn and its arguments must be picklable "
                f"(module-level functions, plain data); {fn!r}: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        slot = next(s for s in self._slots if s.task is None)
        for attempt in (0, 1):  # a worker that died while idle is replaced, once
            if not slot.proc.is_alive():
                slot = self._replace(slot)
            try:
                slot.conn.send_bytes(data)
                break
            except OSError:  # BrokenPipeError: it died just now
                if attempt:
                    raise ExecutorError(
                        f"process executor: cannot send task {key} to a fresh worker {slot.name}"
                    ) from None
                _kill_processes([slot.proc])
        slot.task = _Task(key, limit, sent=time.monotonic())

    def _finish(
        self, slot: _Slot, status: str, value: Any = None, reason: str | None = None, seconds: float | None = None
    ) -> None:
        task = slot.task
        if seconds is None:  # time-out, death: the driver's clock
            seconds = time.monotonic() - (task.started if task.started is not None else task.sent)
        self._ready.append(TaskOutcome(task.key, status, value=value, reason=reason, seconds=seconds, worker=slot.name))
        slot.task = None

    def _collect(self, slot: _Slot) -> None:
        """Read ``slot``'s messages ("start", then the reply), or learn that its worker died."""
        while slot.task is not None and slot.conn.poll():
            try:
                data = slot.conn.recv_bytes()
            except (EOFError, OSError):
                slot.proc.join(5.0)
                self._finish(slot, "failed", reason=_died_reason(slot.proc.exitcode))
                self._replace(slot)
                return
            try:
                msg = pickle.loads(data)
            except Exception as exc:  # noqa: BLE001 - e.g. a result class the driver cannot import
                self._finish(
                    slot, "failed", reason="cannot load the task's result in the driver: " + format_exception(exc)
                )
                return
            if msg[0] == "start":
                slot.task.started = time.monotonic()
            elif msg[0] == "ok":
                self._finish(slot, "ok", value=msg[1], seconds=msg[2])
            else:
                self._finish(slot, "failed", reason=msg[1], seconds=msg[2])
        if slot.task is not None and not slot.proc.is_alive() and not slot.conn.poll():
            self._finish(slot, "failed", reason=_died_reason(slot.proc.exitcode))
            self._replace(slot)

    def _expire(self, now: float) -> None:
        """Kill the workers whose task ran past its limit; fresh workers take their slots."""
        for s in list(self._slots):
            if s.task is None or s.task.deadline is None or now < s.task.deadline:
                continue
            self._collect(s)  # a reply that came in just in time still counts
            if s.task is not None:
                extra = "" if s.task.started is not None else " (the worker had not started the task)"
                self._finish(s, "timeout", reason=timeout_reason(s.task.limit) + extra)
                self._replace(s)

    def wait(self, timeout: float | None = None) -> list[TaskOutcome]:
        timeout = check_wait_timeout(timeout)
        end = None if timeout is None else time.monotonic() + timeout
        while not self._ready:
            self._expire(time.monotonic())
            busy = [s for s in self._slots if s.task is not None]
            if self._ready or not busy:
                break
            until = [s.task.deadline for s in busy if s.task.deadline is not None]
            if end is not None:
                until.append(end)
            block = None if not until else max(0.0, min(until) - time.monotonic())
            # a pipe is ready with a message or at EOF; a sentinel when the worker exits
            ready = set(mpc.wait([s.conn for s in busy] + [s.proc.sentinel for s in busy], block))
            for s in busy:
                if s.conn in ready or s.proc.sentinel in ready:
                    self._collect(s)
            if end is not None and time.monotonic() >= end:
                break
        out, self._ready = self._ready, []
        return out

    @property
    def in_flight(self) -> int:
        return sum(s.task is not None for s in self._slots)

    def shutdown(self, cancel: bool = True) -> None:
        if self._closed:
            return
        if not cancel:
            kept: list[TaskOutcome] = []
            while self.in_flight:
                kept += self.wait()
            self._ready = kept + self._ready
            for s in self._slots:  # ask politely; the kill below reaps stragglers
                try:
                    s.conn.send_bytes(pickle.dumps(None))
                except OSError:
                    pass
            for s in self._slots:
                s.proc.join(2.0)
        _kill_processes(self._procs)
        for s in self._slots:
            s.conn.close()
            s.task = None
        self._closed = True
        self._finalizer.cancel()
