"""A run's leaderboard while it runs: its rows from the journal, the rebuild, and when
to rewrite it (at most :data:`BOARD_SHARE` of the run's time), for
:class:`~vprsearch.study.run_folder.RunFolder`.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..space.core import Space
from .trial import Trial

if TYPE_CHECKING:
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
    """The leaderboard part of the run folder (a mixin of RunFolder, so of Study)."""

    space: Space
    optimizer_name: str
    optimizer_options: dict[str, Any]
    seed: int
    budget: int
    executor_kind: str
    workers: int
    score_key: str
    wall_seconds: float
    trials: dict[int, Trial]
    run_dir: Path | None
    journal: Journal | None
    _started: float
    _board_last: float
    _board_cost: float
    _board_trials: int
    _board_spent: float
    _board_since: float

    @property
    def history(self) -> list[Trial]:
        raise NotImplementedError

    def _runtime_meta(self) -> dict:
        """``{"runtime": ...}``, the run's device settings (study/devices.py), or {} when unset."""
        devices = getattr(self, "devices", None)
        return {} if devices is None else {"runtime": devices.to_dict()}

    def leaderboard(self, finished: bool = False) -> dict:
        """The leaderboard dict, derived from the journal (or memory without a run dir)."""
        from ..leaderboard.build import build_leaderboard

        if self.journal is not None:
            rows = self.journal.trials(candidates=False)
            meta = self.journal.meta()
            started = meta.get("started")
        else:
            rows = [dict(t.to_dict(), retry_of=None, started=None, finished=None) for t in self.history]
            started = _dt.datetime.fromtimestamp(self._started).astimezone().isoformat(timespec="seconds")
        trials = [leaderboard_row(r) for r in rows]
        refs = []
        if self.run_dir is not None and (self.run_dir / "references").is_dir():
            for f in sorted((self.run_dir / "references").glob("*.json")):
                refs.append(json.loads(f.read_text()))
        obj = self.space.objective
        meta_block = {
            "name": self.run_dir.name if self.run_dir else self.space.name,
            "dir": str(self.run_dir) if self.run_dir else None,
            "space": {"name": self.space.name, "fingerprint": self.space.fingerprint(), "file": self.space.source},
            "objective": obj,
            "score": self.score_key,
            "direction": self.space.direction,
            "tiebreak": obj.get("tiebreak"),
            "optimizer": {"name": self.optimizer_name, "options": self.optimizer_options},
            "seed": self.seed,
            "budget": self.budget,
            "executor": self.executor_kind,
            "workers": self.workers,
            **self._environment(),
            **self._runtime_meta(),
            "started": started,
            "finished": finished,
            "wall_seconds": self.wall_seconds,
        }
        # rows read back from the journal are strict JSON already (the writer checks)
        return build_leaderboard(meta_block, trials, refs, clean=self.journal is None)

    def _environment(self) -> dict:
        """Versions, git commit and machine: looked up once per study (a git call is slow)."""
        if not hasattr(self, "_env_cache"):
            from ..leaderboard.build import git_commit, machine_info, runtime_versions

            package_dir = Path(__file__).parent.parent  # vprsearch/
            self._env_cache = {
                "versions": runtime_versions(),
                "git_commit": git_commit(package_dir),
                "machine": machine_info(),
            }
        return self._env_cache

    def _rewrite_leaderboard_if_due(self, trial_seconds: float) -> None:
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
        if trial_seconds < max(1.0, 10 * self._board_cost):
            if now - self._board_last < 1.0:
                return
            # cost ~ fixed + per trial: scaled from the last one with the first
            # BOARD_FIXED_TRIALS counted as fixed cost (a 1-trial rewrite is all fixed)
            grow = (len(self.trials) + BOARD_FIXED_TRIALS) / (self._board_trials + BOARD_FIXED_TRIALS)
            if self._board_spent + self._board_cost * grow > BOARD_SHARE * (now - self._board_since):
                return
        self.write_leaderboard()
        self._board_last = time.monotonic()
        self._board_cost = self._board_last - now
        self._board_trials = len(self.trials)
        self._board_spent += self._board_cost

    def _board_resumed(self) -> None:
        """After a resume: the leaderboard on disk counts as the last rewrite, at the
        measured cost per trial, so a resumed large run does not begin with a rewrite of
        all its trials (30 s at 10^5) before it has run for ten times that long."""
        self._board_last = time.monotonic()
        self._board_trials = len(self.trials)
        self._board_cost = _BOARD_SECONDS_PER_TRIAL * len(self.trials)

    def _board_estimate(self) -> float:
        """Seconds a rewrite of the leaderboard would take now: the last one's cost scaled
        to today's trials (as :meth:`_rewrite_leaderboard_if_due` counts it), at least
        the measured cost per trial."""
        n = len(self.trials)
        scaled = self._board_cost * (n + BOARD_FIXED_TRIALS) / (self._board_trials + BOARD_FIXED_TRIALS)
        return max(scaled, _BOARD_SECONDS_PER_TRIAL * n)

    def write_final_leaderboard(self, finished: bool, interrupted: bool) -> bool:
        """The run's last leaderboard; an interrupted run skips it when it would take over
        :data:`STOP_BOARD_SECONDS` (a line and a ``leaderboard_skipped`` event say so, and
        which trial the file stops at). Returns whether it was written."""
        estimate = self._board_estimate()
        if not interrupted or estimate <= STOP_BOARD_SECONDS or self.run_dir is None or self.journal is None:
            self.write_leaderboard(finished=finished)
            return True
        self.journal.log("leaderboard_skipped", {"trials": len(self.trials), "estimate_s": round(estimate, 1)})
        listed = f"it lists {self._board_trials} trials" if self._board_trials else "it is the one from before"
        _log.warning(
            "leaderboard.json not rewritten (the run was interrupted; rewriting %d trials takes about %.0f s): "
            "%s; resume with --resume %s to bring it up to date",
            len(self.trials),
            estimate,
            listed,
            self.run_dir,
        )
        return False

    def write_leaderboard(self, finished: bool = False) -> Path | None:
        """Rewrite ``leaderboard.json`` atomically (None without a run folder)."""
        from ..leaderboard.file import write_leaderboard

        if self.run_dir is None:
            return None
        path = self.run_dir / "leaderboard.json"
        # strict JSON already (read from the journal, or cleaned by build_leaderboard)
        write_leaderboard(self.leaderboard(finished=finished), path, clean=False)
        return path
