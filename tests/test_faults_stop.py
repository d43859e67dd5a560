"""An interrupted run stops in bounded time: its finish hooks are skipped with a line saying
so (``vprsearch plot`` draws them later), and a final leaderboard that would take too long
is left as the last rewrite with a line; an uninterrupted run does both. The 10^5-trial
figures are measured by ``benchmarks/stop_time.py``."""

from __future__ import annotations

import json
import logging
import sqlite3

import pytest

import vprsearch.study.board as board
from vprsearch.space.core import Space
from vprsearch.study import Study, register_finish_hook

SPACE = Space.from_dict(
    {"name": "sph", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": -5, "high": 5}}}
)
CALLS: list[int] = []
register_finish_hook("test-stop-recorder", lambda lb, run_dir: CALLS.append(len(lb["trials"])))


def square(params: dict) -> float:
    return params["x"] ** 2


def events(run) -> list[str]:
    con = sqlite3.connect(str(run / "journal.sqlite"))
    try:
        return [r[0] for r in con.execute("SELECT kind FROM events WHERE trial IS NULL ORDER BY id")]
    finally:
        con.close()


def make(run, budget: int) -> Study:
    return Study(
        SPACE, "random", budget=budget, seed=0, objective=square, run_dir=run, plots=False,
        finish_hooks=["test-stop-recorder"],
    )  # fmt: skip


def interrupt_at(n: int):
    def cb(trial) -> None:
        if trial.number == n:
            raise KeyboardInterrupt

    return cb


def test_an_uninterrupted_run_writes_its_leaderboard_and_runs_its_hooks(tmp_path):
    CALLS.clear()
    make(tmp_path / "r", 30).run()
    assert CALLS == [30]
    assert json.loads((tmp_path / "r" / "leaderboard.json").read_text())["counts"]["ok"] == 30


def test_an_interrupted_run_skips_its_hooks_with_a_line(tmp_path, caplog):
    CALLS.clear()
    st = make(tmp_path / "r", 200)
    st.callbacks.append(interrupt_at(39))
    with caplog.at_level(logging.WARNING, logger="vprsearch.study"), pytest.raises(KeyboardInterrupt):
        st.run()
    assert CALLS == []
    assert "finish hooks test-stop-recorder not run (the run was interrupted)" in caplog.text
    assert f"vprsearch plot {tmp_path / 'r'}" in caplog.text
    assert "hooks_skipped" in events(tmp_path / "r")
    # cheap to rewrite: the leaderboard is fresh (every finished trial listed)
    assert json.loads((tmp_path / "r" / "leaderboard.json").read_text())["counts"]["ok"] == 40


def test_an_interrupted_run_whose_leaderboard_would_take_too_long_leaves_it_with_a_line(tmp_path, caplog, monkeypatch):
    st = make(tmp_path / "r", 200)
    st.callbacks.append(interrupt_at(39))
    monkeypatch.setattr(board, "STOP_BOARD_SECONDS", -1.0)  # any rewrite is "too long"
    with caplog.at_level(logging.WARNING, logger="vprsearch.study"), pytest.raises(KeyboardInterrupt):
        st.run()
    assert "leaderboard.json not rewritten (the run was interrupted" in caplog.text
    assert f"--resume {tmp_path / 'r'}" in caplog.text
    assert "leaderboard_skipped" in events(tmp_path / "r")
    listed = json.loads((tmp_path / "r" / "leaderboard.json").read_text())["counts"]["ok"]
    assert listed == st.board._listed < 40  # the last periodic rewrite, as the line says
    monkeypatch.undo()
    resumed = Study(
        SPACE, "random", budget=200, seed=0, objective=square, run_dir=tmp_path / "r", resume=True, plots=False
    )
    resumed.run()  # the resume brings it up to date
    assert json.loads((tmp_path / "r" / "leaderboard.json").read_text())["counts"]["ok"] == 200
