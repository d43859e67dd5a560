"""The live multi-fidelity study (vprsearch/study/fidelity_loop.py): a tiny function space
with an epochs fidelity (a cheap synthetic learning curve per configuration). SHA, ASHA,
Hyperband and ROA's generations end with pruned and complete trials and the same best
trial as a replay of the same run (fidelity_replay.simulate_fidelity over the objective's own
curves); the journal's rung rows are the trial's intermediate values; checkpoints are
resumed from and tidied; process workers; a SIGKILL between rungs then --resume equals
the uninterrupted run; bad input is one line naming the key; --fidelity none is the
plain loop."""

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
from vprsearch.fidelity.spec import FidelityError, FidelitySpec
from vprsearch.journal import Journal
from vprsearch.leaderboard.checks import validate_leaderboard
from vprsearch.replay.fidelity import curve_table, simulate_fidelity
from vprsearch.space.core import Space
from vprsearch.space.file import SpaceError
from vprsearch.study import Study

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
sys.path.insert(0, str(TESTS))
from fidelity_objectives import checkpointed, curve, curve_value, no_epochs  # noqa: E402

E = 9
LEVELS = list(range(6))


def space(scheduler: str = "asha", **fid) -> Space:
    """x, y in 0..5 as categoricals: the space a curve table of the grid replays on."""
    return Space.from_dict(
        {
            "name": "curves",
            "objective": {"function": "sphere", "direction": "maximize"},
            "params": {
                "x": {"type": "categorical", "choices": LEVELS},
                "y": {"type": "categorical", "choices": LEVELS},
            },
            "grid": {"points": len(LEVELS)},
            "fidelity": {"scheduler": scheduler, "min_epochs": 1, "max_epochs": E, "eta": 3, **fid},
        }
    )


def table():
    return curve_table(
        [
            {"config": {"x": x, "y": y}, "curve": [curve_value({"x": x, "y": y}, e) for e in range(1, E + 1)]}
            for x in LEVELS
            for y in LEVELS
        ]
    )


def board(run: Path) -> dict:
    return json.loads((run / "leaderboard.json").read_text())


def rows(run: Path) -> list[tuple]:
    return sorted((t["number"], list(t["params"].items()), t["value"], t["status"]) for t in board(run)["trials"])


@pytest.mark.parametrize(
    "scheduler, optimizer", [("sha", "random"), ("asha", "random"), ("hyperband", "sobol"), ("asha", "roa")]
)
def test_serial_run_ends_pruned_and_complete_and_matches_its_replay(tmp_path, scheduler, optimizer):
    run = tmp_path / "run"
    budget = 8
    study = Study(space(scheduler), optimizer, budget=budget, seed=3, objective=curve, run_dir=run)
    best = study.run()
    lb = board(run)
    validate_leaderboard(lb)
    c = lb["counts"]
    assert c["ok"] >= 1 and c["pruned"] >= 1 and c["running"] == 0 and c["failed"] == 0
    assert lb["best"]["number"] == best.number and best.status == "ok"
    assert best.metrics["fidelity"]["epochs"] == E
    # the replay of the same run: same scheduler, optimizer, seed and epoch budget
    spec = FidelitySpec.from_dict({"scheduler": scheduler, "min_epochs": 1, "max_epochs": E})
    sim = simulate_fidelity(table(), spec, optimizer, 3, budget * E)
    assert sim.incumbent == best.params
    assert (sim.trials, sim.complete, sim.pruned) == (c["trials"], c["ok"], c["pruned"])
    fid = lb["fidelity"]
    assert fid["scheduler"] == scheduler and fid["rungs"] == [1, 3, E]
    assert fid["epochs_trained"] == sim.epochs_total and fid["complete"] == c["ok"]
    # ranked: complete trials by their max-fidelity score; pruned apart, furthest first
    ranked = [t for t in lb["trials"] if t["status"] == "ok"]
    assert [t["value"] for t in ranked] == sorted((t["value"] for t in ranked), reverse=True)
    assert all(t["metrics"]["fidelity"]["epochs"] == E for t in ranked)
    pr = fid["pruned"]
    assert len(pr) == c["pruned"] and [p["epochs"] for p in pr] == sorted((p["epochs"] for p in pr), reverse=True)
    by_number = {t["number"]: t for t in lb["trials"]}
    for p in pr:
        t = by_number[p["number"]]
        assert t["status"] == "pruned" and p["value"] == t["value"] < best.value
        assert p["value"] == curve_value(t["params"], p["epochs"])
        assert t["loss"] > -best.value  # told worse than every complete trial
    # the journal's rung rows are each trial's intermediate values, in order
    with Journal(run / "journal.sqlite") as j:
        rungs = j.fidelity.rungs()
        params = {r["number"]: r["params"] for r in j.trials()}
    assert len(rungs) >= c["trials"]
    for r in rungs:
        assert r["status"] == "ok" and r["value"] == curve_value(params[r["number"]], r["epochs"])
    curves = {}
    for r in rungs:
        curves.setdefault(r["number"], []).append([r["epochs"], r["value"]])
    for n, t in by_number.items():
        assert t["metrics"]["fidelity"]["curve"] == curves[n]
    assert (run / "plots" / "learning_curves.png").is_file()


