"""Trial executors: where the driver's trials run (see docs/architecture.md).

One driver process owns the optimizer, the journal and the leaderboard; it hands
each trial to an :class:`Executor` with :meth:`Executor.submit` and collects
:class:`TaskOutcome` s with :meth:`Executor.wait`. Three kinds:

``serial``
    Runs the task in the driver's own thread when :meth:`wait` is called (submit
    only queues it). Python code cannot be interrupted, so a time limit is checked
    *after the fact*: a task that ran past its limit is reported ``"timeout"`` (its
    value is dropped) once it has finished. Use ``process`` for hard limits.
``process``
    ``workers`` long-lived worker processes (``spawn`` context, so torch and
    threads are safe), each fed one task at a time through its own pipe, so a
    worker's module-level caches (the loaded dataset) survive between trials.
    A task past its limit is killed with its worker (terminate, then kill), reported
    ``"timeout"``, and a fresh worker takes the slot; a worker that dies (``os._exit``,
    SIGKILL, segfault) gives ``"failed"`` with its exit code or signal and is
    replaced too. Each worker gets ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``,
    ``OPENBLAS_NUM_THREADS`` and ``VPRSEARCH_THREADS`` = ``threads_per_worker``
    (default ``max(1, os.cpu_count() // workers)``) in its environment before the
    interpreter starts; :func:`vprsearch.study.execute_trial` calls
    ``torch.set_num_threads`` with the task's ``threads``, else ``VPRSEARCH_THREADS``. Workers ignore SIGINT (the driver stops them) and write
    their stdout to the driver's *stderr* (the driver's stdout stays clean for
    tables/JSON); nothing is captured into the outcome. Workers die with the
    driver: on Linux the kernel sends them SIGKILL when it goes
    (``PR_SET_PDEATHSIG``), and everywhere a watchdog thread ends a worker whose
    parent pid changed, which is also checked before each task, so a worker never
    goes on writing into the run folder of a driver that is gone.
``dask``
    A ``dask.distributed.Client`` on an existing scheduler (``tcp://HOST:PORT``), or
    a private ``LocalCluster`` on 127.0.0.1 (``workers`` processes, one thread each,
    no dashboard) when no address is given. Dask cannot kill a running task: on a
    time out the driver stops waiting, cancels the future and reports
    ``"timeout"``, and the worker may finish the task in the background. A worker
    that dies mid-task gives ``"failed"`` (``KilledWorker``); the private cluster is
    created with ``distributed.scheduler.allowed-failures = 0`` so a killing task is
    not retried — an existing scheduler uses its own setting. After a time-out the
    worker stays busy until the task ends, and Dask may hand it the next task, which
    then waits (and fails with it if that worker dies). A Dask task's clock starts at
    submit (the driver cannot see when a worker picks it up). ``threads_per_worker``
    applies to the private cluster only. :func:`probe_scheduler` checks that an
    address answers as a Dask scheduler within an overall time limit.

Capacity: every executor runs at most ``capacity`` (= ``workers``) tasks at once
and *refuses* a submit beyond that (:class:`ExecutorFull`), instead of queueing
it, so a task's time limit always counts from its real start and the driver's
view of what runs is exact. The driver keeps ``in_flight < capacity`` before
submitting. :meth:`Executor.wait` with nothing in flight returns ``[]`` at once.

This module does not import torch (the driver stays light); dask is imported only
by the dask executor.
"""
from __future__ import annotations

import logging
import math
import multiprocessing as mp
import multiprocessing.connection as mpc
import multiprocessing.util as mpu
import os
import pickle
import signal
import threading
import time
import traceback
import uuid
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable

from .errors import VprsearchError

__all__ = [
    "TaskOutcome", "Executor", "SerialExecutor", "ProcessExecutor", "DaskExecutor",
    "ExecutorError", "ExecutorFull", "make_executor", "format_exception", "probe_scheduler",
    "EXECUTOR_KINDS", "THREAD_ENV_VARS",
]

EXECUTOR_KINDS = ("serial", "process", "dask")
# Set in each worker's environment before it imports anything (BLAS/OpenMP read
# them once, at load time); VPRSEARCH_THREADS is read by study.execute_trial.
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "VPRSEARCH_THREADS")
_TRACEBACK_LINES = 15       # traceback excerpt: its last lines ...
_REASON_CHARS = 2000        # ... and at most this many characters in all
_DASK_CONNECT_TIMEOUT = 10.0
_PARENT_POLL = 0.5          # s between a worker's checks that its driver is alive
_ENV_LOCK = threading.Lock()   # os.environ is patched around a worker's start


