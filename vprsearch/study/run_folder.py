"""The run folder: its lock, journal, resume checks, packed models, test report and finish hooks.

:class:`RunFolder` is the part of a :class:`~vprsearch.study.Study` that owns
``run_dir`` (a study without one has none): it opens the folder once, takes its lock
(:mod:`.lock`: a ``flock`` of the folder, a lease in the journal), creates or resumes
the journal (the resume checks live here and only here: the space, optimizer and seed
must match, the budget may only go up, the journal is checked by
:mod:`.journal_checks` before the loop restores its state from it, and nothing is
written before that state loaded), keeps the packed models of the best ``keep_models``
trials, reports on the best trial at the end and runs the finish hooks (:mod:`.hooks`:
the plots) after the final ``leaderboard.json`` (:mod:`.board`). The rules that hold
before the folder is opened (the resume check, the run's space) are in :mod:`.resume`.
The layout of a run folder is in docs/architecture.md, section 4.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ..fileio import atomic_write_text
from ..objectives import best_trial_hook
from .hooks import FINISH_HOOKS
from .journal_checks import check_journal
from .lock import DriverLock, driver_identity
from .records import RunSettings, TrialBook
from .resume import check_resume
from .trial import StudyError, Trial

if TYPE_CHECKING:
    from ..journal.core import Journal

_log = logging.getLogger("vprsearch.study")

__all__ = ["RunFolder"]


class RunFolder:
    """The files of one run in ``run_dir`` (module doc).

    ``settings``: what the run is (its meta and the resume check); ``book``: the study's
    trials (ranked to keep the best packed models, the best reported on at the end);
    ``keep_models`` (None: all), ``finish_hooks`` and ``objective`` (the custom
    objective, whose kind's report runs on the best trial) as :class:`Study` takes them.
    """

    def __init__(
        self,
        run_dir: Path,
        settings: RunSettings,
        book: TrialBook,
        *,
        keep_models: int | None,
        finish_hooks: list[str],
        objective: Callable | None,
    ):
        self.run_dir = run_dir
        self.settings, self.book = settings, book
        self.keep_models, self.finish_hooks, self.objective = keep_models, finish_hooks, objective
        self.journal: Journal | None = None  # open from open() on
        self.with_model: set[int] = set()  # trials whose packed model is on disk
        self.budget_from: int | None = None  # a resume that raises the budget: the run's old one
        self._resumed_meta: dict = {}  # a resume: the journal's meta as the run left it
        self._lock: DriverLock | None = None

    # ------------------------------------------------------- open and resume
    def _meta(self) -> dict:
        """The run's meta as the journal stores it when the run starts."""
        s = self.settings
        return {
            "space": s.space.to_dict(),
            "fingerprint": s.space.fingerprint(),
            "space_file": s.space.source,
            "optimizer": s.optimizer_name,
            "param_order": s.space.names,
            "optimizer_options": s.optimizer_options,
            "seed": s.seed,
            "budget": s.budget,
            "executor": s.executor,
            "workers": s.workers,
            "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
            **s.runtime_meta(),
        }

    def open(self, resume: bool) -> Journal:
        """Create the run folder, or open it to resume: the meta, the lock, then the journal
        checked read-only (:mod:`.journal_checks`); the journal, open.

        A new run is then complete (lease claimed, meta and ``space.yaml`` written). A
        resume has written nothing yet: the loop restores its state from the journal
        (refusing one it cannot load) and :meth:`resumed` claims it after that.
        """
        from ..journal.core import Journal

        s = self.settings
        jpath = self.run_dir / "journal.sqlite"
        if jpath.exists() and not resume:
            raise StudyError(
                f"run folder {self.run_dir} already holds a run; resume it with "
                f"--resume {self.run_dir} or choose another --run-dir"
            )
        if resume and not jpath.exists():
            raise StudyError(f"{self.run_dir}: no journal.sqlite to resume")
        meta = self._read_meta(jpath) if resume else {}
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock = lock = DriverLock(self.run_dir).acquire()
        if resume:  # under the lock: no other driver changes the journal while it is read
            check_resume(self.run_dir, meta, s.space, s.optimizer_name, s.seed, s.budget)
            self._check_journal(jpath)
        self.journal = journal = Journal(jpath, create=not resume)
        if resume:
            self._resumed_meta = meta
            self.budget_from = meta["budget"] if s.budget > meta["budget"] else None
            return journal
        lock.record_pid()
        journal.claim(driver_identity())
        journal.set_meta(**self._meta())
        atomic_write_text(self.run_dir / "space.yaml", s.space.to_yaml(), fsync=False)
        return journal

    def resumed(self) -> None:
        """A resume's last steps, once the loop has restored its state: the lease claimed,
        a new runtime recorded, and a raised budget in the meta and an event (the loop
        raised the optimizer's)."""
        assert self.journal is not None and self._lock is not None  # after open(resume=True)
        meta = self._resumed_meta
        self._lock.record_pid()
        self.journal.claim(driver_identity())
        runtime = self.settings.runtime_meta().get("runtime")
        if runtime != meta.get("runtime"):  # resumed elsewhere: the meta holds the latest
            self.journal.set_meta(runtime=runtime)
            self.journal.log("runtime", {"from": meta.get("runtime"), "to": runtime})
        if self.budget_from is not None:
            budget = self.settings.budget
            self.journal.set_meta(budget=budget)
            self.journal.log("budget", {"from": meta["budget"], "to": budget})

    @staticmethod
    def _read_meta(jpath: Path) -> dict:
        from ..journal.files import JournalError, read_meta

        try:
            return read_meta(jpath)
        except JournalError as e:
            raise StudyError(str(e)) from None

    def _check_journal(self, jpath: Path) -> None:
        from ..journal.files import JournalError

        try:
            check_journal(jpath, self.settings.space)
        except JournalError as e:
            raise StudyError(f"cannot resume {self.run_dir}: {e}") from None

    def close(self) -> None:
        """Release the run folder (its lock); the journal stays open for reading. Safe twice."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def note_model(self, number: int) -> None:
        """Count trial ``number``'s packed model among the kept ones if it is on disk."""
        # os.path on a string: pathlib's joins cost more than a cheap trial
        if os.path.exists(os.path.join(self.run_dir, "trials", str(number), "model.vprs")):
            self.with_model.add(number)

    # ------------------------------------------------------------- outputs
    def evaluate_best_on_test(self) -> None:
        """The objective's report on the best trial, once (model spaces: the test split).

        The objective kind provides it (:func:`vprsearch.objectives.best_trial_hook`),
        so the study never imports an objective itself.
        """
        assert self.journal is not None  # after open()
        best = self.book.best
        space = self.settings.space
        report = best_trial_hook(space, self.objective)
        if best is None or report is None or "test" in best.metrics:
            return
        try:
            figures = report(space, self.run_dir / "trials" / str(best.number))
        except Exception as e:  # noqa: BLE001 - never lose a finished run over it
            self.journal.log("test_error", {"error": f"{type(e).__name__}: {e}"})
            return
        if not figures:
            return
        self.journal.update_metrics(best.number, figures)
        best.metrics.update(figures)

    def prune_models(self, trial: Trial) -> None:
        """Keep the packed models of the best ``keep_models`` trials (``--keep-models``)."""
        if self.keep_models is None:
            return
        self.note_model(trial.number)
        if len(self.with_model) <= self.keep_models:
            return
        trials, rank_key = self.book.trials, self.book.rank_key
        ranked = sorted(
            (trials[n] for n in self.with_model),
            key=lambda t: (0, rank_key(t)) if t.status == "ok" and t.value is not None else (1, (t.number,)),
        )
        for t in ranked[self.keep_models :]:
            f = self.run_dir / "trials" / str(t.number) / "model.vprs"
            f.unlink(missing_ok=True)
            self.with_model.discard(t.number)

    def run_finish_hooks(self, skip: str | None = None) -> None:
        """The run's end-of-run hooks, after its final leaderboard: ``hook(board, run_dir)``.

        The hooks named in :attr:`finish_hooks` (``plots=True`` adds ``"plot"``) are
        looked up in the registry (:func:`register_finish_hook`); the study itself
        knows no plotting. A hook that fails is logged (``<name>_error``), never
        raised: drawing a figure must never lose a run. ``skip``: why not to run them
        now (an interrupted run must stop in bounded time): one warning line and a
        ``hooks_skipped`` event say so, and ``vprsearch plot`` draws the plots later.
        """
        assert self.journal is not None  # after open()
        if not self.finish_hooks:
            return
        if skip is not None:
            self.journal.log("hooks_skipped", {"hooks": self.finish_hooks, "reason": skip})
            _log.warning(
                "finish hooks %s not run (%s); draw the plots with: vprsearch plot %s",
                ", ".join(self.finish_hooks),
                skip,
                self.run_dir,
            )
            return
        board = json.loads((self.run_dir / "leaderboard.json").read_text())
        for name in self.finish_hooks:
            hook = FINISH_HOOKS.get(name)
            try:
                if hook is None:
                    raise LookupError(f"no finish hook {name!r} is registered (known: {sorted(FINISH_HOOKS)})")
                hook(board, self.run_dir)
            except Exception as e:  # noqa: BLE001 - a hook must never lose a run
                self.journal.log(f"{name}_error", {"error": f"{type(e).__name__}: {e}"})
