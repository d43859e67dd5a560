"""Bad input to `vprsearch run`: exit 2, one line naming the key/flag/path, no traceback, nothing written.

Each case builds its inputs in a temporary folder and returns the command line,
the phrases its error must contain and the folder that must stay as it was
(absent for a new run; byte for byte the same for a resume).
"""

from __future__ import annotations

import errno
import http.server
import os
import shutil
import socket
import sqlite3
import threading
from pathlib import Path

import pytest

from vprsearch import cli
from vprsearch.cli import main

ROOT = Path(__file__).resolve().parents[1]
FORESTSNET = ROOT / "search_spaces" / "forestsnet.yaml"
SPHERE = "name: sph\nobjective: {function: sphere}\nparams:\n  x: {type: float, low: -5, high: 5, size: 3}\n"
IS_ROOT = os.geteuid() == 0


def sphere(tmp: Path, text: str = SPHERE) -> str:
    f = tmp / "space.yaml"
    f.write_text(text)
    return str(f)


def new_run(tmp: Path, *flags: str, space: str | None = None) -> list[str]:
    return ["run", "--space", space or sphere(tmp), "--run-dir", str(tmp / "run"), *flags]


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    """A small finished function run; resume cases work on copies of it."""
    run = tmp_path_factory.mktemp("template") / "run"
    assert (
        main(
            [
                "run",
                "--space",
                sphere(run.parent),
                "--optimizer",
                "random",
                "--budget",
                "5",
                "--run-dir",
                str(run),
                "--quiet",
            ]
        )
        == 0
    )
    return run


def copy_run(tmp: Path, template: Path) -> Path:
    run = tmp / "run"
    shutil.copytree(template, run)
    return run


def edit_meta(run: Path, sql: str) -> None:
    con = sqlite3.connect(str(run / "journal.sqlite"))
    con.execute(sql)
    con.commit()
    con.close()


def serve(kind: str) -> str:
    """A local server that is not a Dask scheduler: ``http`` or ``silent`` (accepts, says nothing)."""
    if kind == "http":
        srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        return f"tcp://127.0.0.1:{srv.server_address[1]}"
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(8)
    held: list = []
    threading.Thread(target=lambda: [held.append(sock.accept()) for _ in range(8)], daemon=True).start()
    return f"tcp://127.0.0.1:{sock.getsockname()[1]}"


# ------------------------------------------------------------------ the cases
def c_timeout_nan(tmp, tpl):
    return new_run(tmp, "--trial-timeout", "nan"), ["--trial-timeout", "nan"], tmp / "run"


def c_timeout_inf(tmp, tpl):
    return new_run(tmp, "--trial-timeout", "inf"), ["--trial-timeout", "inf"], tmp / "run"


def c_timeout_zero(tmp, tpl):
    return new_run(tmp, "--trial-timeout", "0"), ["--trial-timeout", "> 0"], tmp / "run"


def c_threads_zero(tmp, tpl):
    return new_run(tmp, "--threads", "0"), ["--threads must be >= 1"], tmp / "run"


def c_seed_negative(tmp, tpl):
    return new_run(tmp, "--seed", "-1"), ["--seed must be", "-1"], tmp / "run"


def c_run_dir_is_a_file(tmp, tpl):
    (tmp / "run").write_text("not a folder")
    return new_run(tmp), ["--run-dir", str(tmp / "run"), "is a file"], tmp / "run"


def c_run_dir_under_a_file(tmp, tpl):
    (tmp / "file").write_text("x")
    argv = ["run", "--space", sphere(tmp), "--run-dir", str(tmp / "file" / "run")]
    return argv, [str(tmp / "file"), "not a writable folder"], tmp / "file"


def c_foreign_database(tmp, tpl):
    run = tmp / "run"
    run.mkdir()
    con = sqlite3.connect(str(run / "journal.sqlite"))
    con.execute("CREATE TABLE people (name TEXT)")
    con.commit()
    con.close()
    return ["run", "--resume", str(run)], [str(run / "journal.sqlite"), "not a vprsearch journal"], run


def c_journal_not_sqlite(tmp, tpl):
    run = tmp / "run"
    run.mkdir()
    (run / "journal.sqlite").write_bytes(b"hello, not a database" * 50)
    return ["run", "--resume", str(run)], [str(run / "journal.sqlite"), "journal"], run


def c_meta_not_json(tmp, tpl):
    run = copy_run(tmp, tpl)
    edit_meta(run, "UPDATE meta SET value='{not json' WHERE key='space'")
    return ["run", "--resume", str(run)], ["meta 'space' is not JSON", str(run)], run


def c_meta_missing(tmp, tpl):
    run = copy_run(tmp, tpl)
    edit_meta(run, "DELETE FROM meta WHERE key IN ('space', 'seed')")
    return ["run", "--resume", str(run)], ["lacks ['space', 'seed']", str(run)], run


