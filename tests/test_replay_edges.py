"""Replay edges (issues 21 and 22): the shipped grid table under ASHA with few epochs, a
Bayesian step that fails, ``--steps``, and the distinct evaluations beside the budget."""

from __future__ import annotations

import json

from test_replay_report import _noisy, _space, _write

from vprsearch.cli import main
from vprsearch.replay.report import budget_warnings

GRID = "search_spaces/tables/nordland_grid.json"


def test_asha_with_a_small_epoch_budget_writes_strict_json(tmp_path, capsys):
    # budget 30 epochs: some seeds end with no complete trial, an infinite regret (was
    # "Out of range float values are not JSON compliant: inf")
    out = tmp_path / "a"
    args = ["replay", "--table", GRID, "--fidelity", "asha", "--budget", "30", "--seeds", "5"]
    assert main([*args, "--out", str(out), "--steps", "300"]) == 0
    rep = json.loads((out / "fidelity_replay.json").read_text())
    rows = [o["asha"]["final_regret"] for o in rep["optimizers"]]
    assert any(r["without_complete_trial"] > 0 and None in r["values"] for r in rows)


def test_a_failing_statistics_step_is_a_warning_and_the_rest_is_written(tmp_path, capsys):
    # with 30 seeds emcee refused BEST's start ("Initial state has a large condition number")
    out = tmp_path / "b"
    args = ["replay", "--table", GRID, "--fidelity", "asha", "--budget", "30", "--seeds", "30"]
    assert main([*args, "--out", str(out), "--steps", "300"]) == 0
    err = capsys.readouterr().err
    rep = json.loads((out / "fidelity_replay.json").read_text())
    skipped = [w for w in rep["warnings"] if "skipped" in w and "condition number" in w]
    assert skipped and all(f"WARNING: {w}" in err for w in skipped)
    assert (out / "fidelity_replay.md").is_file() and len(rep["optimizers"]) == 3
    assert any(o["bayes"]["p_fewer"] is None for o in rep["optimizers"])


def test_steps_sets_the_sampler_and_bad_steps_are_one_line(tmp_path, capsys):
    f = _write(tmp_path, _space(), _noisy(_space()))
    out = tmp_path / "c"
    base = ["replay", "--table", str(f), "--optimizers", "random,grid", "--budget", "5", "--seeds", "3"]
    assert main([*base, "--out", str(out), "--steps", "240"]) == 0
    rep = json.loads((out / "replay.json").read_text())
    assert rep["bayes"]["sampler"]["steps"] == 240 and rep["bayes"]["sampler"]["burn"] == 80
    # distinct evaluations beside the budget, in the JSON and the table
    for o in rep["optimizers"]:
        assert o["evaluations"]["min"] == o["evaluations"]["max"] == 5
    assert "5 (5–5) / 5" in (out / "replay.md").read_text()
    page = (out / "replay.html").read_text()  # the HTML page beside the JSON, with the same figures
    assert page.startswith("<!DOCTYPE html>") and "random" in page and "grid" in page
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "d"), "--steps", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--steps 5" in err and len(err.splitlines()) == 1


def test_an_optimizer_short_of_its_budget_is_warned_about():
    opts = [
        {"name": "roa", "evaluations": {"median": 9.5, "min": 9, "max": 10}},
        {"name": "random", "evaluations": {"median": 16.0, "min": 16, "max": 16}},
    ]
    w = budget_warnings(opts, 16, seeds=30)
    assert w == [
        "roa spent 9.5 distinct evaluations (median; 9–10) of the budget 16: "
        "it was compared at a smaller budget than the others"
    ]
    assert budget_warnings(opts, 16, seeds=30, configs=8) == []  # a table of 8 allows no more
    assert budget_warnings(opts[1:], 16, seeds=1)[0].startswith("a single replay seed")
