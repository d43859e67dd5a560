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
used.

Restarts (option ``restarts``, default true): the run spends its whole budget of
distinct evaluations. A run of the algorithm ends *on its own* when it converges
(xtol/ftol, round-off, nlopt's own stop) or when it *stalls*: ``stall`` consecutive
asks (default 3) decoded to configurations it had asked before, which on a discrete
(snapped) space is how a local search converges inside cells it has evaluated; the
stalled point is not asked. (A repeat is free, but the study caps them at 5x the
budget: on the 48-point Nordland grid at budget 16, ``stall`` 6 left praxis at the cap
with 12-15 distinct evaluations, 3 spent all 16 in 46-62 asks.) Either way the algorithm is started
again, as independent restarts of a local method are (the restart strategy of
Auger & Hansen 2005, IPOP-CMA-ES, without the population growth), until the study's
budget stops it; the best result over all runs is the study's best. Restart ``k``
(1, 2, ...) draws its start point ``x_k`` and its nlopt seed from
``seed_sequence(seed, 3, k)``, so a run is the same for a seed however it was
resumed. What a restart is, per family:

* local methods (bobyqa, neldermead, sbplx, cobyla, praxis): the same algorithm from
  ``x_k``, uniform in the box — a local method's result depends on its start only;
* DIRECT (direct, direct_l, direct_l_rand) and MLSL-LDS, whose first points are fixed
  by the box (its centre and thirds; a low-discrepancy sequence), so a restart on the
  same box would ask again exactly what the first run asked: the algorithm on the
  sub-box of half the side placed around ``x_k`` (and kept inside [0, 1]^d), with a new
  seed for the randomised tie-breaks of direct_l_rand;
* population methods (crs2_lm, esch, isres): the full box with a new seed, which
  draws a new random population.

A restart that asks nothing new is counted; after 50 of those in a row (the space
is all but exhausted) the run ends on its own. Without maxeval the requests do not
depend on the budget, so a resume with a larger budget goes on exactly as one run
with that budget. ``restarts: false`` is the single run of earlier versions:
``maxeval = budget`` and no stall rule, and a local method that converges ends
the run early (``finished`` is True).
"""

from __future__ import annotations

from typing import Any

import nlopt as _nlopt
import numpy as np

from ..errors import VprsearchError
from .base import Result, register_optimizer, seed_sequence
from .bridge import BridgedOptimizer, Evaluate, ReplayError
from .options import Option, integer, is_integer, number, one_of
from .repeats import RepeatWatch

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
_SUBBOX = {"direct", "direct_l", "direct_l_rand", "mlsl_lds"}  # restarted on a sub-box around x_k
_EMPTY_RESTARTS = 50  # restarts in a row that ask nothing new: the space is all but exhausted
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


class _Stalled(VprsearchError):
    """Raised by the objective inside nlopt: the run only repeats itself; restart it."""


def _boolean(value: Any, _opt: Any) -> str | None:
    return None if isinstance(value, bool) else "must be true or false"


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
        "restarts": Option(
            True, "restart the algorithm when it ends on its own or stalls, until the budget is spent", _boolean
        ),
        "stall": Option(3, "restarts: consecutive asks of configurations seen before that end a run", integer(1)),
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
        self._restarts = bool(self.options["restarts"])
        self._stall = int(self.options["stall"])
        self._watch = RepeatWatch(space)
        self._runs: list[int] = []  # nlopt's result code of each finished run, in order

    def _start_point(self, x0: Any) -> np.ndarray:
        """The start point an (already checked) ``x0`` option stands for."""
        if isinstance(x0, str) and x0 == "random":
            return np.random.default_rng(seed_sequence(self.seed, 1)).random(self.dim)
        if isinstance(x0, str) and x0 == "center":
            return np.full(self.dim, 0.5)
        return np.asarray(x0, dtype=float)

    def _make(self, lower: np.ndarray, upper: np.ndarray) -> Any:
        name, _ = ALGORITHMS[self.algorithm]
        d, o = self.dim, self.options
        opt = _nlopt.opt(getattr(_nlopt, name), d)
        opt.set_lower_bounds(lower)
        opt.set_upper_bounds(upper)
        if self.budget is not None and not self._restarts:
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
    def _restart(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Run ``k``'s start point, box and nlopt seed (run 0: the x0 option, the unit box)."""
        zeros, ones = np.zeros(self.dim), np.ones(self.dim)
        if k == 0:
            return self._x0.copy(), zeros, ones, self._nlopt_seed
        rng = np.random.default_rng(seed_sequence(self.seed, 3, k))
        x0, nlopt_seed = rng.random(self.dim), int(rng.integers(2**32))
        if self.algorithm not in _SUBBOX:
            return x0, zeros, ones, nlopt_seed
        lower = np.clip(x0 - 0.25, 0.0, 0.5)  # a box of side 0.5 around x0, inside [0, 1]^d
        return x0, lower, lower + 0.5, nlopt_seed

    def _run_once(self, evaluate: Evaluate, k: int) -> tuple[Any, int]:
        """One nlopt run (restart ``k``); its x (None if none) and nlopt's result code."""
        x0, lower, upper, nlopt_seed = self._restart(k)
        opt = self._make(lower, upper)
        watch = self._watch if self._restarts else None

        def objective(x: np.ndarray, grad: np.ndarray) -> float:  # grad unused (size 0)
            if not np.all(np.isfinite(x)):
                # COBYLA can propose NaN coordinates after a degenerate step; such a point
                # is no configuration: answer it here as infeasible (HUGE_VAL, nlopt's
                # convention) without spending an evaluation of the budget.
                return float("inf")
            if watch is not None and not watch.is_new(x) and watch.streak + 1 >= self._stall:
                raise _Stalled()  # this repeat would complete the stall: not asked
            if watch is not None:
                watch.add(x)
            return float(evaluate([x])[0])

        opt.set_min_objective(objective)
        _nlopt.srand(nlopt_seed)  # right before optimize, in this thread
        try:
            x = opt.optimize(x0)
        except (_nlopt.RoundoffLimited, _Stalled):  # a normal end of a local search, not an error
            x = None
        code = int(opt.last_optimize_result())
        return (None if x is None else [float(v) for v in x]), code

    def _run_library(self, evaluate: Evaluate) -> dict:
        k, empty = 0, 0
        while True:
            before = len(self._watch.seen)
            x, code = self._run_once(evaluate, k)
            self._runs.append(code)
            if not self._restarts:
                return {"x": x, "result": code}
            self._watch.streak = 0  # a new run starts a new streak
            empty = empty + 1 if len(self._watch.seen) == before else 0
            if empty >= _EMPTY_RESTARTS:
                return {"x": x, "result": code, "restarts": k}
            k += 1

    def _reset_library_state(self) -> None:
        self._watch.reset()
        self._runs = []

    def _state(self) -> dict:
        return {**super()._state(), "runs": list(self._runs)}

    def _load_state(self, state: dict) -> None:
        super()._load_state(state)
        saved = [int(c) for c in state.get("runs", [])]
        if self._bridge is None:  # not replayed (stopped, or never started): keep the record
            self._runs = saved
        elif self._runs != saved:
            self._finish_thread()
            raise ReplayError(
                f"optimizer {self.name!r}: the replayed library restarted after runs {self._runs}, "
                f"the saved run after {saved} (same seed and options?)"
            )

    @property
    def restarts(self) -> int:
        """How many times the algorithm has been started again so far."""
        # every finished run was restarted, except the last one of a library that has ended
        return max(0, len(self._runs) - (1 if self._lib_done else 0))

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
