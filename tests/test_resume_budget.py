"""``--resume --budget 2N`` runs N more trials for random, grid, mcmc and nlopt, the same
trials one uninterrupted run with budget 2N makes; what cannot extend is refused by name
before anything is written."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from vprsearch.space.core import Space
from vprsearch.study import Study, StudyError

SPACE = Space.from_dict(
    {
        "name": "sph",
        "objective": {"function": "sphere"},
        # floats only: no two points decode alike, so no repeat changes what a budget counts
        "params": {"x": {"type": "float", "low": -5, "high": 5, "size": 3}},
        "grid": {"points": 8},
    }
)


def rows(run: Path) -> list[tuple]:
    con = sqlite3.connect(str(run / "journal.sqlite"))
    try:
        return con.execute("SELECT number, params, status, value FROM trials ORDER BY number").fetchall()
    finally:
        con.close()


def study(run: Path, optimizer: str, budget: int, resume: bool = False, **options) -> Study:
    return Study(
        SPACE,
        optimizer,
        budget=budget,
        seed=3,
        run_dir=run,
        resume=resume,
        plots=False,
        optimizer_options=options or None,
        max_failures=None,
    )


@pytest.mark.filterwarnings("ignore:grid search on space")
@pytest.mark.parametrize("optimizer", ["random", "sobol", "grid", "mcmc", "nlopt:direct", "nlopt:crs2_lm"])
def test_resume_with_twice_the_budget_runs_the_uninterrupted_trials(tmp_path, optimizer):
    n = 24
    first = study(tmp_path / "a", optimizer, n)
    first.run()
    before = rows(tmp_path / "a")
    assert first.n_evaluations == n
    resumed = study(tmp_path / "a", optimizer, 2 * n, resume=True)
    assert resumed.budget_extended_from == n
    resumed.run()
    assert resumed.n_evaluations == 2 * n  # N more evaluations, not 0
    after = rows(tmp_path / "a")
    assert after[: len(before)] == before  # every finished row kept
    whole = study(tmp_path / "b", optimizer, 2 * n)
    whole.run()
    assert after == rows(tmp_path / "b")  # exactly the run that had the larger budget from the start


def test_grid_with_every_point_asked_is_refused_by_name(tmp_path):
    small = Space.from_dict(
        {
            "name": "g",
            "objective": {"function": "sphere"},
            "params": {"c": {"type": "categorical", "choices": [1, 2, 3]}},
        }
    )
    run = tmp_path / "g"
    Study(small, "grid", budget=3, seed=0, run_dir=run, plots=False).run()
    before = rows(run)
    with pytest.raises(StudyError, match=r"optimizer 'grid' cannot use a budget above 3: every one of its 3 points"):
        Study(small, "grid", budget=6, seed=0, run_dir=run, resume=True, plots=False)
    assert rows(run) == before


def test_nlopt_that_finished_on_its_own_is_refused_by_name(tmp_path):
    run = tmp_path / "n"
    first = study(run, "nlopt:neldermead", 200, xtol_rel=1e-2, restarts=False)
    first.run()
    assert first.optimizer.nlopt_result in (3, 4)  # ended on its own, before the budget
    used = first.n_evaluations
    assert used < 200
    before = rows(run)
    with pytest.raises(StudyError, match=r"optimizer 'nlopt' cannot use a budget above .*finished on its own"):
        study(run, "nlopt:neldermead", 400, resume=True, xtol_rel=1e-2, restarts=False)
    assert rows(run) == before


def test_nlopt_that_converges_restarts_and_a_larger_budget_resumes_the_larger_run(tmp_path):
    # with restarts (the default) neldermead converges (xtol) and starts again, so it spends
    # its budget, and a resume with twice the budget is exactly the run that had it
    first = study(tmp_path / "a", "nlopt:neldermead", 100, xtol_rel=1e-2)
    first.run()
    assert first.n_evaluations == 100 and first.optimizer.restarts >= 1
    before = rows(tmp_path / "a")
    resumed = study(tmp_path / "a", "nlopt:neldermead", 200, resume=True, xtol_rel=1e-2)
    resumed.run()
    after = rows(tmp_path / "a")
    assert resumed.n_evaluations == 200 and after[:100] == before
    whole = study(tmp_path / "b", "nlopt:neldermead", 200, xtol_rel=1e-2)
    whole.run()
    assert after == rows(tmp_path / "b") and whole.optimizer.restarts > first.optimizer.restarts


@pytest.mark.parametrize("optimizer", ["mcmc", "nlopt:direct"])
def test_a_run_interrupted_mid_way_and_resumed_with_more_budget_is_the_larger_run(tmp_path, optimizer):
    """The state saved mid-run (library still running) is replayed under the raised budget."""

    def stop_at_ten(trial) -> None:
        if trial.number == 9:
            raise KeyboardInterrupt

    first = study(tmp_path / "a", optimizer, 24)
    first.callbacks.append(stop_at_ten)
    with pytest.raises(KeyboardInterrupt):
        first.run()
    resumed = study(tmp_path / "a", optimizer, 48, resume=True)
    resumed.run()
    assert resumed.n_evaluations == 48
    whole = study(tmp_path / "b", optimizer, 48)
    whole.run()
    assert rows(tmp_path / "a") == rows(tmp_path / "b")


def test_a_run_resumed_with_fewer_workers_than_it_had_in_flight_runs_them_as_slots_free(tmp_path):
    """Three trials in flight at the interrupt, one worker on resume: the three are run
    again one by one (the executor was once overfilled and the resume refused), and the
    run ends as the uninterrupted one."""

    def stop_at_first(trial) -> None:
        raise KeyboardInterrupt

    first = Study(
        SPACE, "random", budget=12, seed=3, run_dir=tmp_path / "a", plots=False, workers=3, executor="process"
    )
    first.callbacks.append(stop_at_first)
    with pytest.raises(KeyboardInterrupt):
        first.run()
    con = sqlite3.connect(str(tmp_path / "a" / "journal.sqlite"))
    try:
        pending = con.execute("SELECT COUNT(*) FROM trials WHERE status != 'ok'").fetchone()[0]
    finally:
        con.close()
    assert pending >= 2  # more left to run again than the resumed run has workers
    resumed = study(tmp_path / "a", "random", 12, resume=True)  # serial: one worker
    resumed.run()
    assert resumed.n_evaluations == 12
    whole = study(tmp_path / "b", "random", 12)
    whole.run()
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
