"""A thread-and-two-queues bridge that turns a library's own loop into ask/tell.

nlopt and emcee call their objective themselves. :class:`Bridge` runs such a
library in a daemon worker thread; each objective call of the library (nlopt: one
point; emcee: ``pool.map`` over a half-ensemble) becomes a *request* (a batch of
points) on the ``requests`` queue, and the thread blocks until the driver puts the
batch's *answers* on the ``answers`` queue. :class:`BridgedOptimizer` hands the
batch out as candidates, collects the results in any order, and gives them back
to the library in the order it asked for them (the whole batch at once).

Stopping, always without a thread left behind (the driver joins it):

* budget spent, or :meth:`BridgedOptimizer.close` — the driver puts a stop token;
  the bridged objective raises the private :class:`StopBridge` inside the thread,
  the library unwinds, and every later objective call raises again at once;
* the library finishes on its own — the thread reports ``done``;
* the library (or the bridged objective) raises — the thread reports the error,
  and the driver re-raises it as :class:`BridgeError` at the next ``ask``.

State: a running library cannot be pickled, so the state is the sequence of
answered batches ``(points, answers)``; loading it restarts the library from the
same seed and replays the answers, checking each replayed request against the
recorded points *exactly* (:class:`ReplayError` if they differ). The library's
future behaviour is then exactly that of the original run.
"""

from __future__ import annotations

import queue
import threading
from abc import abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import VprsearchError
from .base import BatchedOptimizer, OptimizerError, Result

__all__ = ["Bridge", "BridgeError", "BridgedOptimizer", "ReplayError", "StopBridge"]

_STOP = object()  # the stop token on the answers queue
_JOIN_TIMEOUT_S = 30.0  # a library step between two objective calls is far shorter


class StopBridge(VprsearchError):
    """Raised inside the worker thread by the bridged objective to unwind the library."""


class BridgeError(RuntimeError, VprsearchError):
    """The bridged library (or its objective) raised in the worker thread."""


class ReplayError(OptimizerError):
    """Replaying a saved state produced requests that differ from the recorded ones."""


Evaluate = Callable[[list[np.ndarray]], list[Any]]


class Bridge:
    """Run ``target(evaluate)`` in a daemon thread; ``evaluate(points)`` blocks on answers.

    Messages on ``requests``: ``("batch", [x, ...])``, ``("done", value)``,
    ``("error", exception)``, ``("stopped", None)``.
    """

    def __init__(self, target: Callable[[Evaluate], Any], name: str = "bridge"):
        self._target = target
        self.requests: queue.Queue = queue.Queue()
        self.answers: queue.Queue = queue.Queue()
        self._stopping = threading.Event()
        self.thread = threading.Thread(target=self._main, name=f"vprsearch-{name}", daemon=True)
        self.thread.start()

    # ------------------------------------------------------------ worker side
    def _evaluate(self, points: list[np.ndarray]) -> list[Any]:
        if self._stopping.is_set():  # the library keeps calling after a stop (nlopt's CRS2)
            raise StopBridge()
        self.requests.put(("batch", [np.array(p, dtype=float, copy=True) for p in points]))
        msg = self.answers.get()
        if msg is _STOP:
            self._stopping.set()
            raise StopBridge()
        return msg

    def _main(self) -> None:
        try:
            value = self._target(self._evaluate)
        except StopBridge:
            self.requests.put(("stopped", None))
        except BaseException as e:  # noqa: BLE001 — handed to the driver thread
            if self._stopping.is_set():  # a library may wrap our StopBridge in its own error
                self.requests.put(("stopped", None))
            else:
                self.requests.put(("error", e))
        else:
            self.requests.put(("done", value))

    # ------------------------------------------------------------ driver side
    def next_request(self) -> tuple[str, Any]:
        """The next message of the worker (blocks while the library computes)."""
        while True:
            try:
                return self.requests.get(timeout=1.0)
            except queue.Empty:
                if not self.thread.is_alive() and self.requests.empty():
                    return ("error", RuntimeError("the worker thread died without a message"))

    def answer(self, values: list[Any]) -> None:
        self.answers.put(list(values))

    def stop(self) -> None:
        """Unwind the library and join the thread (idempotent)."""
        if self.thread.is_alive():
            self.answers.put(_STOP)
            self.thread.join(_JOIN_TIMEOUT_S)
            if self.thread.is_alive():
                raise RuntimeError(f"bridge thread {self.thread.name!r} did not stop within {_JOIN_TIMEOUT_S} s")


