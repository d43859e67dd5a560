"""grid, random and sobol: coverage, order, seeding, budget, state round trips."""

from __future__ import annotations

import itertools
import json
import warnings

import numpy as np
import pytest

from vprsearch.optimizers import Optimizer, OptimizerError, Result, available_optimizers, make_optimizer
from vprsearch.optimizers.base import seed_sequence
from vprsearch.optimizers.grid import FeistelPermutation
from vprsearch.space.core import Space

OBJ = {"model": "forestsnet", "score": "recall@1"}  # validation only; tests compute losses


def mixed_space(points: int = 3) -> Space:
    return Space.from_dict(
        {
            "name": "mixed",
            "objective": OBJ,
            "grid": {"points": points},
            "params": {
                "lr": {"type": "float", "low": 1.0e-5, "high": 1.0e-2, "log": True},
                "w": {"type": "float", "low": -1.0, "high": 1.0},
                "batch": {"type": "int", "low": 8, "high": 128, "log": True},
                "layers": {"type": "int", "low": 1, "high": 2},
                "dim": {"type": "categorical", "choices": [256, 512, 1024, 2048, 4096]},
            },
        }
    )


def cube_space(d: int) -> Space:
    return Space.from_dict(
        {"name": "cube", "objective": OBJ, "params": {"x": {"type": "float", "low": -5, "high": 5, "size": d}}}
    )


def drive(opt: Optimizer, batch: int = 3, n_max: int = 10_000, status: str = "ok") -> list:
    """Ask/tell until the optimizer stops; returns every candidate in ask order."""
    out = []
    while not opt.finished and len(out) < n_max:
        cands = opt.ask(batch)
        if not cands:
            break
        out.extend(cands)
        opt.tell([Result(c, status, float(np.sum(c.x**2)) if status == "ok" else None) for c in reversed(cands)])
    return out


def xs(cands: list) -> np.ndarray:
    return np.array([c.x for c in cands])  # [n, d]


def test_registered() -> None:
    names = available_optimizers()
    for n in ("grid", "random", "sobol", "optuna:tpe", "optuna:cmaes"):
        assert n in names


# ------------------------------------------------------------------ grid
def test_grid_levels_of_the_test_space() -> None:
    # worked by hand: geomspace(1e-5, 1e-2, 3), linspace(-1, 1, 3), log ints 8..128,
    # both ints of [1, 2], categorical thinned to indices round(linspace(0, 4, 3))
    levels = mixed_space().grid_levels()
    assert levels[0] == pytest.approx([1e-5, 10**-3.5, 1e-2], rel=1e-11)
    assert levels[1] == [-1.0, 0.0, 1.0]
    assert levels[2] == [8, 32, 128]
    assert levels[3] == [1, 2]
    assert levels[4] == [256, 1024, 4096]


def test_grid_covers_exactly_the_product_in_lexicographic_order() -> None:
    space = mixed_space()
    levels = space.grid_levels()
    product = list(itertools.product(*levels))
    opt = make_optimizer("grid", space, seed=0)
    cands = drive(opt, batch=7)
    assert len(cands) == space.grid_size == 3 * 3 * 3 * 2 * 3 == len(product)
    got = [tuple(c.params[n] for n in space.names) for c in cands]
    assert got == product  # exact values, first parameter slowest
    for c in cands:  # x is encode(levels): decode gives exactly the level values
        assert space.decode(c.x) == c.params
        assert np.all((c.x >= 0) & (c.x <= 1))
    assert opt.finished and not opt.budget_exhausted
    assert opt.ask(5) == []
    assert [c.tag["grid_index"] for c in cands] == list(range(len(product)))


def test_grid_lexicographic_small_case_by_hand() -> None:
    space = Space.from_dict(
        {
            "name": "s",
            "objective": OBJ,
            "params": {"a": {"type": "categorical", "choices": ["p", "q"]}, "b": {"type": "int", "low": 1, "high": 3}},
        }
    )
    opt = make_optimizer("grid", space, seed=0)
    got = [(c.params["a"], c.params["b"]) for c in opt.ask(10)]
    assert got == [("p", 1), ("p", 2), ("p", 3), ("q", 1), ("q", 2), ("q", 3)]
    assert opt.finished


def test_grid_shuffled_is_a_seeded_permutation() -> None:
    space = mixed_space()
    order = lambda seed: [
        c.tag["grid_index"] for c in drive(make_optimizer("grid", space, seed=seed, order="shuffled"))
    ]
    a, b, c = order(1), order(1), order(2)
    n = space.grid_size
    assert sorted(a) == list(range(n)) and sorted(c) == list(range(n))
    assert a == b
    assert a != c
    assert a != list(range(n))
    # the shuffled grid visits the same set of configurations as the lexicographic one
    lex = {tuple(sorted(x.params.items())) for x in drive(make_optimizer("grid", space, seed=0))}
    shuf = {tuple(sorted(x.params.items())) for x in drive(make_optimizer("grid", space, seed=5, order="shuffled"))}
    assert lex == shuf


def test_grid_order_seed_fixes_the_order_whatever_the_run_seed() -> None:
    space = mixed_space()
    order = lambda seed, **o: [
        c.tag["grid_index"] for c in drive(make_optimizer("grid", space, seed=seed, order="shuffled", **o))
    ]
    # runs with seeds 1 and 2 visit the points in the order that seed 0 would
    assert order(1, order_seed=0) == order(2, order_seed=0) == order(0)
    assert order(1, order_seed=0) != order(1)
    for bad in (-1, 1.5, "0", True):
        with pytest.raises(OptimizerError, match="order_seed must be an integer >= 0"):
            make_optimizer("grid", space, seed=0, order="shuffled", order_seed=bad)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 64, 1000])