class ExecutorError(RuntimeError, VprsearchError):
    """An executor cannot run tasks (e.g. unreachable Dask scheduler); one-line message."""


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
    if exc.__traceback__ is None:   # e.g. Dask's KilledWorker: no frames to show
        return head if len(head) <= _REASON_CHARS else head[: _REASON_CHARS - 3] + "..."
    lines = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)).splitlines()
    tail = "\n".join(lines[-_TRACEBACK_LINES:])
    if len(head) >= _REASON_CHARS:
        return head[: _REASON_CHARS - 3] + "..."
    room = _REASON_CHARS - len(head) - 1
    if len(tail) > room:
        tail = "..." + tail[-(room - 3):]
    return f"{head}\n{tail}"


def _timeout_reason(limit: float) -> str:
    return f"timed out after {limit:g} s"


def _check_timeout(timeout: float | None) -> float | None:
    if timeout is None:
        return None
    if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"timeout must be a positive number of seconds or None, got {timeout!r}")
    return float(timeout)


def _check_wait_timeout(timeout: float | None) -> float | None:
    if timeout is None:
        return None
    if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout >= 0):
        raise ValueError(f"wait timeout must be a number of seconds >= 0 or None, got {timeout!r}")
    return float(timeout)


def _died_reason(exitcode: int | None) -> str:
    """``"worker process died (exit code -9, SIGKILL)"`` or ``"... (exit code 3)"``."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"worker process died (exit code {exitcode}, {name})"
    return f"worker process died (exit code {exitcode})"


class Executor(ABC):
    """Runs the driver's tasks; at most ``capacity`` at once (see the module docstring)."""

    kind: str = ""
    workers: int = 1

    @abstractmethod
    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None,
               **kwargs: Any) -> None:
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
            raise ExecutorFull(f"{self.kind} executor is full ({self.in_flight} of {self.capacity} "
                               f"in flight); wait() for a slot before submitting task {key}")
        return _check_timeout(timeout)

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.shutdown(cancel=True)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} workers={self.workers} in_flight={self.in_flight}>"


# --------------------------------------------------------------------------- serial

class SerialExecutor(Executor):
    """One task at a time, run in the calling thread at :meth:`wait`; time-outs after the fact."""

    kind = "serial"

    def __init__(self) -> None:
        self.workers = 1
        self._queued: tuple | None = None
        self._ready: list[TaskOutcome] = []
        self._closed = False

    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None,
               **kwargs: Any) -> None:
        limit = self._check_submit(key, {self._queued[0]} if self._queued else set(), timeout)
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {fn!r}")
        self._queued = (key, fn, args, kwargs, limit)

    def wait(self, timeout: float | None = None) -> list[TaskOutcome]:
        # `timeout` cannot shorten a task that runs in this thread; it is accepted
        # for the common interface.
        if self._queued is not None:
            key, fn, args, kwargs, limit = self._queued
            worker = f"serial (pid {os.getpid()})"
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
                out = TaskOutcome(key, "timeout", reason=_timeout_reason(limit)
                                  + f" (serial executor: checked after the task ended, it took "
                                  f"{out.seconds:.2f} s)", seconds=out.seconds, worker=worker)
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


# --------------------------------------------------------------------------- process