def c_meta_wrong_type(tmp, tpl):
    run = copy_run(tmp, tpl)
    edit_meta(run, "UPDATE meta SET value='\"seven\"' WHERE key='seed'")
    return ["run", "--resume", str(run)], ["meta 'seed'", "not int"], run


def c_resume_no_journal(tmp, tpl):
    (tmp / "run").mkdir()
    return ["run", "--resume", str(tmp / "run")], ["no journal here", str(tmp / "run")], tmp / "run"


def c_resume_missing_folder(tmp, tpl):
    return ["run", "--resume", str(tmp / "run")], ["--resume", "no such folder"], tmp / "run"


def c_resume_with_seed(tmp, tpl):
    run = copy_run(tmp, tpl)
    return ["run", "--resume", str(run), "--seed", "3"], ["--seed", "cannot change it"], run


def c_resume_with_optimizer(tmp, tpl):
    run = copy_run(tmp, tpl)
    return ["run", "--resume", str(run), "--optimizer", "sobol"], ["--optimizer"], run


def c_resume_with_opt(tmp, tpl):
    run = copy_run(tmp, tpl)
    return ["run", "--resume", str(run), "--opt", "a=1"], ["--opt"], run


def c_resume_with_run_dir(tmp, tpl):
    run = copy_run(tmp, tpl)
    return ["run", "--resume", str(run), "--run-dir", str(tmp / "x")], ["--run-dir"], run


def c_resume_with_set(tmp, tpl):
    run = copy_run(tmp, tpl)
    return ["run", "--resume", str(run), "--set", "x0=1"], ["--set"], run


def c_resume_lower_budget(tmp, tpl):
    run = copy_run(tmp, tpl)
    return ["run", "--resume", str(run), "--budget", "2"], ["--budget 2", "budget 5"], run


def c_unknown_fixed_key(tmp, tpl):
    f = tmp / "bad.yaml"
    text = FORESTSNET.read_text()
    assert "fixed: {" in text  # the case must really add the key, or a real run would start
    f.write_text(text.replace("fixed: {", "fixed: {colour: red, ", 1))
    return new_run(tmp, space=str(f)), [str(f), "fixed.colour", "unknown setting"], tmp / "run"


def c_unknown_set_key(tmp, tpl):
    return (
        new_run(tmp, "--set", "colour=red", space=str(FORESTSNET)),
        ["--set colour=red", "unknown setting for model forestsnet"],
        tmp / "run",
    )


def c_bad_set_type(tmp, tpl):
    return (
        new_run(tmp, "--set", "epochs=abc", space=str(FORESTSNET)),
        ["--set epochs=abc", "must be an integer"],
        tmp / "run",
    )


def c_bad_set_value(tmp, tpl):
    return (
        new_run(tmp, "--set", "activation_binarizer=bogus", space=str(FORESTSNET)),
        ["do not build a forestsnet", "bogus"],
        tmp / "run",
    )


def c_categorical_on_function(tmp, tpl):
    f = sphere(tmp, SPHERE + "  c: {type: categorical, choices: [a, b]}\n")
    return new_run(tmp, space=f), ["params.c", "linear floats"], tmp / "run"


def c_set_on_function(tmp, tpl):
    return new_run(tmp, "--set", "x0=1"), ["--set x0=1", "takes no settings"], tmp / "run"


def c_empty_data_folder(tmp, tpl):
    (tmp / "data").mkdir()
    return (
        new_run(tmp, "--data", str(tmp / "data"), "--data-format", "sequence", space=str(FORESTSNET)),
        ["no images", str(tmp / "data")],
        tmp / "run",
    )


def c_data_folder_without_images(tmp, tpl):
    (tmp / "data" / "summer").mkdir(parents=True)
    (tmp / "data" / "summer" / "notes.txt").write_text("no pictures here")
    return (
        new_run(tmp, "--data", str(tmp / "data"), "--data-format", "sequence", space=str(FORESTSNET)),
        ["no images", str(tmp / "data")],
        tmp / "run",
    )


def c_scheduler_http(tmp, tpl):
    addr = serve("http")
    return (
        new_run(tmp, "--executor", "dask", "--scheduler", addr),
        [f"cannot reach Dask scheduler at {addr}"],
        tmp / "run",
    )


def c_scheduler_silent(tmp, tpl):
    addr = serve("silent")
    return (
        new_run(tmp, "--executor", "dask", "--scheduler", addr),
        [f"cannot reach Dask scheduler at {addr}"],
        tmp / "run",
    )


def c_scheduler_without_dask(tmp, tpl):
    return new_run(tmp, "--scheduler", "tcp://127.0.0.1:1"), ["--scheduler needs --executor dask"], tmp / "run"


def c_read_only_run_folder(tmp, tpl):
    if IS_ROOT:
        pytest.skip("root may write into a read-only folder")
    run = copy_run(tmp, tpl)
    run.chmod(0o555)
    return ["run", "--resume", str(run)], [str(run), "read-only"], run


