"""optuna:tpe / optuna:cmaes adapter: mapping, failures, seeding, replayed state, quality."""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np
import pytest

from vprsearch.optimizers import Optimizer, OptimizerError, Result, make_optimizer
from vprsearch.space.core import Space

optuna = pytest.importorskip(
    "optuna", reason="optuna is not installed (pip install vprsearch[optuna]); adapter tests skipped"
)

HAS_CMAES = importlib.util.find_spec("cmaes") is not None
ALGOS = [
    "tpe",
    pytest.param(
        "cmaes",
        marks=pytest.mark.skipif(not HAS_CMAES, reason="the 'cmaes' package is not installed (pip install cmaes)"),
    ),
]

OBJ = {"model": "forestsnet", "score": "recall@1"}  # validation only; tests compute losses
SHIFT = np.array([3.1, -2.4, 1.7, -3.6, 0.8])  # optimum of the shifted sphere in [-5, 5]^5


def space5() -> Space:
    return Space.from_dict(
        {"name": "cube", "objective": OBJ, "params": {"x": {"type": "float", "low": -5, "high": 5, "size": 5}}}
    )


def shifted_sphere(params: dict) -> float:
    v = np.array([params[f"x{i}"] for i in range(5)])
    return float(np.sum((v - SHIFT) ** 2))


def drive(opt: Optimizer, batch: int = 1, fail_every: int = 0) -> list:
    """Ask/tell until the budget is spent; every ``fail_every``-th candidate fails."""
    out = []
    while not opt.finished:
        cands = opt.ask(batch)
        if not cands:
            break
        out.extend(cands)
        opt.tell(
            [
                Result(c, "failed")
                if fail_every and c.id % fail_every == fail_every - 1
                else Result(c, "ok", shifted_sphere(c.params))
                for c in reversed(cands)
            ]
        )
    return out


@pytest.mark.parametrize("algo", ALGOS)
def test_unit_cube_mapping_and_failed_trials(algo: str) -> None:
    opt = make_optimizer(f"optuna:{algo}", space5(), seed=0, budget=12)
    cands = drive(opt, batch=2, fail_every=4)
    trials = opt.study.trials
    assert len(trials) == 12
    for c in cands:
        t = trials[c.tag["trial"]]
        assert [t.params[f"u{i}"] for i in range(5)] == c.x.tolist()  # same cube
        assert c.params == space5().decode(c.x)
        if c.id % 4 == 3:
            assert t.state == optuna.trial.TrialState.FAIL
        else:
            assert t.state == optuna.trial.TrialState.COMPLETE
            assert t.value == pytest.approx(shifted_sphere(c.params))
    ok = [shifted_sphere(c.params) for c in cands if c.id % 4 != 3]
    assert opt.best_loss == pytest.approx(min(ok))
    assert opt.study.best_value == pytest.approx(min(ok))


@pytest.mark.parametrize("algo", ALGOS)
def test_seeding(algo: str) -> None:
    run = lambda seed: np.array(
        [c.x for c in drive(make_optimizer(f"optuna:{algo}", space5(), seed=seed, budget=15, n_startup_trials=5))]
    )
    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("algo", ALGOS)
def test_state_round_trip_by_replay(algo: str) -> None:
    """Save mid-run (with failures and pending trials), replay, continue identically."""
    kw = dict(seed=5, budget=30, n_startup_trials=4)
    ref = make_optimizer(f"optuna:{algo}", space5(), **kw)
    opt = make_optimizer(f"optuna:{algo}", space5(), **kw)
    for o in (ref, opt):  # identical histories up to the save point
        for _ in range(5):
            cs = o.ask(3)
            o.tell([Result(c, "failed") if c.id == 4 else Result(c, "ok", shifted_sphere(c.params)) for c in cs])
    pending = opt.ask(2)
    ref_pending = ref.ask(2)
    state = json.loads(json.dumps(opt.state_dict()))
    opt.close()
    new = make_optimizer(f"optuna:{algo}", space5(), **kw)
    new.load_state_dict(state)
    # the pending trials come back under the same numbers and are told normally
    for o, cs in ((ref, ref_pending), (new, pending)):
        o.tell([Result(c, "ok", shifted_sphere(c.params)) for c in cs])
    assert [c.x.tolist() for c in pending] == [c.x.tolist() for c in ref_pending]
    a, b = drive(ref, batch=2), drive(new, batch=2)
    assert len(a) == len(b) == 30 - 17
    assert [c.x.tolist() for c in a] == [c.x.tolist() for c in b]
    assert [c.id for c in a] == [c.id for c in b] == list(range(17, 30))
    assert new.best_loss == ref.best_loss


def test_replay_mismatch_is_an_error() -> None:
    opt = make_optimizer("optuna:tpe", space5(), seed=1, budget=5)
    drive(opt)
    state = json.loads(json.dumps(opt.state_dict()))
    state["impl"]["log"][0][2][0] += 1e-3  # a history this sampler would not have drawn
    new = make_optimizer("optuna:tpe", space5(), seed=1, budget=5)
    with pytest.raises(OptimizerError, match="does not reproduce"):
        new.load_state_dict(state)


@pytest.mark.parametrize("algo", ALGOS)
def test_beats_random_search_median_on_shifted_sphere(algo: str) -> None:
    best = {}
    for name in (f"optuna:{algo}", "random"):
        best[name] = [
            min(shifted_sphere(c.params) for c in drive(make_optimizer(name, space5(), seed=s, budget=100), batch=4))
            for s in range(5)
        ]
    assert np.median(best[f"optuna:{algo}"]) < np.median(best["random"])


def test_bad_options() -> None:
    with pytest.raises(OptimizerError, match="sigma0"):
        make_optimizer("optuna:tpe", space5(), seed=0, sigma0=0.2)
    with pytest.raises(OptimizerError, match="multivariate"):
        make_optimizer("optuna:cmaes", space5(), seed=0, multivariate=True)
    with pytest.raises(OptimizerError, match="n_startup_trials"):
        make_optimizer("optuna:tpe", space5(), seed=0, n_startup_trials=-1)
    with pytest.raises(OptimizerError, match="optuna:nope"):
        make_optimizer("optuna:nope", space5(), seed=0)


def test_unknown_trial_is_an_error() -> None:
    opt = make_optimizer("optuna:tpe", space5(), seed=0, budget=5)
    c = opt.ask(1)[0]
    opt.tell([Result(c, "ok", 1.0)])
    with pytest.raises(OptimizerError, match="not pending"):
        opt.tell([Result(c, "ok", 1.0)])


def test_missing_optuna_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna -> ImportError
    with pytest.raises(OptimizerError, match=r"pip install vprsearch\[optuna\]"):
        make_optimizer("optuna:tpe", space5(), seed=0)
