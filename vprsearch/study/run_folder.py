"""The run folder: its lock, journal, resume, packed models, leaderboard and finish hooks.

:class:`RunFolder` is the half of :class:`~vprsearch.study.Study` that owns
``run_dir`` (the loop, :mod:`vprsearch.study.loop`, is the other half): it opens
the folder once, takes its lock (:mod:`.lock`: a ``flock`` of the folder, a lease in
the journal), creates or resumes the journal (the resume checks live here and only
here: the space, optimizer and seed must match, the budget may only go up, the
journal is checked by :mod:`.journal_checks` and the optimizer state loaded before
anything is written), keeps the packed models of the best ``keep_models`` trials and
writes ``leaderboard.json``, then runs the finish hooks (:mod:`.hooks`: the plots).
The rules that hold before the folder is opened (the resume check, the run's space)
are in :mod:`.resume`. The layout of a run folder is in docs/architecture.md, section 4.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..fileio import atomic_write_text
from ..objectives import best_trial_hook
from ..space.core import Space
from .board import RunBoard
from .hooks import FINISH_HOOKS
from .journal_checks import check_journal
from .lock import DriverLock, driver_identity
from .resume import check_resume
from .seeds import dedup_key
from .trial import StudyError, Trial

if TYPE_CHECKING:
    from ..journal.core import Journal
    from ..optimizers.base import Optimizer

_log = logging.getLogger("vprsearch.study")

__all__ = ["RunFolder"]


class RunFolder(RunBoard):
    """The run-folder half of a study (a mixin: :class:`~vprsearch.study.Study` is one).

    It reads the study's settings (``space``, ``optimizer``, ``seed``, ``budget``,
    ...) and fills ``trials`` on a resume through the loop's ``_add_trial``.
    """

    # set by the study before any method here runs
    space: Space
    optimizer: Optimizer
    optimizer_name: str
    optimizer_options: dict[str, Any]
    objective: Callable | None
    seed: int
    budget: int
    executor_kind: str
    workers: int
    keep_models: int | None
    score_key: str
    wall_seconds: float
    trials: dict[int, Trial]
    run_dir: Path | None
    journal: Journal | None
    budget_extended_from: int | None
    _by_key: dict[tuple | str, int]
    _retries: list[dict]
    _with_model: set[int]
    _started: float
    _lock: DriverLock | None
    _budget_from: int | None  # a resume that raises the budget: the run's old one
    _budget_applied: bool  # the raise went into the loaded optimizer state
    finish_hooks: list[str]

    # the loop's, used here
    @property
    def history(self) -> list[Trial]:
        raise NotImplementedError

    @property
    def best(self) -> Trial | None:
        raise NotImplementedError

    def _add_trial(self, t: Trial) -> None:
        raise NotImplementedError

    def _rank_key(self, t: Trial) -> tuple:
        raise NotImplementedError

    # ------------------------------------------------------- open and resume
    def _meta(self) -> dict:
        """The run's meta as the journal stores it when the run starts."""
        return {
            "space": self.space.to_dict(),
            "fingerprint": self.space.fingerprint(),
            "space_file": self.space.source,
            "optimizer": self.optimizer_name,
            "param_order": self.space.names,
            "optimizer_options": self.optimizer_options,
            "seed": self.seed,
            "budget": self.budget,
            "executor": self.executor_kind,
            "workers": self.workers,
            "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
            **self._runtime_meta(),
        }

    def _open_run_dir(self, resume: bool) -> None:
        """Create the run folder, or resume it: the meta, the lock, then the journal checked
        read-only (:mod:`.journal_checks`) and the optimizer loaded, before anything is written."""
        from ..journal.core import Journal

        assert self.run_dir is not None  # the study calls this only with a run folder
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
            check_resume(self.run_dir, meta, self.space, self.optimizer_name, self.seed, self.budget)
            self._check_journal(jpath)
        self.journal = Journal(jpath, create=not resume)
        if not resume:
            lock.record_pid()
            self.journal.claim(driver_identity())
            self.journal.set_meta(**self._meta())
            atomic_write_text(self.run_dir / "space.yaml", self.space.to_yaml(), fsync=False)
            return
        self._budget_from = meta["budget"] if self.budget > meta["budget"] else None
        self._budget_applied = False
        self._restore()  # refuses a state it cannot load before its first write
        self._board_resumed()
        lock.record_pid()
        self.journal.claim(driver_identity())
        runtime = self._runtime_meta().get("runtime")
        if runtime != meta.get("runtime"):  # resumed elsewhere: the meta holds the latest
            self.journal.set_meta(runtime=runtime)
            self.journal.log("runtime", {"from": meta.get("runtime"), "to": runtime})
        if self._budget_from is not None:
            if not self._budget_applied and self.optimizer.budget is not None:
                # a multi-fidelity resume: its restored optimizer carries the old budget
                # (plus asks given back for repeats): raise it by what the run's goes up
                self.optimizer.budget += self.budget - meta["budget"]
            self.budget_extended_from = meta["budget"]
            self.journal.set_meta(budget=self.budget)
            self.journal.log("budget", {"from": meta["budget"], "to": self.budget})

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
            check_journal(jpath, self.space)
        except JournalError as e:
            raise StudyError(f"cannot resume {self.run_dir}: {e}") from None

    def close(self) -> None:
        """Release the run folder (its lock); the journal stays open for reading. Safe twice."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def _load_optimizer(self) -> int:
        """The newest optimizer state into the optimizer (with a raised budget, if the resume
        raises it); the next trial number. Refused in one line if it cannot be loaded."""
        from ..optimizers.base import OptimizerError

        assert self.journal is not None
        self._budget_applied = True
        state = self.journal.latest_state()
        if state is None:
            return 0  # nothing told yet: the optimizer was made with the new budget
        n_told, saved = state
        budget = None
        if self._budget_from is not None and isinstance(saved.get("budget"), int):
            budget = saved["budget"] + self.budget - self._budget_from
        try:
            self.optimizer.load_state_dict(saved, budget=budget)
        except OptimizerError as e:
            raise StudyError(f"cannot resume {self.run_dir} with budget {self.budget}: {e}") from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
            raise StudyError(
                f"cannot resume {self.run_dir}: the optimizer state saved after {n_told} tells does not load "
                f"into {self.optimizer_name!r} ({type(e).__name__}: {e}); was the journal changed?"
            ) from None
        return int(saved["next_id"])

    def _restore(self) -> None:
        """Load the newest optimizer state and the finished trials; queue the unfinished."""
        assert self.run_dir is not None and self.journal is not None  # the study calls this only with a run folder
        next_id = self._load_optimizer()
        self.journal.forget_unfinished_after(next_id)
        names = self.space.names
        for row in self.journal.trials():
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
            self._add_trial(t)
            if t.repeat_of is None:
                # in the space's order, as decode gives them (the journal sorts keys)
                self._by_key.setdefault(dedup_key({n: t.params[n] for n in names}), t.number)
            if (self.run_dir / "trials" / str(t.number) / "model.vprs").exists():
                self._with_model.add(t.number)
        self.journal.log("resume", {"retries": [r["number"] for r in self._retries], "next_id": next_id})

    # ------------------------------------------------------------- outputs
    def _evaluate_best_on_test(self) -> None:
        """The objective's report on the best trial, once (model spaces: the test split).

        The objective kind provides it (:func:`vprsearch.objectives.best_trial_hook`),
        so the study never imports an objective itself.
        """
        assert self.run_dir is not None and self.journal is not None  # the study calls this only with a run folder
        best = self.best
        report = best_trial_hook(self.space, self.objective)
        if best is None or report is None or "test" in best.metrics:
            return
        try:
            figures = report(self.space, self.run_dir / "trials" / str(best.number))
        except Exception as e:  # noqa: BLE001 - never lose a finished run over it
            self.journal.log("test_error", {"error": f"{type(e).__name__}: {e}"})
            return
        if not figures:
            return
        self.journal.update_metrics(best.number, figures)
        best.metrics.update(figures)

    def _prune_models(self, trial: Trial) -> None:
        """Keep the packed models of the best ``keep_models`` trials (``--keep-models``)."""
        if self.run_dir is None or self.keep_models is None:
            return
        # os.path on a string: pathlib's joins cost more than a cheap trial
        if os.path.exists(os.path.join(self.run_dir, "trials", str(trial.number), "model.vprs")):
            self._with_model.add(trial.number)
        if len(self._with_model) <= self.keep_models:
            return
        ranked = sorted(
            (self.trials[n] for n in self._with_model),
            key=lambda t: (0, self._rank_key(t)) if t.status == "ok" and t.value is not None else (1, (t.number,)),
        )
        for t in ranked[self.keep_models :]:
            f = self.run_dir / "trials" / str(t.number) / "model.vprs"
            f.unlink(missing_ok=True)
            self._with_model.discard(t.number)

    def _run_finish_hooks(self, skip: str | None = None) -> None:
        """The run's end-of-run hooks, after its final leaderboard: ``hook(board, run_dir)``.

        The hooks named in :attr:`finish_hooks` (``plots=True`` adds ``"plot"``) are
        looked up in the registry (:func:`register_finish_hook`); the study itself
        knows no plotting. A hook that fails is logged (``<name>_error``), never
        raised: drawing a figure must never lose a run. ``skip``: why not to run them
        now (an interrupted run must stop in bounded time): one warning line and a
        ``hooks_skipped`` event say so, and ``vprsearch plot`` draws the plots later.
        """
        assert self.run_dir is not None and self.journal is not None  # the study calls this only with a run folder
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