_STARTUP_GRACE = 120.0   # s a (fresh) worker may take to pick a task up, on top of its limit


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
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)   # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass   # the watchdog below still covers it
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)   # no clean-up: nothing more may reach the run folder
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
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C goes to the driver, which stops us
    try:   # keep the driver's stdout for its own output
        os.dup2(2, 1)
    except OSError:
        pass
    sys.stdout = sys.stderr
    while True:
        try:
            msg = conn.recv_bytes()
        except (EOFError, OSError):
            return   # the driver went away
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
                os._exit(1)   # the driver is gone: never start writing into its run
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
            data = pickle.dumps(("failed", "the task's return value cannot be pickled: "
                                 + format_exception(exc), reply[-1]))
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

    def __init__(self, workers: int = 1, threads_per_worker: int | None = None) -> None:
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if threads_per_worker is None:
            threads_per_worker = max(1, (os.cpu_count() or 1) // workers)
        if not (isinstance(threads_per_worker, int) and threads_per_worker >= 1):
            raise ValueError(f"threads_per_worker must be an integer >= 1, got {threads_per_worker!r}")
        self.workers = workers
        self.threads_per_worker = threads_per_worker
        self._ctx = mp.get_context("spawn")
        self._procs: list = []   # every live child, for the at-exit finalizer
        self._ready: list[TaskOutcome] = []
        self._closed = False
        # Runs before multiprocessing's own at-exit join of non-daemon children
        # (which would wait for ever on an idle worker). Workers are not daemonic so
        # trial code may start processes of its own (e.g. DataLoader workers).
        self._finalizer = mpu.Finalize(self, _kill_processes, args=(self._procs,), exitpriority=10)
        self._slots = [self._start_worker(i + 1) for i in range(workers)]

    def _start_worker(self, index: int) -> _Slot:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, os.getpid()),
                                 name=f"vprsearch-process-{index}")
        env = {v: str(self.threads_per_worker) for v in THREAD_ENV_VARS}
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

    def submit(self, key: int, fn: Callable, *args: Any, timeout: float | None = None,
               **kwargs: Any) -> None:
        limit = self._check_submit(key, {s.task.key for s in self._slots if s.task}, timeout)
        try:
            data = pickle.dumps((key, fn, args, kwargs))
        except Exception as exc:  # noqa: BLE001 - lambdas, local functions, open files ...
            raise TypeError(f"process executor: task {key}: fn and its arguments must be picklable "
                            f"(module-level functions, plain data); {fn!r}: "
                            f"{type(exc).__name__}: {exc}") from exc
        slot = next(s for s in self._slots if s.task is None)
        for attempt in (0, 1):   # a worker that died while idle is replaced, once
            if not slot.proc.is_alive():
                slot = self._replace(slot)
            try:
                slot.conn.send_bytes(data)
                break
            except OSError:   # BrokenPipeError: it died just now
                if attempt:
                    raise ExecutorError(f"process executor: cannot send task {key} to a fresh "
                                        f"worker {slot.name}") from None
                _kill_processes([slot.proc])
        slot.task = _Task(key, limit, sent=time.monotonic())

    def _finish(self, slot: _Slot, status: str, value: Any = None, reason: str | None = None,
                seconds: float | None = None) -> None:
        task = slot.task
        if seconds is None:   # time-out, death: the driver's clock
            seconds = time.monotonic() - (task.started if task.started is not None else task.sent)
        self._ready.append(TaskOutcome(task.key, status, value=value, reason=reason,
                                       seconds=seconds, worker=slot.name))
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
                self._finish(slot, "failed", reason="cannot load the task's result in the driver: "
                             + format_exception(exc))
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
            self._collect(s)   # a reply that came in just in time still counts
            if s.task is not None:
                extra = "" if s.task.started is not None else " (the worker had not started the task)"
                self._finish(s, "timeout", reason=_timeout_reason(s.task.limit) + extra)
                self._replace(s)

    def wait(self, timeout: float | None = None) -> list[TaskOutcome]:
        timeout = _check_wait_timeout(timeout)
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
            for s in self._slots:   # ask politely; the kill below reaps stragglers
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


# --------------------------------------------------------------------------- dask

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
            except Exception as exc:  # noqa: BLE001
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

        timeout = _check_wait_timeout(timeout)
        end = None if timeout is None else time.monotonic() + timeout
        while not self._ready and self._futures:
            now = time.monotonic()
            for key, (fut, _start, deadline, limit) in list(self._futures.items()):
                if deadline is not None and now >= deadline and not fut.done():
                    # Dask cannot stop a running task: stop waiting and cancel; the
                    # worker may still finish it in the background.
                    fut.cancel()
                    _, start, _, _ = self._futures.pop(key)
                    self._ready.append(TaskOutcome(key, "timeout", reason=_timeout_reason(limit),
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
            except Exception:  # noqa: BLE001 - FuturesCancelledError: handled per future below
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


# --------------------------------------------------------------------------- factory

def make_executor(kind: str, workers: int = 1, *, scheduler: str | None = None,
                  threads_per_worker: int | None = None) -> Executor:
    """An executor by name: ``"serial"``, ``"process"`` or ``"dask"`` (see the module docstring).

    ``scheduler`` (dask only): an existing cluster's ``tcp://HOST:PORT``; without it a
    private LocalCluster on 127.0.0.1. ``threads_per_worker``: BLAS/torch threads per
    worker (process, private dask cluster); default ``max(1, os.cpu_count() // workers)``.
    """
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"executor kind must be one of {', '.join(EXECUTOR_KINDS)}; got {kind!r}")
    if kind != "dask" and scheduler is not None:
        raise ValueError(f"scheduler={scheduler!r} is only for the dask executor, not {kind!r}")
    if kind == "serial":
        if workers != 1:
            raise ValueError(f"the serial executor has exactly 1 worker, got workers={workers!r}")
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers, threads_per_worker=threads_per_worker)
    return DaskExecutor(workers, scheduler=scheduler, threads_per_worker=threads_per_worker)
