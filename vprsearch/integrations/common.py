"""What the Optuna and Ray Tune integrations share: other libraries' parameters on
vprsearch's unit cube, and a thread-safe ask/tell driver around any vprsearch optimizer.

Parameters (:class:`OuterParam`, a library's parameter in its own terms) map onto a
:class:`~vprsearch.space.core.Space` whose parameters are named ``p0, p1, ...`` (a
library's names may hold any character; the space's are checked words):

* float ``[low, high]`` (``log`` too): a vprsearch float, the value as decoded;
* float with a ``step``: an int index ``k`` in ``0 .. n-1``, ``n = round((high - low) / step) + 1``,
  the value ``min(low + k step, high)`` (Optuna's ``FloatDistribution(step=...)``,
  Ray's ``tune.quniform``);
* int ``[low, high]`` with ``step`` or ``log`` (not both: vprsearch's log-int map
  rounds to every integer): a vprsearch int, the same values;
* categorical: an index into ``choices`` (any objects: the cube never sees them);
* a parameter with one value (``low == high``, one choice) is a constant, outside
  the cube.

:class:`AskTellDriver` hands out one candidate per key (a trial number, a trial id),
takes its result back by the same key, and, when the optimizer has spent its budget
or finished its algorithm, starts the same optimizer again with a seed derived from
(seed, restart): a tuner's trial count is its own, not the optimizer's budget.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import VprsearchError
from ..optimizers.base import Candidate, Optimizer, Result, make_optimizer, seed_sequence
from ..space.core import Space

__all__ = ["AskTellDriver", "CubeCodec", "IntegrationError", "OuterParam", "derived_seed"]

PARAM_KINDS = ("float", "int", "categorical")  # an OuterParam's kind


class IntegrationError(ValueError, VprsearchError):
    """A parameter, search space or setting an integration cannot take, or a missing library."""


def derived_seed(seed: int, *keys: int) -> int:
    """A 32-bit seed derived from (seed, *keys) through numpy's SeedSequence."""
    return int(seed_sequence(seed, *keys).generate_state(1)[0])


@dataclass(frozen=True)
class OuterParam:
    """A parameter as another library states it: ``kind`` float | int | categorical,
    ``low``/``high`` (inclusive), ``log``, ``step`` (None: continuous, or 1 for ints),
    ``choices`` for categoricals."""

    name: str
    kind: str
    low: Any = None
    high: Any = None
    log: bool = False
    step: Any = None
    choices: tuple = ()

    def __post_init__(self) -> None:
        problem = self._problem()
        if problem:
            raise IntegrationError(f"parameter {self.name!r}: {problem}")

    def _problem(self) -> str | None:
        if self.kind not in PARAM_KINDS:
            return f"kind {self.kind!r} is not one of {list(PARAM_KINDS)}"
        if self.kind == "categorical":
            return None if self.choices else "a categorical needs at least one choice"
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (self.low, self.high)):
            return f"bounds must be finite numbers, got low={self.low!r}, high={self.high!r}"
        if self.low > self.high:
            return f"low {self.low!r} is above high {self.high!r}"
        if self.log and self.low <= 0:
            return f"log scale needs low > 0, got {self.low!r}"
        if self.step is not None and not self.step > 0:
            return f"step must be > 0, got {self.step!r}"
        if self.log and self.step not in (None, 1):
            return "log scale with a step is not supported (vprsearch's log scale reaches every value); drop one"
        return None

    @property
    def constant(self) -> bool:
        """Whether the parameter has one value only (it stays outside the cube)."""
        return len(self.choices) == 1 if self.kind == "categorical" else self.low == self.high

    def constant_value(self) -> Any:
        return self.choices[0] if self.kind == "categorical" else self.low

    def n_steps(self) -> int:
        """Values of a stepped float: ``round((high - low) / step) + 1``."""
        return int(round((self.high - self.low) / self.step)) + 1

    def inner(self) -> dict:
        """The vprsearch parameter block of this parameter."""
        if self.kind == "categorical":
            return {"type": "categorical", "choices": list(range(len(self.choices)))}
        if self.kind == "float" and self.step is None:
            return {"type": "float", "low": float(self.low), "high": float(self.high), "log": bool(self.log)}
        if self.kind == "float":
            return {"type": "int", "low": 0, "high": self.n_steps() - 1}
        out = {"type": "int", "low": int(self.low), "high": int(self.high), "log": bool(self.log)}
        if self.step not in (None, 1):
            out["step"] = int(self.step)
        return out

    def outer(self, v: Any) -> Any:
        """The library's value of the decoded vprsearch value ``v``."""
        if self.kind == "categorical":
            return self.choices[int(v)]
        if self.kind == "float" and self.step is not None:
            return float(min(self.low + int(v) * self.step, self.high))
        return int(v) if self.kind == "int" else float(v)