def test_checkpoints_are_resumed_from_and_deleted(tmp_path):
    """Each promoted rung starts from its previous rung's checkpoint (the objective
    fails without it); checkpoints go when trials end, unless keep_models="all"."""
    run = tmp_path / "run"
    Study(space("sha"), "random", budget=4, seed=0, objective=checkpointed, run_dir=run, plots=False).run()
    lb = board(run)
    assert lb["counts"]["failed"] == 0 and lb["counts"]["ok"] >= 1
    assert not list(run.glob("trials/*/checkpoints/*.pt"))
    keep = tmp_path / "keep"
    Study(
        space("asha"), "random", budget=4, seed=0, objective=checkpointed, run_dir=keep, plots=False, keep_models="all"
    ).run()
    assert board(keep)["counts"]["failed"] == 0
    left = sorted(keep.glob("trials/*/checkpoints/*.pt"))
    # older checkpoints of a trial go once its next rung is recorded: one per trial left
    assert left and len({p.parent for p in left}) == len(left)


@pytest.mark.parametrize("executor", ["process", "dask"])
def test_two_workers_process_and_dask(tmp_path, executor):
    if executor == "dask":
        pytest.importorskip("distributed")
    run = tmp_path / "run"
    study = Study(
        space("asha"),
        "random",
        budget=6,
        seed=1,
        objective=curve,
        workers=2,
        executor=executor,
        run_dir=run,
        plots=False,
    )
    best = study.run()
    lb = board(run)
    assert lb["counts"]["ok"] >= 1 and lb["counts"]["pruned"] >= 1
    assert lb["counts"]["running"] == 0 and lb["counts"]["failed"] == 0
    ok = [t for t in lb["trials"] if t["status"] == "ok"]
    assert best.number == lb["best"]["number"] == max(ok, key=lambda t: t["value"])["number"]
    workers = {t["worker"] for t in lb["trials"]}
    assert all(w and "serial" not in w for w in workers)
    with Journal(run / "journal.sqlite") as j:
        params = {r["number"]: r["params"] for r in j.trials()}
        assert all(r["value"] == curve_value(params[r["number"]], r["epochs"]) for r in j.fidelity.rungs())


SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from fidelity_objectives import curve
    from test_fidelity_live import space
    from vprsearch.journal import read_meta
    from vprsearch.study import Study, run_space
    run = {run!r}
    sp = run_space(run, read_meta(run + "/journal.sqlite")) if {resume} else space({sched!r})
    Study(sp, "random", budget=6, seed=2, objective=curve, run_dir=run, resume={resume},
          plots=False, workers={workers}, executor={executor!r}).run()
