"""Classic benchmark functions for checking optimizers (numpy only, no torch).

Every function is given in its classic form ``f`` (Yao, Liu & Lin 1999, "Evolutionary
programming made faster", IEEE TEC 3(2), Table I; Styblinski & Tang 1990) with its
classic box and known optimum ``f(x*) = f*``, and re-centred as the *error*

    g(z) = f(z + x*) - f*        (>= 0, and g(0) = 0 exactly)

so that the optimum of every "origin" problem is at ``z = 0``. Re-centring, per function:

* rosenbrock: x* = 1, g(z) = f(z + 1); box kept at [-30, 30] for z (f is >= 0 on
  all of R^d, so the shifted box is still a meaningful problem).
* styblinski_tang: x* = c = -2.9035340276... (the root of 4x^3 - 32x + 5 = 0, to full
  double precision), f* = 39.16616570377... * (-d). Per coordinate h(t) = (t^4 - 16t^2 + 5t)/2
  and, since h'(c) = 0, ``h(c + z) - h(c) = z^2 (0.5 z^2 + 2c z + 3c^2 - 8)`` exactly (Taylor
  series of a quartic); that form is used because it is >= 0 in floating point (the
  quadratic factor has no real root). Box kept at [-5, 5] for z.
* schwefel_2_26: x* = 420.968746..., f* = -418.9828872724... * d. The classic function
  has better points than x* outside [-500, 500] (e.g. near t = 719), so the re-centred
  function folds every coordinate that leaves [-500, 500] back in and adds a quadratic
  penalty, exactly as the CEC 2014 "Schwefel's function" does (Liang, Qu & Suganthan 2013,
  CEC 2014 problem definitions, F10); g is then >= 0 on all of R^d. Box kept at
  [-500, 500] for z.
* every other function already has x* = 0 and f* = 0; g = f written so that it is >= 0
  and exactly 0 at 0 in floating point (e.g. Ackley as ``20 (1 - e^{-0.2 r}) + (e - e^{mean
  cos})``, Rastrigin as ``sum z^2 + 10 (1 - cos 2 pi z)``, Griewank as ``sum z^2/4000 +
  (1 - prod cos)``) - algebraically the classic formulas.

Variants (:func:`make_function`), for a problem box ``[lb, ub]`` (the classic one
unless given):

* ``origin``: error(x) = g(x); optimum at x = 0, the centre of a symmetric box.
* ``shifted``: error(x) = g(x - o), o ~ U(m - 0.8 h, m + 0.8 h) per coordinate with
  m, h the box's centre and half-width (= U(0.8 lb, 0.8 ub) for a symmetric box, the
  protocol of Kudela 2022, Nature Machine Intelligence 4:1239).
* ``shifted_rotated``: error(x) = g(R (x - o)), R a random orthogonal matrix
  (``scipy.stats.ortho_group``); o is the same as in ``shifted`` for the same seed.
* ``asymmetric``: error(x) = g(x) on the box ``[0.25 lb, ub]``: the optimum is still
  at 0, but no longer at the box centre (it sits at 20 % of each range from the lower
  bound), so a centre-biased optimizer loses its advantage.

The shift and rotation come from ``np.random.SeedSequence([seed, dim, crc32(name)])``:
same seed, same problem; each seed, a different problem.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import brentq
from scipy.stats import ortho_group

__all__ = [
    "BenchmarkFunction",
    "FunctionProblem",
    "FunctionObjective",
    "FUNCTIONS",
    "VARIANTS",
    "make_function",
    "function_objective",
]

VARIANTS = ("origin", "shifted", "shifted_rotated", "asymmetric")
_SHIFT_FRACTION = 0.8  # o within the inner 80 % of the box (Kudela 2022)
_ASYM_LOWER = 0.25  # asymmetric box: [0.25 lb, ub]

Array = np.ndarray


@dataclass(frozen=True)
class BenchmarkFunction:
    """One classic function.

    ``fn`` is the classic formula, ``centred`` the error ``g(z) = f(z + x*) - f*``;
    both map x [..., d] -> [...]. The optimum is ``x* = x_opt * ones(d)`` with value
    ``f* = f_opt_per_dim * d``; the classic box is ``[lb, ub]^d``.
    """

    name: str
    fn: Callable[[Array], Array]
    centred: Callable[[Array], Array]
    lb: float
    ub: float
    x_opt: float = 0.0
    f_opt_per_dim: float = 0.0
    min_dim: int = 1
    formula: str = ""
    recentring: str = "x* = 0, f* = 0: none needed"

    def f_opt(self, dim: int) -> float:
        return self.f_opt_per_dim * dim

    def x_star(self, dim: int) -> Array:
        return np.full(dim, self.x_opt)


# ------------------------------------------------------------ the formulas
def _sphere(x: Array) -> Array:
    return np.sum(x * x, axis=-1)


def _schwefel_2_22(x: Array) -> Array:
    a = np.abs(x)
    return np.sum(a, axis=-1) + np.prod(a, axis=-1)


def _schwefel_1_2(x: Array) -> Array:
    c = np.cumsum(x, axis=-1)
    return np.sum(c * c, axis=-1)


def _rosenbrock(x: Array) -> Array:
    return np.sum(100.0 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (x[..., :-1] - 1.0) ** 2, axis=-1)


def _rastrigin(x: Array) -> Array:
    # = 10 d + sum(x^2 - 10 cos 2 pi x), written so that it is exactly 0 at 0.
    return np.sum(x * x + 10.0 * (1.0 - np.cos(2.0 * np.pi * x)), axis=-1)


def _ackley(x: Array) -> Array:
    # = -20 exp(-0.2 sqrt(mean x^2)) - exp(mean cos 2 pi x) + 20 + e, grouped so that
    # each bracket is >= 0 and the value at 0 is exactly 0 (not 4.4e-16).
    r = np.sqrt(np.mean(x * x, axis=-1))
    c = np.mean(np.cos(2.0 * np.pi * x), axis=-1)
    return 20.0 * (1.0 - np.exp(-0.2 * r)) + (np.e - np.exp(c))


def _griewank(x: Array) -> Array:
    i = np.arange(1, x.shape[-1] + 1)
    return np.sum(x * x, axis=-1) / 4000.0 + (1.0 - np.prod(np.cos(x / np.sqrt(i)), axis=-1))


def _step(x: Array) -> Array:
    s = np.floor(x + 0.5)
    return np.sum(s * s, axis=-1)


def _quartic(x: Array) -> Array:
    # Yao et al.'s f7 without its random[0, 1) noise term (deterministic here).
    i = np.arange(1, x.shape[-1] + 1)
    return np.sum(i * x**4, axis=-1)


def _schwefel_2_26(x: Array) -> Array:
    return -np.sum(x * np.sin(np.sqrt(np.abs(x))), axis=-1)


def _styblinski_tang(x: Array) -> Array:
    return 0.5 * np.sum(x**4 - 16.0 * x * x + 5.0 * x, axis=-1)


# Optima to full double precision (roots of the first derivative).
_ST_C = brentq(lambda t: 4 * t**3 - 32 * t + 5, -3.5, -2.5, xtol=1e-300, rtol=1e-15)
_SW_C = brentq(
    lambda t: math.sin(math.sqrt(t)) + 0.5 * math.sqrt(t) * math.cos(math.sqrt(t)),
    400.0,
    440.0,
    xtol=1e-300,
    rtol=1e-15,
)
_SW_S = _SW_C * math.sin(math.sqrt(_SW_C))  # 418.9828872724...
_ST_F = 0.5 * (_ST_C**4 - 16 * _ST_C**2 + 5 * _ST_C)  # -39.1661657037...


def _rosenbrock_centred(z: Array) -> Array:
    return _rosenbrock(z + 1.0)


def _styblinski_tang_centred(z: Array) -> Array:
    c = _ST_C
    return np.sum(z * z * (0.5 * z * z + 2.0 * c * z + (3.0 * c * c - 8.0)), axis=-1)


def _schwefel_2_26_centred(z: Array) -> Array:
    """CEC 2014 F10 fold (without its 1000/100 scaling): t = z + x*, per coordinate
    s(t) = t sin sqrt|t| inside [-500, 500]; outside, t is reflected to
    +-(500 - mod(|t|, 500)) and (|t| - 500)^2 / (10^4 d) is subtracted."""
    d = z.shape[-1]
    t = z + _SW_C
    a = np.abs(t)
    inside = a <= 500.0
    r = np.where(inside, t, np.sign(t) * (500.0 - np.mod(a, 500.0)))
    s = r * np.sin(np.sqrt(np.abs(r))) - np.where(inside, 0.0, (a - 500.0) ** 2 / (1e4 * d))
    # _SW_S is the largest value s can take; the max() only guards the last bit of
    # rounding at points within ~1e-7 of the optimum.
    return np.maximum(np.sum(_SW_S - s, axis=-1), 0.0)


def _spec(name: str, fn: Callable, lb: float, ub: float, formula: str, **kw: Any) -> BenchmarkFunction:
    return BenchmarkFunction(name=name, fn=fn, centred=kw.pop("centred", fn), lb=lb, ub=ub, formula=formula, **kw)


FUNCTIONS: dict[str, BenchmarkFunction] = {
    f.name: f
    for f in (
        _spec("sphere", _sphere, -100.0, 100.0, "sum x_i^2"),
        _spec("schwefel_2_22", _schwefel_2_22, -10.0, 10.0, "sum |x_i| + prod |x_i|"),
        _spec("schwefel_1_2", _schwefel_1_2, -100.0, 100.0, "sum_i (sum_{j<=i} x_j)^2"),
        _spec(
            "rosenbrock",
            _rosenbrock,
            -30.0,
            30.0,
            "sum 100 (x_{i+1} - x_i^2)^2 + (x_i - 1)^2",
            centred=_rosenbrock_centred,
            x_opt=1.0,
            min_dim=2,
            recentring="x* = 1: g(z) = f(z + 1); box [-30, 30] kept for z",
        ),
        _spec("rastrigin", _rastrigin, -5.12, 5.12, "sum x_i^2 - 10 cos(2 pi x_i) + 10"),
        _spec("ackley", _ackley, -32.0, 32.0, "-20 exp(-0.2 sqrt(mean x^2)) - exp(mean cos 2 pi x) + 20 + e"),
        _spec("griewank", _griewank, -600.0, 600.0, "sum x_i^2 / 4000 - prod cos(x_i / sqrt i) + 1"),
        _spec("step", _step, -100.0, 100.0, "sum floor(x_i + 0.5)^2"),
        _spec("quartic", _quartic, -1.28, 1.28, "sum i x_i^4 (no noise)"),
        _spec(
            "schwefel_2_26",
            _schwefel_2_26,
            -500.0,
            500.0,
            "-sum x_i sin sqrt|x_i|",
            centred=_schwefel_2_26_centred,
            x_opt=_SW_C,
            f_opt_per_dim=-_SW_S,
            recentring="x* = 420.9687: g(z) = f(z + x*) - f*, CEC 2014 fold outside "
            "[-500, 500]; box [-500, 500] kept for z",
        ),
        _spec(
            "styblinski_tang",
            _styblinski_tang,
            -5.0,
            5.0,
            "0.5 sum x_i^4 - 16 x_i^2 + 5 x_i",
            centred=_styblinski_tang_centred,
            x_opt=_ST_C,
            f_opt_per_dim=_ST_F,
            recentring="x* = -2.903534: g(z) = f(z + x*) - f* (exact Taylor form); box [-5, 5] kept for z",
        ),
    )
}


# ------------------------------------------------------------- problems
@dataclass
class FunctionProblem:
    """A benchmark problem: ``error(x) = g(R (x - o)) >= 0`` on the box ``[lb, ub]``.

    Call it on x [d] (-> float) or [..., d] (-> [...]). ``shift`` is o [d] (zeros if
    unshifted), ``rotation`` R [d, d] (None = identity); the optimum (error 0) is at
    ``optimum`` = o.
    """

    name: str
    variant: str
    dim: int
    seed: int
    lb: Array
    ub: Array
    shift: Array
    rotation: Array | None = None
    function: BenchmarkFunction = field(repr=False, default=None)  # type: ignore[assignment]

    @property
    def optimum(self) -> Array:
        return self.shift.copy()

    def __call__(self, x: Array | list) -> Any:
        x = np.asarray(x, dtype=float)
        if x.ndim == 0 or x.shape[-1] != self.dim:
            raise ValueError(f"{self.name} ({self.variant}) has {self.dim} dimensions, got x of shape {x.shape}")
        z = x - self.shift  # [..., d]
        if self.rotation is not None:
            z = z @ self.rotation.T  # [..., d]: R (x - o) for each point
        e = self.function.centred(z)  # [...]
        return float(e) if e.ndim == 0 else e


def _problem_rng(name: str, dim: int, seed: int, stream: int) -> np.random.Generator:
    ss = np.random.SeedSequence([int(seed), int(dim), zlib.crc32(name.encode()), stream])
    return np.random.default_rng(ss)


def make_function(
    name: str,
    dim: int,
    variant: str = "origin",
    seed: int = 0,
    *,
    lb: Array | list | float | None = None,
    ub: Array | list | float | None = None,
) -> FunctionProblem:
    """Build a problem (see the module docstring for the variants).

    ``lb``/``ub`` override the box (default: the classic box, or ``[0.25 lb, ub]`` for
    ``asymmetric``); the optimum must lie inside it.
    """
    if name not in FUNCTIONS:
        raise ValueError(f"unknown benchmark function {name!r}; allowed: {sorted(FUNCTIONS)}")
    if variant not in VARIANTS:
        raise ValueError(f"unknown function variant {variant!r}; allowed: {list(VARIANTS)}")
    spec = FUNCTIONS[name]
    if not isinstance(dim, (int, np.integer)) or dim < spec.min_dim:
        raise ValueError(f"{name}: dim must be an integer >= {spec.min_dim}, got {dim!r}")
    dim = int(dim)
    default_lb = spec.lb * (_ASYM_LOWER if variant == "asymmetric" else 1.0)
    lo = np.broadcast_to(np.asarray(default_lb if lb is None else lb, dtype=float), (dim,)).copy()
    hi = np.broadcast_to(np.asarray(spec.ub if ub is None else ub, dtype=float), (dim,)).copy()
    if np.any(lo >= hi):
        raise ValueError(f"{name}: box needs lb < ub in every coordinate, got lb={lo}, ub={hi}")
    shift = np.zeros(dim)
    rotation = None
    if variant in ("shifted", "shifted_rotated"):
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        u = _problem_rng(name, dim, seed, 0).uniform(-1.0, 1.0, dim)
        shift = mid + _SHIFT_FRACTION * half * u
    if variant == "shifted_rotated":
        rotation = np.asarray(ortho_group.rvs(dim, random_state=_problem_rng(name, dim, seed, 1)), dtype=float).reshape(
            dim, dim
        )
    if np.any(shift < lo) or np.any(shift > hi):
        raise ValueError(
            f"{name} ({variant}): the optimum {shift.tolist()} is outside the "
            f"box lb={lo.tolist()}, ub={hi.tolist()}; give a box containing it"
        )
    return FunctionProblem(
        name=name, variant=variant, dim=dim, seed=int(seed), lb=lo, ub=hi, shift=shift, rotation=rotation, function=spec
    )


class FunctionObjective:
    """params dict (coordinates in the space's parameter order) -> error (float)."""

    def __init__(self, problem: FunctionProblem, names: list[str]):
        self.problem = problem
        self.names = list(names)

    def __call__(self, params: dict[str, Any]) -> float:
        try:
            x = np.array([params[n] for n in self.names], dtype=float)
        except KeyError as e:
            raise ValueError(
                f"function objective {self.problem.name}: parameter {e.args[0]!r} missing; expected {self.names}"
            ) from None
        return float(self.problem(x))


def function_objective(space: Any, seed: int) -> FunctionObjective:
    """The objective of a Space whose objective is ``{function: NAME, variant: V}``.

    The space's float parameters are the coordinates in order (``x: {size: d}`` gives
    x0..x{d-1}); their low/high are the box. The shift and rotation are drawn from the
    *run* seed, so each seed of a benchmark is a different shifted problem.
    """
    obj = getattr(space, "objective", {})
    if "function" not in obj:
        raise ValueError(
            f"space {getattr(space, 'name', space)!r}: objective {obj!r} is not "
            f"a function objective ({{function: NAME, variant: V}})"
        )
    lo, hi = [], []
    for p in space.params:
        if type(p).__name__ != "FloatParam" or getattr(p, "log", False):
            raise ValueError(
                f"space {space.name!r}: parameter {p.name!r} must be a linear "
                f"float (type: float, log: false) to be a function coordinate"
            )
        lo.append(p.low)
        hi.append(p.high)
    problem = make_function(obj["function"], space.dim, obj.get("variant", "origin"), seed, lb=lo, ub=hi)
    return FunctionObjective(problem, space.names)
