"""``roa``: the Remora Optimization Algorithm as a vprsearch optimizer.

The algorithm (Jia, Peng & Lang 2021, as the authors' MATLAB code runs it) is the
numpy state machine :class:`~vprsearch.optimizers.roa_engine.ROAEngine`, whose module
docstring writes the procedure out; :class:`ROA` drives that SAME engine on the unit
cube, in its frame (``centered``: box [-1, 1]^d, u = (z + 1)/2; ``unit``: box
[0, 1]^d, u = z), one engine batch per :class:`~.base.BatchedOptimizer` batch.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..limits import MAX_AGENTS, MAX_BUDGET, MAX_POPULATION_VALUES
from ..space.core import Space
from .base import BatchedOptimizer, register_optimizer
from .options import Option, integer, one_of, per_dimension
from .roa_adaptive import ABLATIONS, AdaptiveEngine
from .roa_engine import BESTS, CLAMPS, FRAMES, UPDATES, ROAEngine

__all__ = ["ROA", "default_n_agents", "default_iterations", "MODES"]


MODES = ("standard", "adaptive")
_ITERATIONS = integer(1, none=True, high=MAX_BUDGET)


def _ablations(value: Any, opt: Any) -> str | None:
    if not isinstance(value, (list, tuple)) or any(v not in ABLATIONS for v in value):
        return f"must be a list of {list(ABLATIONS)}"
    if value and opt.options["mode"] != "adaptive":
        return "applies to mode adaptive only"
    return None


def _iterations(value: Any, opt: Any) -> str | None:
    if value is not None and opt.options["mode"] == "adaptive":
        return "applies to mode standard only (adaptive plans its cycles from the budget)"
    return _ITERATIONS(value, opt)


# ------------------------------------------------------------ the optimizer
def default_n_agents(budget: int | None) -> int:
    """clip(round(sqrt(budget / 3)), 4, 30); 30 (the paper's N) without a budget."""
    if budget is None:
        return 30
    return int(np.clip(round(math.sqrt(budget / 3.0)), 4, 30))


def default_iterations(budget: int | None, n_agents: int, reevaluate: bool) -> int:
    """ceil(budget / (e N)), at least 1; 500 (the paper's T) without a budget.

    ceil, so the budget runs out in the last iteration rather than leaving some unused.

    e = 3 evaluations per agent per iteration in the original mode (exact); else 2.7
    (2 for V and V', plus step (a) for the agents whose V' lost: 2.72 measured on the
    Sphere, d 30, N 30, T 500).
    """
    if budget is None:
        return 500
    e = 3.0 if reevaluate else 2.7
    return max(1, math.ceil(budget / (e * n_agents)))


@register_optimizer("roa")
class ROA(BatchedOptimizer):
    """ROA on the unit cube through :class:`ROAEngine` (see the module docstring).

    A :class:`~.base.BatchedOptimizer` over the engine's pending batches: candidates
    carry ``tag = {"batch": b, "slot": j}``, slot j of the engine's b-th pending batch;
    the engine moves on once every slot of the batch is told (in any order), with the
    penalised losses. Budget left after iteration T goes to evaluating the last
    population, then to further iterations (:meth:`_ensure_batch`): with a budget,
    ROA spends all of it.
    """

    description = (
        "Remora Optimization Algorithm (Jia, Peng & Lang 2021) as the authors' "
        "MATLAB code runs it, with clamping and a parallel update"
    )
    option_spec = {
        "update": Option(
            "synchronous",
            "synchronous (all 2N V, V' of an iteration as one "
            "parallel batch) | sequential (the original agent-by-agent in-place "
            "order)",
            one_of(UPDATES),
        ),
        "clamp": Option(
            "before_eval",
            "before_eval (every evaluated point in the box) | "
            "original (V, V' unclamped in ROA's arithmetic; the candidate is the "
            "clipped point)",
            one_of(CLAMPS),
        ),
        "best": Option(
            "all_evaluations",
            "all_evaluations (best moves on every evaluated point) | original (only in step (a), on the population)",
            one_of(BESTS),
        ),
        "n_agents": Option(
            None,
            "N, integer >= 4; default clip(round(sqrt(budget/3)), 4, 30), 30 without a budget",
            per_dimension(4, MAX_AGENTS, MAX_POPULATION_VALUES, none=True),
        ),
        "iterations": Option(
            None,
            "T, integer >= 1; default ceil(budget / (e N)), e = 3 in the "
            "original mode (clamp and best original) else 2.7; 500 without a "
            "budget",
            _iterations,
        ),
        "mode": Option(
            "standard",
            "standard (the procedure above, with the options update/clamp/best/frame/iterations) | "
            "adaptive (budget-aware, Latin hypercube start, translation-invariant moves, JADE/SaDE "
            "adaptation, a quadratic trust region at the end, restarts: optimizers/roa_adaptive.py)",
            one_of(MODES),
        ),
        "ablate": Option(
            [],
            f"mode adaptive only: components to switch off, for ablations, a list of {list(ABLATIONS)}",
            _ablations,
        ),
        "frame": Option(
            "centered",
            "centered (ROA in [-1, 1]^d, u = (z + 1)/2) | unit (ROA in "
            "[0, 1]^d: the origin is the lower corner of every range)",
            one_of(FRAMES),
        ),
    }
    failure_policy = (
        "a failed, timed-out or pruned trial gets penalised_loss (worse than "
        "every ok trial seen so far) and then counts like any loss"
    )

    def __init__(self, space: Space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)  # checks the options
        o = self.options
        if o["mode"] == "adaptive":
            self.frame = "unit"  # its moves are translation-invariant; it works on the unit cube
            nominal = 100 * self.dim if self.budget is None else self.budget
            n = None if o["n_agents"] is None else int(o["n_agents"])
            self.engine: ROAEngine | AdaptiveEngine = AdaptiveEngine(
                self.dim, nominal, self.rng, n, tuple(o["ablate"]), same=self._same_config
            )
            self._open_batch(self.engine.pending)
            return
        update, clamp, best = o["update"], o["clamp"], o["best"]
        self.frame = o["frame"]
        n = default_n_agents(self.budget) if o["n_agents"] is None else int(o["n_agents"])
        reevaluate = clamp == "original" and best == "original"
        T = default_iterations(self.budget, n, reevaluate) if o["iterations"] is None else int(o["iterations"])
        lo = -1.0 if self.frame == "centered" else 0.0
        self.engine = ROAEngine(
            np.full(self.dim, lo),
            np.ones(self.dim),
            n,
            T,
            self.rng,
            update=update,
            clamp=clamp,
            best=best,
            final_eval=True,
        )
        self._open_batch(self.engine.pending)

    def _same_config(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether two unit-cube points decode to the same configuration (clipped as asked)."""
        return self.space.decode(np.clip(a, 0.0, 1.0)) == self.space.decode(np.clip(b, 0.0, 1.0))

    @property
    def n_agents(self) -> int:
        return self.engine.N

    @property
    def iterations(self) -> int:
        return self.engine.T

    def to_unit(self, z: np.ndarray) -> np.ndarray:
        """Engine point(s) -> unit cube (not clipped): (z + 1)/2 or z."""
        return (z + 1.0) / 2.0 if self.frame == "centered" else np.array(z, float)

    # ------------------------------------------------------ BatchedOptimizer
    def _batch_units(self, points: np.ndarray) -> np.ndarray:
        return self.to_unit(points)  # [k, d], in one go

    def _batch_done(self, points: np.ndarray, answers: list) -> None:
        if isinstance(self.engine, AdaptiveEngine) and self.budget is not None:
            self.engine.budget = self.budget  # raised by repeats or a resume: the cycles plan on it
        self.engine.tell(np.array(answers, dtype=float))
        self._open_batch(self.engine.pending)

    def _budget_left(self) -> int:
        """Asks the budget still allows (0 without a budget)."""
        return 0 if self.budget is None else max(0, self.budget - self.n_asked)

    def _ensure_batch(self) -> bool:
        """Extend a done engine while the budget lasts (see :meth:`ROAEngine.extend`).

        T = ceil(budget / (e N)) is an estimate: the study gives an ask back for every
        free repeat of an evaluated configuration, and a resume may raise the budget,
        so the budget can outlast T. ROA then goes on into new iterations with the
        same N, k = ceil(left / (e N)) more (the same rule as T, on what is left), as
        a restart that keeps the best (:meth:`ROAEngine.extend` says why), again if
        needed, until the budget is spent. Iterations 1..T, and the final evaluation
        of the last population, are exactly those of a run without the extension.
        """
        left = self._budget_left()
        if isinstance(self.engine, ROAEngine) and self.engine.done and left > 0:
            self.engine.extend(default_iterations(left, self.engine.N, self.engine.reevaluate))
            self._open_batch(self.engine.pending)
        return self._batch_points is not None

    def _done(self) -> bool:
        # with a budget, ROA ends when the budget is spent (finished), never on its own
        return self.engine.done and self._budget_left() == 0

    def _state(self) -> dict:
        return {
            "engine": self.engine.state_dict(),
            "batch": self._batches_done,
            "issued": self._issued,
            "losses": list(self._answers),
        }

    def _load_state(self, state: dict) -> None:
        self.engine.load_state_dict(state["engine"])
        self._batches_done = state["batch"]
        losses = list(state["losses"])  # None: a slot not told yet (a told loss is a float)
        self._restore_batch(self.engine.pending, state["issued"], [v is not None for v in losses], losses)
