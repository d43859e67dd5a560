"""The run folder's lock survives a deleted driver.lock, and a driver whose journal is taken
from under it (lease overwritten, file deleted) stops cleanly with one line, its rows kept."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from vprsearch.cli import main
from vprsearch.journal import Journal
from vprsearch.journal.lease import LeaseLost
from vprsearch.study import LOCK_FILE
from vprsearch.study.lock import DriverLock, lock_holder

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))

# the CLI in a process of its own; the space's objective is the slow, cheap order_sensitive
CLI = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from resume_objectives import function_kind_building, order_sensitive
    table, key, kind = function_kind_building(order_sensitive)
    table[key] = kind
    from vprsearch.cli import main
    sys.exit(main({argv!r}))
""")
SPHERE = "name: sph\nobjective: {function: sphere}\nparams:\n  x: {type: float, low: -5, high: 5, size: 3}\n"


def start_driver(tmp: Path, budget: int, sleep: float = 0.1) -> tuple[subprocess.Popen, Path]:
    (tmp / "space.yaml").write_text(SPHERE)
    run = tmp / "run"
    argv = ["run", "--space", str(tmp / "space.yaml"), "--optimizer", "random", "--budget", str(budget)]
    argv += ["--run-dir", str(run), "--quiet"]
    env = dict(os.environ, VPRSEARCH_TEST_SLEEP=str(sleep))
    code = CLI.format(tests=str(TESTS), argv=argv)
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stderr=subprocess.PIPE, text=True)
    return proc, run


def ok_rows(run: Path) -> list[tuple]:
    try:
        con = sqlite3.connect(f"{(run / 'journal.sqlite').as_uri()}?mode=ro", uri=True, timeout=10)
    except sqlite3.Error:
        return []
    try:
        return con.execute("SELECT number, params, value FROM trials WHERE status='ok' ORDER BY number").fetchall()
    except sqlite3.Error:  # the driver is still creating the journal
        return []
    finally:
        con.close()


def wait_for(cond, limit: float = 60.0) -> None:
    deadline = time.time() + limit
    while not cond() and time.time() < deadline:
        time.sleep(0.05)
    assert cond()


def test_deleting_driver_lock_does_not_let_a_second_driver_in(tmp_path, capsys):
    proc, run = start_driver(tmp_path, budget=20)
    try:
        wait_for(lambda: len(ok_rows(run)) >= 3)
        (run / LOCK_FILE).unlink()  # the audit's attack: the pid file is gone
        before = ok_rows(run)
        assert main(["run", "--resume", str(run), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and f"pid {proc.pid}" in err and "in use by another vprsearch driver" in err
        assert ok_rows(run)[: len(before)] == before
        assert proc.wait(timeout=120) == 0, proc.stderr.read()
    finally:
        proc.kill()
        proc.wait()
    rows = ok_rows(run)
    assert [r[0] for r in rows] == list(range(20))  # the first driver finished its run alone


@pytest.mark.parametrize("attack", ["lease_taken", "journal_deleted", "journal_replaced"])
def test_a_driver_whose_journal_is_taken_stops_cleanly(tmp_path, attack, capsys, monkeypatch):
    """The driver (the CLI, in this process) is attacked from a thread mid-run."""
    from resume_objectives import function_kind_building, order_sensitive

    monkeypatch.setitem(*function_kind_building(order_sensitive))
    monkeypatch.setenv("VPRSEARCH_TEST_SLEEP", "0.02")
    (tmp_path / "space.yaml").write_text(SPHERE)
    run = tmp_path / "run"
    jpath = run / "journal.sqlite"
    kept: list = []

    def attack_now() -> None:
        wait_for(lambda: len(ok_rows(run)) >= 5)
        if attack == "lease_taken":
            con = sqlite3.connect(str(jpath), timeout=10)
            lease = json.dumps({"pid": 4242, "start": 1, "token": "someone-else"})
            con.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('driver', ?)", (lease,))
            con.commit()
            con.close()
            kept.extend(ok_rows(run))
        elif attack == "journal_deleted":
            jpath.unlink()
        else:
            moved = run / "journal-old.sqlite"
            shutil.copyfile(jpath, moved)
            os.replace(moved, jpath)  # a copy in its place: another file

    attacker = threading.Thread(target=attack_now, daemon=True)
    attacker.start()
    argv = ["run", "--space", str(tmp_path / "space.yaml"), "--optimizer", "random", "--budget", "5000"]
    code = main([*argv, "--run-dir", str(run), "--quiet"])
    attacker.join(10)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("vprsearch: error: ") and "\n" not in err and "Traceback" not in err, err
    assert f"pid {os.getpid()}" in err and "stopped without writing more" in err
    expected = {
        "lease_taken": "was taken over by pid 4242",
        "journal_deleted": "was deleted or moved away",
        "journal_replaced": "was replaced by another file",
    }[attack]
    assert expected in err, err
    if attack == "lease_taken":
        after = ok_rows(run)
        assert after[: len(kept)] == kept and len(after) < 5000  # its committed rows are all there


def test_lease_check_rolls_back_the_batch(tmp_path):
    """In-process: a lost lease rolls the open batch back (nothing half-written)."""
    path = tmp_path / "j.sqlite"
    with Journal(path, create=True) as j:
        j.claim({"pid": 1, "start": None, "token": "mine"})
        j.batch(True)
        j.record_ask(0, {"params": {"x": 1}, "x": [0.5]}, "k", 7)
        other = sqlite3.connect(str(path), timeout=10)
        other.execute("""UPDATE meta SET value='{"pid": 2, "token": "theirs"}' WHERE key='driver'""")
        other.commit()
        with pytest.raises(LeaseLost, match="taken over by pid 2"):
            j.flush()
        assert other.execute("SELECT COUNT(*) FROM trials").fetchone()[0] == 0
        other.close()


def test_lock_holder_reads_the_lease_then_the_pid_file(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    assert lock_holder(run) == "unknown"
    (run / LOCK_FILE).write_text("123\n")
    assert lock_holder(run) == "123"
    with Journal(run / "journal.sqlite", create=True) as j:
        j.claim({"pid": 456, "start": None, "token": "t"})
    assert lock_holder(run) == "456"
    first = DriverLock(run).acquire()
    try:
        with pytest.raises(Exception, match="in use by another vprsearch driver"):
            DriverLock(run).acquire()
    finally:
        first.release()
    DriverLock(run).acquire().release()  # free again once released
