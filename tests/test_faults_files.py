"""Files are written only to regular paths: a device, FIFO, socket or folder at the target is
refused in one line and left as it was; a regular file is replaced atomically."""

from __future__ import annotations

import os
import re
import socket
import stat
from pathlib import Path

import pytest

from vprsearch.deploy.export import export_record
from vprsearch.deploy.model import DeployError
from vprsearch.fileio import NotAFileError, atomic_write_text, check_regular_target

IS_ROOT = os.geteuid() == 0


def _fifo(tmp: Path) -> Path:
    p = tmp / "pipe"
    os.mkfifo(p)
    return p


def _folder(tmp: Path) -> Path:
    p = tmp / "folder"
    p.mkdir()
    return p


def _socket(tmp: Path) -> Path:
    p = tmp / "sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(p))
    s.close()  # the socket file stays
    return p


def _char_device(tmp: Path) -> Path:
    if not IS_ROOT:
        pytest.skip("making a device node needs root (the audit's case: root writing to /dev/full)")
    p = tmp / "full"
    os.mknod(p, stat.S_IFCHR | 0o600, os.makedev(1, 7))  # the numbers of /dev/full
    return p


@pytest.mark.parametrize(
    ("make", "kind"),
    [
        (_fifo, "a FIFO"),
        (_folder, "a folder"),
        (_socket, "a socket"),
        (_char_device, "a character device"),
    ],
)
def test_atomic_write_refuses_what_is_not_a_regular_file(tmp_path, make, kind):
    target = make(tmp_path)
    mode = os.lstat(target).st_mode
    with pytest.raises(NotAFileError, match=re.escape(f"cannot write {target}: it is {kind}")):
        atomic_write_text(target, "data")
    assert os.lstat(target).st_mode == mode  # still what it was
    assert [p.name for p in tmp_path.iterdir()] == [target.name]  # no temporary file left


def test_a_regular_file_and_a_link_to_one_are_replaced_atomically(tmp_path):
    f = tmp_path / "a.txt"
    f.write_text("old")
    atomic_write_text(f, "new")
    assert f.read_text() == "new"
    link = tmp_path / "link"
    link.symlink_to(f)
    check_regular_target(link)  # a link is judged by what it points to
    check_regular_target(tmp_path / "absent")  # a new file is fine


def test_export_to_a_fifo_is_refused_before_the_model_is_read(tmp_path):
    pipe = _fifo(tmp_path)
    record = {"model_file": str(tmp_path / "no-such-model.vprs"), "number": 3, "run_dir": str(tmp_path)}
    with pytest.raises(DeployError, match=f"cannot write {pipe}: it is a FIFO"):
        export_record(record, pipe)
    assert stat.S_ISFIFO(os.lstat(pipe).st_mode)


def test_plots_are_saved_atomically_and_refuse_a_fifo(tmp_path):
    from vprsearch.report.plots import plot_scores

    board = {
        "run": {"name": "r", "score": "value", "direction": "minimize", "optimizer": {"name": "random"}},
        "trials": [
            {"number": i, "status": "ok", "value": float(i), "seconds": 1.0, "metrics": {}, "repeat_of": None}
            for i in range(3)
        ],
    }
    out = plot_scores(board, tmp_path / "score.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "p").mkdir()
    pipe = _fifo(tmp_path / "p")
    with pytest.raises(NotAFileError):
        plot_scores(board, pipe)


def test_replay_and_table_reports_refuse_a_fifo_in_one_line(tmp_path, capsys):
    # the replay's JSON/Markdown and a table export go through atomic_write_text too
    from vprsearch.cli import main

    out = tmp_path / "rep"
    out.mkdir()
    os.mkfifo(out / "replay.json")
    argv = ["replay", "--table", "nordland_grid", "--optimizers", "random", "--budget", "4", "--seeds", "2"]
    assert main([*argv, "--out", str(out), "--steps", "200", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "replay.json" in err[0] and "Traceback" not in err[0], err
    assert stat.S_ISFIFO(os.stat(out / "replay.json").st_mode)  # left as it was
