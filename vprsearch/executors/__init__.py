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
    address answers as a Dask scheduler within an overall time limit. A scheduler
    that goes away, or a cluster left without a live worker for
    ``no_worker_timeout`` seconds, raises :class:`ExecutorLost` from ``submit`` or
    ``wait`` (one line, with the tasks in flight, which get no outcome): the driver
    stops, leaves them unfinished, and a resume runs them again.

Capacity: every executor runs at most ``capacity`` (= ``workers``) tasks at once
and *refuses* a submit beyond that (:class:`ExecutorFull`), instead of queueing
it, so a task's time limit always counts from its real start and the driver's
view of what runs is exact. The driver keeps ``in_flight < capacity`` before
submitting. :meth:`Executor.wait` with nothing in flight returns ``[]`` at once.

The package's modules: :mod:`~vprsearch.executors.base` (the interface, the
outcome, the errors), :mod:`~vprsearch.executors.serial`,
:mod:`~vprsearch.executors.process`, :mod:`~vprsearch.executors.dask` and
:mod:`~vprsearch.executors.dask_probe` (the scheduler probe); and
:func:`make_executor` here. Nothing here imports torch (the driver stays light);
dask is imported only by the dask executor, when one is made.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from .base import (
    EXECUTOR_KINDS,
    THREAD_ENV_VARS,
    Executor,
    ExecutorError,
    ExecutorFull,
    ExecutorLost,
    TaskOutcome,
    format_exception,
)
from .dask import DaskExecutor
from .dask_probe import probe_scheduler
from .process import ProcessExecutor
from .serial import SerialExecutor

__all__ = [
    "EXECUTOR_KINDS",
    "THREAD_ENV_VARS",
    "DaskExecutor",
    "Executor",
    "ExecutorError",
    "ExecutorFull",
    "ExecutorLost",
    "ProcessExecutor",
    "SerialExecutor",
    "TaskOutcome",
    "format_exception",
    "make_executor",
    "probe_scheduler",
]


def make_executor(
    kind: str,
    workers: int = 1,
    *,
    scheduler: str | None = None,
    threads_per_worker: int | None = None,
    worker_env: Sequence[Mapping[str, str]] | None = None,
    gpu_resource: bool = False,
) -> Executor:
    """An executor by name: ``"serial"``, ``"process"`` or ``"dask"`` (see the module docstring).

    ``scheduler`` (dask only): an existing cluster's ``tcp://HOST:PORT``; without it a
    private LocalCluster on 127.0.0.1. ``threads_per_worker``: BLAS/torch threads per
    worker (process, private dask cluster); default ``max(1, os.cpu_count() // workers)``.
    ``worker_env``: one dict of extra variables per worker, set before it starts
    (its GPU, ``CUDA_VISIBLE_DEVICES``; process and private dask cluster).
    ``gpu_resource`` (dask): every task asks for ``resources={"GPU": 1}``.
    """
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"executor kind must be one of {', '.join(EXECUTOR_KINDS)}; got {kind!r}")
    if kind != "dask" and scheduler is not None:
        raise ValueError(f"scheduler={scheduler!r} is only for the dask executor, not {kind!r}")
    if kind == "serial" and worker_env is not None:
        raise ValueError("worker_env is for the process and dask executors (serial runs in the driver)")
    if kind != "dask" and gpu_resource:
        raise ValueError(f"gpu_resource is only for the dask executor, not {kind!r}")
    if kind == "serial":
        if workers != 1:
            raise ValueError(f"the serial executor has exactly 1 worker, got workers={workers!r}")
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers, threads_per_worker=threads_per_worker, worker_env=worker_env)
    return DaskExecutor(
        workers,
        scheduler=scheduler,
        threads_per_worker=threads_per_worker,
        worker_env=worker_env,
        gpu_resource=gpu_resource,
    )
