"""Benchmark functions: optima, hand-computed values, variants, space files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from vprsearch.objectives.functions import FUNCTIONS, VARIANTS, function_objective, make_function
from vprsearch.space.core import Space

ROOT = Path(__file__).resolve().parents[1]
SPACE_DIR = ROOT / "search_spaces" / "functions"
REQUIRED = [
    "sphere",
    "schwefel_2_22",
    "schwefel_1_2",
    "rosenbrock",
    "rastrigin",
    "ackley",
    "griewank",
    "step",
    "quartic",
    "schwefel_2_26",
    "styblinski_tang",
]


def test_required_functions_are_registered():
    assert set(REQUIRED) <= set(FUNCTIONS)


@pytest.mark.parametrize("name", REQUIRED)
@pytest.mark.parametrize("variant", VARIANTS)
def test_zero_at_optimum_positive_elsewhere(name, variant):
    p = make_function(name, 4, variant, seed=7)
    assert p(p.optimum) == 0.0
    rng = np.random.default_rng(1)
    x = rng.uniform(p.lb, p.ub, size=(2000, 4))
    e = p(x)
    assert e.shape == (2000,)
    assert np.all(e >= 0.0)
    # Points a clear step away from the optimum (inside the box) are strictly worse.
    far = np.clip(p.optimum + 0.3 * (p.ub - p.lb) * np.array([1, -1, 1, -1]), p.lb, p.ub)
    assert p(far) > 0.0
    assert np.all(e[np.linalg.norm(x - p.optimum, axis=1) > 0.1 * np.linalg.norm(p.ub - p.lb)] > 0)


@pytest.mark.parametrize("name", REQUIRED)
def test_centred_is_classic_minus_optimum(name):
    """g(z) = f(z + x*) - f* on the part of the box where no fold applies."""
    f = FUNCTIONS[name]
    d = 3
    assert f.fn(f.x_star(d)) - f.f_opt(d) == pytest.approx(0.0, abs=1e-9)
    rng = np.random.default_rng(0)
    z = rng.uniform(f.lb, f.ub, size=(500, d))
    if name == "schwefel_2_26":  # the CEC fold starts where z + x* leaves [-500, 500]
        z = z[np.all(np.abs(z + f.x_opt) <= 500, axis=1)]
    classic = f.fn(z + f.x_star(d)) - f.f_opt(d)
    np.testing.assert_allclose(f.centred(z), classic, rtol=1e-10, atol=1e-9)


def test_hand_computed_values():
    F = {k: v.fn for k, v in FUNCTIONS.items()}
    a = np.array
    assert F["sphere"](a([1.0, 2.0])) == 5.0
    assert F["rastrigin"](a([1.0, 0.0])) == 1.0
    assert F["rastrigin"](a([0.5, 0.0])) == pytest.approx(0.25 + 20.0, abs=1e-12)
    assert abs(F["ackley"](np.zeros(5))) <= 1e-15
    assert F["ackley"](a([1.0, 1.0])) == pytest.approx(20 * (1 - math.exp(-0.2)), abs=1e-12)
    assert F["griewank"](a([math.pi])) == pytest.approx(math.pi**2 / 4000 + 2.0, abs=1e-12)
    assert F["step"](a([0.4, -0.6, 1.5])) == 5.0  # 0 + (-1)^2 + 2^2
    assert F["quartic"](a([0.5, -1.0])) == 0.0625 + 2.0
    assert F["schwefel_2_22"](a([1.0, -2.0, 3.0])) == 12.0  # 6 + 6
    assert F["schwefel_1_2"](a([1.0, 2.0, 3.0])) == 46.0  # 1 + 9 + 36
    assert F["rosenbrock"](a([1.0, 1.0, 1.0])) == 0.0
    assert F["rosenbrock"](a([-1.0, 1.0])) == 4.0
    # Published optima: Schwefel 2.26 -418.9829 d at 420.9687, Styblinski-Tang -39.16617 d.
    sw, st = FUNCTIONS["schwefel_2_26"], FUNCTIONS["styblinski_tang"]
    assert sw.x_opt == pytest.approx(420.9687, abs=1e-4)
    assert sw.f_opt(30) == pytest.approx(-12569.487, abs=1e-2)  # Yao et al. 1999, f8
    assert F["schwefel_2_26"](np.full(2, 420.9687)) == pytest.approx(-2 * 418.9829, abs=1e-3)
    assert st.x_opt == pytest.approx(-2.903534, abs=1e-6)
    assert st.f_opt(2) == pytest.approx(-78.33233, abs=1e-5)
    # Errors of the re-centred problems at hand-picked points.
    assert make_function("rosenbrock", 2)(a([-1.0, -1.0])) == 1.0  # f(0, 0) = 1
    assert make_function("styblinski_tang", 1)(a([-st.x_opt])) == pytest.approx(-st.f_opt(1))
    assert make_function("schwefel_2_26", 2)(-np.full(2, sw.x_opt)) == pytest.approx(
        2 * 418.98288727, abs=1e-6
    )  # f(0) - f* = -f*


def test_vectorised_over_leading_axes():
    p = make_function("ackley", 3, "shifted_rotated", seed=2)
    x = np.random.default_rng(0).uniform(p.lb, p.ub, size=(2, 5, 3))
    e = p(x)
    assert e.shape == (2, 5)
    assert e[1, 3] == pytest.approx(p(x[1, 3]))
    assert isinstance(p(x[0, 0]), float)


def test_shift_and_rotation_deterministic_by_seed():
    a = make_function("rastrigin", 6, "shifted_rotated", seed=3)
    b = make_function("rastrigin", 6, "shifted_rotated", seed=3)
    c = make_function("rastrigin", 6, "shifted_rotated", seed=4)
    np.testing.assert_array_equal(a.shift, b.shift)
    np.testing.assert_array_equal(a.rotation, b.rotation)
    assert not np.allclose(a.shift, c.shift)
    assert not np.allclose(a.rotation, c.rotation)
    # The rotated problem has the same shift as the plain shifted one of the same seed.
    np.testing.assert_array_equal(make_function("rastrigin", 6, "shifted", seed=3).shift, a.shift)
    # Shift in the inner 80 % of the box.
    lb, ub = FUNCTIONS["rastrigin"].lb, FUNCTIONS["rastrigin"].ub
    for s in range(20):
        o = make_function("rastrigin", 6, "shifted", seed=s).shift
        assert np.all(o >= 0.8 * lb) and np.all(o <= 0.8 * ub)


def test_rotation_is_orthogonal_and_applied_as_R_times_x_minus_o():
    p = make_function("sphere", 5, "shifted_rotated", seed=11)
    R = p.rotation
    np.testing.assert_allclose(R @ R.T, np.eye(5), atol=1e-12)
    # Sphere is rotation invariant: error = |x - o|^2.
    x = np.random.default_rng(0).uniform(-50, 50, 5)
    assert p(x) == pytest.approx(float(np.sum((x - p.shift) ** 2)))
    # Rastrigin is not: moving along R^T e_0 by 1 from o gives g(e_0) = 1.
    q = make_function("rastrigin", 5, "shifted_rotated", seed=11)
    assert q(q.shift + q.rotation.T[:, 0]) == pytest.approx(1.0, abs=1e-12)
    assert q(q.shift + np.eye(5)[0]) != pytest.approx(1.0, abs=1e-6)


def test_asymmetric_box_contains_the_optimum_off_centre():
    for name in REQUIRED:
        f = FUNCTIONS[name]
        p = make_function(name, 3, "asymmetric")
        np.testing.assert_array_equal(p.lb, 0.25 * f.lb)
        np.testing.assert_array_equal(p.ub, f.ub)
        assert np.all(p.lb < 0) and np.all(p.ub > 0)
        assert np.all(np.abs((p.lb + p.ub) / 2) > 0.3 * f.ub)  # far from the centre
        assert p(np.zeros(3)) == 0.0


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown benchmark function 'nope'"):
        make_function("nope", 2)
    with pytest.raises(ValueError, match="unknown function variant"):
        make_function("sphere", 2, "twisted")
    with pytest.raises(ValueError, match="dim must be an integer >= 2"):
        make_function("rosenbrock", 1)
    with pytest.raises(ValueError, match="outside the box"):
        make_function("sphere", 2, lb=[1, 1], ub=[2, 2])
    with pytest.raises(ValueError, match="3 dimensions"):
        make_function("sphere", 3)(np.zeros(2))


def test_function_objective_on_loaded_space_files():
    files = sorted(SPACE_DIR.glob("*.yaml"))
    names = {f.stem for f in files}
    assert {"sphere", "rastrigin", "ackley", "rosenbrock", "griewank", "schwefel_2_26", "styblinski_tang"} <= names
    for f in files:
        space = Space.from_yaml(f)
        assert space.dim == 10 and space.names == [f"x{i}" for i in range(10)]
        obj = function_objective(space, seed=5)
        p = obj.problem
        assert p.name == space.objective["function"]
        assert p.variant == space.objective["variant"]
        np.testing.assert_array_equal(p.lb, [q.low for q in space.params])
        u = np.random.default_rng(0).uniform(size=10)
        params = space.decode(u)
        x = np.array([params[n] for n in space.names])
        assert obj(params) == pytest.approx(p(x))
        # The optimum, given as a params dict, has error 0.
        best = dict(zip(space.names, p.optimum.tolist()))
        assert obj(best) == 0.0
    # The README quick start: shifted Rastrigin, different optimum per run seed.
    space = Space.from_yaml(SPACE_DIR / "rastrigin.yaml")
    assert space.objective["variant"] == "shifted"
    a, b = function_objective(space, 1), function_objective(space, 2)
    assert not np.allclose(a.problem.shift, b.problem.shift)
    np.testing.assert_array_equal(a.problem.shift, function_objective(space, 1).problem.shift)


def test_function_objective_rejects_non_function_spaces():
    model = Space.from_dict(
        {
            "name": "m",
            "objective": {"model": "forestsnet"},
            "params": {"lr": {"type": "float", "low": 1e-4, "high": 1e-1}},
        }
    )
    with pytest.raises(ValueError, match="not a function objective"):
        function_objective(model, 0)
    ints = Space.from_dict(
        {"name": "i", "objective": {"function": "sphere"}, "params": {"n": {"type": "int", "low": -3, "high": 3}}}
    )
    with pytest.raises(ValueError, match="'n' must be a linear float"):
        function_objective(ints, 0)