""")


def n_rungs(run: Path) -> int:
    try:
        con = sqlite3.connect(str(run / "journal.sqlite"), timeout=5)
        try:
            return con.execute("SELECT COUNT(*) FROM rungs").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


@pytest.mark.parametrize("sched", ["sha", "asha"])
def test_sigkill_between_rungs_then_resume_equals_uninterrupted(tmp_path, sched):
    env = dict(os.environ, VPRSEARCH_TEST_SLEEP="0.02")

    def script(run: Path, resume: bool) -> list[str]:
        code = SCRIPT.format(tests=str(TESTS), run=str(run), resume=resume, sched=sched, workers=1, executor="serial")
        return [sys.executable, "-c", code]

    ref, run = tmp_path / "ref", tmp_path / "crash"
    subprocess.run(script(ref, False), env=env, check=True, timeout=300)
    total = n_rungs(ref)
    proc = subprocess.Popen(script(run, False), env=env, start_new_session=True)
    deadline = time.time() + 120
    while n_rungs(run) < total // 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    at_kill = n_rungs(run)
    assert 0 < at_kill < total
    subprocess.run(script(run, True), env=env, check=True, timeout=300)
    assert rows(run) == rows(ref)
    assert board(run)["fidelity"]["pruned"] == board(ref)["fidelity"]["pruned"]
    with Journal(run / "journal.sqlite") as a, Journal(ref / "journal.sqlite") as b:
        key = [(r["number"], r["rung"], r["epochs"], r["value"]) for r in a.fidelity.rungs()]
        assert key == [(r["number"], r["rung"], r["epochs"], r["value"]) for r in b.fidelity.rungs()]


def test_rungs_in_flight_on_three_workers_resume_on_one(tmp_path):
    """SIGKILL with rungs running on three process workers, resume on one: the rungs to run
    again go out as the one slot frees (they were once all submitted at once, and the
    executor refused the resume), and the run ends complete."""
    env = dict(os.environ, VPRSEARCH_TEST_SLEEP="0.1")
    run = tmp_path / "crash"

    def script(resume: bool, workers: int, executor: str) -> list[str]:
        code = SCRIPT.format(
            tests=str(TESTS), run=str(run), resume=resume, sched="asha", workers=workers, executor=executor
        )
        return [sys.executable, "-c", code]

    proc = subprocess.Popen(script(False, 3, "process"), env=env, start_new_session=True)
    deadline = time.time() + 120
    while n_rungs(run) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = subprocess.run(script(True, 1, "serial"), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    con = sqlite3.connect(str(run / "journal.sqlite"))
    try:
        (resumed,) = con.execute("SELECT payload FROM events WHERE kind = 'resume'").fetchone()
    finally:
        con.close()
    assert len(json.loads(resumed)["retries"]) >= 2  # more rungs to run again than workers
    counts = board(run)["counts"]
    assert counts["running"] == 0 and counts["failed"] == 0 and counts["ok"] >= 1


# ------------------------------------------------------------------ bad input
def _space_file(tmp_path, fidelity: str, objective: str = "{function: sphere}") -> str:
    f = tmp_path / "s.yaml"
    f.write_text(
        f"name: s\nobjective: {objective}\nparams:\n"
        f"  x: {{type: float, low: 0, high: 1}}\n  y: {{type: float, low: 0, high: 1}}\n"
        + (f"fidelity: {fidelity}\n" if fidelity else "")
    )
    return str(f)


@pytest.mark.parametrize(
    "fidelity, flags, what",
    [
        (
            "{scheduler: asha, min_epochs: 9, max_epochs: 3}",
            [],
            "fidelity.min_epochs: must be <= max_epochs (3), got 9",
        ),
        ("{scheduler: asha, min_epochs: 1, max_epochs: 9, eta: 1}", [], "fidelity.eta: must be an integer >= 2, got 1"),
        (
            "{scheduler: asha, min_epochs: 1, max_epochs: 9}",
            [],
            "fidelity.scheduler: 'asha' needs an objective trained in epochs",
        ),
        ("", ["--fidelity", "sha"], "--fidelity sha: give --max-epochs"),
        (
            "",
            ["--fidelity", "sha", "--min-epochs", "5", "--max-epochs", "3"],
            "fidelity.min_epochs: must be <= max_epochs (3), got 5",
        ),
        ("", ["--fidelity", "asha", "--max-epochs", "9", "--eta", "1"], "fidelity.eta: must be an integer >= 2, got 1"),
        (
            "",
            ["--fidelity", "hyperband", "--max-epochs", "9"],
            "fidelity.scheduler: 'hyperband' needs an objective trained in epochs",
        ),
        ("", ["--eta", "3"], "--eta needs --fidelity"),
    ],
)
def test_bad_fidelity_is_one_line_naming_the_key(tmp_path, capsys, fidelity, flags, what):
    run = tmp_path / "run"
    rc = main(
        ["run", "--space", _space_file(tmp_path, fidelity), "--budget", "3", "--quiet", "--run-dir", str(run), *flags]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and what in err and len(err.splitlines()) == 1, err
    assert not run.exists()


def test_python_api_errors():
    with pytest.raises(SpaceError, match="fidelity.min_epochs: must be <= max_epochs"):
        space(min_epochs=20)
    with pytest.raises(FidelityError, match="fidelity.scheduler: 'asha' needs an objective"):
        Study(space(), "random", budget=2, objective=no_epochs)
    with pytest.raises(SpaceError, match="fidelity.max_epochs: the space searches 'epochs'"):
        Space.from_dict(
            {
                "name": "m",
                "objective": {"model": "forestsnet"},
                "params": {"epochs": {"type": "int", "low": 1, "high": 9}},
                "fidelity": {"scheduler": "asha", "min_epochs": 1, "max_epochs": 9},
            }
        )


def test_fidelity_none_is_the_plain_loop(tmp_path):
    """``--fidelity none`` on a space with a fidelity block runs the plain loop: the same
    trials as the same space without the block, and no fidelity tables or block."""
    a, b = tmp_path / "a", tmp_path / "b"
    argv = ["run", "--optimizer", "random", "--budget", "12", "--seed", "4", "--quiet"]
    with_block = _space_file(tmp_path, "{scheduler: asha, min_epochs: 1, max_epochs: 9}")
    assert main([*argv, "--space", with_block, "--fidelity", "none", "--run-dir", str(a)]) == 0
    plain = _space_file(tmp_path, "")
    assert main([*argv, "--space", plain, "--run-dir", str(b)]) == 0
    assert rows(a) == rows(b) and "fidelity" not in board(a)
    assert Space.from_yaml(a / "space.yaml").fidelity is None
    with Journal(a / "journal.sqlite") as j:
        assert j.fidelity.rungs() == [] and j.fidelity.latest_state() is None


TINY_MODEL = """\
name: tinyfid
objective: {model: forestsnet, score: recall@1, direction: maximize}
data: {dataset: synthetic, places: 24}
fixed: {depth: 18, width: 8, stem: small, stage1_stride: 2, out_stage: 3, mixer_layers: 1,
        image_size: [32, 32], epochs: 3, batch_size: 16, descriptor_dim: 64}
