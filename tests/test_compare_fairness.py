"""vprsearch compare: equal budgets reported and warned about, and where the report goes."""

from __future__ import annotations

import json
import os

from test_compare import _trial, write_leaderboard

from vprsearch.cli import main

FAST = ["--steps", "300"]


def _run(tmp, name, opt, seed, values, repeats=0, budget=None):
    trials = [_trial(i, v, 1.0) for i, v in enumerate(values)]
    trials += [_trial(len(values) + j, values[0], 0.0, repeat_of=0) for j in range(repeats)]
    d = write_leaderboard(tmp / name, optimizer=opt, seed=seed, trials=trials)
    if budget is not None:  # write_leaderboard records budget = trials; a run may have had another
        lb = json.loads((d / "leaderboard.json").read_text())
        lb["run"]["budget"] = budget
        (d / "leaderboard.json").write_text(json.dumps(lb))
    return str(d)


def test_unequal_budgets_repeated_seeds_and_free_repeats_warn_on_stderr(tmp_path, capsys):
    runs = [
        _run(tmp_path, "a0", "A", 0, [3.0, 2.0, 1.0], budget=3),
        _run(tmp_path, "a1", "A", 0, [3.0, 2.5, 1.5], budget=3),  # seed 0 again
        # B asked 4 times; the 4th was a free repeat, so it spent 3 distinct evaluations of 4
        _run(tmp_path, "b0", "B", 0, [4.0, 2.0, 1.2], repeats=1, budget=4),
        _run(tmp_path, "b1", "B", 1, [4.0, 2.2, 1.1, 0.9], budget=4),
    ]
    out = tmp_path / "cmp"
    assert main(["compare", *runs, "--out", str(out), "--json", *FAST]) == 0
    cap = capsys.readouterr()
    rep = json.loads(cap.out)
    w = rep["warnings"]
    assert any("unequal budgets: 3 (2 runs" in x and "4 (2 runs" in x for x in w), w
    assert any(x.startswith("A: runs repeat seed(s) [0]") for x in w), w
    assert any(
        "1 run(s) spent a number of distinct evaluations other than their budget" in x and "3 of 4" in x for x in w
    )
    for x in w:  # every warning is also a line on stderr
        assert f"WARNING: {x}" in cap.err
    a, b = rep["optimizers"]
    assert a["budget"] == 3 and a["evaluations"]["values"] == [3, 3]
    assert b["budget"] == 4 and b["evaluations"] == {"median": 3.5, "min": 3, "max": 4, "values": [3, 4]}
    md = (out / "comparison.md").read_text()
    assert "| B | 2 | 3.5 (3–4) / 4 |" in md
    page = (out / "comparison.html").read_text()  # the warnings come first on the page too
    assert page.index("unequal budgets") < page.index("<h2>Optimizers</h2>")


def test_a_single_run_warns(tmp_path, capsys):
    run = _run(tmp_path, "only", "A", 0, [1.0, 0.5])
    assert main(["compare", run, "--out", str(tmp_path / "c"), *FAST]) == 0
    assert "WARNING: a single run" in capsys.readouterr().err


def test_equal_budgets_spent_do_not_warn(tmp_path, capsys):
    runs = [_run(tmp_path, f"{o}{s}", o, s, [3.0 - s, 2.0, 1.0 + s]) for o in "AB" for s in range(3)]
    assert main(["compare", *runs, "--out", str(tmp_path / "c"), "--json", *FAST]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert not [w for w in rep["warnings"] if "budget" in w or "seed" in w or "single" in w], rep["warnings"]


def test_the_report_goes_beside_the_runs_not_into_the_current_folder(tmp_path, capsys, monkeypatch):
    here = tmp_path / "elsewhere"
    here.mkdir()
    monkeypatch.chdir(here)
    runs = [_run(tmp_path / "runs", f"{o}{s}", o, s, [2.0 + s, 1.0]) for o in "AB" for s in range(3)]
    assert main(["compare", *runs, *FAST]) == 0
    out = capsys.readouterr().out
    assert os.listdir(here) == []  # nothing written where the command ran
    made = [p for p in (tmp_path / "runs").iterdir() if p.name.startswith("comparison-")]
    assert len(made) == 1 and (made[0] / "comparison.json").is_file()
    assert f"written to {made[0]}/" in out


def test_an_unwritable_out_is_one_line(tmp_path, capsys):
    runs = [_run(tmp_path, f"{o}0", o, 0, [2.0, 1.0]) for o in "AB"]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["compare", *runs, "--out", str(blocker / "sub"), *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot write the comparison" in err and "--out" in err and len(err.splitlines()) == 1
