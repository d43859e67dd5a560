"""ROA: one iteration against the equations, the original mode's figures, counting,
clamping, budget, determinism, resume, and the Optimizer driver."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from vprsearch.optimizers.base import OptimizerError, Result, make_optimizer, seed_sequence
from vprsearch.optimizers.roa import ROA
from vprsearch.optimizers.roa_engine import ROAEngine, roa_minimize
from vprsearch.space.core import Space

_spec = importlib.util.spec_from_file_location(
    "roa_reference", Path(__file__).resolve().parents[1] / "benchmarks" / "roa_reference.py"
)
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)

ORIGINAL = dict(update="sequential", clamp="original", best="original")


def sphere1(x: np.ndarray) -> float:
    return float(np.sum(x * x))


def space(d: int) -> Space:
    return Space.from_dict(
        {
            "name": "t",
            "objective": {"model": "forestsnet", "score": "recall@1"},
            "params": {"x": {"type": "float", "low": -5, "high": 5, "size": d}},
        }
    )


def drive(opt, f, n: int = 7, shuffle: np.random.Generator | None = None, stop_after: int | None = None) -> list:
    """ask/tell loop; returns the candidates. ``stop_after``: stop once that many are
    asked, leaving the last ask's candidates untold (in ``drive.untold``)."""
    seen = []
    while not opt.finished:
        cands = opt.ask(n)
        if not cands:
            break
        seen += cands
        if stop_after is not None and len(seen) >= stop_after:
            drive.untold = cands
            return seen
        res = [Result(c, "ok", f(c.x)) for c in cands]
        if shuffle is not None:
            res = [res[j] for j in shuffle.permutation(len(res))]
        opt.tell(res)
    return seen


# ------------------------------------------------ one iteration, by hand
def _woa(best, x, a):
    return np.abs(best - x) * math.exp(a) * math.cos(2 * math.pi * a) + best  # Eqs. 9-10


def _sfo(best, xk, r):
    return best - (r * (best + xk) / 2 - xk)  # Eq. 7


