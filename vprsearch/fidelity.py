"""Multi-fidelity schedulers with epochs as the fidelity: SHA, ASHA, Hyperband.

Torch-free (numpy only). A scheduler decides *which trial trains to which epoch*; the
optimizer (any :class:`vprsearch.optimizers.base.Optimizer`) only proposes
configurations and is told one loss per configuration. The framework minimises a loss
throughout (a ``maximize`` score is negated before it gets here).

Rungs
-----
``r_k = min_epochs * eta^k`` capped at ``max_epochs``, for k = 0..K, where K is the
first k with ``min_epochs * eta^k >= max_epochs``; e.g. (1, 27, 3) -> 1, 3, 9, 27 and
(2, 20, 3) -> 2, 6, 18, 20. K is also Hyperband's ``s_max``.

Schedulers (``fidelity: {scheduler: ...}`` in the space file)
-------------------------------------------------------------
* ``sha`` -- synchronous successive halving (Jamieson & Talwalkar 2016, Algorithm 1;
  Li et al. 2018, JMLR 18(185), the inner loop of Algorithm 1): a bracket fills its
  bottom rung with ``n`` configurations (``n_configs``, default ``eta^K``); when every
  member of a rung has reported, the top ``max(1, floor(m / eta))`` of its m members
  are promoted to the next rung, the others are pruned for good. Brackets repeat.
* ``hyperband`` -- Li et al. 2018 (JMLR), Algorithm 1: brackets s = s_max..0, bracket s
  starts ``n_s = ceil((s_max + 1) / (s + 1) * eta^s)`` configurations at rung index
  ``K - s`` (resource ``R eta^-s``) and runs SHA from there; brackets run in turn and
  the cycle repeats. ``brackets: b`` keeps the b most aggressive ones (s = s_max ..
  s_max - b + 1), as Syne Tune's ``brackets`` does.
* ``asha`` -- asynchronous successive halving, Li et al. 2018 ("A System for Massively
  Parallel Hyperparameter Tuning", MLSys 2020), Algorithm 2 (promotion variant, minimum
  early-stopping rate 0): whenever a worker is free, look for rungs k = K-1..0 for a
  trial in the top ``floor(|rung k| / eta)`` of the results *seen so far* at rung k
  that is not yet promoted, and promote the best such one to rung k+1; if there is
  none, start a new configuration at the bottom rung. It never waits.
  Ties (equal losses) go to the earlier result at that rung.
* ``none`` -- full fidelity: every configuration trains ``max_epochs`` in one job.

Parallel workers in the synchronous schedulers: when no started bracket has a job to
hand out (its rung waits for stragglers), the next bracket starts, so workers never
idle (as Syne Tune's synchronous Hyperband does); with one worker the brackets run
strictly in turn.

Generation mode (population optimizers such as ROA): ``make_scheduler(spec,
generation=True)`` returns :class:`GenerationSHA` for any scheduler but ``none``:
each bracket is *one generation* -- every configuration the optimizer hands out until it
has nothing more to give (``decline(finished=False)``: it waits for its results) --
scored at the lowest rung and promoted by successive halving within the generation
(``max(1, floor(m / eta))`` per rung, so the generation's best reaches max_epochs).
The next generation starts only when the whole generation is final and told, because
the optimizer needs every result of a generation before it can propose the next.
ROA's evaluations map onto generations batch by batch: step (a) (the population points
whose loss ROA does not know) is one generation, and step (b) (the 2N points V_i, V'_i
of every agent in ``update: synchronous``; V_i, V'_i of one agent in ``sequential``) is
another. So each of ROA's 2-3 evaluations per agent per iteration costs at least
``min_epochs``, only the generation's best ones pay for ``max_epochs``, and ROA's
comparisons (``f(V') < f(V)``, the best) use the losses told below.

What the optimizer is told (:class:`Decision`, ``tell=True`` exactly once per trial)
-----------------------------------------------------------------------------------
* complete (reached ``max_epochs``): its loss at max_epochs;
* pruned at rung k with loss l: ``told_loss = hi + (K - k) * W + (l - lo)``, where lo,
  hi are the smallest and largest finite losses reported at any rung so far (this one
  included) and ``W = hi - lo`` (1 when that is 0). That is worse than every loss seen
  so far -- so worse than every complete trial -- and orders pruned trials
  lexicographically: a trial that reached a higher rung is better, within a rung the
  lower loss is better. It is the order Optuna's TPE gives pruned trials (complete
  first, then by (-step, value)) as one number, so it works for optimizers that compare
  losses (ROA's ``f(V') < f(V)``) and keeps the incumbent a full-fidelity trial. The
  caller tells it as an ``ok`` result with that loss (the trial itself is recorded as
  ``pruned``); the optimizer's flat penalty (``status: pruned``, equal for every pruned
  trial) would throw this order away.
* failed (``report(..., loss=None)`` or non-finite): ``told_loss=None``; tell it as
  ``failed`` (the optimizer's own penalty).

When: SHA/Hyperband/generation tell a trial when its rung is decided (pruned) or when
it completes. ASHA tells a trial the first time it stops: when it completes, or as soon
as it is not in the top ``floor(|rung| / eta)`` of its rung (paused); ASHA may promote a
paused trial later (Algorithm 2: the top set grows with the rung), which is handed out
as an ordinary promotion job and, when it completes, reported as ``complete`` with
``tell=False`` -- the optimizer was told once, at its first stop, which keeps
one-tell-per-candidate optimizers (and sequential ones that wait for a tell before the
next ask) working. ``pruned`` therefore lists ASHA's paused trials, which may still move
on; in the synchronous schedulers pruned is final.

Protocol (an event loop; any number of workers)
-----------------------------------------------
::

    job = sched.next_job()                  # None: nothing to do now (see sched.done)
    if job.config is None:                  # a new trial: ask the optimizer
        cands = optimizer.ask(1)
        if cands: sched.attach(job.trial_id, cand.to_dict())  # JSON-able
        else:     sched.decline(job.trial_id, finished=optimizer.finished)
    ... train job.config from epoch job.epochs_from (checkpoint) to job.epochs_to ...
    sched.report(job.trial_id, job.rung, loss)            # loss None: failed
    for d in sched.pop_decisions(): journal d; if d.tell: optimizer.tell(...)

A decline closes the bottom rung of the bracket being filled (it runs with fewer
configurations) and no new configuration is asked again before the next report. Trial
ids are the scheduler's own (0, 1, 2, ...; a declined id is not reused).
``state_dict()``/``load_state_dict()`` are JSON-able and restore identical behaviour.
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any

from .errors import VprsearchError

__all__ = [
    "ASHA",
    "GENERATION_OPTIMIZERS",
    "SCHEDULERS",
    "Decision",
    "FidelityError",
    "FidelitySpec",
    "FullFidelity",
    "GenerationSHA",
    "Hyperband",
    "Job",
    "Scheduler",
    "SuccessiveHalving",
    "check_fidelity",
    "hyperband_brackets",
    "make_rungs",
    "make_scheduler",
    "parse_fidelity",
    "pruned_told_loss",
    "uses_generations",
]

SCHEDULERS = ("sha", "asha", "hyperband", "none")
_KEYS = ("scheduler", "min_epochs", "max_epochs", "eta", "brackets", "n_configs")


class FidelityError(ValueError, VprsearchError):
    """A bad ``fidelity:`` block: one line naming the key (``fidelity.<key>``)."""

    def __init__(self, key: str, message: str, source: str = ""):
        self.key = f"fidelity.{key}" if key else "fidelity"
        super().__init__(f"{source + ': ' if source else ''}{self.key}: {message}")


def _int(source: str, key: str, v: Any, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise FidelityError(key, f"must be an integer >= {low}, got {v!r}", source)
    if v < low:
        raise FidelityError(key, f"must be an integer >= {low}, got {v}", source)
    return int(v)


def make_rungs(min_epochs: int, max_epochs: int, eta: int) -> list[int]:
    """Rung epochs ``min_epochs * eta^k`` capped at ``max_epochs`` (the last rung)."""
    out = [min_epochs]
    while out[-1] < max_epochs:
        out.append(min(out[-1] * eta, max_epochs))
    return out


@dataclass(frozen=True)
class FidelitySpec:
    """The space file's ``fidelity:`` mapping (see the module docstring)."""

    scheduler: str = "none"
    min_epochs: int = 1
    max_epochs: int = 1
    eta: int = 3
    brackets: int | None = None  # hyperband: how many (most aggressive) brackets
    n_configs: int | None = None  # sha: configurations per bracket (default eta^K)

    @classmethod
    def from_dict(cls, raw: Any, source: str = "") -> FidelitySpec:
        """Parse and check; every mistake is a one-line :class:`FidelityError`."""
        if not isinstance(raw, dict):
            raise FidelityError("", f"must be a mapping with keys {list(_KEYS)}, got {type(raw).__name__}", source)
        for k in raw:
            if k not in _KEYS:
                raise FidelityError(str(k), f"unknown key; allowed keys are {list(_KEYS)}", source)
        sched = raw.get("scheduler", "none")
        if sched not in SCHEDULERS:
            raise FidelityError("scheduler", f"unknown scheduler {sched!r}; allowed: {list(SCHEDULERS)}", source)
        if sched != "none":
            for k in ("min_epochs", "max_epochs"):
                if k not in raw:
                    raise FidelityError(k, f"missing: scheduler {sched!r} needs min_epochs and max_epochs", source)
        lo = _int(source, "min_epochs", raw.get("min_epochs", 1), 1)
        hi = _int(source, "max_epochs", raw.get("max_epochs", lo), 1)
        if lo > hi:
            raise FidelityError("min_epochs", f"must be <= max_epochs ({hi}), got {lo}", source)
        eta = _int(source, "eta", raw.get("eta", 3), 2)
        spec = cls(sched, lo, hi, eta)
        brackets = raw.get("brackets")
        if brackets is not None:
            if sched != "hyperband":
                raise FidelityError("brackets", f"only for scheduler hyperband, not {sched!r}", source)
            brackets = _int(source, "brackets", brackets, 1)
            if brackets > spec.s_max + 1:
                raise FidelityError(
                    "brackets", f"at most s_max + 1 = {spec.s_max + 1} for rungs {spec.rungs}, got {brackets}", source
                )
        n_configs = raw.get("n_configs")
        if n_configs is not None:
            if sched != "sha":
                raise FidelityError("n_configs", f"only for scheduler sha, not {sched!r}", source)
            n_configs = _int(source, "n_configs", n_configs, 1)
        return cls(sched, lo, hi, eta, brackets, n_configs)

    @property
    def rungs(self) -> list[int]:
        return make_rungs(self.min_epochs, self.max_epochs, self.eta)

    @property
    def s_max(self) -> int:
        return len(self.rungs) - 1

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}


