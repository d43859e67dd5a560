"""Tests of vprsearch.executors: serial, process pool, Dask (marked ``dask``).

Task functions live in tests/executor_tasks.py so spawned workers can import them.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback

import executor_tasks as T
import pytest

from vprsearch.executors import make_executor
from vprsearch.executors.base import ExecutorError, ExecutorFull, TaskOutcome, format_exception
from vprsearch.executors.process import ProcessExecutor
from vprsearch.executors.serial import SerialExecutor


def drain(ex, limit: float = 30.0) -> dict[int, TaskOutcome]:
    """Wait until nothing is in flight; outcomes by key."""
    out: dict[int, TaskOutcome] = {}
    end = time.monotonic() + limit
    while ex.in_flight:
        assert time.monotonic() < end, "tasks did not finish"
        for o in ex.wait(timeout=limit):
            assert o.key not in out
            out[o.key] = o
    return out


def pid_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


# --------------------------------------------------------------------------- shared


def test_format_exception_head_excerpt_and_limits():
    try:
        T.boom("bad input 42")
    except ValueError as exc:
        r = format_exception(exc)
    assert r.splitlines()[0] == "ValueError: bad input 42"
    assert "Traceback" in r and "executor_tasks.py" in r and "in boom" in r

    def deep(n, msg):
        if n == 0:
            raise KeyError(msg)
        deep(n - 1, msg)

    try:  # a huge message: cut to 2000 characters
        deep(40, "x" * 5000)
    except KeyError as exc:
        r = format_exception(exc)
    assert len(r) <= 2000 and r.startswith("KeyError: ")
    try:  # a chained error: a traceback of more than 15 lines
        try:
            deep(3, "inner")
        except KeyError as inner:
            raise RuntimeError("short") from inner
    except RuntimeError as exc:
        r = format_exception(exc)
        full = "".join(traceback.format_exception(exc)).splitlines()
    assert len(full) > 16
    assert r.splitlines() == ["RuntimeError: short"] + full[-15:]


def test_make_executor_rejects_bad_arguments():
    with pytest.raises(ValueError, match="'threads'"):
        make_executor("threads")
    with pytest.raises(ValueError, match="workers=2"):
        make_executor("serial", 2)
    with pytest.raises(ValueError, match="only for the dask"):
        make_executor("process", 1, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ValueError, match="workers"):
        make_executor("process", 0)
    with pytest.raises(ValueError, match="tcp://HOST:PORT"):
        make_executor("dask", 1, scheduler="127.0.0.1:8786")


# --------------------------------------------------------------------------- serial


def test_serial_ok_failed_and_timeout_after_the_fact():
    ex = make_executor("serial")
    assert isinstance(ex, SerialExecutor) and ex.capacity == 1
    ex.submit(7, T.add, 2, b=5)
    assert ex.in_flight == 1
    with pytest.raises(ExecutorFull, match="task 8"):
        ex.submit(8, T.add, 1)
    [o] = ex.wait()
    assert (o.key, o.status, o.value, o.reason) == (7, "ok", 7, None)
    assert o.worker == f"serial (pid {os.getpid()})" and ex.in_flight == 0

    ex.submit(8, T.boom, "bad input 42")
    [o] = ex.wait()
    assert o.status == "failed" and o.reason.startswith("ValueError: bad input 42\n")
    assert "in boom" in o.reason

    ex.submit(9, T.nap, 0.3, timeout=0.1)
    [o] = ex.wait()
    assert o.status == "timeout" and o.value is None and o.seconds >= 0.3
    assert o.reason.startswith("timed out after 0.1 s")
    assert ex.wait() == []  # nothing in flight: at once
    ex.shutdown()
    with pytest.raises(ExecutorError, match="shut down"):
        ex.submit(10, T.add, 1)


def test_bad_timeout_is_rejected():
    with make_executor("serial") as ex:
        with pytest.raises(ValueError, match="-1"):
            ex.submit(0, T.add, 1, timeout=-1)


# --------------------------------------------------------------------------- process


def test_process_results_keys_values_and_capacity():
    with make_executor("process", 2) as ex:
        assert isinstance(ex, ProcessExecutor) and ex.capacity == 2
        ex.submit(10, T.add, 1, b=2)
        ex.submit(11, T.add, 40, 2)
        assert ex.in_flight == 2
        with pytest.raises(ExecutorFull, match="2 of 2"):
            ex.submit(12, T.add, 0)
        with pytest.raises(ValueError, match="already in flight"):
            ex.submit(10, T.add, 0)
        got = drain(ex)
        assert {k: (o.status, o.value) for k, o in got.items()} == {10: ("ok", 3), 11: ("ok", 42)}
        assert {o.worker.split(" ")[0] for o in got.values()} == {"process-1", "process-2"}
        # as slots free up, the pool takes more; in flight never exceeds capacity
        pending, seen = list(range(20, 26)), {}
        while pending or ex.in_flight:
            while pending and ex.in_flight < ex.capacity:
                k = pending.pop()
                ex.submit(k, T.add, k, 1)
            assert ex.in_flight <= ex.capacity
            seen.update({o.key: o.value for o in ex.wait()})
        assert seen == {k: k + 1 for k in range(20, 26)}


def test_process_exception_is_failed_with_traceback():
    with make_executor("process", 1) as ex:
        ex.submit(3, T.boom, "bad input 42")
        [o] = ex.wait(timeout=20)
        assert (o.key, o.status) == (3, "failed")
        assert o.reason.startswith("ValueError: bad input 42\n")
        assert "executor_tasks.py" in o.reason and "raise ValueError(message)" in o.reason
        ex.submit(4, T.add, 1, 1)  # the same worker goes on
        [o] = ex.wait(timeout=20)
        assert o.value == 2


def test_process_unpicklable_task_is_a_clear_error():
    with make_executor("process", 1) as ex:
        with pytest.raises(TypeError, match="picklable"):
            ex.submit(0, lambda: 1)
        assert ex.in_flight == 0


def test_process_timeout_kills_the_task_and_a_fresh_worker_goes_on(tmp_path):
    with make_executor("process", 1) as ex:
        ex.submit(0, T.pid, timeout=20)
        [first] = ex.wait(timeout=20)
        t0 = time.monotonic()
        path = str(tmp_path / "pid")
        ex.submit(1, T.pid_file_then_sleep, path, 60.0, timeout=0.5)
        [o] = ex.wait(timeout=20)
        elapsed = time.monotonic() - t0
        assert (o.key, o.status, o.reason) == (1, "timeout", "timed out after 0.5 s")
        assert 0.5 <= o.seconds < 3.0 and elapsed < 4.0
        killed = int(open(path).read())
        assert killed == first.value and pid_gone(killed)
        ex.submit(2, T.pid)
        [o] = ex.wait(timeout=20)
        assert o.status == "ok" and o.value != killed


@pytest.mark.parametrize(
    "task,args,reason",
    [
        (T.hard_exit, (3,), "worker process died (exit code 3)"),
        (T.sigkill_self, (), "worker process died (exit code -9, SIGKILL)"),
    ],
)
def test_process_worker_death_is_failed_and_the_pool_goes_on(task, args, reason):
    with make_executor("process", 2) as ex:
        ex.submit(0, task, *args)
        ex.submit(1, T.add, 5, 6)
        got = drain(ex)
        assert (got[0].status, got[0].reason) == ("failed", reason)
        assert (got[1].status, got[1].value) == ("ok", 11)
        ex.submit(2, T.add, 1, 2)
        ex.submit(3, T.add, 3, 4)
        got = drain(ex)
        assert [got[k].value for k in (2, 3)] == [3, 7]


def test_process_worker_keeps_module_state_between_tasks():
    with make_executor("process", 1) as ex:
        values = []
        for k in range(3):
            ex.submit(k, T.count)
            [o] = ex.wait(timeout=20)
            values.append(o.value)
        assert [c for c, _ in values] == [1, 2, 3]
        assert len({p for _, p in values}) == 1 and values[0][1] != os.getpid()


def test_process_thread_environment():
    before = os.environ.get("VPRSEARCH_THREADS")
    with make_executor("process", 1, threads_per_worker=3) as ex:
        for k, name in enumerate(["VPRSEARCH_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"]):
            ex.submit(k, T.env, name)
            [o] = ex.wait(timeout=20)
            assert (name, o.value) == (name, "3")
    assert os.environ.get("VPRSEARCH_THREADS") == before  # the driver's env is restored
    ex = ProcessExecutor(2)
    try:
        ex.submit(0, T.env, "VPRSEARCH_THREADS")
        [o] = ex.wait(timeout=20)
        assert o.value == str(max(1, os.cpu_count() // 2))
    finally:
        ex.shutdown()


def test_process_wait_timeout_returns_empty_and_shutdown_leaves_no_child():
    ex = make_executor("process", 2)
    ex.submit(0, T.nap, 30.0)
    ex.submit(1, T.pid)
    got = ex.wait(timeout=20)
    assert [o.key for o in got] == [1]
    t0 = time.monotonic()
    assert ex.wait(timeout=0.3) == []
    assert 0.25 <= time.monotonic() - t0 < 2.0
    pids = [p.pid for p in mp.active_children()]
    assert got[0].value in pids
    ex.shutdown(cancel=True)
    assert mp.active_children() == [] and all(pid_gone(p) for p in pids)
    ex.shutdown()  # twice is fine


def test_process_shutdown_without_cancel_lets_tasks_finish():
    ex = make_executor("process", 1)
    ex.submit(5, T.nap, 0.2)
    ex.shutdown(cancel=False)
    assert mp.active_children() == []
    [o] = ex.wait()
    assert (o.key, o.status, o.value) == (5, "ok", 0.2)


# --------------------------------------------------------------------------- dask


@pytest.fixture(scope="module")
def dask_ex():
    pytest.importorskip("distributed")
    ex = make_executor("dask", 2)
    yield ex
    ex.shutdown()


@pytest.mark.dask
def test_dask_local_cluster_runs_tasks(dask_ex):
    assert dask_ex.capacity == 2 and dask_ex.address.startswith("tcp://127.0.0.1:")
    dask_ex.submit(1, T.add, 1, b=2)
    dask_ex.submit(2, T.env, "VPRSEARCH_THREADS")
    got = drain(dask_ex)
    assert (got[1].status, got[1].value) == ("ok", 3)
    assert got[2].value == str(max(1, os.cpu_count() // 2))
    assert got[1].worker.startswith("tcp://127.0.0.1:")


@pytest.mark.dask
def test_dask_exception_is_failed(dask_ex):
    dask_ex.submit(3, T.boom, "bad input 42")
    [o] = dask_ex.wait(timeout=20)
    assert (o.key, o.status) == (3, "failed")
    assert o.reason.startswith("ValueError: bad input 42\n") and "executor_tasks.py" in o.reason


@pytest.mark.dask
def test_dask_dead_worker_is_failed_not_retried(dask_ex):
    dask_ex.submit(4, T.hard_exit, 3)
    [o] = dask_ex.wait(timeout=30)
    assert o.status == "failed" and o.reason.startswith("KilledWorker")
    dask_ex.submit(5, T.add, 2, 2)  # the (restarted) cluster goes on
    [o] = dask_ex.wait(timeout=30)
    assert (o.status, o.value) == ("ok", 4)


@pytest.mark.dask
def test_dask_timeout(dask_ex):
    t0 = time.monotonic()
    dask_ex.submit(6, T.nap, 1.5, timeout=0.3)
    [o] = dask_ex.wait(timeout=20)
    assert (o.key, o.status, o.reason) == (6, "timeout", "timed out after 0.3 s")
    assert time.monotonic() - t0 < 1.4 and dask_ex.in_flight == 0


@pytest.mark.dask
def test_dask_unreachable_scheduler_is_a_quick_clear_error():
    pytest.importorskip("distributed")
    t0 = time.monotonic()
    with pytest.raises(ExecutorError, match=r"cannot reach Dask scheduler at tcp://127\.0\.0\.1:1: "):
        make_executor("dask", 1, scheduler="tcp://127.0.0.1:1")
    assert time.monotonic() - t0 < 15


def test_process_worker_stdout_goes_to_the_driver_stderr(capfd):
    with make_executor("process", 1) as ex:
        ex.submit(0, T.shout, "hello-from-worker")
        [o] = ex.wait(timeout=20)
        assert o.value == "hello-from-worker"
    out, err = capfd.readouterr()
    assert "hello-from-worker" not in out and "hello-from-worker" in err