def test_one_synchronous_iteration_matches_the_equations():
    N, d, T, seed = 6, 3, 4, 3
    lb, ub = np.array([-2.0, -1.0, 0.0]), np.array([3.0, 1.0, 5.0])
    o = np.array([2.5, -0.9, 4.8])  # optimum near a corner: clamping
    f = lambda P: np.sum((P - o) ** 2, axis=-1)  # noqa: E731
    eng = ROAEngine(lb, ub, N, T, np.random.default_rng(seed))
    g = np.random.default_rng(seed)  # the same draws, in MATLAB order
    X0 = lb + g.random((N, d)) * (ub - lb)
    Xp0 = lb + g.random((N, d)) * (ub - lb)
    H0 = (g.random(N) >= 0.5).astype(int)
    np.testing.assert_array_equal(eng.X, X0)
    np.testing.assert_array_equal(eng.X_prev, Xp0)
    np.testing.assert_array_equal(eng.H, H0)
    assert 0 < H0.sum() < N  # both hosts in play
    np.testing.assert_array_equal(eng.pending, X0)  # step (a): everything unknown
    fX = f(X0)
    eng.tell(fX)
    best = X0[np.argmin(fX)]
    np.testing.assert_array_equal(eng.best_x, best)
    # step (b): draws r1 (A), a, k, rand(d), randn
    t = 1
    r1, ua, k, r, n = (g.random(N), g.random(N), g.integers(N, size=N), g.random((N, d)), g.standard_normal(N))
    b = -(1 + t / T)
    a = (b - 1) * ua + 1
    for key, val in {"r1": r1, "a": a, "k": k, "r": r, "randn": n}.items():
        np.testing.assert_allclose(eng.draws[key], val, rtol=0, atol=1e-15)
    V = np.empty((N, d))
    Vp = np.empty((N, d))
    for i in range(N):
        v = _woa(best, X0[i], a[i]) if H0[i] == 0 else _sfo(best, X0[k[i]], r[i])
        V[i] = np.clip(v, lb, ub)  # clamp: before_eval
        Vp[i] = np.clip(V[i] + (V[i] - Xp0[i]) * n[i], lb, ub)  # Eq. 8
    np.testing.assert_allclose(eng.V, V, atol=1e-12)
    np.testing.assert_allclose(eng.Vp, Vp, atol=1e-12)
    np.testing.assert_allclose(eng.pending[0::2], V, atol=1e-12)
    np.testing.assert_allclose(eng.pending[1::2], Vp, atol=1e-12)
    fV, fVp = f(eng.V), f(eng.Vp)
    losses = np.empty(2 * N)
    losses[0::2], losses[1::2] = fV, fVp
    eng.tell(losses)
    # acceptance, new X and H, Eqs. 13-16 with the best over every evaluation so far
    allx = np.vstack([X0, np.stack([V, Vp], 1).reshape(-1, d)])  # V_1, V'_1, ...
    allf = np.concatenate([fX, losses])
    best2 = allx[np.argmin(allf)]
    np.testing.assert_allclose(eng.best_x, best2, atol=1e-12)
    coin = g.random(N)
    a1 = 2 - 2 * t / T
    A = 2 * a1 * r1 - a1
    np.testing.assert_allclose(eng.draws["A"], A, atol=1e-15)
    X1, H1 = np.empty((N, d)), H0.copy()
    accept = fVp < fV
    assert 0 < accept.sum() < N  # both branches in play
    for i in range(N):
        if accept[i]:
            X1[i], H1[i] = Vp[i], int(coin[i] >= 0.5)
        else:
            X1[i] = V[i] - A[i] * (V[i] - 0.1 * best2)
    np.testing.assert_allclose(eng.X_prev, X1, atol=1e-12)  # X_prev = X (unclamped)
    np.testing.assert_allclose(eng.X, np.clip(X1, lb, ub), atol=1e-12)  # (a) of t = 2
    assert np.any(np.clip(X1, lb, ub) != X1)  # ... which clamped something
    np.testing.assert_array_equal(eng.H, H1)
    # next step (a): only the rejected agents' host-feeding points, clamped
    np.testing.assert_array_equal(eng.pending_agents, np.flatnonzero(~accept))
    np.testing.assert_allclose(eng.pending, np.clip(X1[~accept], lb, ub), atol=1e-12)
    assert eng.t == 2 and eng.phase == "a"


def test_sequential_original_is_the_loop_port_bit_for_bit():
    d, N, T = 5, 6, 8
    res = roa_minimize(sphere1, -10.0, 10.0, N, T, np.random.default_rng(11), dim=d, **ORIGINAL)
    best_f, best_x, n = ref.loop_port(sphere1, -10.0, 10.0, d, N, T, np.random.default_rng(11))
    assert res.fun == best_f and n == res.n_evals == 3 * N * T
    np.testing.assert_array_equal(res.x, best_x)


def test_sequential_later_agents_see_the_moved_best():
    eng = ROAEngine(-5.0, 5.0, 5, 3, np.random.default_rng(0), dim=4, update="sequential")
    eng.tell(ref.sphere(eng.pending))
    f0 = eng.best_f
    for i in range(5):
        P = eng.pending
        fl = ref.sphere(P)
        eng.tell(fl)
        f0 = min(f0, float(fl.min()))
        assert eng.best_f == f0 and eng.i == (i + 1) % 5  # moved agent by agent


