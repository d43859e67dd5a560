"""What the parts of a study share while it drives: its settings, its trials, its clock, its epochs.

A :class:`~vprsearch.study.Study` is composed of parts (the run folder, the leaderboard,
a loop; :mod:`vprsearch.study.core`), and each part is handed what it needs when it is
made. The state more than one part reads or writes is in the small objects here, each
owned by the study and passed to the parts explicitly, so no part reads another's
attributes:

* :class:`RunSettings`, what the run is (space, optimizer, seed, budget, executor), fixed
  once the optimizer is made; the journal's meta and the leaderboard's run block;
* :class:`TrialBook`, the trials told so far, their counters, the de-duplication keys and
  the best trial (filled by the loop, read by the run folder, leaderboard and progress);
* :class:`RunClock`, when the study began and the wall time its runs took;
* :class:`EpochBudget`, a multi-fidelity run's epochs: how many it may hand out and how
  many it has (counted by the fidelity loop, shown by the leaderboard and the progress).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ..leaderboard.rank import plain_rank_key
from ..space.core import Space
from .trial import Trial, trial_rank_key

if TYPE_CHECKING:
    from ..device import DevicePlan

__all__ = ["EpochBudget", "RunClock", "RunSettings", "TrialBook"]


@dataclass(frozen=True)
class RunSettings:
    """What a run is, as its journal's meta and its leaderboard's run block record it."""

    space: Space
    optimizer_name: str
    optimizer_options: dict[str, Any]
    seed: int
    budget: int
    executor: str
    workers: int
    devices: DevicePlan | None = None  # the study's device settings (study/devices.py), None when unset

    def runtime_meta(self) -> dict:
        """``{"runtime": ...}``, the run's device settings, or {} when unset."""
        return {} if self.devices is None else {"runtime": self.devices.to_dict()}


class TrialBook:
    """The study's trials by number, with counters kept as they are added (never recounted
    per trial), each configuration's first trial (``by_key``, for repeats) and the best.

    Every trial enters through :meth:`add`, so ``n_evaluations`` and ``n_repeats`` stay
    exact; ``best`` ranks by the leaderboard's one sort, so it is the leaderboard's first row.
    """

    def __init__(self, space: Space, score_key: str):
        self.trials: dict[int, Trial] = {}
        self.by_key: dict[tuple | str, int] = {}  # dedup_key -> the first trial of it
        self.n_evaluations = 0
        self.n_repeats = 0
        self._objective = space.objective
        self._direction = space.direction
        self._score_key = score_key

    def add(self, t: Trial) -> None:
        """Record ``t`` under its number (a number seen before is replaced, its count undone)."""
        old = self.trials.get(t.number)
        if old is not None:  # never happens in a run; keeps the counts right if it did
            if old.repeat_of is None:
                self.n_evaluations -= 1
            else:
                self.n_repeats -= 1
        self.trials[t.number] = t
        if t.repeat_of is None:
            self.n_evaluations += 1
        else:
            self.n_repeats += 1

    @property
    def history(self) -> list[Trial]:
        """The trials in number order."""
        return [self.trials[n] for n in sorted(self.trials)]

    @property
    def best(self) -> Trial | None:
        """The first ok, non-repeat trial in the leaderboard's order (None: no such trial)."""
        ok = [t for t in self.trials.values() if t.status == "ok" and t.repeat_of is None and t.value is not None]
        if not ok:
            return None
        if self._score_key == "bcr" and self._direction == "maximize":
            return min(ok, key=self.rank_key)
        tb = self._objective.get("tiebreak")  # the plain order: rank_key's, its constants once
        plain = plain_rank_key(self._direction, tb)
        # t.value is not None: ok holds only trials with a value
        return min(ok, key=lambda t: plain(t.value, None if tb is None else t.metrics.get(tb), t.number))  # type: ignore[arg-type]

    def rank_key(self, t: Trial) -> tuple:
        """The leaderboard's one sort (noise-aware BCR included), so best = its first row."""
        return trial_rank_key(t, self._objective, self._direction, self._score_key)


@dataclass
class RunClock:
    """When the study was made (``started``, wall-clock time, for a leaderboard without a
    journal) and the wall seconds its runs have taken (added as each run ends)."""

    started: float = field(default_factory=time.time)
    wall_seconds: float = 0.0


@dataclass
class EpochBudget:
    """A multi-fidelity run's budget in epochs (``total``: budget x max_epochs) and the
    epochs handed out so far (``started``), restored on a resume."""

    total: int
    started: int = 0
