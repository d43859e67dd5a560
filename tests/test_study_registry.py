"""The serial Study (repeats, failures, direction, seeds) and the optimizer registry."""

from __future__ import annotations

import json
import math
import sys
import textwrap

import numpy as np
import pytest

from vprsearch.optimizers import base
from vprsearch.optimizers.base import (
    Optimizer,
    OptimizerError,
    Result,
    get_optimizer,
    make_optimizer,
    register_optimizer,
)
from vprsearch.space.core import Space
from vprsearch.study import Study, TrialFailed, trial_seed


def cat_space(direction="maximize"):
    return Space.from_dict(
        {
            "name": "tiny",
            "objective": {"model": "forestsnet", "score": "recall@1", "direction": direction},
            "params": {
                "a": {"type": "categorical", "choices": [1, 2, 3]},
                "b": {"type": "float", "low": 0.0, "high": 1.0},
            },
        }
    )


class ListOptimizer(Optimizer):
    """Asks a fixed list of unit-cube points, recording what it is told."""

    name = "list-test"
    option_defaults = {"points": None}

    def __init__(self, space, *, seed, budget=None, **options):
        super().__init__(space, seed=seed, budget=budget, **options)
        self.i = 0
        self.told: list[Result] = []

    def _ask(self, n):
        pts = self.options["points"]
        out = []
        while len(out) < n and self.i < len(pts):
            out.append(self._candidate(np.asarray(pts[self.i])))
            self.i += 1
        return out

    def _tell(self, results):
        self.told.extend(results)

    def _done(self):
        return self.i >= len(self.options["points"])

    def _state(self):
        return {"i": self.i}

    def _load_state(self, s):
        self.i = s["i"]


def test_repeats_answered_from_memory_and_counted():
    space = cat_space()
    pts = [[0.1, 0.5], [0.2, 0.5], [0.9, 0.5], [0.1, 0.5]]  # 1st, 2nd and 4th decode alike
    calls = []

    def objective(params):
        calls.append(params)
        return params["a"] / 10

    opt = ListOptimizer(space, seed=0, budget=10, points=pts)
    study = Study(space, opt, budget=10, objective=objective)
    best = study.run()
    assert len(calls) == 2  # (1, .5) and (3, .5) evaluated once each
    assert study.n_evaluations == 2 and study.n_repeats == 2
    assert [t.repeat_of for t in study.history] == [None, 0, None, 0]
    assert best.params == {"a": 3, "b": 0.5} and best.value == pytest.approx(0.3)
    # maximize: the optimizer is told the negated score
    assert [r.loss for r in opt.told] == pytest.approx([-0.1, -0.1, -0.3, -0.1])


def test_minimize_is_not_negated():
    space = cat_space("minimize")
    opt = ListOptimizer(space, seed=0, points=[[0.9, 0.0]])
    study = Study(space, opt, budget=5, objective=lambda p: 2.5)
    study.run()
    assert opt.told[0].loss == 2.5 and study.best.value == 2.5


def test_failures_are_recorded_and_the_study_goes_on():
    space = cat_space()
    pts = [[0.1, 0.1], [0.5, 0.2], [0.9, 0.3], [0.9, 0.9]]

    def objective(params):
        if params["b"] == pytest.approx(0.1):
            raise RuntimeError("boom")
        if params["b"] == pytest.approx(0.2):
            return float("nan")
        if params["b"] == pytest.approx(0.3):
            raise TrialFailed("loss went NaN at step 3")
        return {"recall@1": 0.7, "size_mib": 1.5}

    opt = ListOptimizer(space, seed=0, points=pts)
    study = Study(space, opt, budget=10, objective=objective)
    best = study.run()
    st = [(t.status, (t.reason or "").split("\n")[0]) for t in study.history]
    assert st[0] == ("failed", "RuntimeError: boom")
    assert st[1] == ("failed", "score recall@1 is nan")
    assert st[2] == ("failed", "loss went NaN at step 3")
    assert st[3] == ("ok", "")
    assert best.number == 3 and best.metrics["size_mib"] == 1.5
    assert [r.status for r in opt.told] == ["failed", "failed", "failed", "ok"]
    assert all(r.loss is None for r in opt.told[:3])


def test_budget_counts_new_evaluations():
    space = cat_space()
    pts = [[0.1, 0.5]] * 3 + [[u, u] for u in np.linspace(0, 1, 20)]
    opt = ListOptimizer(space, seed=0, budget=7, points=pts)
    study = Study(space, opt, budget=7, objective=lambda p: p["b"])
    study.run()
    # repeats are free: 7 new evaluations, and the optimizer got its 2 asks back
    assert study.n_evaluations == 7 and study.n_repeats == 2 and opt.n_asked == 9


def test_an_optimizer_that_only_repeats_still_ends():
    space = cat_space()
    opt = ListOptimizer(space, seed=0, budget=4, points=[[0.1, 0.5]] * 100)
    study = Study(space, opt, budget=4, objective=lambda p: 1.0)
    study.run()
    assert study.n_evaluations == 1 and opt.n_asked == 20  # capped at 5x the budget


