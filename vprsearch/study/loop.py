"""The plain study loop: ask, de-duplicate, submit, wait, tell; the budget and the failure policy.

:class:`PlainLoop` keeps an executor full of trials the optimizer asks for and tells it
what came back, one job per trial; a :class:`~vprsearch.study.Study` runs it unless its
space has a fidelity (then :class:`~vprsearch.study.fidelity_loop.FidelityLoop`). The
rules (numbers and seeds, repeats, budget, failures) are in the package docstring,
:mod:`vprsearch.study`. It is made with the study's parts it drives: the optimizer, the
trial book, the tasks, and the journal, run folder and leaderboard (None without a run
folder).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ..journal.codec import dumps
from ..optimizers.base import Candidate, Optimizer, OptimizerError, Result
from .board import RunBoard
from .progress import Progress
from .records import TrialBook
from .run_folder import RunFolder
from .seeds import ask_texts, dedup_key
from .tasks import BadOutput, TrialTasks
from .trial import StudyError, Trial
from .worker import execute_trial

if TYPE_CHECKING:
    from ..journal.core import Journal

__all__ = [
    "COMMIT_CHEAP_SECONDS",
    "COMMIT_INTERVAL_SECONDS",
    "COMMIT_MAX_SECONDS",
    "COMMIT_SHARE",
    "PlainLoop",
    "floats",
]

# A trial under COMMIT_CHEAP_SECONDS does not make the driver commit the journal
# before its next wait while the open batch is younger than COMMIT_INTERVAL_SECONDS,
# or than the last commit's time over COMMIT_SHARE when that is longer, never longer
# than COMMIT_MAX_SECONDS (PlainLoop._commit_if_due): the most a kill can lose is that
# interval of cheap trials.
COMMIT_CHEAP_SECONDS = 0.01
COMMIT_INTERVAL_SECONDS = 0.05
COMMIT_SHARE = 0.1
COMMIT_MAX_SECONDS = 0.5

# the Trial fields Journal.record_finish stores
_FINISH_FIELDS = ("number", "status", "value", "loss", "metrics", "seconds", "repeat_of", "reason", "worker")
_F64 = np.dtype(np.float64)  # numpy's one float64 dtype: an `is` test, not dtype.__eq__


class PlainLoop:
    """One job per trial until the optimizer finishes or ``budget`` evaluations are made.

    ``stop_reason`` says why it stopped early (too many failures in a row, or what the
    study sets when the executor is lost); None while it may go on.
    """

    def __init__(
        self,
        optimizer: Optimizer,
        *,
        optimizer_name: str,
        budget: int,
        book: TrialBook,
        tasks: TrialTasks,
        board: RunBoard,
        folder: RunFolder | None,
        journal: Journal | None,
        callbacks: list[Callable[[Trial], None]],
        sign: float,
        max_failures: int | None,
        trial_timeout: float | None,
    ):
        self.optimizer, self.optimizer_name, self.budget = optimizer, optimizer_name, budget
        self.book, self.tasks, self.board, self.folder, self.journal = book, tasks, board, folder, journal
        self.callbacks = callbacks  # the study's list: one appended later is called too
        self.sign = sign  # loss = sign x score: -1 for a maximised score
        self.max_failures, self.trial_timeout = max_failures, trial_timeout
        self.stop_reason: str | None = None
        self.consecutive_failures = 0
        self._retries: list[dict] = []  # a resume's asked or running trials, to run again
        self._attempts: dict[int, int] = {}  # trial number -> attempt in flight
        self._state_pending = False  # a tell since the optimizer state was last journaled
        self._committed_at = -math.inf  # time.monotonic() of the end of the journal's last commit
        self._commit_interval = COMMIT_INTERVAL_SECONDS  # how long cheap trials may wait for one
        self._last_trial_seconds = math.inf  # the last finished trial's seconds (inf: none yet)

    # ------------------------------------------------------------- resume
    def restore(self, budget_from: int | None) -> None:
        """A resume: the newest optimizer state (with the raised budget, if ``budget_from``,
        the run's old budget, says it was raised) and the finished trials from the journal;
        the trials asked or running then are queued to run again with their own seeds."""
        journal, folder = self.journal, self.folder
        assert journal is not None and folder is not None  # a resume has a run folder
        next_id = self._load_optimizer(budget_from)
        journal.forget_unfinished_after(next_id)
        names = folder.settings.space.names
        for row in journal.trials():
            t = Trial(
                number=row["number"],
                params=row["params"],
                x=row["x"],
                seed=row["seed"],
                status=row["status"],
                value=row["value"],
                loss=row["loss"],
                metrics=row["metrics"],
                seconds=row["seconds"] or 0.0,
                repeat_of=row["repeat_of"],
                reason=row["reason"],
                attempts=row["attempts"],
                worker=row["worker"],
            )
            if row["status"] in ("asked", "running"):
                self._retries.append(row)  # told to nobody yet: run it again, same seed
                continue
            self.book.add(t)
            if t.repeat_of is None:
                # in the space's order, as decode gives them (the journal sorts keys)
                self.book.by_key.setdefault(dedup_key({n: t.params[n] for n in names}), t.number)
            folder.note_model(t.number)
        journal.log("resume", {"retries": [r["number"] for r in self._retries], "next_id": next_id})

    def _load_optimizer(self, budget_from: int | None) -> int:
        """The newest optimizer state into the optimizer (with a raised budget, if the resume
        raises it); the next trial number. Refused in one line if it cannot be loaded."""
        assert self.journal is not None and self.folder is not None
        state = self.journal.latest_state()
        if state is None:
            return 0  # nothing told yet: the optimizer was made with the new budget
        n_told, saved = state
        budget = None
        if budget_from is not None and isinstance(saved.get("budget"), int):
            budget = saved["budget"] + self.budget - budget_from
        run_dir = self.folder.run_dir
        try:
            self.optimizer.load_state_dict(saved, budget=budget)
        except OptimizerError as e:
            raise StudyError(f"cannot resume {run_dir} with budget {self.budget}: {e}") from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
            raise StudyError(
                f"cannot resume {run_dir}: the optimizer state saved after {n_told} tells does not load "
                f"into {self.optimizer_name!r} ({type(e).__name__}: {e}); was the journal changed?"
            ) from None
        return int(saved["next_id"])

    # --------------------------------------------------------------- the loop
    def run(self, ex: Any, bar: Progress | None, in_flight: dict[int, Candidate]) -> None:
        """Keep ``ex`` full until the optimizer is finished, the budget spent or the loop stopped."""
        held: dict[int, list[Candidate]] = {}  # original number -> repeats waiting for it
        self.consecutive_failures = 0
        while True:
            self._submit_retries(ex, in_flight)
            if not self._retries:  # the resumed trials first, then new asks
                self._fill(ex, in_flight, held)
            if ex.in_flight == 0:
                if self.optimizer.finished or self.stop_reason or self.book.n_evaluations >= self.budget:
                    break
                raise StudyError(
                    f"optimizer {self.optimizer_name!r} asks nothing and is not "
                    f"finished, with no trial in flight to wait for"
                )
            if self.journal is not None:
                self._commit_if_due()
            for out in ex.wait(timeout=0.5):
                self._collect(out, in_flight, held, bar)
            if bar:
                bar.refresh(in_flight)

    def _commit_if_due(self) -> None:
        """Commit the journal's open batch before waiting, unless the trials are cheap.

        One transaction holds everything since the last commit (finishes, asks,
        starts) and the optimizer state after it, so a kill leaves the journal at a
        consistent point and a resume is exact. The commit is made before every wait
        unless the last trial took under :data:`COMMIT_CHEAP_SECONDS` and the batch
        is younger than :data:`COMMIT_INTERVAL_SECONDS`: a commit (and the state it
        carries) costs more than a trial of a cheap function, and what a kill can
        lose then is at most that interval's worth of such trials, which a resume
        runs again with the same seeds. A trial that costs more is committed before
        the next wait, so it is never lost.

        The interval grows to the last state's encoding time over :data:`COMMIT_SHARE`
        when that is longer (at most :data:`COMMIT_MAX_SECONDS`), so the states take at
        most about that share of a cheap run: an ROA state is ~40 KB of JSON, ~5-8 ms
        to make on a loaded machine, which at a fixed 50 ms took a tenth of the run or
        more. (The state's time, not the commit's: the commit also writes the batch's
        rows, whose time grows with the interval.)
        """
        assert self.journal is not None
        now = time.monotonic()
        if self._last_trial_seconds < COMMIT_CHEAP_SECONDS and now - self._committed_at < self._commit_interval:
            return
        cost = self._save_state()
        self.journal.flush()
        self._committed_at = time.monotonic()
        self._commit_interval = min(COMMIT_MAX_SECONDS, max(COMMIT_INTERVAL_SECONDS, cost / COMMIT_SHARE))

    def _save_state(self) -> float:
        """The optimizer's state into the open batch, once per commit (not per tell);
        the seconds its state took to make and encode (0 when none was due)."""
        if not (self._state_pending and self.journal is not None):
            return 0.0
        t0 = time.monotonic()
        state = dumps(self.optimizer.state_dict())
        cost = time.monotonic() - t0
        self.journal.record_state(self.optimizer.n_told, state_json=state)
        self._state_pending = False
        return cost

    def finish_journal(self) -> None:
        """The run's last commit (batch mode off), with the optimizer's state after the
        last tell: however the loop ended, the journal ends at a consistent point."""
        if self.journal is not None:
            self._save_state()
            self.journal.batch(False)

    def _submit_retries(self, ex: Any, in_flight: dict[int, Candidate]) -> None:
        """Submit again the trials a resume found asked or running, with their own seeds, as
        slots free (a run resumed with fewer workers than it had holds more than fit at once)."""
        while self._retries and ex.in_flight < ex.capacity and self.stop_reason is None:
            row = self._retries.pop(0)
            cand = Candidate.from_dict(row["candidate"])
            self.tasks.keep_seed(cand.id, row["seed"])
            self._submit(ex, cand, retry=row["attempts"] > 0, attempts=row["attempts"])
            in_flight[cand.id] = cand

    def _fill(self, ex: Any, in_flight: dict[int, Candidate], held: dict[int, list[Candidate]]) -> None:
        """Keep the workers busy, never over-asking; answer repeats from their first trial."""
        book, by_key = self.book, self.book.by_key
        while ex.in_flight < ex.capacity and self.stop_reason is None:
            n_new = book.n_evaluations + len(in_flight)
            if n_new >= self.budget:
                break
            cands = self.optimizer.ask(min(ex.capacity - ex.in_flight, self.budget - n_new))
            if not cands:
                break
            for c in cands:  # every ask journaled before any submit: a lost executor loses none
                seed = self.tasks.assign_seed(c.id)  # once per trial
                if self.journal:
                    params_json, ckey = ask_texts(c.params)
                    self.journal.record_ask(c.id, c.to_dict(), ckey, seed, params_json=params_json)
            for c in cands:
                key = dedup_key(c.params)
                first = by_key.get(key)
                if first is None:
                    by_key[key] = c.id
                    self._submit(ex, c)
                    in_flight[c.id] = c
                elif first in in_flight:
                    held.setdefault(first, []).append(c)
                else:
                    self._finish_repeat(c, book.trials[first])

    def _collect(
        self, out: Any, in_flight: dict[int, Candidate], held: dict[int, list[Candidate]], bar: Progress | None
    ) -> None:
        """One outcome back from the executor: finish it, its repeats, the failure policy."""
        cand = in_flight.pop(out.key)
        trial = self._finish(cand, out)
        self.consecutive_failures = 0 if trial.status == "ok" else self.consecutive_failures + 1
        for rep in held.pop(cand.id, []):
            self._finish_repeat(rep, trial)
        if bar:
            bar.update(trial, in_flight)
        n = self.consecutive_failures
        if self.max_failures and n >= self.max_failures and self.stop_reason is None:
            self.stop_reason = (
                f"{n} trials in a row did not finish "
                f"ok (last: {trial.status}: "
                f"{(trial.reason or '').splitlines()[0][:200]})"
            )

    # --------------------------------------------------------------- a trial
    def _submit(self, ex: Any, cand: Candidate, retry: bool = False, attempts: int = 0) -> None:
        if self.journal:
            self.journal.record_start(cand.id, retry=retry)
        self._attempts[cand.id] = attempts + 1
        ex.submit(cand.id, execute_trial, self.tasks.task(cand), timeout=self.trial_timeout)

    def _finish(self, cand: Candidate, out: Any) -> Trial:
        trial = Trial(
            number=cand.id,
            params=cand.params,
            x=floats(cand.x),
            seed=self.tasks.seed(cand.id, done=True),
            seconds=out.seconds,
            attempts=self._attempts.pop(cand.id, 1),
            worker=out.worker,
        )
        self._last_trial_seconds = out.seconds
        if out.status != "ok":
            trial.status, trial.reason = out.status, out.reason
        else:
            try:
                value, metrics = self.tasks.read(out.value)
                trial.metrics = metrics
                reported = metrics.get("seconds")
                if isinstance(reported, (int, float)) and math.isfinite(reported):
                    trial.seconds = float(reported)  # e.g. a replay's recorded time
                if value is None or not math.isfinite(value):
                    trial.status, trial.reason = "failed", f"score {self.tasks.score_key} is {value!r}"
                else:
                    trial.value, trial.loss = value, self.sign * value
            except BadOutput as e:
                trial.status, trial.reason = "failed", str(e)
        self._record(cand, trial)
        if self.folder is not None and self.tasks.gives_trial_dir:
            self.folder.prune_models(trial)
        return trial

    def _finish_repeat(self, cand: Candidate, first: Trial) -> None:
        # A repeat costs no evaluation, so it does not use up the budget either: the
        # optimizer gets its ask back (capped at 5x the budget in all, so an optimizer
        # that only repeats itself still ends).
        opt = self.optimizer
        if opt.budget is not None and opt.budget < 5 * self.budget:
            opt.budget += 1
        trial = Trial(
            number=cand.id,
            params=cand.params,
            x=floats(cand.x),
            seed=self.tasks.seed(cand.id, done=True),
            status=first.status,
            value=first.value,
            loss=first.loss,
            metrics={},
            seconds=0.0,
            repeat_of=first.number,
            reason=first.reason,
            attempts=0,
        )
        self._record(cand, trial)

    def _record(self, cand: Candidate, trial: Trial) -> None:
        self.book.add(trial)
        self.optimizer.tell([Result(cand, trial.status, trial.loss if trial.status == "ok" else None)])
        if self.journal is not None:
            # record_finish reads these fields only; Trial.to_dict (a deep asdict) is slow
            # the state follows at the batch's commit (_commit_if_due), not per tell
            self.journal.record_finish({k: getattr(trial, k) for k in _FINISH_FIELDS}, None, self.optimizer.n_told)
            self._state_pending = True
            self.board.rewrite_if_due(trial.seconds)
        for cb in self.callbacks:
            cb(trial)


def floats(x: Any) -> list[float]:
    """A candidate's point as a list of Python floats (tolist: no per-item float())."""
    return x.tolist() if type(x) is np.ndarray and x.dtype is _F64 else [float(v) for v in x]
