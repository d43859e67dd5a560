"""Every optimizer spends its budget of distinct evaluations on a discrete space.

On a space of ints and categoricals many asks decode to a configuration asked
before; the study answers such a repeat for free and hands the ask back. nlopt's
local methods used to converge inside a cell (and DIRECT to reach ``maxeval``
counting repeats), TPE to repeat its best until the study's 5x cap: all ended with
fewer distinct evaluations than the budget. Now nlopt restarts and the Optuna
adapter asks a random unseen configuration after a streak of repeats.
"""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest

from vprsearch.space.core import Space
from vprsearch.study import Study


def _space(a_high: int = 3, b: tuple = (-2, -1, 0, 1, 2), c_high: int = 1) -> Space:
    return Space.from_dict(
        {
            "name": "disc",
            "objective": {"model": "forestsnet", "score": "recall@1"},
            "params": {
                "a": {"type": "int", "low": -3, "high": a_high},
                "b": {"type": "categorical", "choices": list(b)},
                "c": {"type": "int", "low": -2, "high": c_high},
            },
        }
    )


MID = _space(a_high=1, b=(-1, 0, 1), c_high=0)  # 5 * 3 * 3 = 45 configurations
SMALL = _space(a_high=-2, b=(0, 1), c_high=0)  # 2 * 2 * 3 = 12 configurations


def _score(params: dict, seed: int = 0) -> dict:
    """A maximised score with its optimum at a = 1, b = -1, c = 0 (score 0)."""
    return {"recall@1": -((params["a"] - 1) ** 2 + (params["b"] + 1) ** 2 + 0.5 * params["c"] ** 2)}


def _study(space: Space, optimizer: str, budget: int, run: Path | None = None, resume: bool = False, **options):
    kwargs = {"run_dir": str(run), "resume": resume} if run is not None else {}
    return Study(
        space,
        optimizer,
        budget=budget,
        seed=5,
        objective=_score,
        plots=False,
        optimizer_options=options or None,
        max_failures=None,
        **kwargs,
    )


SPENDERS = ["nlopt:bobyqa", "nlopt:neldermead", "nlopt:direct", "optuna:tpe"]


def _needs(optimizer: str) -> None:
    if optimizer.startswith("optuna"):
        pytest.importorskip("optuna", reason="optuna is an optional dependency")


@pytest.mark.parametrize("optimizer", SPENDERS)
def test_each_spends_exactly_its_budget_of_distinct_evaluations(optimizer):
    _needs(optimizer)
    s = _study(MID, optimizer, 20)
    s.run()
    assert s.n_evaluations == 20 and s.stop_reason is None
    assert s.best is not None and s.best.value >= -1.0  # found a configuration next to the optimum


@pytest.mark.parametrize("optimizer", SPENDERS)
def test_on_a_space_smaller_than_the_budget_each_evaluates_every_configuration(optimizer):
    _needs(optimizer)
    s = _study(SMALL, optimizer, 20)
    s.run()
    assert s.n_evaluations == 12  # the space's size: every configuration, then the study's cap ends it


@pytest.mark.parametrize(
    ("optimizer", "off"), [("nlopt:neldermead", {"restarts": False}), ("optuna:tpe", {"stall": None})]
)
def test_the_old_behaviour_stays_available_and_spent_less(optimizer, off):
    _needs(optimizer)
    s = _study(MID, optimizer, 20, **off)
    s.run()
    assert s.n_evaluations < 20  # why the default changed


def _rows_hash(run: Path) -> str:
    con = sqlite3.connect(str(run / "journal.sqlite"))
    try:
        rows = con.execute("SELECT number, params, status, value, repeat_of FROM trials ORDER BY number").fetchall()
    finally:
        con.close()
    return hashlib.sha256(repr(rows).encode()).hexdigest()


@pytest.mark.parametrize("optimizer", ["nlopt:bobyqa", "optuna:tpe"])
def test_a_restarted_run_resumed_mid_way_equals_the_uninterrupted_run(tmp_path, optimizer):
    _needs(optimizer)

    def stop(trial) -> None:
        if trial.number == 25:  # after bobyqa's first restarts and TPE's first random asks
            raise KeyboardInterrupt

    first = _study(MID, optimizer, 20, run=tmp_path / "a")
    first.callbacks.append(stop)
    with pytest.raises(KeyboardInterrupt):
        first.run()
    if optimizer.startswith("nlopt"):
        assert first.optimizer.restarts >= 1  # the interruption falls after a restart
    else:  # ... and after a random unseen configuration was enqueued
        assert any("fixed_params" in t.system_attrs for t in first.optimizer.study.trials)
    resumed = _study(MID, optimizer, 20, run=tmp_path / "a", resume=True)
    resumed.run()
    whole = _study(MID, optimizer, 20, run=tmp_path / "b")
    whole.run()
    assert resumed.n_evaluations == whole.n_evaluations == 20
    assert _rows_hash(tmp_path / "a") == _rows_hash(tmp_path / "b")
