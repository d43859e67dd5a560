"""The run driver end to end: CLI, crash safety and resume, failure injection, Dask."""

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
from vprsearch.leaderboard.checks import validate_leaderboard
from vprsearch.space.core import Space
from vprsearch.study import Study, trial_seed

ROOT = Path(__file__).resolve().parents[1]
RASTRIGIN = ROOT / "search_spaces" / "functions" / "rastrigin.yaml"


def sphere_space(d: int = 3) -> Space:
    return Space.from_dict(
        {
            "name": "sph",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "float", "low": -5, "high": 5, "size": d}},
        }
    )


def lb(run_dir: Path) -> dict:
    board = json.loads((run_dir / "leaderboard.json").read_text())
    validate_leaderboard(board)
    return board


def by_number(board: dict) -> list[tuple]:
    return sorted((t["number"], t["params"], t["value"], t["status"], t["repeat_of"]) for t in board["trials"])


# ----------------------------------------------------------------- CLI
def test_cli_function_space_end_to_end(tmp_path, capsys):
    run = tmp_path / "run"
    command = ["run", "--space", str(RASTRIGIN), "--optimizer", "random", "--budget", "25"]
    command += ["--run-dir", str(run), "--quiet"]
    assert main(command) == 0
    out = capsys.readouterr().out
    assert f"leaderboard: {run / 'leaderboard.json'}" in out
    board = lb(run)
    assert board["counts"]["ok"] == 25 and len(board["trials"]) == 25
    assert board["run"]["optimizer"]["name"] == "random" and board["run"]["budget"] == 25
    vals = [t["value"] for t in board["trials"]]
    assert vals == sorted(vals) and board["best"]["value"] == vals[0]
    assert (run / "space.yaml").is_file() and (run / "journal.sqlite").is_file()
    assert sorted(p.name for p in (run / "plots").glob("*.png"))
    # the same command again resumes a finished run: nothing is re-run
    assert main(command) == 0
    assert by_number(lb(run)) == by_number(board)
    assert main(["leaderboard", str(run), "--top", "3"]) == 0
    assert f"best: trial {board['best']['number']}" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,phrase",
    [
        (["run", "--space", "nope.yaml"], "nope.yaml: no such file"),
        (["run", "--space", str(RASTRIGIN), "--optimizer", "zzz"], "unknown optimizer 'zzz'; known: ["),
        (["run", "--space", str(RASTRIGIN), "--opt", "colour=red"], "unknown option(s) ['colour']"),
        (["run", "--space", str(RASTRIGIN), "--budget", "0"], "--budget must be >= 1, got 0"),
        (["run", "--space", str(RASTRIGIN), "--workers", "0"], "--workers must be >= 1, got 0"),
        (
            ["run", "--space", str(RASTRIGIN), "--executor", "dask", "--scheduler", "tcp://127.0.0.1:1"],
            "cannot reach Dask scheduler at tcp://127.0.0.1:1",
        ),
        (
            ["run", "--space", str(ROOT / "search_spaces" / "forestsnet.yaml"), "--data", "/no/such/folder"]
            + ["--data-format", "sequence"],
            "--data /no/such/folder: no such folder",
        ),
    ],
)
def test_cli_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, monkeypatch, argv, phrase):
    monkeypatch.chdir(tmp_path)
    assert main(argv + ["--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vprsearch: error: ") and phrase in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_cli_existing_run_folder_with_other_settings_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "--space",
                str(RASTRIGIN),
                "--budget",
                "5",
                "--optimizer",
                "random",
                "--run-dir",
                str(run),
                "--quiet",
            ]
        )
        == 0
    )
    before = (run / "leaderboard.json").read_bytes()
    assert (
        main(
            [
                "run",
                "--space",
                str(RASTRIGIN),
                "--budget",
                "5",
                "--optimizer",
                "sobol",
                "--run-dir",
                str(run),
                "--quiet",
            ]
        )
        == 2
    )
    assert "exists and holds a different run" in capsys.readouterr().err
    assert (run / "leaderboard.json").read_bytes() == before


