"""Resume keeps the parameter order: SIGKILL, then resume, equals an uninterrupted run, row by row.

The journal stored the space with sorted keys once, so a resumed optimizer decoded
its unit-cube dimensions into other parameters. Every shipped model space (a
cheap stand-in objective; the space, journal and resume path are the real ones)
and a 12-d function space (``x10`` sorts before ``x2``; the real CLI end to end)
is killed mid-run and resumed, and every row's parameters and values must equal
those of a run that was never interrupted.
"""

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

from vprsearch.journal import read_meta
from vprsearch.space.core import Space
from vprsearch.study import Study, run_space

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
VPRSEARCH = [sys.executable, "-m", "vprsearch.cli"]

SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from resume_objectives import order_sensitive
    from vprsearch.journal import read_meta
    from vprsearch.space.core import Space
    from vprsearch.study import Study, run_space
    run = {run!r}
    if {resume}:   # what `vprsearch run --resume` does: the space from the journal
        space = run_space(run, read_meta(run + "/journal.sqlite"))
    else:
        space = Space.from_yaml({space!r})
    Study(space, "roa", budget={budget}, seed=5, objective=order_sensitive, workers=2,
          executor="process", run_dir=run, resume={resume}, plots=False).run()
""")


def rows(run: Path) -> list[tuple]:
    """Every trial row: number, params (in order), value, status, repeat_of."""
    board = json.loads((run / "leaderboard.json").read_text())
    return sorted(
        (t["number"], list(t["params"].items()), t["value"], t["status"], t["repeat_of"]) for t in board["trials"]
    )


def finished(run: Path) -> int:
    try:
        con = sqlite3.connect(str(run / "journal.sqlite"), timeout=5)
        try:
            return con.execute("SELECT COUNT(*) FROM trials WHERE status='ok'").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def kill_when(proc: subprocess.Popen, run: Path, n: int, limit: float = 120) -> int:
    """SIGKILL the process group once ``n`` trials finished; the count at the kill."""
    deadline = time.time() + limit
    while finished(run) < n and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return finished(run)


@pytest.mark.parametrize("space_file", ["forestsnet.yaml", "capsnet.yaml"])
def test_model_space_sigkill_resume_equals_uninterrupted(tmp_path, space_file):
    path = str(ROOT / "search_spaces" / space_file)
    budget = 16
    env = dict(os.environ, VPRSEARCH_TEST_SLEEP="0.15")

    def script(run: Path, resume: bool) -> str:
        return SCRIPT.format(tests=str(TESTS), run=str(run), resume=resume, space=path, budget=budget)

    ref = tmp_path / "ref"
    subprocess.run([sys.executable, "-c", script(ref, False)], env=env, check=True, timeout=300)
    run = tmp_path / "crash"
    proc = subprocess.Popen([sys.executable, "-c", script(run, False)], env=env, start_new_session=True)
    at_kill = kill_when(proc, run, 6)
    assert 4 <= at_kill < budget
    # the space the resume decodes with is the file's, parameter for parameter
    assert run_space(run, read_meta(run / "journal.sqlite")).names == Space.from_yaml(path).names
    subprocess.run([sys.executable, "-c", script(run, True)], env=env, check=True, timeout=300)
    assert rows(run) == rows(ref)
    assert len(rows(run)) >= budget


def test_function_space_12d_cli_sigkill_resume_equals_uninterrupted(tmp_path):
    space = tmp_path / "sphere12.yaml"
    space.write_text(
        "name: sphere12\nobjective: {function: sphere}\nparams:\n  x: {type: float, low: -5, high: 5, size: 12}\n"
    )
    assert Space.from_yaml(space).names[2] == "x2"  # x10 would sort before it
    argv = ["run", "--space", str(space), "--optimizer", "roa", "--budget", "500", "--seed", "3", "--quiet"]
    ref, run = tmp_path / "ref", tmp_path / "crash"
    subprocess.run(VPRSEARCH + argv + ["--run-dir", str(ref)], check=True, timeout=300, capture_output=True)
    proc = subprocess.Popen(
        VPRSEARCH + argv + ["--run-dir", str(run)],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    at_kill = kill_when(proc, run, 120)
    assert 60 <= at_kill < 480
    done = subprocess.run(
        VPRSEARCH + ["run", "--resume", str(run), "--quiet"], timeout=300, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert rows(run) == rows(ref)


def test_fingerprint_covers_order_and_legacy_journal_order_comes_from_space_yaml(tmp_path):
    a = Space.from_dict(
        {
            "name": "s",
            "objective": {"function": "sphere"},
            "params": {"b": {"type": "float", "low": 0, "high": 1}, "a": {"type": "float", "low": 0, "high": 1}},
        }
    )
    b = a.reordered(["a", "b"])
    assert a.fingerprint() != b.fingerprint() and b.names == ["a", "b"]
    assert a.differences(b) == ["parameter order: ['b', 'a'] -> ['a', 'b']"]
    study = Study(a, "random", budget=2, run_dir=tmp_path / "run", plots=False)
    study.run()
    meta = read_meta(tmp_path / "run" / "journal.sqlite")
    assert meta["param_order"] == ["b", "a"] and list(meta["space"]["params"]) == ["b", "a"]
    # a journal written before param_order, with sorted keys: space.yaml has the order
    legacy = dict(meta, space=json.loads(json.dumps(meta["space"], sort_keys=True)))
    legacy.pop("param_order")
    assert list(legacy["space"]["params"]) == ["a", "b"]
    assert run_space(tmp_path / "run", legacy).names == ["b", "a"]
