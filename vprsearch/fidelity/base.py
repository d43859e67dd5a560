"""What every scheduler shares: its jobs and decisions, the trial book-keeping and its state.

A :class:`Scheduler` subclass decides only which job comes next and what a report
changes (:mod:`vprsearch.fidelity.sync`, :mod:`vprsearch.fidelity.asha`); the protocol
(attach, decline, report, decisions), the trial records and the JSON-able state are
here. See :mod:`vprsearch.fidelity.schedulers` for the protocol and what the optimizer is told.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any

from .spec import FidelitySpec


@dataclass(frozen=True)
class Job:
    """Train ``trial_id`` from ``epochs_from`` (its checkpoint; 0 = from scratch) to
    ``epochs_to`` = the epochs of rung index ``rung``. ``config`` None: a new trial,
    ask the optimizer (then :meth:`Scheduler.attach` or :meth:`Scheduler.decline`)."""

    trial_id: int
    config: Any
    rung: int
    epochs_from: int
    epochs_to: int


@dataclass(frozen=True)
class Decision:
    """A trial stopped: ``status`` complete | pruned | failed at rung index ``rung``
    (``epochs``) with ``loss`` there; ``tell``: tell the optimizer now (once per trial),
    ``told_loss`` (None for failed; see :mod:`vprsearch.fidelity.schedulers`)."""

    trial_id: int
    status: str
    rung: int | None
    epochs: int | None
    loss: float | None
    told_loss: float | None
    tell: bool


def pruned_told_loss(loss: float, rung: int, top: int, lo: float, hi: float) -> float:
    """``hi + (top - rung) * W + (loss - lo)``, ``W = hi - lo`` (1 if 0): worse than every
    loss in [lo, hi], higher rungs first, then by loss (see :mod:`vprsearch.fidelity.schedulers`)."""
    w = hi - lo if hi > lo else 1.0
    return hi + (top - rung) * w + (loss - lo)


def _rank_key(loss: float | None, order: int) -> tuple:
    return (math.inf if loss is None else loss, order)


class Scheduler(ABC):
    """Base of the schedulers: the trial book-keeping, decisions and state.

    Trial records (JSON-able): ``config``, ``status`` (asking | running | waiting |
    complete | pruned | failed), ``rung`` (last rung reported, -1 none), ``losses``
    ({rung: loss}), ``told``.
    """

    name = ""

    def __init__(self, spec: FidelitySpec):
        self.spec = spec
        self.rungs = spec.rungs if spec.scheduler != "none" else [spec.max_epochs]
        self.top = len(self.rungs) - 1
        self.eta = spec.eta
        self.trials: dict[int, dict] = {}
        self.next_id = 0
        self.exhausted = False  # the optimizer is finished: no new configurations
        self.await_report = False  # a decline: ask nothing new before the next report
        self.lo: float | None = None  # smallest / largest finite loss reported
        self.hi: float | None = None
        self._decisions: list[Decision] = []

    # ------------------------------------------------------------- protocol
    @abstractmethod
    def next_job(self) -> Job | None:
        """The next job for a free worker, or None (nothing now; see :attr:`done`)."""

    def attach(self, trial_id: int, config: Any) -> None:
        """The optimizer's configuration (JSON-able) for a new trial's job."""
        t = self._trial(trial_id, "asking")
        if config is None:
            raise ValueError("attach: config must not be None")
        t["config"], t["status"] = config, "running"

    def decline(self, trial_id: int, finished: bool) -> None:
        """The optimizer had no configuration for a new trial's job (finished: never
        again). Closes the bottom rung being filled; nothing new before the next report."""
        self._trial(trial_id, "asking")
        del self.trials[trial_id]
        self.exhausted = self.exhausted or bool(finished)
        self.await_report = True
        self._declined(trial_id)

    def report(self, trial_id: int, rung: int, loss: float | None) -> None:
        """The trial's loss at rung index ``rung`` (None or non-finite: it failed)."""
        t = self._trial(trial_id, "running")
        if rung != t["job_rung"]:
            raise ValueError(f"report: trial {trial_id} runs to rung {t['job_rung']}, got rung {rung}")
        ok = loss is not None and math.isfinite(float(loss))
        loss = float(loss) if ok else None
        t["rung"], t["losses"][str(rung)] = rung, loss
        self.await_report = False
        if ok:
            self.lo = loss if self.lo is None else min(self.lo, loss)
            self.hi = loss if self.hi is None else max(self.hi, loss)
            t["status"] = "waiting"
        else:
            self._decide(trial_id, "failed")
        if ok and rung == self.top:
            self._decide(trial_id, "complete")
        self._reported(trial_id, rung, loss)

    def pop_decisions(self) -> list[Decision]:
        """Decisions since the last call (journal each; tell the optimizer where tell)."""
        out, self._decisions = self._decisions, []
        return out

    def close(self) -> None:
        """End of the run (no trial running): every trial not final is pruned."""
        running = [i for i, t in self.trials.items() if t["status"] in ("running", "asking")]
        if running:
            raise ValueError(f"close: trials {running} are still running")
        for i, t in sorted(self.trials.items()):
            if t["status"] == "waiting":
                self._decide(i, "pruned")

    @property
    def done(self) -> bool:
        """True when the optimizer is finished, nothing runs and no job will come again."""
        return (
            self.exhausted
            and not self._has_pending()
            and not any(t["status"] in ("running", "asking") for t in self.trials.values())
        )

    def running_jobs(self) -> list[Job]:
        """The jobs handed out and not reported (to submit again after a resume); a new
        trial never attached comes with config None (ask, or decline, again)."""
        out = []
        for i, t in sorted(self.trials.items()):
            if t["status"] in ("running", "asking"):
                r = t["job_rung"]
                out.append(Job(i, t["config"], r, self.rungs[t["rung"]] if t["rung"] >= 0 else 0, self.rungs[r]))
        return out

    # ----------------------------------------------------------- book-keeping
    @property
    def complete(self) -> dict[int, tuple[int, float]]:
        """trial id -> (epochs, loss at max_epochs) of the complete trials."""
        return {
            i: (self.rungs[t["rung"]], t["losses"][str(t["rung"])])
            for i, t in self.trials.items()
            if t["status"] == "complete"
        }

    @property
    def pruned(self) -> dict[int, tuple[int, float]]:
        """trial id -> (epochs of its last rung, loss there) of the pruned trials."""
        return {
            i: (self.rungs[t["rung"]], t["losses"][str(t["rung"])])
            for i, t in self.trials.items()
            if t["status"] == "pruned"
        }

    @property
    def failed(self) -> list[int]:
        return sorted(i for i, t in self.trials.items() if t["status"] == "failed")

    def loss_of(self, trial_id: int) -> float | None:
        t = self.trials[trial_id]
        return None if t["rung"] < 0 else t["losses"][str(t["rung"])]

    def _trial(self, trial_id: int, status: str) -> dict:
        t = self.trials.get(trial_id)
        if t is None or t["status"] != status:
            raise ValueError(f"trial {trial_id} is {'unknown' if t is None else t['status']}, expected {status}")
        return t

    def _new_trial(self, rung: int) -> Job:
        tid = self.next_id
        self.next_id += 1
        self.trials[tid] = {
            "config": None,
            "status": "asking",
            "rung": -1,
            "losses": {},
            "told": False,
            "job_rung": rung,
        }
        return Job(tid, None, rung, 0, self.rungs[rung])

    def _resume(self, trial_id: int, rung: int) -> Job:
        t = self.trials[trial_id]
        prev = self.rungs[t["rung"]]
        t["status"], t["job_rung"] = "running", rung
        return Job(trial_id, t["config"], rung, prev, self.rungs[rung])

    def _decide(self, trial_id: int, status: str) -> None:
        t = self.trials[trial_id]
        t["status"] = status
        r = t["rung"]
        loss = t["losses"].get(str(r)) if r >= 0 else None
        told = None
        if status == "complete":
            told = loss
        elif status == "pruned":
            told = pruned_told_loss(loss, r, self.top, self.lo, self.hi)
        tell = not t["told"]
        t["told"] = True
        self._decisions.append(
            Decision(trial_id, status, r if r >= 0 else None, self.rungs[r] if r >= 0 else None, loss, told, tell)
        )

    def _may_ask(self) -> bool:
        return not self.exhausted and not self.await_report

    # ------------------------------------------------------ for subclasses
    def _declined(self, trial_id: int) -> None:  # noqa: B027  (an optional hook: a trial the optimizer did not take)
        pass

    def _reported(self, trial_id: int, rung: int, loss: float | None) -> None:  # noqa: B027  (an optional hook: a rung result)
        pass

    def _has_pending(self) -> bool:
        """Whether a job other than a new configuration may still come."""
        return False

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {
            "scheduler": self.name,
            "spec": self.spec.to_dict(),
            "trials": [[i, t] for i, t in sorted(self.trials.items())],
            "next_id": self.next_id,
            "exhausted": self.exhausted,
            "await_report": self.await_report,
            "lo": self.lo,
            "hi": self.hi,
            "decisions": [asdict(d) for d in self._decisions],
            "impl": self._state(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("scheduler") != self.name or state.get("spec") != self.spec.to_dict():
            raise ValueError(
                f"scheduler state {state.get('scheduler')!r} "
                f"{state.get('spec')} does not fit {self.name!r} "
                f"{self.spec.to_dict()}"
            )
        self.trials = {int(i): dict(t) for i, t in state["trials"]}
        self.next_id, self.exhausted = state["next_id"], state["exhausted"]
        self.await_report, self.lo, self.hi = state["await_report"], state["lo"], state["hi"]
        self._decisions = [Decision(**d) for d in state["decisions"]]
        self._load_state(state["impl"])

    def _state(self) -> dict:
        return {}

    def _load_state(self, state: dict) -> None:  # noqa: B027  (an optional hook, the pair of _state)
        pass


class FullFidelity(Scheduler):
    """``none``: every configuration trains max_epochs in one job (the baseline)."""

    name = "none"

    def next_job(self) -> Job | None:
        return self._new_trial(self.top) if self._may_ask() else None