def parse_fidelity(raw: Any, source: str = "") -> FidelitySpec | None:
    """``None`` (no ``fidelity:`` block) stays None; else :meth:`FidelitySpec.from_dict`."""
    return None if raw is None else FidelitySpec.from_dict(raw, source)


def check_fidelity(spec: FidelitySpec | None, objective_has_epochs: bool, source: str = "") -> None:
    """Refuse a scheduler on an objective without epochs (e.g. a benchmark function)."""
    if spec is not None and spec.scheduler != "none" and not objective_has_epochs:
        raise FidelityError(
            "scheduler",
            f"{spec.scheduler!r} needs an objective trained "
            f"in epochs; this objective has no epochs (use scheduler: none "
            f"or drop the fidelity block)",
            source,
        )


def hyperband_brackets(spec: FidelitySpec) -> list[tuple[int, int, int]]:
    """(s, n_s, start rung index K - s) for s = s_max..s_max - brackets + 1 (Li et al.
    2018, Algorithm 1: ``n = ceil((s_max + 1) / (s + 1) * eta^s)``)."""
    K, eta = spec.s_max, spec.eta
    nb = spec.brackets or K + 1
    return [(s, -(-(K + 1) * eta**s // (s + 1)), K - s) for s in range(K, K - nb, -1)]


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
    ``told_loss`` (None for failed; see the module docstring)."""

    trial_id: int
    status: str
    rung: int | None
    epochs: int | None
    loss: float | None
    told_loss: float | None
    tell: bool


def pruned_told_loss(loss: float, rung: int, top: int, lo: float, hi: float) -> float:
    """``hi + (top - rung) * W + (loss - lo)``, ``W = hi - lo`` (1 if 0): worse than every
    loss in [lo, hi], higher rungs first, then by loss (see the module docstring)."""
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


class _SyncBrackets(Scheduler):
    """Synchronous successive halving over a sequence of brackets.

    A bracket (JSON-able dict): ``start`` rung index, ``n`` bottom size (None: open until
    a decline), ``levels`` (member ids per rung from ``start``), ``queue`` (ids to hand
    out at the current level), ``filled`` (the bottom is closed).
    """

    serial = False  # a bracket starts only when no other is active

    def __init__(self, spec: FidelitySpec):
        super().__init__(spec)
        self.active: list[dict] = []
        self.n_started = 0  # brackets started so far

    @abstractmethod
    def _plan(self, b: int) -> tuple[int, int | None]:
        """(start rung index, bottom size or None) of the b-th bracket."""

    def next_job(self) -> Job | None:
        for br in self.active:
            job = self._job_from(br)
            if job is not None:
                return job
        if self._may_ask() and not (self.serial and self.active):
            start, n = self._plan(self.n_started)
            self.n_started += 1
            br = {"id": self.n_started - 1, "start": start, "n": n, "levels": [[]], "queue": [], "filled": False}
            self.active.append(br)
            return self._job_from(br)
        return None

    def _job_from(self, br: dict) -> Job | None:
        if br["queue"]:
            tid = br["queue"].pop(0)
            return self._resume(tid, br["start"] + len(br["levels"]) - 1)
        if len(br["levels"]) == 1 and not br["filled"] and self._may_ask():
            job = self._new_trial(br["start"])
            br["levels"][0].append(job.trial_id)
            if br["n"] is not None and len(br["levels"][0]) >= br["n"]:
                br["filled"] = True
            return job
        return None

    def _bracket_of(self, trial_id: int) -> dict:
        for br in self.active:
            if trial_id in br["levels"][-1]:
                return br
        raise ValueError(f"trial {trial_id} is in no active bracket")

    def _declined(self, trial_id: int) -> None:
        br = self._bracket_of(trial_id)
        br["levels"][0].remove(trial_id)
        br["filled"] = True
        if not br["levels"][0]:
            self.active.remove(br)
        else:
            self._advance(br)

    def _reported(self, trial_id: int, rung: int, loss: float | None) -> None:
        self._advance(self._bracket_of(trial_id))

    def _advance(self, br: dict) -> None:
        """If the current level is complete, promote its top max(1, floor(m/eta))."""
        members = br["levels"][-1]
        if len(br["levels"]) == 1 and not br["filled"]:
            return
        if br["queue"] or any(self.trials[i]["status"] in ("running", "asking") for i in members):
            return
        rung = br["start"] + len(br["levels"]) - 1
        if rung == self.top:  # complete trials were decided at report
            self.active.remove(br)
            return
        alive = [i for i in members if self.trials[i]["status"] == "waiting"]
        alive.sort(key=lambda i: _rank_key(self.trials[i]["losses"][str(rung)], members.index(i)))
        keep = alive[: max(1, len(members) // self.eta)]
        for i in alive[len(keep) :]:
            self._decide(i, "pruned")
        if not keep:
            self.active.remove(br)
            return
        br["levels"].append(list(keep))
        br["queue"] = list(keep)

    def _has_pending(self) -> bool:
        return bool(self.active)

    def _state(self) -> dict:
        return {"active": self.active, "n_started": self.n_started}

    def _load_state(self, state: dict) -> None:
        self.active = [dict(b) for b in state["active"]]
        self.n_started = state["n_started"]


class SuccessiveHalving(_SyncBrackets):
    """``sha``: brackets of ``n_configs`` (default eta^K) configurations from the bottom
    rung (Jamieson & Talwalkar 2016, Algorithm 1; see the module docstring)."""

    name = "sha"

    def _plan(self, b: int) -> tuple[int, int | None]:
        return 0, self.spec.n_configs or self.eta**self.top


class Hyperband(_SyncBrackets):
    """``hyperband``: Li et al. 2018 (JMLR) Algorithm 1, brackets s = s_max..0 in turn."""

    name = "hyperband"

    def __init__(self, spec: FidelitySpec):
        super().__init__(spec)
        self.plan = hyperband_brackets(spec)

    def _plan(self, b: int) -> tuple[int, int | None]:
        _, n, start = self.plan[b % len(self.plan)]
        return start, n


class GenerationSHA(_SyncBrackets):
    """Generation mode: one bracket per optimizer generation (until the optimizer
    declines, or ``generation_size``), from the bottom rung, one generation at a time."""

    name = "generation"
    serial = True

    def __init__(self, spec: FidelitySpec, generation_size: int | None = None):
        super().__init__(spec)
        self.generation_size = generation_size

    def _plan(self, b: int) -> tuple[int, int | None]:
        return 0, self.generation_size


class ASHA(Scheduler):
    """``asha``: Li et al. 2018 (MLSys 2020) Algorithm 2, promotion variant.

    ``results[k]``: [trial id, loss] at rung k in arrival order; ``promoted[k]``: ids
    promoted from rung k. ``get_job``: for k = K-1..0, candidates = the top
    ``floor(|rung k| / eta)`` of rung k (by loss, ties to the earlier arrival; failed
    results never count), promote the first not yet promoted; else a new configuration.
    """

    name = "asha"

    def __init__(self, spec: FidelitySpec):
        super().__init__(spec)
        self.results: list[list[list]] = [[] for _ in self.rungs]
        self.promoted: list[list[int]] = [[] for _ in self.rungs]
        self._index()

    def _index(self) -> None:
        """Derived, not in the state: per rung the results sorted by (loss, arrival),
        the arrival index of each id, the promoted set, the waiting trials per rung."""
        self._ranked = [sorted(_rank_key(loss, j) + (tid,) for j, (tid, loss) in enumerate(rs)) for rs in self.results]
        self._arrival = [{tid: j for j, (tid, _) in enumerate(rs)} for rs in self.results]
        self._promoted = [set(p) for p in self.promoted]
        self._watch: list[set[int]] = [set() for _ in self.rungs]
        for i, t in self.trials.items():
            if t["status"] == "waiting":
                self._watch[t["rung"]].add(i)

    def _top_n(self, k: int) -> int:
        return len(self.results[k]) // self.eta

    def top_of(self, k: int) -> list[int]:
        """Ids in the top floor(|rung k| / eta) of rung k so far (failed never count)."""
        return [tid for loss, _, tid in self._ranked[k][: self._top_n(k)] if loss < math.inf]

    def in_top(self, k: int, trial_id: int) -> bool:
        j = self._arrival[k][trial_id]
        loss = self.results[k][j][1]
        return loss is not None and bisect.bisect_left(self._ranked[k], (loss, j)) < self._top_n(k)

    def _promotable(self, k: int) -> int | None:
        for loss, _, tid in self._ranked[k][: self._top_n(k)]:
            if loss == math.inf:
                return None
            if tid not in self._promoted[k]:
                return tid
        return None

    def next_job(self) -> Job | None:
        for k in range(self.top - 1, -1, -1):
            tid = self._promotable(k)
            if tid is not None:
                self.promoted[k].append(tid)
                self._promoted[k].add(tid)
                self._watch[k].discard(tid)
                return self._resume(tid, k + 1)
        return self._new_trial(0) if self._may_ask() else None

    def _reported(self, trial_id: int, rung: int, loss: float | None) -> None:
        j = len(self.results[rung])
        self.results[rung].append([trial_id, loss])
        self._arrival[rung][trial_id] = j
        bisect.insort(self._ranked[rung], _rank_key(loss, j) + (trial_id,))
        if self.trials[trial_id]["status"] == "waiting":
            self._watch[rung].add(trial_id)
        self._settle(rung)

    def _settle(self, k: int) -> None:
        """Every waiting trial of rung k not in its top is paused: pruned (told if it
        never was; a revived trial paused again is pruned with tell=False)."""
        for tid in sorted(self._watch[k]):
            t = self.trials[tid]
            if t["status"] != "waiting" or t["rung"] != k:
                self._watch[k].discard(tid)
            elif not self.in_top(k, tid):
                self._watch[k].discard(tid)
                self._decide(tid, "pruned")

    def _has_pending(self) -> bool:
        return any(self._promotable(k) is not None for k in range(self.top))

    def _state(self) -> dict:
        return {"results": self.results, "promoted": self.promoted}

    def _load_state(self, state: dict) -> None:
        self.results = [[list(r) for r in rs] for rs in state["results"]]
        self.promoted = [list(p) for p in state["promoted"]]
        self._index()


GENERATION_OPTIMIZERS = ("roa",)  # population optimizers: run in generation mode


def uses_generations(optimizer: Any) -> bool:
    """Population optimizers (a ``generational`` attribute, else ROA) use generations."""
    flag = getattr(optimizer, "generational", None)
    return bool(flag) if flag is not None else getattr(optimizer, "name", "") in GENERATION_OPTIMIZERS


def make_scheduler(
    spec: FidelitySpec | None, generation: bool = False, generation_size: int | None = None
) -> Scheduler:
    """The scheduler of ``spec`` (None or ``none``: :class:`FullFidelity`); with
    ``generation`` (population optimizers, e.g. ROA) :class:`GenerationSHA`."""
    spec = spec or FidelitySpec()
    if spec.scheduler == "none":
        return FullFidelity(spec)
    if generation:
        return GenerationSHA(spec, generation_size)
    return {"sha": SuccessiveHalving, "hyperband": Hyperband, "asha": ASHA}[spec.scheduler](spec)
