"""roa mode: adaptive — the trust-region step against hand-worked quadratics, the
adaptation rules, determinism, an exact JSON state round trip across its phases and a
restart, the budget spent in a study, and its option checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vprsearch.objectives.functions import make_function
from vprsearch.optimizers import OptimizerError, Result, make_optimizer
from vprsearch.optimizers.roa_adaptive import AdaptiveEngine, _lehmer, adaptive_n_agents, stall_steps
from vprsearch.optimizers.roa_local import _ball_step, fit_quadratic, n_quadratic, trust_region_step, update_radius
from vprsearch.space.core import Space


def space(d: int) -> Space:
    return Space.from_dict(
        {
            "name": "t",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "float", "low": 0, "high": 1, "size": d}},
        }
    )


def drive(opt, f, n=3, stop_after=None):
    seen = []
    while not opt.finished:
        cands = opt.ask(n)
        seen += cands
        if stop_after is not None and len(seen) >= stop_after:
            return seen, cands
        opt.tell([Result(c, "ok", f(c.x)) for c in cands])
    return seen, []


# ------------------------------------------------------- the local model, by hand
def test_fit_recovers_an_exact_quadratic_and_the_step_is_newtons():
    rng = np.random.default_rng(0)
    d = 3
    H = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    g = np.array([0.3, -0.2, 0.1])
    S = rng.uniform(-1, 1, (n_quadratic(d) + 5, d))
    f = 7.0 + S @ g + 0.5 * np.einsum("mi,ij,mj->m", S, H, S)
    g_fit, H_fit = fit_quadratic(S, f)
    np.testing.assert_allclose(g_fit, g, atol=1e-10)
    np.testing.assert_allclose(H_fit, H, atol=1e-10)
    s = _ball_step(g, H)  # ||H^-1 g|| < 1: the Newton step
    np.testing.assert_allclose(s, -np.linalg.solve(H, g), atol=1e-12)


def test_above_20_dimensions_the_model_is_separable():
    rng = np.random.default_rng(2)
    d = 25
    assert n_quadratic(d) == 51 and n_quadratic(20) == 231
    h = rng.uniform(1, 3, d)
    g = rng.uniform(-1, 1, d)
    S = rng.uniform(-1, 1, (60, d))
    g_fit, H_fit = fit_quadratic(S, 2.0 + S @ g + 0.5 * np.sum(h * S * S, axis=1))
    np.testing.assert_allclose(g_fit, g, atol=1e-9)
    np.testing.assert_allclose(H_fit, np.diag(h), atol=1e-9)


def test_ball_step_on_the_boundary_and_with_negative_curvature():
    H = np.diag([1.0, 2.0])
    g = np.array([-4.0, 0.0])  # Newton step (4, 0) is outside: the step is (1, 0)
    np.testing.assert_allclose(_ball_step(g, H), [1.0, 0.0], atol=1e-9)
    s = _ball_step(np.array([0.0, -1.0]), np.diag([1.0, -3.0]))  # concave along y: to the boundary
    assert np.linalg.norm(s) == pytest.approx(1.0, abs=1e-9) and s[1] > 0.99


def test_trust_region_step_finds_a_sphere_minimum_and_the_radius_rules():
    rng = np.random.default_rng(1)
    o = np.array([0.3, 0.6])
    f = lambda x: np.sum((x - o) ** 2, axis=-1)  # noqa: E731
    c = np.array([0.5, 0.5])
    Y = c + 0.2 * rng.uniform(-1, 1, (12, 2))
    x, pred = trust_region_step(c, float(f(c)), Y, f(Y), 0.4)
    np.testing.assert_allclose(x, o, atol=1e-9)  # the exact model's minimiser, inside the radius
    assert pred == pytest.approx(f(c) - f(o), rel=1e-9)
    assert update_radius(0.1, 0.9, 1.0) == 0.2 and update_radius(0.1, 0.05, 1.0) == 0.05
    assert update_radius(0.1, 0.9, 0.5) == 0.1 and update_radius(0.4, 1.0, 1.0) == 0.5  # at most 0.5


def test_adaptation_rules():
    assert _lehmer([0.5, 1.0]) == pytest.approx(1.25 / 1.5)
    assert adaptive_n_agents(100) == 5 and adaptive_n_agents(500) == 11 and adaptive_n_agents(10**6) == 20
    eng = AdaptiveEngine(2, 100, np.random.default_rng(0))
    eng.F = np.array([0.2, 0.8, 0.5, 0.5, 0.5])
    eng.fX = np.full(5, 10.0)
    eng.sfo = np.array([True, True, False, False, False])
    eng._adapt(np.array([5.0, 5.0, 20.0, 20.0, 20.0]), np.array([1.0, 9.0, 20.0, 20.0, 1.0]))
    assert eng.mu_f == pytest.approx(0.9 * 0.5 + 0.1 * _lehmer([0.2, 0.5]))  # agents 0 and 4: V' beat V
    # SFO improved 2/2, WOA 1/3: p <- 0.9 * 0.5 + 0.1 * 1 / (1 + 1/3)
    assert eng.p_sfo == pytest.approx(0.45 + 0.1 * 0.75)


# ------------------------------------------------------------- the optimizer
def test_adaptive_solves_a_rotated_ill_conditioned_quadratic_in_100_evaluations():
    for seed in range(3):
        p = make_function("schwefel_1_2", 5, "shifted_rotated", seed=seed, lb=0.0, ub=1.0)
        opt = make_optimizer("roa", space(5), seed=seed, budget=100, mode="adaptive")
        seen, _ = drive(opt, lambda x: float(p(x)), n=1)  # noqa: B023
        assert len(seen) == 100 and opt.best_loss < 1e-8, (seed, opt.best_loss)


def test_same_seed_same_asks_and_exact_state_round_trip_across_a_restart():
    f = lambda x: float(np.sum((x - 0.37) ** 2))  # noqa: E731
    kw = dict(seed=2, budget=400, mode="adaptive")
    full, _ = drive(make_optimizer("roa", space(2), **kw), f)
    again, _ = drive(make_optimizer("roa", space(2), **kw), f)
    other, _ = drive(make_optimizer("roa", space(2), **dict(kw, seed=3)), f)
    np.testing.assert_array_equal([c.x for c in full], [c.x for c in again])
    assert not np.array_equal([c.x for c in full], [c.x for c in other])
    for cut in (7, 60, 250):  # global phase, local phase, after a restart
        opt = make_optimizer("roa", space(2), **kw)
        part, untold = drive(opt, f, stop_after=cut)
        fresh = make_optimizer("roa", space(2), **dict(kw, seed=99))
        fresh.load_state_dict(json.loads(json.dumps(opt.state_dict(), allow_nan=False)))
        fresh.tell([Result(c, "ok", f(c.x)) for c in untold])
        rest, _ = drive(fresh, f)
        np.testing.assert_array_equal([c.x for c in part + rest], [c.x for c in full])
    assert opt.engine.cycle >= 2  # the sphere converged and the run restarted


def test_adaptive_spends_its_budget_in_a_study_and_checks_its_options():
    from vprsearch.study import Study

    sp = Space.from_dict(
        {
            "name": "s",
            "objective": {"function": "rastrigin", "variant": "shifted"},
            "params": {"x": {"type": "float", "low": -5.12, "high": 5.12, "size": 3}},
        }
    )
    study = Study(sp, "roa", budget=60, seed=1, optimizer_options={"mode": "adaptive"}, plots=False, test_best=False)
    study.run()
    assert study.n_evaluations == 60
    from test_roa_budget import SPACE, score  # the 48-point grid: steps below its resolution restart

    for seed in range(3):
        study = Study(
            Space.from_dict(SPACE),
            "roa",
            budget=16,
            seed=seed,
            objective=score,
            optimizer_options={"mode": "adaptive"},
            plots=False,
            test_best=False,
        )
        study.run()
        assert study.n_evaluations == 16 and len(study.trials) < 40
    with pytest.raises(OptimizerError, match="applies to mode adaptive only"):
        make_optimizer("roa", space(2), seed=0, ablate=["lhs"])
    with pytest.raises(OptimizerError, match="must be a list of"):
        make_optimizer("roa", space(2), seed=0, mode="adaptive", ablate=["nothing"])
    with pytest.raises(OptimizerError, match="applies to mode standard only"):
        make_optimizer("roa", space(2), seed=0, mode="adaptive", iterations=5)
    with pytest.raises(OptimizerError, match="mode"):
        make_optimizer("roa", space(2), seed=0, mode="fast")


# ------------------------------------------------- plateaus and stalled cycles
def _local(dim: int, seed: int, ablate: tuple[str, ...] = ()) -> AdaptiveEngine:
    """An engine driven on a constant loss to its first local step."""
    eng = AdaptiveEngine(dim, 200, np.random.default_rng(seed), ablate=ablate)
    while eng.phase != "local":
        eng.tell(np.full(eng.pending.shape[0], 3.0))
    return eng


def test_a_flat_local_step_sets_a_radius_floor_of_twice_the_radius():
    eng = _local(3, 0)
    d0 = eng.delta
    eng.tell(np.full(eng.pending.shape[0], 3.0))  # every point of the step on the centre's level
    assert eng.floor == pytest.approx(min(2 * d0, 0.5)) and eng.delta == eng.floor
    eng.tell(np.full(eng.pending.shape[0], 5.0))  # a worse step: the radius would halve, the floor holds it
    assert eng.delta == pytest.approx(min(2 * d0, 0.5))
    old = _local(3, 0, ablate=("flat",))  # without the rule a flat step shrinks the radius
    old.tell(np.full(old.pending.shape[0], 3.0))
    assert old.floor == 0.0 and old.delta == pytest.approx(0.5 * d0)


def test_a_stalled_local_phase_restarts_after_10_plus_2d_steps():
    d = 3
    eng = _local(d, 1)
    cycle = eng.cycle
    for _ in range(stall_steps(d) - 1):
        eng.tell(np.full(eng.pending.shape[0], 3.0))
    assert eng.cycle == cycle and eng.phase == "local" and eng.stall == stall_steps(d) - 1
    eng.tell(np.full(eng.pending.shape[0], 3.0))
    assert eng.cycle == cycle + 1 and eng.phase == "init"  # IPOP: a new, larger population
    assert eng.N == min(2 * (2 * d + 1), 4 * eng.N0)


def _step(seed: int):
    """The 5-d shifted, rotated step function on [-100, 100]^5 as a loss on the unit cube (f* = 0)."""
    p = make_function("step", 5, "shifted_rotated", seed=seed)
    return lambda x: float(p(p.lb + x * (p.ub - p.lb)))


def test_on_the_step_function_the_plateau_floor_reaches_the_optimum_the_old_rule_did_not():
    # development instances: with the floor these runs end in the optimum's cell (loss 0);
    # without it the radius shrinks inside a plateau, the cycle restarts, and none does
    for seed in (100, 102, 103):
        f = _step(seed)
        best = {}
        for ablate in ([], ["flat"]):
            opt = make_optimizer("roa", space(5), seed=seed, budget=500, mode="adaptive", ablate=ablate)
            drive(opt, f, n=1)
            best[bool(ablate)] = opt.best_loss
        assert best[False] == 0.0 and best[True] >= 1.0, (seed, best)


def test_exact_state_round_trip_with_a_plateau_floor_set():
    f = _step(100)
    kw = dict(seed=100, budget=300, mode="adaptive")
    full, _ = drive(make_optimizer("roa", space(5), **kw), f, n=1)
    opt = make_optimizer("roa", space(5), **kw)
    part, untold = drive(opt, f, n=1, stop_after=200)
    assert opt.engine.floor > 0  # the cut falls after a flat step
    fresh = make_optimizer("roa", space(5), **dict(kw, seed=7))
    fresh.load_state_dict(json.loads(json.dumps(opt.state_dict(), allow_nan=False)))
    fresh.tell([Result(c, "ok", f(c.x)) for c in untold])
    rest, _ = drive(fresh, f, n=1)
    np.testing.assert_array_equal([c.x for c in part + rest], [c.x for c in full])
