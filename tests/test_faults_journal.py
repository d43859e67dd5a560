"""Damaged journals are refused before a resume trusts them: exit 2, one line naming the
trial or the damage, no traceback, nothing written (the contract of test_bad_inputs_cli)."""

from __future__ import annotations

import shutil
import sqlite3
import sys
from pathlib import Path

import pytest

from vprsearch.cli import main
from vprsearch.journal.files import sqlite_problem
from vprsearch.study.journal_checks import number_ranges

sys.path.insert(0, str(Path(__file__).parent))
import test_bad_inputs_cli as bad  # noqa: E402  (its snapshot: the folder byte for byte)


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    """A finished 40-trial function run (a journal of several pages)."""
    run = tmp_path_factory.mktemp("template") / "run"
    space = bad.sphere(run.parent)
    argv = ["run", "--space", space, "--optimizer", "random", "--budget", "40", "--run-dir", str(run), "--quiet"]
    assert main(argv) == 0
    return run


def _sql(run: Path, *statements: str) -> None:
    con = sqlite3.connect(str(run / "journal.sqlite"))
    for s in statements:
        con.execute(s)
    con.commit()
    con.close()


def d_garbage_page(run: Path) -> list[str]:
    # a 4 KiB page of garbage at about 20 % into the file (not the header page)
    path = run / "journal.sqlite"
    _sql(run, "PRAGMA wal_checkpoint(TRUNCATE)")  # every page in the file itself, none in the -wal
    size = path.stat().st_size
    page = 4096
    at = max(page, (size // 5) // page * page)
    with open(path, "r+b") as f:
        f.seek(at)
        f.write(bytes((i * 37 + 11) % 256 for i in range(page)))
    return ["damaged", str(path)]


def d_trials_deleted(run: Path) -> list[str]:
    _sql(run, "DELETE FROM trials WHERE number BETWEEN 10 AND 20")
    return ["trials 10-20 are missing", "11 of the numbers 0-39"]


def d_trials_deleted_at_the_top(run: Path) -> list[str]:
    # the newest rows gone, but the saved optimizer state counts them as asked
    _sql(run, "DELETE FROM trials WHERE number >= 35")
    return ["trials 35-39 are missing"]


def d_params_unknown_key(run: Path) -> list[str]:
    _sql(run, """UPDATE trials SET params='{"zz": 1}' WHERE number=7""")
    return ["trial 7", "do not match the run's space", "unknown ['zz']"]


def d_params_not_json(run: Path) -> list[str]:
    _sql(run, "UPDATE trials SET params='{oops' WHERE number=3")
    return ["trial 3", "not a JSON object"]


def d_param_out_of_range(run: Path) -> list[str]:
    _sql(run, """UPDATE trials SET params='{"x0": 99.0, "x1": 0.0, "x2": 0.0}' WHERE number=4""")
    return ["trial 4", "params['x0'] = 99.0", "allows"]


def d_value_text(run: Path) -> list[str]:
    _sql(run, "UPDATE trials SET value='abc' WHERE number=5")
    return ["trial 5", "value 'abc' is not a finite number"]


def d_ok_without_value(run: Path) -> list[str]:
    _sql(run, "UPDATE trials SET value=NULL WHERE number=6")
    return ["trial 6", "status ok without a value"]


def d_status_unknown(run: Path) -> list[str]:
    _sql(run, "UPDATE trials SET status='done' WHERE number=8")
    return ["trial 8", "status 'done'"]


def d_x_wrong_length(run: Path) -> list[str]:
    _sql(run, "UPDATE trials SET x='[0.5]' WHERE number=9")
    return ["trial 9", "not a point of [0, 1]^3"]


def d_metrics_not_object(run: Path) -> list[str]:
    _sql(run, "UPDATE trials SET metrics='[1, 2]' WHERE number=2")
    return ["trial 2", "metrics"]


def d_repeat_of_later(run: Path) -> list[str]:
    _sql(run, "UPDATE trials SET repeat_of=30 WHERE number=1")
    return ["trial 1", "repeat_of 30 is not an earlier trial"]


def d_unfinished_candidate(run: Path) -> list[str]:
    # a trial left running (the resume submits its candidate again) whose candidate is damaged
    _sql(run, "UPDATE trials SET status='running', candidate='{\"id\": 12}' WHERE number=12")
    return ["trial 12: its candidate", "is not one of this run's"]


def d_state_null(run: Path) -> list[str]:
    _sql(run, "UPDATE states SET state='null'")
    return ["optimizer state saved after", "None, not a vprsearch state"]


def d_state_without_impl_fields(run: Path) -> list[str]:
    # a JSON object with next_id that the optimizer cannot load: refused by the load, by name
    _sql(run, """UPDATE states SET state='{"name": "random", "next_id": 40}'""")
    return ["optimizer state saved after", "does not load into 'random'"]


DAMAGE = {name[2:]: fn for name, fn in dict(globals()).items() if name.startswith("d_")}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_damaged_journal_is_refused_in_one_line_and_left_as_it_was(case, tmp_path, template, capsys):
    run = tmp_path / "run"
    shutil.copytree(template, run)
    (run / "driver.lock").write_text("999999\n")  # another process's pid: a rewrite would show
    phrases = DAMAGE[case](run)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and not p.name.endswith(("-shm", "-wal"))}
    code = main(["run", "--resume", str(run), "--budget", "60", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("vprsearch: error: ") and "\n" not in err and "Traceback" not in err, err
    for phrase in phrases:
        assert phrase in err, (phrase, err)
    assert "free space" not in err  # damage is never told as a full disk
    after = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and not p.name.endswith(("-shm", "-wal"))}
    assert after == before  # refused before anything was written (the pid file included)


def test_an_intact_copy_of_the_template_resumes(tmp_path, template):
    """The control: the same copy, undamaged, resumes and runs the raised budget."""
    run = tmp_path / "run"
    shutil.copytree(template, run)
    assert main(["run", "--resume", str(run), "--budget", "45", "--quiet"]) == 0
    con = sqlite3.connect(str(run / "journal.sqlite"))
    assert con.execute("SELECT COUNT(*) FROM trials WHERE status='ok'").fetchone()[0] == 45
    con.close()


@pytest.mark.parametrize(
    ("error", "says", "never"),
    [
        (sqlite3.DatabaseError("database disk image is malformed"), "is damaged", "free space"),
        (sqlite3.DatabaseError("file is not a database"), "is damaged", "free space"),
        (sqlite3.OperationalError("database or disk is full"), "disk is full", "not a vprsearch journal"),
        (sqlite3.OperationalError("disk I/O error"), "disk I/O error", "not a vprsearch journal"),
    ],
)
def test_sqlite_errors_are_told_as_what_they_are(error, says, never):
    line = sqlite_problem(Path("R/journal.sqlite"), error)
    assert line.startswith("R/journal.sqlite: ") and says in line and never not in line


def test_number_ranges():
    assert number_ranges([3, 4, 5, 9]) == "3-5, 9"
    assert number_ranges([1]) == "1"
    assert number_ranges(list(range(0, 40, 2))).endswith("and 12 more ranges")


def test_a_journal_damaged_at_run_time_is_told_as_damage_not_a_full_disk(tmp_path, capsys, monkeypatch):
    import vprsearch.journal as journal

    real = journal.Journal.record_finish
    calls = {"n": 0}

    def record_finish(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise sqlite3.DatabaseError("database disk image is malformed")
        return real(self, *a, **k)

    monkeypatch.setattr(journal.Journal, "record_finish", record_finish)
    argv = ["run", "--space", bad.sphere(tmp_path), "--optimizer", "random", "--budget", "8"]
    assert main([*argv, "--run-dir", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert "the journal is damaged" in err and "free space" not in err and "(the run stopped)" in err