# ---------------------------------------------------- the original's figures
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_original_mode_sphere_centre_bias(seed):
    res = roa_minimize(sphere1, -100.0, 100.0, 10, 100, seed, dim=10, **ORIGINAL)
    assert res.n_evals == 3000
    # The procedure reaches 1e-49..1e-70 here (the loop port agrees); 1e-100 needs
    # more iterations. Shifted, the same run stays far from the optimum.
    assert res.fun < 1e-40
    o = np.random.default_rng([seed, 1]).uniform(-80, 80, 10)
    res = roa_minimize(lambda x: sphere1(x - o), -100.0, 100.0, 10, 100, seed, dim=10, **ORIGINAL)
    assert res.fun > 1.0


def test_reference_distributions_reduced():
    """Dim 30, N 30, T 500, original mode: shifted Sphere with the reference's 10 seeds
    (Welch's t-test, p >= 0.01), every function at the origin with 1 seed. The full
    table (Rastrigin and Ackley shifted too) is benchmarks/roa_reference.py."""
    rows = ref.reference_table(seeds=10, origin_seeds=1, names=("sphere",))
    rows += ref.reference_table(seeds=0, origin_seeds=1, names=("rastrigin", "ackley"), shifted=(False,))
    for r in rows:
        assert r["ok"], r
    at_origin = {r["function"]: r["values"][0] for r in rows if not r["shifted"]}
    assert at_origin["sphere"] < 1e-250  # reference: 0
    assert at_origin["rastrigin"] == 0.0
    assert at_origin["ackley"] == 4.440892098500626e-16  # float Ackley at 0
    shifted = rows[1]["values"]
    assert len(shifted) == 10 and min(shifted) > 1e3  # far from the optimum


# ------------------------------------------------------ counting, clamping
@pytest.mark.parametrize("mode", [dict(), dict(update="sequential"), ORIGINAL, dict(clamp="original")])
def test_counter_equals_evaluations_and_clamped_points_stay_in_box(mode):
    lb, ub = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 3.0, 2.5])
    o = np.array([0.95, 0.1, 2.49])
    calls = []

    def f(x):
        if mode.get("clamp", "before_eval") == "before_eval":
            assert np.all(x >= lb) and np.all(x <= ub), x
        calls.append(x.copy())
        return float(np.sum((x - o) ** 2))

    res = roa_minimize(f, lb, ub, 5, 20, 4, **mode)
    assert res.n_evals == len(calls)
    if mode == ORIGINAL:
        assert res.n_evals == 3 * 5 * 20
    else:
        assert 2 * 5 * 20 + 5 <= res.n_evals < 3 * 5 * 20  # accepted V' not re-evaluated
    if mode.get("clamp") == "original":
        assert any(np.any(x < lb) or np.any(x > ub) for x in calls)  # unclamped V, V'


def test_engine_rejects_bad_arguments():
    with pytest.raises(OptimizerError, match="n_agents"):
        ROAEngine(0.0, 1.0, 3, 5, np.random.default_rng(0), dim=2)
    with pytest.raises(OptimizerError, match="update"):
        ROAEngine(0.0, 1.0, 4, 5, np.random.default_rng(0), dim=2, update="async")
    with pytest.raises(ValueError, match="lb < ub"):
        ROAEngine([0.0, 1.0], [1.0, 1.0], 4, 5, np.random.default_rng(0))
    eng = ROAEngine(0.0, 1.0, 4, 5, np.random.default_rng(0), dim=2)
    with pytest.raises(ValueError, match="4 pending"):
        eng.tell([1.0, 2.0])


# --------------------------------------------------------- the Optimizer
def unit_sphere(x):
    return float(np.sum((np.asarray(x) - 0.3) ** 2))


def test_optimizer_budget_candidates_in_cube_and_defaults():
    opt = make_optimizer("roa", space(4), seed=1, budget=200)
    assert opt.n_agents == 8 and opt.iterations == 10  # sqrt(200/3) -> 8; 200/(2.7*8)
    cands = drive(opt, unit_sphere, n=7, shuffle=np.random.default_rng(0))
    assert len(cands) == opt.n_asked == 200 and opt.finished
    X = np.array([c.x for c in cands])
    assert X.min() >= 0.0 and X.max() <= 1.0
    assert [c.id for c in cands] == list(range(200))
    opt = make_optimizer("roa", space(4), seed=1, budget=200, clamp="original", frame="unit")
    X = np.array([c.x for c in drive(opt, unit_sphere)])
    assert X.min() >= 0.0 and X.max() <= 1.0 and len(X) == 200


