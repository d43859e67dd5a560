"""What a study tells while it runs: a tqdm bar on a terminal, a line per finished trial in a log.

:class:`Progress` is made by the loop when there is something to tell
(:meth:`Progress.for_study`), fed every finished trial (:meth:`Progress.update`) and,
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
from pathlib import Path
from typing import Any, Protocol

from ..logs import PROGRESS_LOGGER, duration, heartbeat_text, run_log, run_log_key, set_bar_active
from ..space.core import Space
from .trial import Trial, trial_rank_key


class StudyState(Protocol):
    """What the progress reads of a running study (:class:`vprsearch.study.Study` is one);
    a protocol, so that this module sits below the loop that drives it."""

    run_dir: Path | None
    space: Space
    budget: int
    seed: int
    progress: bool | str
    fidelity: Any
    optimizer_name: str
    score_key: str
    stop_reason: str | None
    trials: dict[int, Trial]
    _epochs_started: int
    _epoch_budget: int

    @property
    def best(self) -> Trial | None: ...

    @property
    def n_evaluations(self) -> int: ...

    @property
    def n_repeats(self) -> int: ...


__all__ = ["HEARTBEAT_SECONDS", "LINES_PER_SECOND", "LINE_BURST", "Progress"]

HEARTBEAT_SECONDS = 60.0  # nothing finished for this long while trials run: a heartbeat line
LINES_PER_SECOND = 5.0  # the token bucket's rate ...
LINE_BURST = 30  # ... and its size: the first 30 trials always get a line each

_log = logging.getLogger(PROGRESS_LOGGER)


class Progress:
    """The bar and the lines of one :meth:`Study.run` (module doc); ``close`` ends the
    bar, ``finish`` writes the study's last line and closes ``run.log``."""

    def __init__(self, study: StudyState, bar: bool, lines: bool, console: bool):
        self.study = study
        self.lines = lines
        # what each line carries: shown on the console or not; the run.log it belongs to
        self._console: dict[str, Any] = {"console": console}
        if study.run_dir is not None:
            self._console["run_log"] = run_log_key(study.run_dir)
        self._run_log = run_log(study.run_dir)
        self._run_log.__enter__()
        # best and failed count kept up to date trial by trial (a recount per trial
        # made the line O(trials) per trial); the trials of a resume are counted once
        self.best = study.best
        self._best_key: tuple | None = None
        self._plain = not (study.score_key == "bcr" and study.space.direction == "maximize")
        self.failed = sum(_failed(t) for t in study.trials.values())
        self._t0 = self._last_line = self._drawn = time.monotonic()
        self._p0 = self._fraction()
        self._tokens = float(LINE_BURST)
        self._folded: list[Trial] = []
        self._since: dict[Any, float] = {}  # in-flight key -> when first seen
        self._running = 0
        self.bar = self._make_bar() if bar else None

    @classmethod
    def for_study(cls, study: StudyState) -> Progress | None:
        """The study's progress, or None when nothing would see it (no display, no run
        folder, and a logger that drops INFO), so a replay's many studies pay nothing."""
        mode = study.progress
        bar = mode is True or mode == "bar"
        lines = study.run_dir is not None or mode == "lines"
        if not (bar or lines or _log.isEnabledFor(logging.INFO)):  # INFO: the study's last line
            return None
        return cls(study, bar=bar, lines=lines, console=mode == "lines")

    def _make_bar(self) -> Any:
        from tqdm import tqdm

        s: Any = self.study
        set_bar_active(True)
        fidelity = s.fidelity is not None  # a multi-fidelity budget is in epochs
        return tqdm(
            total=s._epoch_budget if fidelity else s.budget,
            initial=min(s._epochs_started, s._epoch_budget) if fidelity else s.n_evaluations,
            unit="epoch" if fidelity else "trial",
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
            if self.study.fidelity is not None:  # epochs started so far, as the lines count them
                self.bar.update(max(0, min(self.study._epochs_started, self.bar.total) - self.bar.n))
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

    def _rank(self, t: Trial) -> tuple:
        s = self.study
        return trial_rank_key(t, s.space.objective, s.space.direction, s.score_key)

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
            self._best_key = self._rank(best)
        key = self._rank(t)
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

        key = self.study.score_key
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
        s: Any = self.study
        elapsed = time.monotonic() - self._t0
        p = self._fraction()
        eta = "ETA -"
        if p > self._p0 and p < 1.0:
            eta = f"ETA {duration(elapsed * (1.0 - p) / (p - self._p0))}"
        elif p >= 1.0:
            eta = "ETA 0 s"
        if s.fidelity is not None:  # the budget is in epochs: max-fidelity trials' worth
            done = f"{s.n_evaluations} trials, {s._epochs_started}/{s._epoch_budget} epochs"
        else:
            done = f"{s.n_evaluations}/{s.budget} done"
        text = f"{done}, {n_running} running, {duration(elapsed)}, {eta}"
        if self.best is not None and self.best.value is not None:
            text += f" | best {self.best.value:.4g} (#{self.best.number})"
        return text

    def _fraction(self) -> float:
        """How much of the budget is spent: evaluations, or epochs started on a multi-fidelity run."""
        s: Any = self.study
        if s.fidelity is not None and s._epoch_budget:
            return min(1.0, s._epochs_started / s._epoch_budget)
        return min(1.0, s.n_evaluations / s.budget) if s.budget else 1.0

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

    def finish(self) -> None:
        """The study's last line (evaluations, best, time), then ``run.log`` closed."""
        try:
            s = self.study
            best = "no trial ok"
            if self.best is not None and self.best.value is not None:
                best = f"best {s.score_key} {self.best.value:.6g} (trial {self.best.number})"
            stop = f"; stopped: {s.stop_reason}" if s.stop_reason else ""
            _log.info(
                "study %s with %s, seed %s: %d evaluations, %d repeats, %s, %s%s",
                s.space.name,
                s.optimizer_name,
                s.seed,
                s.n_evaluations,
                s.n_repeats,
                best,
                duration(time.monotonic() - self._t0),
                stop,
                extra={**self._console, "console": s.progress is False},  # a replay's line; a run prints its summary
            )
        finally:
            self._run_log.__exit__(None, None, None)


def _failed(t: Trial) -> bool:
    """A trial the bar counts as failed: failed or timed out (pruned is a scheduler's
    decision, a repeat is its original's), as the summary counts them."""
    return t.repeat_of is None and t.status not in ("ok", "pruned")