def test_resume_with_changed_space_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["run", "--space", str(RASTRIGIN), "--budget", "5", "--run-dir", str(run), "--quiet"]) == 0
    changed = tmp_path / "changed.yaml"
    changed.write_text(RASTRIGIN.read_text().replace("5.12", "5.0"))
    assert main(["run", "--resume", str(run), "--space", str(changed), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "differs from the run's space" in err and "params.x0.high" in err


# ------------------------------------------------------- crash and resume
CRASH_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from run_objectives import slow_sphere
    from vprsearch.space.core import Space
    from vprsearch.study import Study
    space = Space.from_dict({{"name": "sph", "objective": {{"function": "sphere"}},
        "params": {{"x": {{"type": "float", "low": -5, "high": 5, "size": 3}}}}}})
    Study(space, {opt!r}, budget=24, seed=7, objective=slow_sphere, workers=2,
          executor="process", run_dir={run!r}, resume={resume}).run()
""")


def _finished_numbers(run: Path) -> set[int]:
    try:
        con = sqlite3.connect(str(run / "journal.sqlite"), timeout=5)
        rows = con.execute("SELECT number, seed FROM trials WHERE status='ok'").fetchall()
        con.close()
        return {r[0] for r in rows}
    except sqlite3.Error:
        return set()


@pytest.mark.parametrize("opt", ["random", "roa"])
def test_sigkill_then_resume_equals_uninterrupted_run(tmp_path, opt):
    sys.path.insert(0, str(ROOT / "tests"))
    from run_objectives import slow_sphere

    ref = Study(sphere_space(), opt, budget=24, seed=7, objective=slow_sphere, run_dir=tmp_path / "ref")
    ref.run()
    run = tmp_path / "crash"
    log = tmp_path / "evals.log"
    env = dict(os.environ, VPRSEARCH_TEST_LOG=str(log))
    script = CRASH_SCRIPT.format(tests=str(ROOT / "tests"), opt=opt, run=str(run), resume=False)
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True)
    deadline = time.time() + 60
    while len(_finished_numbers(run)) < 8 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-flight
    proc.wait()
    done_at_kill = _finished_numbers(run)
    assert 8 <= len(done_at_kill) < 24
    script = CRASH_SCRIPT.format(tests=str(ROOT / "tests"), opt=opt, run=str(run), resume=True)
    subprocess.run([sys.executable, "-c", script], env=env, check=True, timeout=120)
    assert by_number(lb(run)) == by_number(lb(tmp_path / "ref"))
    # no trial that had finished before the kill ran again
    evaluated = [int(s) for s in log.read_text().split()]
    for n in done_at_kill:
        assert evaluated.count(trial_seed(7, n)) == 1
    assert lb(run)["counts"]["ok"] == 24


# ----------------------------------------------------- failure injection
def test_failures_are_recorded_and_the_study_finishes_its_budget(tmp_path):
    sys.path.insert(0, str(ROOT / "tests"))
    from run_objectives import misbehave

    space = Space.from_dict(
        {
            "name": "faults",
            "objective": {"model": "forestsnet", "score": "recall@1", "direction": "minimize"},
            "params": {
                "mode": {"type": "categorical", "choices": ["ok", "raise", "nan", "sleep", "die"]},
                "x": {"type": "categorical", "choices": [0.25, 0.5]},
            },
            "grid": {"points": 5},
        }
    )
    study = Study(
        space,
        "grid",
        budget=10,
        objective=misbehave,
        workers=2,
        executor="process",
        trial_timeout=3.0,
        run_dir=tmp_path / "run",
    )
    study.run()
    board = lb(tmp_path / "run")
    got = {(t["params"]["mode"], t["params"]["x"]): (t["status"], (t["reason"] or "")) for t in board["trials"]}
    assert len(got) == 10 and board["counts"]["ok"] == 2
    for x in (0.25, 0.5):
        assert got[("ok", x)][0] == "ok"
        assert got[("raise", x)][0] == "failed" and "ValueError: injected failure" in got[("raise", x)][1]
        assert got[("nan", x)] == ("failed", "score recall@1 is nan")
        assert got[("sleep", x)][0] == "timeout" and "3" in got[("sleep", x)][1]
        assert got[("die", x)][0] == "failed" and "SIGKILL" in got[("die", x)][1]
    assert board["counts"] == {**board["counts"], "failed": 6, "timeout": 2}
    assert board["best"]["params"] == {"mode": "ok", "x": 0.25}


def test_max_failures_stops_a_study_that_only_fails(tmp_path):
    sys.path.insert(0, str(ROOT / "tests"))
    from run_objectives import misbehave

    space = Space.from_dict(
        {
            "name": "allfail",
            "objective": {"model": "forestsnet", "score": "recall@1"},
            "params": {
                "mode": {"type": "categorical", "choices": ["raise"]},
                "x": {"type": "float", "low": 0, "high": 1},
            },
        }
    )
    study = Study(space, "random", budget=50, objective=misbehave, max_failures=4, run_dir=tmp_path / "run")
    assert study.run() is None
    assert study.n_evaluations == 4 and "4 trials in a row did not finish ok" in study.stop_reason


# ------------------------------------------------------------------ Dask
@pytest.mark.dask
@pytest.mark.parametrize("opt", ["grid", "random"])
def test_dask_local_cluster_equals_serial(tmp_path, opt):
    space = Space.from_dict(
        {
            "name": "sph",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "float", "low": -5, "high": 5, "size": 2}},
            "grid": {"points": 3},
        }
    )
    serial = Study(space, opt, budget=9, seed=3, run_dir=tmp_path / "serial")
    serial.run()
    dask = Study(space, opt, budget=9, seed=3, workers=2, executor="dask", run_dir=tmp_path / "dask")
    dask.run()
    assert by_number(lb(tmp_path / "dask")) == by_number(lb(tmp_path / "serial"))
    assert lb(tmp_path / "dask")["run"]["executor"] == "dask"


@pytest.mark.parametrize("keep,expected", [("all", 6), ("none", 0), (2, 2), ("best", 1)])
def test_keep_models_keeps_exactly_what_it_says(tmp_path, keep, expected):
    sys.path.insert(0, str(ROOT / "tests"))
    from run_objectives import writes_model

    space = Space.from_dict(
        {
            "name": "keep",
            "objective": {"model": "forestsnet", "score": "recall@1", "direction": "minimize"},
            "params": {"x": {"type": "categorical", "choices": [5, 3, 1, 6, 2, 4]}},
            "grid": {"points": 6},
        }
    )
    run = tmp_path / "run"
    Study(space, "grid", budget=6, objective=writes_model, keep_models=keep, run_dir=run, test_best=False).run()
    kept = sorted(int(p.parent.name) for p in run.glob("trials/*/model.vprs"))
    board = lb(run)
    best_numbers = [t["number"] for t in board["trials"]][:expected]
    assert kept == sorted(best_numbers) and len(kept) == expected


def test_optimizers_command_lists_every_optimizer_with_its_line(capsys):
    from vprsearch.optimizers import available_optimizers

    assert main(["optimizers"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [ln.split()[0] for ln in lines]
    assert names == list(available_optimizers())
    assert any(ln.startswith("nlopt:bobyqa") and "BOBYQA" in ln for ln in lines)
    assert any(ln.startswith("roa") and "Remora" in ln for ln in lines)


def test_data_flag_keeps_the_space_reading_options_for_the_same_layout(tmp_path, monkeypatch):
    """--data replaces the folder; a space's split / tolerance stay when the layout is the same."""
    from vprsearch.cli.plan import _load_space
    from vprsearch.objectives import checks

    monkeypatch.setattr(checks, "check_space", lambda space: None)  # the folders hold no images

    (tmp_path / "data").mkdir()
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "name: s\nobjective: {model: forestsnet, score: recall@1, direction: maximize}\n"
        f"data: {{path: {tmp_path / 'data'}, format: sequence, split: blocks, tolerance: 1}}\n"
        "params:\n  lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}\n"
    )
    other = tmp_path / "other"
    other.mkdir()
    same = _load_space(str(spec), {}, str(other), "sequence").data
    assert same == {"path": str(other.resolve()), "format": "sequence", "split": "blocks", "tolerance": 1}
    changed = _load_space(str(spec), {}, str(other), "places").data
    assert changed == {"path": str(other.resolve()), "format": "places"}


def test_models_are_looked_for_only_when_the_objective_gets_its_trial_folder(tmp_path, monkeypatch):
    """A custom objective without ``trial_dir`` has no folder to write a model into: the
    driver makes no file check per trial; one with it (or the space's own) is checked."""
    import os

    from vprsearch.study import run_folder

    checked: list[str] = []
    real = os.path.exists
    monkeypatch.setattr(run_folder.os.path, "exists", lambda p: checked.append(str(p)) or real(p))
    space = Space.from_dict({"name": "m", "objective": {"function": "sphere"},
                             "params": {"x": {"type": "float", "low": -1, "high": 1}}})  # fmt: skip

    def no_dir(params):
        return params["x"] ** 2

    def with_dir(params, trial_dir=None):
        return params["x"] ** 2

    Study(space, "random", budget=5, objective=no_dir, run_dir=tmp_path / "a", plots=False, test_best=False).run()
    assert not [p for p in checked if p.endswith("model.vprs")]
    Study(space, "random", budget=5, objective=with_dir, run_dir=tmp_path / "b", plots=False, test_best=False).run()
    assert len([p for p in checked if p.endswith("model.vprs")]) == 5
