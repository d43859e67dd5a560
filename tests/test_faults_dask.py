"""Dask faults: a scheduler that dies mid-run stops the driver with one line, its trials in
flight left unfinished; ``--resume`` runs them again and finishes with every finished row
kept. A cluster without a live worker is told within a timeout, not waited on for ever."""

from __future__ import annotations

import logging
import sqlite3
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed", reason="the dask extra is not installed")

from distributed import LocalCluster  # noqa: E402

from vprsearch.executors.base import ExecutorLost  # noqa: E402
from vprsearch.executors.dask import DaskExecutor  # noqa: E402
from vprsearch.space.core import Space  # noqa: E402
from vprsearch.study import Study  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from resume_objectives import order_sensitive  # noqa: E402

SPACE = Space.from_dict(
    {
        "name": "sph",
        "objective": {"function": "sphere"},
        "params": {"x": {"type": "float", "low": -5, "high": 5, "size": 3}},
    }
)


def cluster(workers: int = 2) -> LocalCluster:
    """A scheduler on 127.0.0.1 with thread workers in this process (quick to start and stop)."""
    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )


def rows(run: Path) -> list[tuple]:
    con = sqlite3.connect(str(run / "journal.sqlite"))
    try:
        return con.execute("SELECT number, params, status, value, seed FROM trials ORDER BY number").fetchall()
    finally:
        con.close()


def study(run: Path, address: str, resume: bool = False) -> Study:
    return Study(
        SPACE,
        "roa",
        budget=40,
        seed=1,
        objective=order_sensitive,
        workers=2,
        executor="dask",
        scheduler=address,
        run_dir=run,
        resume=resume,
        plots=False,
    )


def test_a_dead_scheduler_stops_the_run_resumably_and_the_resume_keeps_every_row(tmp_path, monkeypatch):
    monkeypatch.setenv("VPRSEARCH_TEST_SLEEP", "0.05")
    run = tmp_path / "run"
    first = cluster()
    st = study(run, first.scheduler_address)

    def kill_scheduler() -> None:
        while len(st.trials) < 8:
            time.sleep(0.02)
        first.close()

    threading.Thread(target=kill_scheduler, daemon=True).start()
    t0 = time.monotonic()
    st.run()  # no exception: a stop with a reason, as a failure limit is
    assert time.monotonic() - t0 < 30
    assert "lost the connection to the Dask scheduler" in st.stop_reason
    assert "\n" not in st.stop_reason and f"--resume {run}" in st.stop_reason
    before = rows(run)
    statuses = {r[2] for r in before}
    assert statuses <= {"ok", "running", "asked"} and "running" in statuses  # nothing failed, in flight kept
    finished = [r for r in before if r[2] == "ok"]
    second = cluster()
    try:
        resumed = study(run, second.scheduler_address, resume=True)
        resumed.run()
    finally:
        second.close()
    after = rows(run)
    assert resumed.stop_reason is None and resumed.n_evaluations == 40
    assert [r for r in after if r[0] in {f[0] for f in finished}] == finished  # every finished row kept
    assert {r[2] for r in after} == {"ok"}
    in_flight = {r[0]: r for r in before if r[2] != "ok"}
    assert all(after[n][4] == r[4] for n, r in in_flight.items())  # re-run with their own seeds


def test_no_live_worker_is_told_within_the_timeout(monkeypatch):
    empty = cluster(workers=0)
    try:
        ex = DaskExecutor(1, scheduler=empty.scheduler_address, no_worker_timeout=1.0)
        monkeypatch.setattr("vprsearch.executors.dask._WORKER_POLL", 0.2)
        ex.submit(7, order_sensitive, {"x0": 0.0})
        t0 = time.monotonic()
        with pytest.raises(ExecutorLost, match="has had no live worker for") as info:
            while time.monotonic() - t0 < 20:
                assert ex.wait(timeout=0.5) == []
        assert info.value.keys == [7] and time.monotonic() - t0 < 10
        ex.shutdown()
    finally:
        empty.close()
