"""One driver per run folder, SIGTERM as SIGINT, workers that die with the driver, SystemExit."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from vprsearch.cli import main
from vprsearch.journal import Journal, JournalError
from vprsearch.space.core import Space
from vprsearch.study import LOCK_FILE, Study

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
sys.path.insert(0, str(TESTS))

HOLDER = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from resume_objectives import {objective}
    from vprsearch.space.core import Space
    from vprsearch.study import Study
    space = Space.from_dict({{"name": "sph", "objective": {{"function": "sphere"}},
        "params": {{"x": {{"type": "float", "low": -5, "high": 5, "size": 3}}}}}})
    Study(space, "random", budget={budget}, seed=1, objective={objective}, workers=2,
          executor="process", run_dir={run!r}, plots=False).run()
""")

# the CLI in a process of its own, with the space's objective replaced by a slow one
# (serial executor: the objective runs in the driver, where the patch applies)
SLOW_CLI = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from resume_objectives import function_kind_building, order_sensitive
    table, key, kind = function_kind_building(order_sensitive)
    table[key] = kind
    from vprsearch.cli import main
    sys.exit(main({argv!r}))
""")


def ok_rows(run: Path) -> list[tuple]:
    con = sqlite3.connect(str(run / "journal.sqlite"), timeout=10)
    try:
        return con.execute("SELECT number, params, value FROM trials WHERE status='ok' ORDER BY number").fetchall()
    except sqlite3.OperationalError:  # the driver is still creating the journal
        return []
    finally:
        con.close()


def wait_for(cond, limit: float = 60.0) -> None:
    deadline = time.time() + limit
    while not cond() and time.time() < deadline:
        time.sleep(0.05)
    assert cond()


def test_second_driver_on_a_live_run_is_refused_with_the_pid(tmp_path, capsys):
    run = tmp_path / "run"
    env = dict(os.environ, VPRSEARCH_TEST_SLEEP="0.2")
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER.format(tests=str(TESTS), objective="order_sensitive", budget=30, run=str(run))],
        env=env,
    )
    try:
        wait_for(lambda: (run / "journal.sqlite").exists() and len(ok_rows(run)) >= 2)
        assert (run / LOCK_FILE).read_text().strip() == str(proc.pid)
        before = ok_rows(run)
        assert main(["run", "--resume", str(run), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and f"pid {proc.pid}" in err and str(run) in err
        assert ok_rows(run)[: len(before)] == before  # nothing of the live run was touched
        assert proc.wait(timeout=120) == 0
    finally:
        proc.kill()
    assert len(ok_rows(run)) == 30
    # the lock went with its driver: the run can be resumed now
    assert main(["run", "--resume", str(run), "--quiet"]) == 0


def test_record_finish_of_a_missing_row_is_an_error(tmp_path):
    with Journal(tmp_path / "j.sqlite", create=True) as j:
        j.record_ask(0, {"params": {"x": 1}, "x": [0.5]}, "k", 7)
        with pytest.raises(JournalError, match="trial 5 updated 0 rows"):
            j.record_finish({"number": 5, "status": "ok", "value": 1.0}, {"s": 1}, 1)
        assert j.latest_state() is None  # the failed finish was rolled back whole


def test_sigterm_stops_cleanly_with_a_fresh_leaderboard_and_the_resume_hint(tmp_path):
    space = tmp_path / "sphere.yaml"
    space.write_text(
        "name: sph\nobjective: {function: sphere}\nparams:\n  x: {type: float, low: -5, high: 5, size: 3}\n"
    )
    run = tmp_path / "run"
    argv = ["run", "--space", str(space), "--optimizer", "random", "--budget", "200", "--run-dir", str(run), "--quiet"]
    env = dict(os.environ, VPRSEARCH_TEST_SLEEP="0.1")
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW_CLI.format(tests=str(TESTS), argv=argv)], env=env, stderr=subprocess.PIPE, text=True
    )
    wait_for(lambda: (run / "journal.sqlite").exists() and len(ok_rows(run)) >= 5)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 143
    assert f"resume with --resume {run}" in err and "SIGTERM" in err and "Traceback" not in err
    board = json.loads((run / "leaderboard.json").read_text())
    assert board["counts"]["ok"] == len(ok_rows(run)) >= 5  # written after the last finish
    assert main(["run", "--resume", str(run), "--budget", "20", "--quiet"]) == 2  # cannot lower
    assert main(["run", "--resume", str(run), "--quiet"]) == 0
    assert json.loads((run / "leaderboard.json").read_text())["counts"]["ok"] == 200


def test_workers_die_with_a_killed_driver_and_write_nothing_after(tmp_path):
    run = tmp_path / "run"
    log = tmp_path / "pids.log"
    env = dict(os.environ, VPRSEARCH_TEST_LOG=str(log))
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER.format(tests=str(TESTS), objective="slow_writer", budget=4, run=str(run))],
        env=env,
    )
    wait_for(lambda: log.exists() and len(log.read_text().split()) >= 2)
    workers = [int(p) for p in log.read_text().split()]
    os.kill(proc.pid, signal.SIGKILL)  # the driver only: its workers are mid-trial
    proc.wait()
    for pid in workers:
        wait_for(lambda: not _alive(pid), limit=10)  # noqa: B023  (called at once, inside this iteration)
    time.sleep(3.5)  # past the moment the trials would have written
    assert list(run.glob("trials/*/model.vprs")) == []


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"  # a zombie is dead
    except FileNotFoundError:
        return False


def test_system_exit_in_a_serial_objective_is_a_failed_trial(tmp_path):
    from resume_objectives import exits

    space = Space.from_dict(
        {"name": "ex", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": 0, "high": 1}}}
    )
    study = Study(space, "random", budget=8, seed=2, objective=exits, run_dir=tmp_path / "run", plots=False)
    study.run()
    statuses = {t.status for t in study.history}
    failed = [t for t in study.history if t.status == "failed"]
    assert study.n_evaluations == 8 and statuses <= {"ok", "failed"} and failed
    assert all(t.reason.startswith("SystemExit: 3") for t in failed)
    con = sqlite3.connect(str(tmp_path / "run" / "journal.sqlite"))
    assert con.execute("SELECT COUNT(*) FROM trials WHERE status IN ('asked','running')").fetchone()[0] == 0
    con.close()


def test_leaderboard_json_mode_follows_the_umask(tmp_path):
    from vprsearch.leaderboard.file import write_leaderboard

    old = os.umask(0o022)
    try:
        write_leaderboard({"a": 1}, tmp_path / "a.json")
        os.umask(0o077)
        write_leaderboard({"a": 1}, tmp_path / "b.json")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "b.json").stat().st_mode & 0o777 == 0o600