reference: {keys: [depth], lr: 1.0e-3, batch_size: 16, mode: fixed}
params:
  lr: {type: float, low: 1.0e-3, high: 3.0e-2, log: true}
"""


def test_model_space_cli_rungs_resume_from_checkpoints(tmp_path, monkeypatch, capsys):
    """``vprsearch run --fidelity asha`` on a tiny ForestsNet space (max_epochs = its
    fixed epochs 3, rungs 1 and 3): pruned and complete trials; the complete trial,
    trained 1 epoch then resumed from its checkpoint for 2, scores exactly what one
    uninterrupted 3-epoch run_trial scores; its checkpoints are gone at the end."""
    from vprsearch.objectives.vpr import trial as vpr

    monkeypatch.setenv("VPRSEARCH_CACHE", str(tmp_path / "cache"))
    f = tmp_path / "tiny.yaml"
    f.write_text(TINY_MODEL)
    run = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "--space",
                str(f),
                "--optimizer",
                "random",
                "--budget",
                "2",
                "--fidelity",
                "asha",
                "--workers",
                "1",
                "--run-dir",
                str(run),
                "--quiet",
            ]
        )
        == 0
    )
    assert "pruned" in capsys.readouterr().out
    lb = board(run)
    assert lb["counts"]["ok"] >= 1 and lb["counts"]["pruned"] >= 1
    assert lb["fidelity"]["rungs"] == [1, 3] and lb["fidelity"]["max_epochs"] == 3
    best = lb["best"]
    assert [e for e, _ in best["metrics"]["fidelity"]["curve"]] == [1, 3]
    assert Space.from_yaml(run / "space.yaml").fidelity.scheduler == "asha"
    assert not list(run.glob("trials/*/checkpoints/*.pt"))
    sp = Space.from_yaml(f)
    whole = vpr.run_trial(
        "forestsnet", best["params"], sp.fixed, sp.data, best["seed"], reference=sp.reference, run_dir=run
    )
    assert whole["recall@1"] == best["value"]