def test_optimizer_same_seed_same_candidates():
    a = drive(make_optimizer("roa", space(3), seed=5, budget=120), unit_sphere)
    b = drive(make_optimizer("roa", space(3), seed=5, budget=120), unit_sphere)
    c = drive(make_optimizer("roa", space(3), seed=6, budget=120), unit_sphere)
    np.testing.assert_array_equal([x.x for x in a], [x.x for x in b])
    assert not np.array_equal([x.x for x in a], [x.x for x in c])


@pytest.mark.parametrize("update", ["synchronous", "sequential"])
def test_optimizer_state_dict_round_trip_mid_batch(update):
    kw = dict(seed=2, budget=150, update=update)
    full = drive(make_optimizer("roa", space(3), **kw), unit_sphere, n=5)
    opt = make_optimizer("roa", space(3), **kw)
    part = drive(opt, unit_sphere, n=5, stop_after=63)  # the last ask is not told
    state = json.loads(json.dumps(opt.state_dict()))
    fresh = make_optimizer("roa", space(3), seed=99, budget=150, update=update)
    fresh.load_state_dict(state)
    fresh.tell([Result(c, "ok", unit_sphere(c.x)) for c in drive.untold])
    rest = drive(fresh, unit_sphere, n=5)
    got = [c.x for c in part] + [c.x for c in rest]
    np.testing.assert_array_equal(got, [c.x for c in full])
    assert [c.id for c in rest] == list(range(len(part), len(full)))


def test_optimizer_runs_the_same_engine_as_roa_minimize():
    g = lambda u: float(np.sum((u - 0.8) ** 2))  # noqa: E731  (unit cube)
    for frame, to_u in (("centered", lambda z: (z + 1) / 2), ("unit", lambda z: z)):
        opt = make_optimizer("roa", space(3), seed=7, n_agents=5, iterations=6, frame=frame)
        cands = drive(opt, g, n=4)
        lo = -1.0 if frame == "centered" else 0.0
        res = roa_minimize(
            lambda z: g(to_u(z)),  # noqa: B023  (used only inside this iteration)
            lo,
            1.0,
            5,
            6,
            np.random.default_rng(seed_sequence(7, 0)),
            dim=3,
            final_eval=True,
        )
        assert len(cands) == res.n_evals and opt.finished
        assert opt.best_loss == pytest.approx(res.fun, abs=1e-15)
        np.testing.assert_allclose(opt.best_x, to_u(res.x), atol=1e-15)


def test_optimizer_failures_get_the_penalty():
    opt = make_optimizer("roa", space(2), seed=0, n_agents=4, iterations=3)
    cands = opt.ask(4)  # step (a), 4 agents
    opt.tell([Result(c, "ok", float(j)) for j, c in enumerate(cands[:3])])
    opt.tell([Result(cands[3], "failed")])
    assert opt.engine.fX[3] == 2.0 + 2.0  # worst ok + max(1, |worst|)
    with pytest.raises(OptimizerError, match="does not belong"):
        opt.tell([Result(cands[0], "ok", 1.0)])


def test_optimizer_rejects_bad_options():
    with pytest.raises(OptimizerError, match="frame"):
        ROA(space(2), seed=0, frame="middle")
    with pytest.raises(OptimizerError, match="n_agents"):
        ROA(space(2), seed=0, n_agents=2)
    with pytest.raises(OptimizerError, match="iterations"):
        ROA(space(2), seed=0, iterations=0)
    assert set(ROA.option_docs) == set(ROA.option_defaults)