class CubeCodec:
    """Outer parameters <-> a vprsearch :class:`Space` on the unit cube (module docstring)."""

    def __init__(self, params: Sequence[OuterParam], name: str = "integration"):
        self.params = tuple(params)
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise IntegrationError(f"parameter names repeat: {names}")
        self.searched = [p for p in self.params if not p.constant]
        if not self.searched:
            raise IntegrationError(f"nothing to search: every parameter of {names} has a single value")
        blocks = {f"p{i}": p.inner() for i, p in enumerate(self.searched)}
        self.space = Space.from_dict({"name": name, "objective": {"direction": "minimize"}, "params": blocks})

    def outer(self, inner: dict[str, Any]) -> dict[str, Any]:
        """A candidate's decoded params -> ``{library name: library value}`` (constants too)."""
        out = {p.name: p.constant_value() for p in self.params if p.constant}
        for i, p in enumerate(self.searched):
            out[p.name] = p.outer(inner[f"p{i}"])
        return {p.name: out[p.name] for p in self.params}


class AskTellDriver:
    """One vprsearch optimizer (by name) behind ``ask(key)`` / ``tell(key, ...)``, thread-safe.

    ``ask`` returns a :class:`Candidate` or None while the optimizer waits for results
    of candidates it handed out (the rest of a generation). A finished optimizer is
    made again with seed :func:`derived_seed` (seed, 1, restart); results that come
    back for an earlier restart's candidates are dropped. A result is told with the
    statuses of :data:`vprsearch.status.FINISHED`; a non-finite loss becomes
    ``failed``, and the optimizer's own failure penalty applies to every non-ok result.
    """

    def __init__(self, optimizer: str, space: Space, *, seed: int, budget: int | None, options: dict):
        self.optimizer_name, self.space = optimizer, space
        self.seed, self.budget, self.options = int(seed), budget, dict(options)
        self.lock = threading.RLock()
        self.restarts = 0
        self.optimizer = self._make(0)
        self.pending: dict[Hashable, tuple[int, Candidate]] = {}

    def _make(self, restart: int) -> Optimizer:
        seed = self.seed if restart == 0 else derived_seed(self.seed, 1, restart)
        return make_optimizer(self.optimizer_name, self.space, seed=seed, budget=self.budget, **self.options)

    def ask(self, key: Hashable) -> Candidate | None:
        """The next candidate for ``key``; None while the optimizer waits for results."""
        with self.lock:
            cands = self.optimizer.ask(1)
            if not cands and self.optimizer.finished:
                self.optimizer.close()
                self.restarts += 1
                self.optimizer = self._make(self.restarts)
                cands = self.optimizer.ask(1)
            if not cands:
                return None
            self.pending[key] = (self.restarts, cands[0])
            return cands[0]

    def tell(self, key: Hashable, status: str, loss: float | None = None) -> bool:
        """Tell the result of ``key``'s candidate; False when ``key`` holds none of this run."""
        with self.lock:
            entry = self.pending.pop(key, None)
            if entry is None or entry[0] != self.restarts:
                return False
            if status == "ok" and (loss is None or not math.isfinite(float(loss))):
                status = "failed"
            self.optimizer.tell([Result(entry[1], status, float(loss) if status == "ok" else None)])
            return True

    def waiting_on(self) -> list[Hashable]:
        """Keys whose candidates (of the optimizer now running) are not told yet."""
        with self.lock:
            return [k for k, (r, _) in self.pending.items() if r == self.restarts]

    def state_dict(self) -> dict:
        """JSON-able state: the optimizer's, the restart count and the candidates out."""
        with self.lock:
            return {
                "optimizer": self.optimizer.state_dict(),
                "restarts": self.restarts,
                "pending": [[k, r, c.to_dict()] for k, (r, c) in self.pending.items()],
            }

    def load_state_dict(self, state: dict) -> None:
        with self.lock:
            self.restarts = int(state["restarts"])
            self.optimizer.close()
            self.optimizer = self._make(self.restarts)
            self.optimizer.load_state_dict(state["optimizer"])
            self.pending = {k: (int(r), Candidate.from_dict(c)) for k, r, c in state["pending"]}

    def close(self) -> None:
        self.optimizer.close()
