"""What a study tells while it runs: a tqdm bar on a terminal, a line per finished trial in a log.

:class:`Progress` is made by the loop when there is something to tell
(:meth:`Progress.for_run`, from the run's :class:`ProgressLabel`, its trial book and a
multi-fidelity run's epochs), fed every finished trial (:meth:`Progress.update`) and,
between waits, the trials in flight (:meth:`Progress.refresh`). What it shows:

- ``Study(progress=True)`` or ``"bar"``: the tqdm bar on stderr (done/budget, running,
  failed, best and its trial, ETA), as before;
- ``progress="lines"`` (what ``vprsearch run`` uses when stderr is not a terminal): a
  line per finished trial through the ``vprsearch.progress`` logger, e.g.::

      trial 12 ok  bcr 9.05 [8.2, 9.1]  31 s | 12/40 done, 2 running, 6 min 10 s, ETA 14 min 20 s | best 9.12 (#7)

  and, when nothing has finished for :data:`HEARTBEAT_SECONDS` while trials run, a
  heartbeat (``3 trials running, longest 4 min 05 s (trial 7)``);
- with a run folder, the same lines (whatever the display) go to its ``run.log``
  (:func:`vprsearch.logs.run_log`), marked to stay off the console where the bar shows
  them or progress is off.

Trials that finish faster than a person reads (benchmark functions, replays) are not
given a line each: at most :data:`LINES_PER_SECOND` lines a second after a burst of
:data:`LINE_BURST` (a token bucket), the trials in between folded into the next line
(``trials 51-812: 762 finished (760 ok, 2 failed)``), so a run of 100 000 cheap trials
writes a few hundred lines, not 100 000, and pays about a microsecond per folded trial.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..logs import PROGRESS_LOGGER, duration, heartbeat_text, run_log, run_log_key, set_bar_active
from ..space.core import Space
from .records import EpochBudget, TrialBook
from .trial import Trial

__all__ = ["HEARTBEAT_SECONDS", "LINES_PER_SECOND", "LINE_BURST", "Progress", "ProgressLabel"]

HEARTBEAT_SECONDS = 60.0  # nothing finished for this long while trials run: a heartbeat line
LINES_PER_SECOND = 5.0  # the token bucket's rate ...
LINE_BURST = 30  # ... and its size: the first 30 trials always get a line each

_log = logging.getLogger(PROGRESS_LOGGER)


@dataclass(frozen=True)
class ProgressLabel:
    """What the lines name and count against: the run's space, optimizer, seed and budget,
    its score, its folder (``run.log``) and the display asked for (``Study(progress=)``)."""

    space: Space
    optimizer_name: str
    seed: int
    budget: int
    score_key: str
    run_dir: Path | None
    mode: bool | str


class Progress:
    """The bar and the lines of one :meth:`Study.run` (module doc); ``close`` ends the
    bar, ``finish`` writes the study's last line and closes ``run.log``."""

    def __init__(
        self, label: ProgressLabel, book: TrialBook, epochs: EpochBudget | None, bar: bool, lines: bool, console: bool
    ):
        self.label, self.book, self.epochs = label, book, epochs
        self.lines = lines
        # what each line carries: shown on the console or not; the run.log it belongs to
        self._console: dict[str, Any] = {"console": console}
        if label.run_dir is not None:
            self._console["run_log"] = run_log_key(label.run_dir)
        self._run_log = run_log(label.run_dir)
        self._run_log.__enter__()
        # best and failed count kept up to date trial by trial (a recount per trial
        # made the line O(trials) per trial); the trials of a resume are counted once
        self.best = book.best
        self._best_key: tuple | None = None
        self._plain = not (label.score_key == "bcr" and label.space.direction == "maximize")
        self.failed = sum(_failed(t) for t in book.trials.values())
        self._t0 = self._last_line = self._drawn = time.monotonic()
        self._p0 = self._fraction()
        self._tokens = float(LINE_BURST)
        self._folded: list[Trial] = []
        self._since: dict[Any, float] = {}  # in-flight key -> when first seen
        self._running = 0
        self.bar = self._make_bar() if bar else None

    @classmethod
    def for_run(cls, label: ProgressLabel, book: TrialBook, epochs: EpochBudget | None = None) -> Progress | None:
        """The run's progress, or None when nothing would see it (no display, no run
        folder, and a logger that drops INFO), so a replay's many studies pay nothing.
        ``epochs``: a multi-fidelity run's, whose budget is counted in epochs."""
        mode = label.mode
        bar = mode is True or mode == "bar"
        lines = label.run_dir is not None or mode == "lines"
        if not (bar or lines or _log.isEnabledFor(logging.INFO)):  # INFO: the study's last line
            return None
        return cls(label, book, epochs, bar=bar, lines=lines, console=mode == "lines")

    def _make_bar(self) -> Any:
        from tqdm import tqdm

        set_bar_active(True)
        e = self.epochs  # a multi-fidelity budget is in epochs
        return tqdm(
            total=e.total if e is not None else self.label.budget,
            initial=min(e.started, e.total) if e is not None else self.book.n_evaluations,
            unit="epoch" if e is not None else "trial",
            dynamic_ncols=True,
            file=sys.stderr,
            leave=True,
        )

    # ------------------------------------------------------------ per trial
    def update(self, trial: Trial, running: int | Collection[Any]) -> None:
        """Count a finished trial (a repeat adds nothing to done), redraw, write its line."""
        self.failed += _failed(trial)
        if trial.status == "ok" and trial.repeat_of is None and trial.value is not None:
            self._new_best(trial)
        if not isinstance(running, int):
            self._since.pop(trial.number, None)
        if self.bar is not None:
            if self.epochs is not None:  # epochs started so far, as the lines count them
                self.bar.update(max(0, min(self.epochs.started, self.bar.total) - self.bar.n))
            else:
                self.bar.update(1 if trial.repeat_of is None else 0)
            self.refresh(running)
        if self.lines:
            self._trial_line(trial, running)
            if _log.isEnabledFor(logging.DEBUG):  # --log-level debug: what the trial was
                _log.debug(
                    "trial %d: params %s, seed %d, worker %s",
                    trial.number,
                    trial.params,
                    trial.seed,
                    trial.worker,
                    extra=self._console,
                )

    def _new_best(self, t: Trial) -> None:
        """``t`` as the best if it ranks first: the same key as Study.best, a running min.

        The key costs microseconds, so the best's is kept and, where the order is the
        plain one (every score but the noise-aware BCR), a trial whose loss is worse
        than the best's is passed over without one: it cannot rank first."""
        best = self.best
        if best is None:
            self.best, self._best_key = t, None
            return
        if self._plain and t.loss is not None and best.loss is not None and t.loss > best.loss:
            return
        if self._best_key is None:
            self._best_key = self.book.rank_key(best)
        key = self.book.rank_key(t)
        if key < self._best_key:
            self.best, self._best_key = t, key

    def _trial_line(self, trial: Trial, running: int | Collection[Any]) -> None:
        """The trial's line, or the trial folded into the next line when lines come too fast."""
        now = time.monotonic()
        self._tokens = min(float(LINE_BURST), self._tokens + (now - self._last_line) * LINES_PER_SECOND)
        self._last_line = now
        if self._tokens < 1.0:
            self._folded.append(trial)
            return
        self._tokens -= 1.0
        n_running = running if isinstance(running, int) else len(running)
        if self._folded:  # the trials folded since the last line, this one with them
            self._folded.append(trial)
            head = self._fold_text()
        else:
            head = self.trial_text(trial)
        _log.info("%s | %s", head, self._status_text(n_running), extra=self._console)

    def trial_text(self, t: Trial) -> str:
        """``trial 12 ok  bcr 0.353 [0.28, 0.43]  31 s``, ``trial 13 failed  2.0 s: why``,
        ``trial 14 = repeat of #7 (no evaluation)``."""
        if t.repeat_of is not None:
            return f"trial {t.number} = repeat of #{t.repeat_of} ({t.status}, no evaluation)"
        head = f"trial {t.number} {t.status}"
        score = self._score_text(t)
        if t.status == "ok" or (t.status == "pruned" and t.value is not None):
            return f"{head}  {score}  {duration(t.seconds)}"
        reason = ((t.reason or "").strip().splitlines() or ["no reason given"])[0][:160]
        return f"{head}  {duration(t.seconds)}: {reason}"

    def _score_text(self, t: Trial) -> str:
        from ..leaderboard.table import format_interval

        key = self.label.score_key
        return f"{key} {format_interval(t.value, t.metrics.get(f'{key}_ci'))}"

    def _fold_text(self) -> str:
        """``trials 51-812: 762 finished (760 ok, 2 failed)``: the trials folded since the last line."""
        folded, self._folded = self._folded, []
        by: dict[str, int] = {}
        for t in folded:
            status = "repeats" if t.repeat_of is not None else t.status
            by[status] = by.get(status, 0) + 1
        counts = ", ".join(f"{n} {s}" for s, n in by.items())
        lo, hi = min(t.number for t in folded), max(t.number for t in folded)
        return f"trials {lo}-{hi}: {len(folded)} finished ({counts})"

    def _status_text(self, n_running: int) -> str:
        """``12/40 done, 2 running, 6 min 10 s, ETA 14 min 20 s | best 0.371 (#7)``."""
        elapsed = time.monotonic() - self._t0
        p = self._fraction()
        eta = "ETA -"
        if p > self._p0 and p < 1.0:
            eta = f"ETA {duration(elapsed * (1.0 - p) / (p - self._p0))}"
        elif p >= 1.0:
            eta = "ETA 0 s"
        n, e = self.book.n_evaluations, self.epochs
        if e is not None:  # the budget is in epochs: max-fidelity trials' worth
            done = f"{n} trials, {e.started}/{e.total} epochs"
        else:
            done = f"{n}/{self.label.budget} done"
        text = f"{done}, {n_running} running, {duration(elapsed)}, {eta}"
        if self.best is not None and self.best.value is not None:
            text += f" | best {self.best.value:.4g} (#{self.best.number})"
        return text

    def _fraction(self) -> float:
        """How much of the budget is spent: evaluations, or epochs started on a multi-fidelity run."""
        e, budget = self.epochs, self.label.budget
        if e is not None and e.total:
            return min(1.0, e.started / e.total)
        return min(1.0, self.book.n_evaluations / budget) if budget else 1.0

    # ------------------------------------------------------------ between waits
    def refresh(self, running: int | Collection[Any]) -> None:
        """Between waits: the bar redrawn (at most 10 times a second); with the trials in
        flight, their start times noted and the heartbeat when nothing finished for a while."""
        now = time.monotonic()
        n = running if isinstance(running, int) else len(running)
        self._running = n
        if self.lines and not isinstance(running, int):
            self._track(running, now)
        if self.bar is not None and now - self._drawn >= 0.1:  # a redraw costs more than a fast trial
            self._drawn = now
            post: dict[str, int | str] = {"running": n, "failed": self.failed}
            if self.best is not None:
                post["best"] = f"{self.best.value:.4g} (#{self.best.number})"
            self.bar.set_postfix(post, refresh=True)

    def _track(self, running: Collection[Any], now: float) -> None:
        """Note when each trial in flight was first seen (DEBUG: its start line); the heartbeat."""
        if len(self._since) != len(running) or any(k not in self._since for k in running):
            for k in running:
                if k not in self._since:
                    self._since[k] = now
                    if _log.isEnabledFor(logging.DEBUG):
                        params = getattr(running, "get", lambda _k: None)(k)
                        _log.debug("trial %s started: %s", k, getattr(params, "params", params), extra=self._console)
            for k in [k for k in self._since if k not in running]:
                del self._since[k]
        if self._folded and now - self._last_line >= 1.0:  # a burst of fast trials, then a wait
            self._last_line = now
            _log.info("%s | %s", self._fold_text(), self._status_text(len(running)), extra=self._console)
        if self._since and now - self._last_line >= HEARTBEAT_SECONDS:
            self._last_line = now
            if self._folded:  # what finished since the last line first
                _log.info("%s | %s", self._fold_text(), self._status_text(len(running)), extra=self._console)
            ages = {k: now - t for k, t in self._since.items()}
            _log.info("%s | %s", heartbeat_text(ages), self._status_text(len(running)), extra=self._console)

    # ------------------------------------------------------------ the end
    def close(self) -> None:
        """Draw the final figures and close the bar; the trials still folded get their line."""
        if self.bar is not None:
            self._drawn = -math.inf
            self.refresh(self._running)  # the final figures, whatever the redraw rate
            self.bar.close()
            set_bar_active(False)
            self.bar = None
        if self.lines and self._folded:
            _log.info("%s | %s", self._fold_text(), self._status_text(self._running), extra=self._console)

    def finish(self, stop_reason: str | None = None) -> None:
        """The study's last line (evaluations, best, time, why it stopped early), then
        ``run.log`` closed."""
        try:
            s = self.label
            best = "no trial ok"
            if self.best is not None and self.best.value is not None:
                best = f"best {s.score_key} {self.best.value:.6g} (trial {self.best.number})"
            stop = f"; stopped: {stop_reason}" if stop_reason else ""
            _log.info(
                "study %s with %s, seed %s: %d evaluations, %d repeats, %s, %s%s",
                s.space.name,
                s.optimizer_name,
                s.seed,
                self.book.n_evaluations,
                self.book.n_repeats,
                best,
                duration(time.monotonic() - self._t0),
                stop,
                extra={**self._console, "console": s.mode is False},  # a replay's line; a run prints its summary
            )
        finally:
            self._run_log.__exit__(None, None, None)


def _failed(t: Trial) -> bool:
    """A trial the bar counts as failed: failed or timed out (pruned is a scheduler's
    decision, a repeat is its original's), as the summary counts them."""
    return t.repeat_of is None and t.status not in ("ok", "pruned")
