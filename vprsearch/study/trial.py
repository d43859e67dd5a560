"""The study's record of one trial, and the study's own error."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from ..errors import VprsearchError
from ..leaderboard.rank import rank_key
from ..status import TrialStatus

__all__ = ["StudyError", "Trial", "trial_rank_key"]


class StudyError(RuntimeError, VprsearchError):
    """A study that cannot start, resume or go on (the message says why)."""


@dataclass
class Trial:
    """One evaluated (or repeated) configuration."""

    number: int
    params: dict[str, Any]
    x: list[float]
    seed: int
    status: str = TrialStatus.OK.value  # a vprsearch.status.FINISHED value
    value: float | None = None  # the score, in the objective's own direction
    loss: float | None = None  # what the optimizer minimises
    metrics: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0  # compute seconds (0 for a repeat)
    repeat_of: int | None = None  # number of the trial this one repeats
    reason: str | None = None  # why a trial failed
    attempts: int = 1
    worker: str | None = None

    def to_dict(self) -> dict:
        """The trial as a plain dict (a deep copy of its fields)."""
        return asdict(self)


def trial_rank_key(t: Trial, objective: dict[str, Any], direction: str, score: str) -> tuple:
    """The leaderboard's one sort key for an ok trial (noise-aware BCR included), so the best
    trial of a study is its leaderboard's first row; ``objective`` is the space's block (its
    ``tiebreak``), ``score`` the ranked metric."""
    assert t.value is not None, "only ok trials with a value are ranked"
    tb = objective.get("tiebreak")
    return rank_key(
        t.value,
        None if tb is None else t.metrics.get(tb),
        t.number,
        t.metrics,
        score=score,
        direction=direction,
        tiebreak=tb,
    )