def test_trial_seed_depends_on_run_seed_and_number():
    seeds = {trial_seed(s, n) for s in range(3) for n in range(50)}
    assert len(seeds) == 150
    assert trial_seed(4, 7) == trial_seed(4, 7)
    assert 0 <= trial_seed(0, 0) < 2**31


def test_objective_seed_keyword_receives_trial_seed():
    space = cat_space()
    got = []
    opt = ListOptimizer(space, seed=0, points=[[0.1, 0.1], [0.9, 0.9]])
    Study(space, opt, budget=5, seed=11, objective=lambda params, seed: got.append(seed) or 1.0).run()
    assert got == [trial_seed(11, 0), trial_seed(11, 1)]


def test_ok_result_needs_finite_loss():
    space = cat_space()
    c = ListOptimizer(space, seed=0, points=[[0, 0]]).ask(1)[0]
    with pytest.raises(ValueError, match="finite loss"):
        Result(c, "ok", math.nan)
    with pytest.raises(ValueError, match="status must be one of"):
        Result(c, "crashed", 1.0)


def test_penalty_is_worse_than_every_ok():
    space = cat_space()
    opt = ListOptimizer(space, seed=0, points=[[0, 0]] * 3)
    c = opt.ask(3)
    assert opt.penalised_loss(Result(c[0], "failed")) == 1e12
    opt.tell([Result(c[0], "ok", -3.0), Result(c[1], "ok", 5.0)])
    assert opt.penalised_loss(Result(c[2], "timeout")) == 10.0


def test_state_dict_is_json_and_restores():
    space = cat_space()
    pts = [[u, 1 - u] for u in np.linspace(0, 1, 6)]
    a = ListOptimizer(space, seed=3, budget=6, points=pts)
    a.ask(2)
    state = json.loads(json.dumps(a.state_dict()))
    b = ListOptimizer(space, seed=3, budget=6, points=pts)
    b.load_state_dict(state)
    assert [c.to_dict() for c in a.ask(4)] == [c.to_dict() for c in b.ask(4)]


# --------------------------------------------------------------- registry
def test_register_and_lookup():
    @register_optimizer("unit-test-opt")
    class UnitOpt(ListOptimizer):
        description = "for the test"

    try:
        cls, implied = get_optimizer("unit-test-opt")
        assert cls is UnitOpt and implied == {}
        opt = make_optimizer("unit-test-opt", cat_space(), seed=0, points=[[0, 0]])
        assert isinstance(opt, UnitOpt)
    finally:
        base._REGISTRY.pop("unit-test-opt")


def test_unknown_name_lists_known_ones():
    with pytest.raises(OptimizerError, match=r"unknown optimizer 'nope'; known: \["):
        get_optimizer("nope")


def test_unknown_option_is_refused():
    with pytest.raises(OptimizerError, match=r"unknown option\(s\) \['colour'\]; allowed: \['points'\]"):
        ListOptimizer(cat_space(), seed=0, colour="red")


def test_register_needs_an_optimizer_class():
    with pytest.raises(TypeError, match="needs an Optimizer subclass"):
        register_optimizer("bad")(object)


def test_entry_point_plugin_is_discovered(tmp_path, monkeypatch):
    pkg = tmp_path / "my_plugin_opt.py"
    pkg.write_text(
        textwrap.dedent("""
        import numpy as np
        from vprsearch.optimizers import Optimizer

        class CentreOptimizer(Optimizer):
            description = "asks the centre of the cube"
            def _ask(self, n):
                return [self._candidate(np.full(self.dim, 0.5)) for _ in range(n)]
            def _tell(self, results):
                pass
    """)
    )
    dist = tmp_path / "my_plugin_opt-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-plugin-opt\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[vprsearch.optimizers]\ncentre = my_plugin_opt:CentreOptimizer\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    base.reload_entry_points()
    try:
        cls, _ = get_optimizer("centre")
        assert cls.__name__ == "CentreOptimizer"
        opt = make_optimizer("centre", cat_space(), seed=0, budget=2)
        assert [c.params for c in opt.ask(5)] == [{"a": 2, "b": 0.5}] * 2
    finally:
        base._REGISTRY.pop("centre", None)
        sys.modules.pop("my_plugin_opt", None)


def test_best_is_the_leaderboards_first_row_when_a_minimised_tiebreak_is_missing():
    # three trials tie on recall@1; the tiebreak size_mib (smaller is better) is missing on
    # the first, so the leaderboard ranks it last among the tied ones; Study.best must agree
    space = Space.from_dict(
        {
            "name": "tiny",
            "objective": {"model": "forestsnet", "score": "recall@1", "direction": "maximize", "tiebreak": "size_mib"},
            "params": {"a": {"type": "categorical", "choices": [1, 2, 3]}},
        }
    )
    sizes = {1: None, 2: 2.0, 3: 1.0}

    def objective(params):
        out = {"recall@1": 0.5}
        if sizes[params["a"]] is not None:
            out["size_mib"] = sizes[params["a"]]
        return out

    opt = ListOptimizer(space, seed=0, budget=3, points=[[0.1], [0.5], [0.9]])
    study = Study(space, opt, budget=3, objective=objective)
    best = study.run()
    first = study.leaderboard()["trials"][0]
    assert best.params == {"a": 3} and first["number"] == best.number
