"""``nlopt:<algorithm>`` — nlopt's derivative-free optimizers, bridged to ask/tell.

nlopt (S. G. Johnson, https://github.com/stevengj/nlopt) calls its objective
itself, so the library runs in a worker thread of :class:`~.bridge.Bridge`; each
objective call is one candidate. The problem nlopt sees: minimise the loss over
the bounds ``[0, 1]^d`` with ``maxeval = budget`` (nlopt may overshoot maxeval,
e.g. CRS2's initial population; the framework's budget is the hard limit and
stops the thread).

Determinism: ``nlopt.srand(seed)`` is called in the worker thread right before
``opt.optimize``. nlopt's generator is global to the process, but this build keeps
it thread-local (checked by ``tests/test_nlopt_mcmc.py``), so two nlopt
optimizers running side by side in one process do not disturb each other; with an
nlopt built without thread-local storage, run stochastic algorithms (crs2_lm,
esch, isres, direct_l_rand, mlsl_lds, praxis) one at a time per process.

Start point ``x0`` (option): ``random`` (default) — a uniform point drawn from
``seed_sequence(seed, 1)``, fairer for the local methods than the centre, which is
where a centred test optimum would sit; ``center`` — ``0.5`` in every coordinate;
or a list of d numbers in ``[0, 1]``. DIRECT ignores x0 (it starts at the centre).

Tolerances ``ftol_rel`` / ``xtol_rel`` are off by default so the whole budget is
used; a local method that converges anyway (or is stopped by round-off) ends the
run early (``finished`` is True).
"""

from __future__ import annotations

from typing import Any

import nlopt as _nlopt
import numpy as np

from .base import Result, register_optimizer, seed_sequence
from .bridge import BridgedOptimizer, Evaluate
from .options import Option, is_integer, number, one_of

__all__ = ["NloptOptimizer", "ALGORITHMS"]

# variant -> (nlopt constant name, population-based?)
ALGORITHMS: dict[str, tuple[str, bool]] = {
    "direct": ("GN_DIRECT", False),
    "direct_l": ("GN_DIRECT_L", False),
    "direct_l_rand": ("GN_DIRECT_L_RAND", False),
    "crs2_lm": ("GN_CRS2_LM", True),
    "esch": ("GN_ESCH", True),
    "isres": ("GN_ISRES", True),
    "mlsl_lds": ("G_MLSL_LDS", True),
    "bobyqa": ("LN_BOBYQA", False),
    "neldermead": ("LN_NELDERMEAD", False),
    "sbplx": ("LN_SBPLX", False),
    "cobyla": ("LN_COBYLA", False),
    "praxis": ("LN_PRAXIS", False),
    # LN_NEWUOA_BOUND is left out: at d 10 with budgets of ~800 on a shifted Sphere it
    # spins inside nlopt's C code holding the GIL, so neither the bridge nor a signal
    # can stop it (seen in benchmarks/optimizers.py); BOBYQA is its bounded successor.
}
_POPULATION_BASED = [k for k, (_, pop) in ALGORITHMS.items() if pop]
_MLSL_LOCAL = "LN_BOBYQA"
_MLSL_LOCAL_XTOL = 1e-4  # MLSL's local searches need their own stop, else the first never ends
_MAXEVAL_LIMIT = 2**31 - 1
# nlopt's return codes (nlopt.h), for the line that says why a run ended on its own
_RESULTS = {
    1: "SUCCESS",
    2: "STOPVAL_REACHED",
    3: "FTOL_REACHED",
    4: "XTOL_REACHED",
    5: "MAXEVAL_REACHED",
    6: "MAXTIME_REACHED",
    -1: "FAILURE",
    -2: "INVALID_ARGS",
    -3: "OUT_OF_MEMORY",
    -4: "ROUNDOFF_LIMITED",
    -5: "FORCED_STOP",
}


def _check_x0(x0: Any, dim: int) -> str | None:
    """The x0 option: 'random', 'center', or d numbers in [0, 1]."""
    if isinstance(x0, str) and x0 in ("random", "center"):
        return None
    try:
        x = np.asarray(x0, dtype=float)
    except (TypeError, ValueError):
        x = None
    if x is None or x.shape != (dim,) or np.any(x < 0) or np.any(x > 1):
        return f"must be 'random', 'center' or a list of {dim} numbers in [0, 1]"
    return None


def _check_population(pop: Any, options: dict[str, Any]) -> str | None:
    """The population option: null, or an integer >= 2 for a population-based algorithm."""
    if pop is None:
        return None
    if not ALGORITHMS.get(options["algorithm"], ("", True))[1]:
        return f"applies to {_POPULATION_BASED}, not {options['algorithm']!r}"
    if not is_integer(pop) or pop < 2:
        return "must be an integer >= 2 or null"
    return None


