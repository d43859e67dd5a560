"""The study driver: optimizer <-> objective, budget, seeds, repeats, failures.

This is the serial driver. The framework minimises ``loss``; for a ``maximize``
objective ``loss = -value``. Identical decoded configurations are evaluated once:
a repeat is answered from memory, recorded as a repeat of the first trial, and
does not count as a new evaluation (the optimizer still spent one ask on it).
Each trial's seed derives from (run seed, trial number), so the same seed gives
the same run.
"""
from __future__ import annotations

import inspect
import json
import math
import time
import traceback
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from .optimizers.base import Candidate, Optimizer, Result, make_optimizer, seed_sequence
from .space import Space

__all__ = ["Trial", "Study", "trial_seed", "config_key", "TrialFailed"]


class TrialFailed(Exception):
    """Raised by an objective to end a trial as failed with a reason (no traceback kept)."""


def trial_seed(run_seed: int, number: int) -> int:
    """The seed of trial ``number`` of a run: a 31-bit integer from (run seed, number)."""
    return int(seed_sequence(run_seed, 1, number).generate_state(1, dtype=np.uint32)[0] >> 1)


def config_key(params: dict[str, Any]) -> str:
    """Canonical JSON of a decoded configuration (the de-duplication key)."""
    return json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)


@dataclass
class Trial:
    """One evaluated (or repeated) configuration."""
    number: int
    params: dict[str, Any]
    x: list[float]
    candidate_id: int
    seed: int
    status: str = "ok"               # ok | failed | timeout | pruned
    value: float | None = None       # the score, in the objective's own direction
    loss: float | None = None        # what the optimizer minimises
    metrics: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    repeat_of: int | None = None     # number of the trial this one repeats
    reason: str | None = None        # why a trial failed

    def to_dict(self) -> dict:
        return asdict(self)


def _objective_takes_seed(fn: Callable) -> bool:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return False
    return "seed" in sig.parameters


class Study:
    """Drive an optimizer against an objective for a budget of evaluations.

    ``objective(params) -> float | dict`` (optionally with a ``seed`` keyword): a float
    is the score; a dict must hold the space's score key (e.g. ``"bcr"``) or ``"value"``
    and may hold any other metrics. By default the objective comes from the space
    (benchmark functions now; the VPR trial for model spaces).
    """

    def __init__(self, space: Space, optimizer: str | Optimizer = "random", *,
                 budget: int, seed: int = 0, objective: Callable | None = None,
                 optimizer_options: dict[str, Any] | None = None, batch_size: int = 1,
                 callbacks: list[Callable[[Trial], None]] | None = None):
        if not isinstance(budget, (int, np.integer)) or budget < 1:
            raise ValueError(f"budget must be an integer >= 1, got {budget!r}")
        self.space = space
        self.budget = int(budget)
        self.seed = int(seed)
        self.batch_size = max(1, int(batch_size))
        if isinstance(optimizer, Optimizer):
            self.optimizer = optimizer
        else:
            self.optimizer = make_optimizer(optimizer, space, seed=self.seed, budget=self.budget,
                                            **(optimizer_options or {}))
        self.objective = objective if objective is not None else default_objective(space, self.seed)
        self._pass_seed = _objective_takes_seed(self.objective)
        self.score_key = space.objective.get("score", "value")
        self.sign = -1.0 if space.direction == "maximize" else 1.0
        self.trials: list[Trial] = []
        self._by_key: dict[str, Trial] = {}
        self.callbacks = list(callbacks or [])
        self.wall_seconds = 0.0

    # ------------------------------------------------------------ counters
    @property
    def n_evaluations(self) -> int:
        return sum(1 for t in self.trials if t.repeat_of is None)

    @property
    def n_repeats(self) -> int:
        return sum(1 for t in self.trials if t.repeat_of is not None)

    @property
    def best(self) -> Trial | None:
        ok = [t for t in self.trials if t.status == "ok" and t.repeat_of is None]
        if not ok:
            return None
        return min(ok, key=lambda t: (t.loss, t.number))

    # --------------------------------------------------------------- the loop
    def run(self) -> Trial | None:
        """Run until the optimizer finishes or the budget is spent; return the best trial."""
        opt = self.optimizer
        t_start = time.perf_counter()
        try:
            while self.n_evaluations < self.budget and not opt.finished:
                cands = opt.ask(self.batch_size)
                if not cands:
                    if opt.finished:
                        break
                    raise RuntimeError(f"optimizer {opt.name!r} returned no candidate and is "
                                       f"not finished, with nothing left to wait for")
                opt.tell([self._evaluate(c) for c in cands])
        finally:
            opt.close()
            self.wall_seconds += time.perf_counter() - t_start
        return self.best

    @property
    def overhead_seconds(self) -> float:
        """Driver time not spent in the objective: ask, tell, de-duplication, records."""
        return self.wall_seconds - sum(t.seconds for t in self.trials if t.repeat_of is None)

    def _evaluate(self, cand: Candidate) -> Result:
        number = len(self.trials)
        key = config_key(cand.params)
        first = self._by_key.get(key)
        trial = Trial(number=number, params=cand.params, x=[float(v) for v in cand.x],
                      candidate_id=cand.id, seed=trial_seed(self.seed, number))
        if first is not None:
            trial.repeat_of = first.number
            trial.status, trial.value, trial.loss = first.status, first.value, first.loss
            trial.metrics, trial.reason = first.metrics, first.reason
        else:
            self._by_key[key] = trial
            self._run_objective(trial)
        self.trials.append(trial)
        for cb in self.callbacks:
            cb(trial)
        return Result(cand, trial.status, trial.loss if trial.status == "ok" else None)

    def _run_objective(self, trial: Trial) -> None:
        t0 = time.perf_counter()
        try:
            kwargs = {"seed": trial.seed} if self._pass_seed else {}
            out = self.objective(trial.params, **kwargs)
            value, metrics = self._read(out)
            trial.metrics = metrics
            if value is None or not math.isfinite(value):
                trial.status, trial.reason = "failed", f"score {self.score_key} is {value!r}"
            else:
                trial.value, trial.loss = value, self.sign * value
        except TrialFailed as e:
            trial.status, trial.reason = "failed", str(e)
        except Exception as e:  # noqa: BLE001 - any objective error is a failed trial
            tb = traceback.format_exc(limit=-3)
            trial.status, trial.reason = "failed", f"{type(e).__name__}: {e}\n{tb}"[-2000:]
        trial.seconds = time.perf_counter() - t0

    def _read(self, out: Any) -> tuple[float | None, dict]:
        if isinstance(out, dict):
            key = self.score_key if self.score_key in out else "value"
            if key not in out:
                raise KeyError(f"objective returned {sorted(out)} without the score "
                               f"{self.score_key!r}")
            v = out[key]
            return (None if v is None else float(v)), dict(out)
        return float(out), {}


def default_objective(space: Space, seed: int) -> Callable:
    """The objective a space names: a benchmark function, or the VPR trial."""
    if "function" in space.objective:
        from .objectives.functions import function_objective

        return function_objective(space, seed)
    from .objectives.vpr import vpr_objective  # imports torch only for model spaces

    return vpr_objective(space)
