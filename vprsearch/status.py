"""The one list of trial statuses (a leaf module, like :mod:`vprsearch.errors`).

:class:`TrialStatus` is str-valued: a member equals its string (``TrialStatus.OK ==
"ok"``) and prints as it, so the journal, the leaderboard and every message keep
the plain strings they always had. Records store the ``.value``.

A finished trial is ``ok``, ``failed``, ``timeout`` or ``pruned`` (what an optimizer
is told, :data:`FINISHED`); the leaderboard adds ``running`` for a trial in flight
(:data:`LISTED`), and the journal's ``asked`` (asked, not yet started) is shown as
``running`` outside it.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["FINISHED", "LISTED", "TrialStatus"]


class TrialStatus(str, Enum):
    """The state of one trial."""

    OK = "ok"  # finished with a finite score
    FAILED = "failed"  # raised, returned no finite score, or its worker died
    TIMEOUT = "timeout"  # ran past the trial time limit
    # Stopped early on purpose. No code path sets it yet: kept for the multi-fidelity
    # schedulers of issue 15 (a rung that is not promoted), which the optimizers,
    # the journal and the leaderboard already accept.
    PRUNED = "pruned"
    RUNNING = "running"  # started (or asked) and not finished: leaderboard only
    ASKED = "asked"  # journal only: asked by the optimizer, not yet started

    def __str__(self) -> str:
        return self.value


FINISHED: tuple[str, ...] = tuple(
    s.value for s in (TrialStatus.OK, TrialStatus.FAILED, TrialStatus.TIMEOUT, TrialStatus.PRUNED)
)
LISTED: tuple[str, ...] = (*FINISHED, TrialStatus.RUNNING.value)
