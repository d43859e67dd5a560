"""A run's leaderboard while it runs: its rows from the journal, the rebuild, and when
to rewrite it (at most :data:`BOARD_SHARE` of the run's time).

:class:`RunBoard` is the part of a :class:`~vprsearch.study.Study` that builds and writes
``leaderboard.json``; the study makes it once its run folder is open and the loop asks it
to rewrite the file after each finished trial (:meth:`RunBoard.rewrite_if_due`).
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import time
from collections.abc import Mapping
from json.encoder import encode_basestring_ascii
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..journal.codec import loads as _loads
from ..journal.files import TRIAL_TEXT_COLUMNS
from ..leaderboard.file import trial_line
from ..leaderboard.rank import repeat_spread
from ..leaderboard.values import _finite
from ..status import LISTED
from .records import EpochBudget, RunClock, RunSettings, TrialBook

if TYPE_CHECKING:
    from ..fidelity.spec import FidelitySpec
    from ..journal.core import Journal

_log = logging.getLogger("vprsearch.study")

__all__ = ["BOARD_FIXED_TRIALS", "BOARD_SHARE", "STOP_BOARD_SECONDS", "RunBoard", "leaderboard_row"]

_ROW_FIELDS = (
    "number",
    "params",
    "x",
    "seed",
    "value",
    "loss",
    "metrics",
    "seconds",
    "started",
    "finished",
    "repeat_of",
    "retry_of",
    "reason",
    "worker",
)


def leaderboard_row(r: dict[str, Any]) -> dict[str, Any]:
    """A journal row (or a trial's dict) as the leaderboard lists it: asked trials are running."""
    status = "running" if r["status"] in ("asked", "running") else r["status"]
    return {k: r.get(k) for k in _ROW_FIELDS} | {
        "status": status,
        "attempts": r.get("attempts") or 0,
        "seconds": r.get("seconds") or 0.0,
        "metrics": r.get("metrics") or {},
    }


# the most of a run's time its leaderboard rewrites may take (the final one aside)
BOARD_SHARE = 0.1
BOARD_FIXED_TRIALS = 1000
# an interrupted run skips its final rewrite when that would take longer than this (it is
# said in a line; the resume rewrites it): a SIGTERM must end the driver in seconds
STOP_BOARD_SECONDS = 2.0
_BOARD_SECONDS_PER_TRIAL = 1e-4  # a rewrite's cost per trial, measured (~80-110 us), before any rewrite


class RunBoard:
    """The leaderboard of one run: built from the journal (from ``book`` without a run
    folder), rewritten while the run goes on at a bounded share of its time, and once
    more at its end.

    ``fidelity`` and ``epochs``: a multi-fidelity run's spec and epoch count, for the
    leaderboard's ``fidelity`` block (None: a plain run).
    """

    def __init__(
        self,
        settings: RunSettings,
        book: TrialBook,
        clock: RunClock,
        *,
        run_dir: Path | None,
        journal: Journal | None,
        fidelity: FidelitySpec | None = None,
        epochs: EpochBudget | None = None,
    ):
        self.settings, self.book, self.clock = settings, book, clock
        self.run_dir, self.journal = run_dir, journal
        self.fidelity, self.epochs = fidelity, epochs
        self._score_key = settings.space.objective.get("score", "value")
        self._env_cache: dict | None = None
        # the rewrites while the run goes on (rewrite_if_due)
        self._last = -math.inf  # time.monotonic() of the last rewrite
        self._cost = 0.0  # seconds the last rewrite took
        self._listed = 0  # trials it listed
        self._spent = 0.0  # seconds all rewrites took
        self._since = time.monotonic()  # when the study began
        # the finished trials made once (_kept_trials): normalised, and their lines
        self._kept: dict[int, dict] = {}
        self._lines: dict[int, str] = {}
        self._below = 0  # every row numbered below this is finished and kept

    def leaderboard(self, finished: bool = False) -> dict:
        """The leaderboard dict, derived from the journal (or memory without a run dir):
        every trial read and made afresh (the caller may change what it gets)."""
        return self._build(finished, kept=False)[0]

    def _build(self, finished: bool, kept: bool) -> tuple[dict, Mapping[int, str] | None]:
        """The leaderboard dict and, with ``kept`` and a journal, the lines of its
        finished trials (:meth:`_kept_trials`: made once, shared between rewrites)."""
        from ..leaderboard.build import add_fidelity, build_leaderboard

        lines: Mapping[int, str] | None = None
        if self.journal is not None:
            if kept:
                trials, lines = self._kept_trials(self.journal)
            else:
                trials = [leaderboard_row(r) for r in self.journal.trials(candidates=False)]
            started = self.journal.meta().get("started")
        else:
            rows = [dict(t.to_dict(), retry_of=None, started=None, finished=None) for t in self.book.history]
            trials = [leaderboard_row(r) for r in rows]
            started = _dt.datetime.fromtimestamp(self.clock.started).astimezone().isoformat(timespec="seconds")
        refs = []
        if self.run_dir is not None and (self.run_dir / "references").is_dir():
            for f in sorted((self.run_dir / "references").glob("*.json")):
                refs.append(json.loads(f.read_text()))
        s = self.settings
        obj = s.space.objective
        meta_block = {
            "name": self.run_dir.name if self.run_dir else s.space.name,
            "dir": str(self.run_dir) if self.run_dir else None,
            "space": {"name": s.space.name, "fingerprint": s.space.fingerprint(), "file": s.space.source},
            "objective": obj,
            "score": self._score_key,
            "direction": s.space.direction,
            "tiebreak": obj.get("tiebreak"),
            "optimizer": {"name": s.optimizer_name, "options": s.optimizer_options},
            "seed": s.seed,
            "budget": s.budget,
            "executor": s.executor,
            "workers": s.workers,
            **self._environment(),
            **s.runtime_meta(),
            "started": started,
            "finished": finished,
            "wall_seconds": self.clock.wall_seconds,
        }
        # rows read back from the journal are strict JSON already (the writer checks)
        lb = build_leaderboard(meta_block, trials, refs, clean=self.journal is None, normalised=lines is not None)
        if self.fidelity is None or self.epochs is None:
            return lb, lines
        spec = {
            **self.fidelity.to_dict(),
            "rungs": self.fidelity.rungs,
            "epoch_budget": self.epochs.total,
            "epochs_started": self.epochs.started,
        }
        return add_fidelity(lb, spec), lines

    def _kept_trials(self, journal: Journal) -> tuple[list[dict], Mapping[int, str]]:
        """The journal's trials, normalised, and the file lines of the finished ones.

        A finished trial's row does not change (:meth:`Journal.take_revised` names the
        ones that did, which are made again), so each is read, normalised and encoded
        once and kept: a rewrite reads only the rows from the first unfinished one on
        and joins the kept lines, instead of decoding and encoding every trial again
        (at 10^4 trials that was most of the journal's cost per evaluation). A
        multi-fidelity run's rows change as their rungs go on: it keeps nothing.
        """
        kept, lines = self._kept, self._lines
        if self.fidelity is not None:
            kept.clear()
            lines.clear()
            self._below = 0
        for n in journal.take_revised():
            kept.pop(n, None)
            lines.pop(n, None)
            self._below = min(self._below, n)
        tiebreak = self.settings.space.objective.get("tiebreak")
        unfinished: list[dict] = []
        below = None
        rows = journal.trial_texts(self._below)
        for row in rows:
            n = row[0]
            if n in kept:
                continue
            trial, line = _kept_entry(row, tiebreak)
            if trial["status"] == "running":  # asked or running: it changes, so not kept
                unfinished.append(trial)
                below = n if below is None else below
            else:
                kept[n], lines[n] = trial, line
        if rows:
            self._below = rows[-1][0] + 1 if below is None else below
        return [*kept.values(), *unfinished], lines

    def _environment(self) -> dict:
        """Versions, git commit and machine: looked up once per study (a git call is slow)."""
        if self._env_cache is None:
            from ..leaderboard.build import git_commit, machine_info, runtime_versions

            package_dir = Path(__file__).parent.parent  # vprsearch/
            self._env_cache = {
                "versions": runtime_versions(),
                "git_commit": git_commit(package_dir),
                "machine": machine_info(),
            }
        return self._env_cache

    def rewrite_if_due(self, trial_seconds: float) -> None:
        """Rewrite ``leaderboard.json`` during a run, at a bounded share of its time.

        A rewrite reads every trial, so its cost grows with the run. It is made right
        after a trial that took >= max(1 s, 10x the last rewrite) (a slow objective:
        each result shows at once), else at most once a second and only while all
        rewrites, the next one counted at the last one's cost per trial, stay within
        :data:`BOARD_SHARE` of the time since the study began. Waiting 10x the last
        rewrite's cost instead (the rule before) let the share approach 50 % on a
        fast objective, since the next rewrite lists several times as many trials.
        """
        now = time.monotonic()
        n = len(self.book.trials)
        if trial_seconds < max(1.0, 10 * self._cost):
            if now - self._last < 1.0:
                return
            # cost ~ fixed + per trial: scaled from the last one with the first
            # BOARD_FIXED_TRIALS counted as fixed cost (a 1-trial rewrite is all fixed)
            grow = (n + BOARD_FIXED_TRIALS) / (self._listed + BOARD_FIXED_TRIALS)
            if self._spent + self._cost * grow > BOARD_SHARE * (now - self._since):
                return
        self.write()
        self._last = time.monotonic()
        self._cost = self._last - now
        self._listed = n
        self._spent += self._cost

    def resumed(self) -> None:
        """After a resume: the leaderboard on disk counts as the last rewrite, at the
        measured cost per trial, so a resumed large run does not begin with a rewrite of
        all its trials (30 s at 10^5) before it has run for ten times that long."""
        self._last = time.monotonic()
        self._listed = len(self.book.trials)
        self._cost = _BOARD_SECONDS_PER_TRIAL * len(self.book.trials)

    def _estimate(self) -> float:
        """Seconds a rewrite of the leaderboard would take now: the last one's cost scaled
        to today's trials (as :meth:`rewrite_if_due` counts it), at least the measured
        cost per trial."""
        n = len(self.book.trials)
        scaled = self._cost * (n + BOARD_FIXED_TRIALS) / (self._listed + BOARD_FIXED_TRIALS)
        return max(scaled, _BOARD_SECONDS_PER_TRIAL * n)

    def write_final(self, finished: bool, interrupted: bool) -> bool:
        """The run's last leaderboard; an interrupted run skips it when it would take over
        :data:`STOP_BOARD_SECONDS` (a line and a ``leaderboard_skipped`` event say so, and
        which trial the file stops at). Returns whether it was written."""
        estimate = self._estimate()
        if not interrupted or estimate <= STOP_BOARD_SECONDS or self.run_dir is None or self.journal is None:
            self.write(finished=finished)
            return True
        n = len(self.book.trials)
        self.journal.log("leaderboard_skipped", {"trials": n, "estimate_s": round(estimate, 1)})
        listed = f"it lists {self._listed} trials" if self._listed else "it is the one from before"
        _log.warning(
            "leaderboard.json not rewritten (the run was interrupted; rewriting %d trials takes about %.0f s): "
            "%s; resume with --resume %s to bring it up to date",
            n,
            estimate,
            listed,
            self.run_dir,
        )
        return False

    def write(self, finished: bool = False) -> Path | None:
        """Rewrite ``leaderboard.json`` atomically (None without a run folder)."""
        from ..leaderboard.file import write_leaderboard

        if self.run_dir is None:
            return None
        path = self.run_dir / "leaderboard.json"
        # strict JSON already (read from the journal, or cleaned by build_leaderboard)
        lb, lines = self._build(finished, kept=True)
        write_leaderboard(lb, path, clean=False, lines=lines)
        return path


def _kept_entry(row: tuple, tiebreak: str | None) -> tuple[dict, str]:
    """A :meth:`Journal.trial_texts` row as the leaderboard lists it, and its line in the file.

    The trial is what the build's normalisation makes of :func:`leaderboard_row` of the
    decoded row, spelled out for the types the journal's columns hold (``tests/
    test_board_kept.py`` checks both ways agree); a row with anything else takes the
    general way. The line splices in the row's params, x and metrics texts as the
    journal stored them: the journal writes them as ``dumps`` does (sorted keys, json's
    separators), which is what encoding the decoded values gives again, so the line is
    :func:`~vprsearch.leaderboard.file.trial_line` of the trial without encoding its
    floats a second time (they are most of a line).
    """
    (number, seed, status, value, loss, seconds, started, finished, repeat_of, retry_of, attempts, reason, worker,
     params_text, x_text, metrics_text) = row  # fmt: skip
    params, x, metrics = _loads(f"[{params_text},{x_text},{metrics_text}]")
    if status in ("asked", "running"):
        status = "running"
    if not (
        type(number) is int
        and type(seed) is int
        and status in LISTED
        and type(params) is dict
        and type(metrics) is dict
        and type(x) is list
        and all(type(v) is float for v in x)
        and (attempts is None or type(attempts) is int)
        and (repeat_of is None or type(repeat_of) is int)
        and (retry_of is None or type(retry_of) is int)
        and (reason is None or type(reason) is str)
        and (worker is None or type(worker) is str)
        and number >= 0
    ):
        return _general_entry(row, params, x, metrics, tiebreak)
    value, loss, started, finished = _finite(value), _finite(loss), _finite(started), _finite(finished)
    seconds = _finite(seconds) or 0.0
    tb = None if tiebreak is None else _finite(metrics.get(tiebreak))
    attempts = attempts or 0
    trial = {
        "number": number,
        "params": params,
        "x": x,
        "seed": seed,
        "value": value,
        "loss": loss,
        "metrics": metrics,
        "seconds": seconds,
        "started": started,
        "finished": finished,
        "repeat_of": repeat_of,
        "retry_of": retry_of,
        "reason": reason,
        "worker": worker,
        "status": status,
        "attempts": attempts,
        "tiebreak_value": tb,
    }
    spread = repeat_spread(metrics) if "repeats" in metrics else None
    line = (
        f'{{"number": {number}, "params": {params_text}, "x": {x_text}, "seed": {seed}, '
        f'"value": {_float(value)}, "loss": {_float(loss)}, "metrics": {metrics_text}, '
        f'"seconds": {float.__repr__(seconds)}, "started": {_float(started)}, "finished": {_float(finished)}, '
        f'"repeat_of": {_int(repeat_of)}, "retry_of": {_int(retry_of)}, "reason": {_str(reason)}, '
        f'"worker": {_str(worker)}, "status": "{status}", "attempts": {attempts}, "tiebreak_value": {_float(tb)}'
    )
    if spread is not None:
        trial["repeats"] = spread
        line += f', "repeats": {trial_line(spread)}'
    return trial, line + "}"


def _general_entry(row: tuple, params: Any, x: Any, metrics: Any, tiebreak: str | None) -> tuple[dict, str]:
    """:func:`_kept_entry` of a row with values of other types: normalised and encoded in full."""
    from ..leaderboard.build import _normalise_trial

    r = dict(zip(TRIAL_TEXT_COLUMNS, row[:-3]), params=params, x=x, metrics=metrics)
    trial = _normalise_trial(leaderboard_row(r), tiebreak, 0)
    return trial, trial_line(trial)


def _float(v: float | None) -> str:
    return "null" if v is None else float.__repr__(v)


def _int(v: int | None) -> str:
    return "null" if v is None else int.__repr__(v)


def _str(v: str | None) -> str:
    return "null" if v is None else encode_basestring_ascii(v)
