"""The live progress line of a study on a terminal (tqdm on stderr)."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING

from .trial import Trial

if TYPE_CHECKING:
    from .loop import Study

__all__ = ["Progress"]


class Progress:
    """A live line on a terminal: done/budget, running, failed, best and its trial, ETA."""

    def __init__(self, study: Study):
        from tqdm import tqdm

        self.study = study
        self.bar = tqdm(
            total=study.budget,
            initial=study.n_evaluations,
            unit="trial",
            dynamic_ncols=True,
            file=sys.stderr,
            leave=True,
        )
        # best and failed count kept up to date trial by trial (a recount per trial
        # made the line O(trials) per trial); the trials of a resume are counted once
        self.best = study.best
        self.failed = sum(t.status != "ok" for t in study.trials.values())
        self._drawn = 0.0
        self._running = 0

    def update(self, trial: Trial, running: int) -> None:
        """Count a finished trial (a repeat adds nothing to done) and redraw."""
        self.failed += trial.status != "ok"
        if (
            trial.status == "ok"
            and trial.repeat_of is None
            and trial.value is not None
            and (self.best is None or self.study._rank_key(trial) < self.study._rank_key(self.best))
        ):
            self.best = trial  # the same trial as Study.best: the same key, a running min
        self.bar.update(1 if trial.repeat_of is None else 0)
        self.refresh(running)

    def refresh(self, running: int) -> None:
        """Redraw with ``running`` trials in flight, at most 10 times a second."""
        self._running = running
        now = time.monotonic()
        if now - self._drawn < 0.1:  # a redraw costs more than a fast trial: 10 per second
            return
        self._drawn = now
        post: dict[str, int | str] = {"running": running, "failed": self.failed}
        if self.best is not None:
            post["best"] = f"{self.best.value:.4g} (#{self.best.number})"
        self.bar.set_postfix(post, refresh=True)

    def close(self) -> None:
        """Draw the final figures and close the bar."""
        self._drawn = 0.0
        self.refresh(self._running)  # the final figures, whatever the redraw rate
        self.bar.close()