class BridgedOptimizer(BatchedOptimizer):
    """Base of optimizers whose library owns the loop (nlopt, emcee).

    Subclasses implement :meth:`_run_library` (runs the library in the worker
    thread, calling ``evaluate(points) -> answers`` for every objective call; it
    must be deterministic given the seed and the answers), :meth:`_to_unit` (a
    library point -> unit-cube vector) and :meth:`_answer` (a result -> the value
    the library gets; JSON-able).

    Each objective call of the library is one batch of the
    :class:`~.base.BatchedOptimizer`; tags: ``{"b": batch number, "i": index in the batch}``.
    """

    batch_tag = ("b", "i")

    def __init__(self, space, *, seed: int, budget: int | None = None, **options: Any):
        super().__init__(space, seed=seed, budget=budget, **options)
        self._bridge: Bridge | None = None
        self._history: list[dict] = []  # answered batches: {"x": [[..]], "a": [..]}
        self._lib_done = False
        self._lib_value: Any = None
        self._error: BaseException | None = None
        self._stopped = False  # bridge stopped for good (budget, close)

    # ---------------------------------------------------------- subclass API
    @abstractmethod
    def _run_library(self, evaluate: Evaluate) -> Any: ...

    def _to_unit(self, point: np.ndarray) -> np.ndarray:
        return point

    @abstractmethod
    def _answer(self, result: Result) -> Any: ...

    def _reset_library_state(self) -> None:
        """Clear what :meth:`_run_library` accumulates, before a replay."""

    # ------------------------------------------------------------- internals
    def _start(self) -> None:
        self._reset_library_state()
        self._bridge = Bridge(self._run_library, name=self.name)
        self._fetch()

    def _fetch(self) -> None:
        """Take the worker's next message: a new batch, done, or an error."""
        assert self._bridge is not None
        kind, payload = self._bridge.next_request()
        self._batch_points = None
        if kind == "batch":
            self._open_batch(payload)
        elif kind == "done":
            self._lib_done, self._lib_value = True, payload
            self._finish_thread()
        else:  # error (a stop is only asked for by _finish_thread)
            self._error = payload
            self._finish_thread()

    def _finish_thread(self) -> None:
        if self._bridge is not None:
            self._bridge.stop()
            self._bridge = None

    def _raise_error(self) -> None:
        e = self._error
        raise BridgeError(
            f"optimizer {self.name!r}: its library raised {type(e).__name__}: {e} "
            f"(after {sum(len(h['a']) for h in self._history)} answered evaluations)"
        ) from e

    # ------------------------------------------------------ BatchedOptimizer
    def _ensure_batch(self) -> bool:
        """Start the library at the first ask; re-raise its error; False once it is over."""
        if self._error is not None:
            self._raise_error()
        if self._lib_done or self._stopped:
            return False
        if self._bridge is None:
            self._start()
            if self._error is not None:
                self._raise_error()
            if self._lib_done:
                return False
        assert self._batch_points is not None
        return True

    def _batch_units(self, points: list[np.ndarray]) -> list[np.ndarray]:
        return [self._to_unit(p) for p in points]

    def _batch_done(self, points: list[np.ndarray], answers: list[Any]) -> None:
        # the whole batch, in the order the library asked for it
        self._history.append({"x": [p.tolist() for p in points], "a": list(answers)})
        if self._bridge is not None:
            self._bridge.answer(self._history[-1]["a"])
            self._fetch()

    def _tell(self, results: list[Result]) -> None:
        super()._tell(results)
        if self.budget_exhausted and not self._outstanding:
            self.close()

    def _done(self) -> bool:
        return self._lib_done or self._stopped

    def close(self) -> None:
        """Stop the library thread (after the budget, or when the study ends early)."""
        self._stopped = True
        self._finish_thread()

    # --------------------------------------------------------------- state
    def _state(self) -> dict:
        return {
            "history": self._history,
            "batch": None
            if self._batch_points is None
            else {
                "x": [p.tolist() for p in self._batch_points],
                "asked": self._issued,
                "told": list(self._told),
                "answers": list(self._answers),
            },
            "lib_done": self._lib_done,
            "stopped": self._stopped,
            "error": None if self._error is None else f"{type(self._error).__name__}: {self._error}",
        }

    def _load_state(self, state: dict) -> None:
        self._finish_thread()
        self._history = [{"x": list(h["x"]), "a": list(h["a"])} for h in state["history"]]
        self._batches_done = len(self._history)
        self._saved = state  # replayed again if a resume raises the budget (_budget_raised)
        self._batch_points, self._lib_done, self._error = None, False, None
        self._stopped = bool(state["stopped"])
        started = bool(self._history) or state["batch"] is not None or state["lib_done"]
        if self._stopped or not started:
            # nothing to replay: a stopped run never asks again; an unstarted one starts lazily
            if state["batch"] is not None:
                self._restore_saved_batch(state["batch"], [np.asarray(p) for p in state["batch"]["x"]])
            self._lib_done = bool(state["lib_done"])
            return
        self._replay(state)

    def _replay(self, state: dict) -> None:
        """Restart the library and give it the recorded answers (each request checked)."""
        self._reset_library_state()
        self._bridge = Bridge(self._run_library, name=self.name)
        for k, h in enumerate(self._history):
            self._expect(k, h["x"])
            self._bridge.answer(h["a"])
        self._fetch()
        if state["batch"] is not None:
            self._expect(len(self._history), state["batch"]["x"], fetched=True)
            self._restore_saved_batch(state["batch"], self._batch_points)
        elif state["lib_done"] and not self._lib_done:
            self._finish_thread()
            raise ReplayError(
                f"optimizer {self.name!r}: the saved run had finished but the replayed library asks again"
            )

    def _budget_raised(self, old: int) -> None:
        """A resume raised the budget: replay the library under the new one and go on.

        A run stopped by its budget (the bridge was closed) is restarted from the seed
        and replayed, so the library (which reads ``self.budget``, e.g. nlopt's
        ``maxeval``) continues past the old end exactly as one run with the larger
        budget would, as long as its requests do not depend on the budget
        (:class:`ReplayError` otherwise). A library that had finished on its own, or
        raised, is refused: it would ask nothing more.
        """
        saved = self._saved
        n = sum(len(h["a"]) for h in self._history)
        if saved.get("error"):
            raise OptimizerError(
                f"optimizer {self.name!r} cannot go on past its budget of {old}: its library "
                f"stopped with an error after {n} evaluations ({saved['error']})"
            )
        if not (self._history or saved["batch"] is not None or saved["lib_done"]):
            return  # never started: it starts at the first ask, with the new budget
        self._finish_thread()
        self._stopped = self._lib_done = False
        self._lib_value = None
        self._replay({**saved, "lib_done": False})
        if self._lib_done or self._error is not None:
            why = self._finished_reason() if self._lib_done else f"its library raised {self._error!r}"
            self._finish_thread()
            raise OptimizerError(
                f"optimizer {self.name!r} cannot use a budget above {old}: it {why} after {n} "
                f"evaluations and would ask nothing more; start a new run with the budget you want"
            )

    def _finished_reason(self) -> str:
        """Why the library ended on its own (a subclass names its own stop criterion)."""
        return "finished on its own"

    def _expect(self, k: int, xs: list, fetched: bool = False) -> None:
        """Check that the library's request number ``k`` is exactly the recorded one."""
        if not fetched:
            self._fetch()
        got = self._batch_points
        if got is None:
            what = "finished" if self._lib_done else f"raised {self._error!r}"
            self._finish_thread()
            raise ReplayError(
                f"optimizer {self.name!r}: replay diverged at batch {k}: the "
                f"library {what} instead of asking for {len(xs)} point(s)"
            )
        want = np.asarray(xs, dtype=float)
        if np.asarray(got).shape != want.shape or not np.array_equal(np.asarray(got), want):
            self._finish_thread()
            raise ReplayError(
                f"optimizer {self.name!r}: replay diverged at batch {k}: the "
                f"library asked for {np.asarray(got).tolist()}, the saved run "
                f"for {want.tolist()} (same seed and options?)"
            )

    def _restore_saved_batch(self, saved: dict, points: list[np.ndarray]) -> None:
        self._restore_batch(
            [np.asarray(p, dtype=float) for p in points], saved["asked"], saved["told"], saved["answers"]
        )