@register_optimizer("nlopt", family=True)
class NloptOptimizer(BridgedOptimizer):
    """nlopt's derivative-free global (GN_*) and local (LN_*) algorithms on [0, 1]^d."""

    description = "nlopt's derivative-free optimizers (DIRECT, CRS2, ESCH, ISRES, BOBYQA, ...)"
    variants = tuple(ALGORITHMS)
    variant_descriptions = {
        "direct": "DIRECT (Jones 1993): global, divides the box into hyper-rectangles",
        "direct_l": "DIRECT-L (Gablonsky 2001): locally biased DIRECT",
        "direct_l_rand": "DIRECT-L with randomised choice among near-ties",
        "crs2_lm": "controlled random search with local mutation (Kaelo & Ali 2006)",
        "esch": "ESCH evolutionary algorithm (da Silva Santos 2010)",
        "isres": "improved stochastic ranking evolution strategy (Runarsson & Yao 2005)",
        "mlsl_lds": "multi-level single-linkage with low-discrepancy starts, BOBYQA local searches",
        "bobyqa": "BOBYQA (Powell 2009): local, bound-constrained quadratic models",
        "neldermead": "Nelder-Mead simplex, bound-constrained",
        "sbplx": "Subplex (Rowan 1990): Nelder-Mead on subspaces",
        "cobyla": "COBYLA (Powell 1994): local, linear approximations",
        "praxis": "PRAXIS (Brent 1972): principal-axis local search",
    }
    option_spec = {
        "algorithm": Option("direct_l", f"nlopt algorithm, one of {list(ALGORITHMS)}", one_of(ALGORITHMS)),
        "x0": Option(
            "random",
            "start point: 'random' (seeded uniform), 'center', or a list of d numbers in [0, 1]",
            lambda v, opt: _check_x0(v, opt.dim),
        ),
        "initial_step": Option(None, "initial step in unit-cube units (null: nlopt's heuristic)", number(none=True)),
        "population": Option(
            None,
            "population size of crs2_lm / esch / isres / mlsl_lds (null: nlopt's default)",
            lambda v, opt: _check_population(v, opt.options),
        ),
        "ftol_rel": Option(
            None, "relative loss tolerance that stops the run (null: off, use the whole budget)", number(none=True)
        ),
        "xtol_rel": Option(
            None, "relative x tolerance that stops the run (null: off, use the whole budget)", number(none=True)
        ),
    }
    failure_policy = (
        "nlopt gets the penalised loss of a failed/timed-out/pruned trial: the worst "
        "ok loss so far + max(1, |worst ok|) (1e12 before any ok result)"
    )

    def __init__(self, space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)  # checks the options
        self.algorithm = self.options["algorithm"]
        self._x0 = self._start_point(self.options["x0"])
        # nlopt.srand takes an unsigned integer; derive one from the run seed
        self._nlopt_seed = int(seed_sequence(self.seed, 2).generate_state(1)[0])

    def _start_point(self, x0: Any) -> np.ndarray:
        """The start point an (already checked) ``x0`` option stands for."""
        if isinstance(x0, str) and x0 == "random":
            return np.random.default_rng(seed_sequence(self.seed, 1)).random(self.dim)
        if isinstance(x0, str) and x0 == "center":
            return np.full(self.dim, 0.5)
        return np.asarray(x0, dtype=float)

    def _make(self) -> Any:
        name, _ = ALGORITHMS[self.algorithm]
        d, o = self.dim, self.options
        opt = _nlopt.opt(getattr(_nlopt, name), d)
        opt.set_lower_bounds(np.zeros(d))
        opt.set_upper_bounds(np.ones(d))
        if self.budget is not None:
            # nlopt's maxeval is a C int; the framework's budget stops the run anyway
            opt.set_maxeval(min(self.budget, _MAXEVAL_LIMIT))
        if o["ftol_rel"] is not None:
            opt.set_ftol_rel(float(o["ftol_rel"]))
        if o["xtol_rel"] is not None:
            opt.set_xtol_rel(float(o["xtol_rel"]))
        if o["initial_step"] is not None:
            opt.set_initial_step(float(o["initial_step"]))
        if o["population"] is not None:
            opt.set_population(int(o["population"]))
        if self.algorithm == "mlsl_lds":
            local = _nlopt.opt(getattr(_nlopt, _MLSL_LOCAL), d)
            local.set_xtol_rel(_MLSL_LOCAL_XTOL)
            opt.set_local_optimizer(local)
        return opt

    # ------------------------------------------------------ bridge hooks
    def _run_library(self, evaluate: Evaluate) -> dict:
        opt = self._make()

        def objective(x: np.ndarray, grad: np.ndarray) -> float:  # grad unused (size 0)
            if not np.all(np.isfinite(x)):
                # COBYLA can propose NaN coordinates after a degenerate step; such a point
                # is no configuration: answer it here as infeasible (HUGE_VAL, nlopt's
                # convention) without spending an evaluation of the budget.
                return float("inf")
            return float(evaluate([x])[0])

        opt.set_min_objective(objective)
        _nlopt.srand(self._nlopt_seed)  # right before optimize, in this thread
        try:
            x = opt.optimize(self._x0.copy())
        except _nlopt.RoundoffLimited:  # a normal end of a local search, not an error
            x = None
        return {"x": None if x is None else [float(v) for v in x], "result": int(opt.last_optimize_result())}

    def _answer(self, result: Result) -> float:
        return self.penalised_loss(result)

    def _finished_reason(self) -> str:
        code = self.nlopt_result
        name = "unknown" if code is None else _RESULTS.get(code, str(code))
        return f"finished on its own (nlopt result {name})"

    @property
    def nlopt_result(self) -> int | None:
        """nlopt's return code once the library has finished on its own (else None)."""
        return None if self._lib_value is None else self._lib_value["result"]
