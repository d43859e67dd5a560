"""``--resume R --budget 2N`` runs N more trials for roa: the state keeps its N and T
(derived from the first budget), and the engine goes on into new iterations; the
first rows are the finished run's, the new ones distinct evaluations; a resume with
the same budget adds nothing (``vprsearch run --resume R --budget 2N`` is this path:
the CLI builds the same Study)."""

from __future__ import annotations

import shutil

import pytest

from vprsearch.space.core import Space
from vprsearch.study import Study

SPACE = {
    "name": "sphere4",
    "objective": {"function": "sphere", "variant": "shifted"},
    "params": {"x": {"type": "float", "low": -5.0, "high": 5.0, "size": 4}},
}


def rows(study: Study) -> list[tuple]:
    return [(t.number, t.x, t.value, t.status, t.repeat_of) for t in study.history]


def run(run_dir, budget: int, resume: bool, mode: dict | None = None) -> Study:
    study = Study(
        Space.from_dict(SPACE),
        "roa",
        budget=budget,
        seed=3,
        optimizer_options=mode or {},
        run_dir=run_dir,
        resume=resume,
        plots=False,
        test_best=False,
    )
    study.run()
    return study


@pytest.mark.parametrize("mode", [{}, {"update": "sequential", "clamp": "original", "best": "original"}])
def test_resume_with_a_doubled_budget_runs_the_other_half(tmp_path, mode):
    study = run(tmp_path / "a", 40, False, mode)
    first = rows(study)
    assert study.n_evaluations == 40  # distinct; clamped corners repeat, free
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    doubled = run(tmp_path / "a", 80, True, mode)
    got = rows(doubled)
    assert doubled.n_evaluations == 80 and len(got) > len(first)
    assert got[: len(first)] == first  # the finished run's rows, untouched
    assert doubled.optimizer.n_agents == 4 and doubled.optimizer.engine.t0 > 0  # N of budget 40, extended
    assert rows(run(tmp_path / "b", 80, True, mode)) == got  # same seed, same continuation
    again = run(tmp_path / "a", 80, True, mode)  # nothing left to run
    assert rows(again) == got
