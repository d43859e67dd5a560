"""The run's board keeps its finished trials between rewrites: what it writes is what
encoding every trial afresh gives, byte for byte, after a metrics update and a resume too."""

from __future__ import annotations

import json
from pathlib import Path

from vprsearch.leaderboard.build import _normalise_trial
from vprsearch.leaderboard.file import leaderboard_text, trial_line
from vprsearch.space.core import Space
from vprsearch.study import Study
from vprsearch.study.board import _kept_entry, leaderboard_row

SPACE = """
name: mixed
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
params:
  lr: {type: float, low: 1.0e-5, high: 1.0e-1, log: true}
  weight_decay: {type: float, low: 0.0, high: 0.1}
  depth: {type: int, low: 1, high: 4}
  activation_binarizer: {type: categorical, choices: ["leaky_sign", "sign"]}
"""


def rich(params: dict) -> dict:
    """Scores, intervals, nested and non-ASCII metrics, NaN scores and failures, by the params."""
    v = params["lr"] * 1e3 + params["weight_decay"] * 10 + params["depth"]
    k = int(v * 1000)
    if k % 7 == 0:
        return {"bcr": float("nan")}
    if k % 11 == 0:
        return {"__trial_failed__": "boom \u00e9\nsecond line"}
    r = (k % 5) / 5
    out = {"bcr": round(v, 2), "bcr_saturated": r > 0.5, "bcr_ci": [v - 1, v + 1], "recall@1": r}
    out |= {"recall@1_ci": [max(0.0, r - 0.1), min(1.0, r + 0.1)], "zeta": {"b": 1, "a": [1, 2.5]}, "name": "\u00fc"}
    if k % 3 == 0:
        out["repeats"] = {"n": 3, "score": "bcr", "sd": {"bcr": 0.5}}
    return out


def _space(tmp_path: Path) -> Space:
    path = tmp_path / "mixed.yaml"
    path.write_text(SPACE)
    return Space.from_yaml(path)


def _study(tmp_path: Path, budget: int, resume: bool = False) -> Study:
    return Study(_space(tmp_path), "random", budget=budget, seed=2, objective=rich, plots=False,
                 test_best=False, run_dir=tmp_path / "run", resume=resume)  # fmt: skip


def test_a_kept_entry_is_the_normalised_row_and_its_line(tmp_path):
    study = _study(tmp_path, 120)
    study.run()
    from vprsearch.journal.core import Journal

    with Journal(tmp_path / "run" / "journal.sqlite") as j:
        texts = j.trial_texts()
        rows = j.trials(candidates=False)
    assert len(texts) == len(rows) == 120
    statuses = set()
    for text_row, row in zip(texts, rows):
        trial, line = _kept_entry(text_row, "recall@1")
        expected = _normalise_trial(leaderboard_row(row), "recall@1", 0)
        assert trial == expected
        assert list(trial) == list(expected)  # the key order is the line's
        assert line == trial_line(expected)
        statuses.add(trial["status"])
    assert statuses == {"ok", "failed"}


def test_the_written_file_is_the_fresh_one_after_a_metrics_update_and_a_resume(tmp_path):
    study = _study(tmp_path, 60)
    study.run()
    board, journal = study.board, study.journal
    path = tmp_path / "run" / "leaderboard.json"

    def fresh() -> str:
        text = path.read_text()
        updated = json.loads(text)["run"]["updated"]
        lb = board.leaderboard(finished=True)
        lb["run"]["updated"] = updated  # the one field that is the time of the rewrite
        lb["run"]["wall_seconds"] = json.loads(text)["run"]["wall_seconds"]
        return leaderboard_text(lb)

    # the study is closed; a board over a reopened journal, as a resume would make it
    from vprsearch.journal.core import Journal

    journal = Journal(path.parent / "journal.sqlite")
    board.journal = journal
    board.write(finished=True)
    assert path.read_text() == fresh()
    best = json.loads(path.read_text())["best"]["number"]
    journal.update_metrics(best, {"test": {"recall@1": 0.5}})
    board.write(finished=True)
    assert path.read_text() == fresh()
    assert json.loads(path.read_text())["best"]["metrics"]["test"] == {"recall@1": 0.5}
    journal.close()
    _study(tmp_path, 90, resume=True).run()
    lb = json.loads(path.read_text())
    assert len(lb["trials"]) == 90 and lb["counts"]["trials"] == 90
