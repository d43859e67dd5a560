"""The synchronous schedulers: successive halving, Hyperband and generation mode.

Each runs brackets of synchronous successive halving (a rung is decided when every
member has reported); they differ only in the brackets they plan. See
:mod:`vprsearch.fidelity.schedulers` for the algorithms and their references.
"""

from __future__ import annotations

from abc import abstractmethod

from .base import Job, Scheduler, _rank_key
from .spec import FidelitySpec, hyperband_brackets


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
    rung (Jamieson & Talwalkar 2016, Algorithm 1; see :mod:`vprsearch.fidelity.schedulers`)."""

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