def test_feistel_permutation_is_a_bijection(n: int) -> None:
    perm = FeistelPermutation(n, seed_sequence(3, 1))
    assert sorted(perm(i) for i in range(n)) == list(range(n))
    with pytest.raises(IndexError):
        perm(n)


def test_grid_warns_when_budget_below_size() -> None:
    space = mixed_space()  # 162 points
    with pytest.warns(UserWarning, match=r"162 points.*budget is 20"):
        opt = make_optimizer("grid", space, seed=0, budget=20)
    cands = drive(opt)
    assert len(cands) == 20 and opt.finished and opt.budget_exhausted
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning when the grid fits
        opt = make_optimizer("grid", space, seed=0, budget=500)
    assert len(drive(opt)) == 162 and opt.finished


def test_grid_is_lazy_on_a_huge_grid() -> None:
    space = cube_space(40)  # 3^40 ~ 1.2e19 points: only enumerable lazily
    assert space.grid_size == 3**40
    with pytest.warns(UserWarning):
        opt = make_optimizer("grid", space, seed=0, budget=10)
    first = opt.ask(4)
    # the last parameter varies fastest: x39 = -5, 0, 5, then x38 steps
    assert [c.params["x39"] for c in first] == [-5.0, 0.0, 5.0, -5.0]
    assert [c.params["x38"] for c in first] == [-5.0, -5.0, -5.0, 0.0]
    with pytest.warns(UserWarning):
        shuf = make_optimizer("grid", space, seed=0, budget=10, order="shuffled")
    idx = [c.tag["grid_index"] for c in shuf.ask(10)]
    assert len(set(idx)) == 10 and all(0 <= i < 3**40 for i in idx)
    assert max(idx) > 3**39  # spread over the grid, not its first corner


def test_grid_ignores_failures_and_state_round_trip() -> None:
    space = mixed_space()
    ref = make_optimizer("grid", space, seed=4, order="shuffled")
    full = [c.tag["grid_index"] for c in drive(ref, status="failed")]  # failures: no effect
    assert sorted(full) == list(range(space.grid_size))
    opt = make_optimizer("grid", space, seed=4, order="shuffled")
    head = opt.ask(50)
    state = json.loads(json.dumps(opt.state_dict()))
    new = make_optimizer("grid", space, seed=4, order="shuffled")
    new.load_state_dict(state)
    tail = drive(new)
    assert [c.tag["grid_index"] for c in head + tail] == full
    assert [c.id for c in tail] == list(range(50, space.grid_size))


def test_grid_rejects_bad_order() -> None:
    with pytest.raises(OptimizerError, match="order"):
        make_optimizer("grid", mixed_space(), seed=0, order="random")


# ------------------------------------------------------------ random / sobol
@pytest.mark.parametrize("name", ["random", "sobol"])
def test_seeding_budget_and_range(name: str) -> None:
    space = cube_space(4)
    a = xs(drive(make_optimizer(name, space, seed=7, budget=40), batch=6))
    b = xs(drive(make_optimizer(name, space, seed=7, budget=40), batch=5))
    c = xs(drive(make_optimizer(name, space, seed=8, budget=40), batch=6))
    assert a.shape == (40, 4)  # never more than the budget
    np.testing.assert_array_equal(a, b)  # same seed, any batching: same points
    assert not np.allclose(a, c)
    assert np.all((a >= 0) & (a <= 1))
    opt = make_optimizer(name, space, seed=1, budget=10)
    assert len(opt.ask(1000)) == 10 and opt.ask(1) == [] and opt.finished


@pytest.mark.parametrize("name", ["random", "sobol"])
def test_state_round_trip_mid_run(name: str) -> None:
    space = cube_space(3)
    full = xs(drive(make_optimizer(name, space, seed=11, budget=30), batch=4))
    opt = make_optimizer(name, space, seed=11, budget=30)
    head = []
    for _ in range(3):
        head += opt.ask(4)
    opt.tell([Result(c, "ok", 1.0) for c in head])
    state = json.loads(json.dumps(opt.state_dict()))
    new = make_optimizer(name, space, seed=11, budget=30)
    new.load_state_dict(state)
    tail = drive(new, batch=4)
    np.testing.assert_array_equal(np.vstack([xs(head), xs(tail)]), full)
    assert new.n_asked == 30


def test_random_is_uniform() -> None:
    # 2000 points in 2-d: each coordinate's mean 1/2 (sd 1/sqrt(12 n) ~ 0.0065)
    pts = xs(drive(make_optimizer("random", cube_space(2), seed=0, budget=2000), batch=100))
    assert np.all(np.abs(pts.mean(axis=0) - 0.5) < 0.03)
    assert np.all(np.abs(pts.var(axis=0) - 1 / 12) < 0.01)


@pytest.mark.parametrize("m", [1, 2, 3, 4, 5])
def test_sobol_first_2m_points_are_balanced(m: int) -> None:
    d, n = 5, 2**m
    pts = xs(drive(make_optimizer("sobol", cube_space(d), seed=m, budget=n), batch=3))
    for j in range(d):  # each of the 2^m bins of every coordinate holds exactly one point
        counts = np.bincount(np.floor(pts[:, j] * n).astype(int), minlength=n)
        assert counts.tolist() == [1] * n


def test_sobol_is_not_random() -> None:
    space = cube_space(3)
    s = xs(drive(make_optimizer("sobol", space, seed=0, budget=16)))
    r = xs(drive(make_optimizer("random", space, seed=0, budget=16)))
    assert not np.allclose(s, r)