def c_unreadable_data_folder(tmp, tpl):
    if IS_ROOT:
        pytest.skip("root may read any folder")
    (tmp / "data" / "summer").mkdir(parents=True)
    (tmp / "data" / "summer").chmod(0)
    return (
        new_run(tmp, "--data", str(tmp / "data"), "--data-format", "sequence", space=str(FORESTSNET)),
        [str(tmp / "data")],
        tmp / "run",
    )


CASES = {name[2:]: fn for name, fn in dict(globals()).items() if name.startswith("c_")}


def snapshot(path: Path) -> dict | None:
    """Every file under ``path`` (or the file itself) with its bytes; None when absent."""
    if not path.exists():
        return None
    if path.is_file():
        return {".": path.read_bytes()}
    out: dict = {}
    for p in sorted(path.rglob("*")):
        if p.name.endswith(("-shm", "-wal")):
            continue  # SQLite's own index/log files: a reader may touch them
        try:
            out[str(p.relative_to(path))] = _content(p) if p.is_file() else b"<dir>"
        except PermissionError:
            out[str(p.relative_to(path))] = b"<unreadable>"
    return out


def _content(p: Path) -> object:
    """A file's bytes; for a SQLite database, its SQL dump (the data, not the page layout)."""
    data = p.read_bytes()
    if not data.startswith(b"SQLite format 3"):
        return data
    con = sqlite3.connect(str(p))
    try:
        return list(con.iterdump())
    finally:
        con.close()


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_exit_2_one_line_nothing_written(case, tmp_path, template, capsys, monkeypatch):
    monkeypatch.setattr(cli, "SCHEDULER_TIMEOUT", 2.0)
    argv, phrases, watched = CASES[case](tmp_path, template)
    before = snapshot(watched)
    try:
        code = main(argv + ["--quiet"])
    finally:
        for p in (tmp_path / "run", tmp_path / "data" / "summer"):
            if p.is_dir():
                p.chmod(0o755)  # so pytest can clean up
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("vprsearch: error: ") and "\n" not in err, err
    assert "Traceback" not in err
    for phrase in phrases:
        assert phrase in err, (phrase, err)
    assert snapshot(watched) == before


# ------------------------------------------------------- failures at run time
@pytest.mark.parametrize("failure", ["sqlite_full", "enospc"])
def test_full_disk_at_run_time_is_one_line_and_resumable(tmp_path, capsys, monkeypatch, failure):
    import importlib

    journal = importlib.import_module("vprsearch.journal")
    leaderboard = importlib.import_module("vprsearch.leaderboard.file")  # the function the board calls

    run = tmp_path / "run"
    argv = new_run(tmp_path, "--optimizer", "random", "--budget", "12", "--quiet")
    calls = {"n": 0}
    if failure == "sqlite_full":
        real = journal.Journal.record_finish

        def record_finish(self, *a, **k):
            calls["n"] += 1
            if calls["n"] == 6:
                raise sqlite3.OperationalError("database or disk is full")
            return real(self, *a, **k)

        monkeypatch.setattr(journal.Journal, "record_finish", record_finish)
    else:
        real = leaderboard.write_leaderboard

        def write_leaderboard(*a, **k):
            calls["n"] += 1
            if calls["n"] >= 1:
                raise OSError(errno.ENOSPC, "No space left on device", str(run / "leaderboard.json"))
            return real(*a, **k)

        monkeypatch.setattr(leaderboard, "write_leaderboard", write_leaderboard)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert str(run) in err and f"--resume {run}" in err and "free space" in err
    monkeypatch.undo()  # space freed
    assert main(["run", "--resume", str(run), "--quiet"]) == 0
    assert "12 trials (12 ok" in capsys.readouterr().out


def test_resume_with_budget_extends_it_and_says_so(tmp_path, capsys, template):
    run = copy_run(tmp_path, template)
    before = [ln for ln in _rows(run)]
    assert main(["run", "--resume", str(run), "--budget", "9", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "budget raised from 5 to 9" in captured.err
    assert "9 trials (9 ok" in captured.out
    after = _rows(run)
    assert after[: len(before)] == before and len(after) == 9


def _rows(run: Path) -> list:
    con = sqlite3.connect(str(run / "journal.sqlite"))
    try:
        return con.execute("SELECT number, params, value FROM trials WHERE status='ok' ORDER BY number").fetchall()
    finally:
        con.close()


def test_the_first_failure_reason_is_printed(tmp_path, capsys, monkeypatch):
    from dataclasses import replace

    from vprsearch.registry import objectives as registry

    def failing(space, seed, run_dir=None):
        def objective(params):
            raise RuntimeError("the data folder vanished")

        return objective

    kind = registry.objective_kinds()["function"]
    monkeypatch.setitem(registry._KINDS, "function", replace(kind, build=failing))
    assert main(new_run(tmp_path, "--optimizer", "random", "--budget", "3", "--quiet")) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].startswith("3 trials (0 ok, 3 failed")
    assert out[-1] == "first failure: trial 0 failed: RuntimeError: the data folder vanished"
