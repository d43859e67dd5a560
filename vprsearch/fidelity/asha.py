"""The asynchronous scheduler: ASHA, which never waits for a rung to fill.

See :mod:`vprsearch.fidelity.schedulers` for the algorithm, its reference and when it tells the
optimizer about a trial.
"""

from __future__ import annotations

import bisect
import math

from .base import Job, Scheduler, _rank_key
from .spec import FidelitySpec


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
