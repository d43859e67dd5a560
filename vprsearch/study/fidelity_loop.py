"""The multi-fidelity loop of a study: a scheduler decides rungs, the optimizer configurations.

A space with a ``fidelity:`` block (or ``vprsearch run --fidelity sha|asha|hyperband``)
runs :class:`FidelityLoop` instead of the one-job-per-trial
:class:`~vprsearch.study.loop.PlainLoop` (the study picks it, :func:`fidelity_spec`);
``scheduler: none`` (or no block) is the plain loop, untouched. The schedulers, their
promotion rules and what the optimizer is told are :mod:`vprsearch.fidelity.schedulers`'s; this
module drives them against a real executor, exactly as
:func:`vprsearch.replay.fidelity.simulate_fidelity` drives them against a table (with one
worker the two make the same calls in the same order, so a serial run and its replay
agree trial for trial).

* **Jobs.** While a worker is free and fewer than the epoch budget have been handed
  out, ``scheduler.next_job()``; a new trial asks the optimizer for one configuration
  (``ask(1)``; none: ``decline``). A job runs on the executor as a rung task
  (:func:`vprsearch.study.worker.execute_rung`): epochs [from, to) of the trial's
  ``max_epochs``-long schedule, resumed from the checkpoint of its previous rung in
  ``trials/<n>/checkpoints/``. Population optimizers (ROA) run in generation mode.
* **Budget.** ``budget`` counts full-fidelity evaluations: the run may hand out
  ``budget x max_epochs`` epochs (a job costs ``to - from``); the optimizer may propose
  ``budget x max_epochs // min_epochs`` configurations. When the epochs are spent and
  nothing runs, the trials still waiting are pruned (``scheduler.close()``).
* **Records.** Every rung result is a row of the journal's ``rungs`` table (the trial's
  intermediate value), with an event, and after it the scheduler's state, the
  optimizer's state and the loop's counters go to ``fidelity_states``, in the same
  transaction (the journal commits before each wait), so a SIGKILL during a rung loses
  at most that rung. A trial's row stays ``running`` while it may go on; it ends
  ``ok`` (complete: its score at max_epochs), ``pruned`` (its last rung's score as the
  value, the surrogate it was told as the loss) or ``failed`` / ``timeout``. Its
  metrics are the last rung's, with ``fidelity: {rung, epochs, curve: [[epochs, score],
  ...], told_loss}``. ASHA's pruned trials are paused and may be promoted later (their
  row is ``running`` again meanwhile).
* **Tells** as :mod:`vprsearch.fidelity.schedulers` documents: once per trial, a complete trial
  its max-fidelity loss, a pruned one ``told_loss`` as an ``ok`` result
  (:func:`~vprsearch.fidelity.schedulers.pruned_told_loss`), a failed one its status.
* **Repeats** are trained again (as the replay does): a scheduler needs every rung of
  every trial, so the plain loop's free repeats do not apply.
* **Checkpoints.** Once a rung is recorded (committed), the trial's older checkpoints
  are deleted; when a trial is final (complete, failed, pruned by a synchronous
  scheduler; ASHA's paused trials when the run ends, as ASHA may still promote them)
  its checkpoint folder goes, unless ``keep_models="all"``. Packed models follow
  ``keep_models`` as in any run. (A run resumed with a higher budget after it ended may
  promote an ASHA trial whose checkpoint is gone: the VPR objective then trains it again
  from epoch 0, ``rung_restarted`` in its metrics.)
* **Resume.** The newest ``fidelity_states`` row restores the scheduler, the optimizer
  and the counters; trials asked after it are forgotten (asked again under the same
  numbers), the jobs it lists as running are submitted again, the trial rows are set
  back to what it says, and rung rows past it are dropped. With the serial executor
  the resumed run ends with the same leaderboard as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..fidelity.asha import ASHA
from ..fidelity.base import Decision, Job
from ..fidelity.schedulers import make_scheduler, uses_generations
from ..fidelity.spec import FidelitySpec, check_fidelity
from ..optimizers.base import Candidate, Optimizer, Result
from .board import RunBoard
from .records import EpochBudget, TrialBook
from .run_folder import RunFolder
from .seeds import ask_texts
from .tasks import BadOutput, TrialTasks
from .trial import Trial
from .worker import accepts, execute_rung

if TYPE_CHECKING:
    from ..journal.core import Journal

__all__ = ["FidelityLoop", "fidelity_spec", "objective_has_epochs", "optimizer_budget"]

_CKPT = re.compile(r"^epoch_(\d+)\.pt$")  # objectives/vpr/trial.py's rung_checkpoint_path names
_EVENTS = {"ok": "complete", "pruned": "prune", "failed": "failure", "timeout": "failure"}


def objective_has_epochs(space: Any, objective: Any) -> bool:
    """Whether trials of this objective train in epochs: the VPR model objective, or a
    callable with a ``rung`` method or an ``epochs`` keyword argument."""
    if objective is not None:
        return callable(getattr(objective, "rung", None)) or accepts(objective, "epochs")
    return "model" in space.objective


def fidelity_spec(space: Any, objective: Any) -> FidelitySpec | None:
    """The space's fidelity when its scheduler is not ``none`` (a multi-fidelity run), else
    None; checked first (a benchmark function has no epochs), before the optimizer is made."""
    spec = getattr(space, "fidelity", None)
    if spec is None or spec.scheduler == "none":
        return None
    check_fidelity(spec, objective_has_epochs(space, objective), source=space.source)
    return spec


def optimizer_budget(budget: int, spec: FidelitySpec | None) -> int:
    """Configurations the optimizer may propose: the run's budget without a fidelity, else
    as many as the epoch budget (``budget x max_epochs``) pays for at the lowest rung."""
    if spec is None:
        return budget
    return max(1, budget * spec.max_epochs // spec.min_epochs)


class FidelityLoop:
    """The multi-fidelity loop of a :class:`~vprsearch.study.Study` whose space has a
    fidelity (module doc): ``spec`` the space's :class:`~vprsearch.fidelity.spec.FidelitySpec`,
    ``epochs`` the run's epoch budget and count; the other parts as
    :class:`~vprsearch.study.loop.PlainLoop` takes them, and ``keep_models`` (None: keep
    every checkpoint) for the checkpoints.
    """

    def __init__(
        self,
        spec: FidelitySpec,
        epochs: EpochBudget,
        optimizer: Optimizer,
        *,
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
        keep_models: int | None,
    ):
        self.spec, self.epochs, self.optimizer, self.budget = spec, epochs, optimizer, budget
        self.book, self.tasks, self.board, self.folder, self.journal = book, tasks, board, folder, journal
        self.callbacks = callbacks  # the study's list: one appended later is called too
        self.sign = sign
        self.max_failures, self.trial_timeout, self.keep_models = max_failures, trial_timeout, keep_models
        self.run_dir = None if folder is None else folder.run_dir
        self.stop_reason: str | None = None
        self.consecutive_failures = 0
        self._sched = make_scheduler(spec, generation=uses_generations(optimizer))
        self._fid_reports = 0
        self._fid_told: dict[int, float] = {}  # trial number -> told loss (pruned)
        self._fid_cands: dict[int, Candidate] = {}  # scheduler id -> candidate
        self._fid_info: dict[int, dict] = {}  # trial number -> its rungs so far
        self._fid_retry: list[Job] = []
        self._fid_delete: list[tuple[Path, int | None]] = []  # after the next commit
        self._fid_tmp: str | None = None
        self._fid_bar: Any = None
        self._fid_in_flight: dict[int, Job] = {}
        self._fid_failures = 0  # consecutive non-ok rungs, restored

    # ----------------------------------------------------------------- the loop
    def run(self, ex: Any, bar: Any, in_flight: dict) -> None:
        """Run jobs until the epochs are spent or no job comes; then prune what waits."""
        sched = self._sched
        self._fid_bar, self._fid_in_flight = bar, in_flight
        self.consecutive_failures = self._fid_failures  # as the run left it (a resume: restored)
        if self.journal is not None:
            self.journal.fidelity.ensure_tables()
        while True:
            # the resumed rungs first, as slots free (a resume may have fewer workers)
            while self._fid_retry and ex.in_flight < ex.capacity and self.stop_reason is None:
                self._fid_submit(ex, self._fid_retry.pop(0), in_flight, retry=True)
            if not self._fid_retry:
                self._fid_fill(ex, in_flight)
            if ex.in_flight == 0:
                break
            self._fid_commit()
            for out in ex.wait(timeout=0.5):
                self._fid_collect(out, in_flight)
            if bar:
                bar.refresh(in_flight)
        sched.close()
        for d in sched.pop_decisions():
            self._fid_decide(d, final=True)
        self._fid_snapshot()
        if self.keep_models is not None:  # every trial is final now (ASHA's paused too)
            self._fid_delete += [(self._checkpoint_dir(c.id), None) for c in self._fid_cands.values()]
        self._fid_commit()
        if self._fid_tmp is not None:
            shutil.rmtree(self._fid_tmp, ignore_errors=True)

    def _fid_commit(self) -> None:
        """Commit the journal, then delete the checkpoints it no longer needs."""
        if self.journal is not None:
            self.journal.flush()
        for folder, below in self._fid_delete:
            if below is None:
                shutil.rmtree(folder, ignore_errors=True)
                continue
            for f in folder.glob("epoch_*.pt") if folder.is_dir() else ():
                m = _CKPT.match(f.name)
                if m and int(m.group(1)) < below:
                    f.unlink(missing_ok=True)
        self._fid_delete = []

    def _fid_fill(self, ex: Any, in_flight: dict) -> None:
        sched = self._sched
        while ex.in_flight < ex.capacity and self.stop_reason is None and self.epochs.started < self.epochs.total:
            job = sched.next_job()
            if job is None:
                break
            if job.config is None:
                got = self.optimizer.ask(1)
                if not got:
                    sched.decline(job.trial_id, finished=self.optimizer.finished)
                    continue
                c = got[0]
                sched.attach(job.trial_id, c.to_dict())
                self._fid_cands[job.trial_id] = c
                seed = self.tasks.assign_seed(c.id)
                if self.journal is not None:
                    params_json, ckey = ask_texts(c.params)
                    self.journal.record_ask(c.id, c.to_dict(), ckey, seed, params_json=params_json)
                job = dataclasses.replace(job, config=c.to_dict())
            self.epochs.started += job.epochs_to - job.epochs_from
            self._fid_submit(ex, job, in_flight)

    def _checkpoint_dir(self, number: int) -> Path:
        if self.run_dir is not None:
            return self.run_dir / "trials" / str(number) / "checkpoints"
        if self._fid_tmp is None:
            self._fid_tmp = tempfile.mkdtemp(prefix="vprsearch-checkpoints-")
        return Path(self._fid_tmp) / str(number)

    def _fid_submit(self, ex: Any, job: Job, in_flight: dict, retry: bool = False) -> None:
        c = self._fid_cands[job.trial_id]
        n = c.id
        info = self._fid_info.setdefault(
            n,
            {"curve": [], "seconds": 0.0, "metrics": {}, "worker": None, "attempts": 0, "status": None, "reason": None},
        )
        j = self.journal
        if job.epochs_from == 0 or retry:
            info["attempts"] += 1
            if j is not None:
                j.record_start(n, retry=retry)
        elif j is not None:  # a promotion: the row is running again (ASHA: from pruned)
            j.fidelity.record_trial_state(
                self._fid_row(n, "running"), "promote", {"rung": job.rung, "from": job.epochs_from, "to": job.epochs_to}
            )
        task = self.tasks.task(c)
        task["rung"] = {
            "from_epoch": job.epochs_from,
            "to_epoch": job.epochs_to,
            "max_epochs": self.spec.max_epochs,
            "checkpoint_dir": str(self._checkpoint_dir(n)),
        }
        ex.submit(n, execute_rung, task, timeout=self.trial_timeout)
        in_flight[n] = job

    def _fid_row(self, n: int, status: str, **kw: Any) -> dict:
        info = self._fid_info[n]
        return {
            "number": n,
            "status": status,
            "value": kw.get("value"),
            "loss": kw.get("loss"),
            "metrics": kw.get("metrics", self._fid_metrics(n)),
            "seconds": info["seconds"],
            "reason": kw.get("reason"),
            "worker": info["worker"],
        }

    def _fid_metrics(
        self, n: int, rung: int | None = None, epochs: int | None = None, told: float | None = None
    ) -> dict:
        info = self._fid_info[n]
        curve = info["curve"]
        fid = {
            "scheduler": self._sched.name,
            "curve": [list(p) for p in curve],
            "rung": rung,
            "epochs": epochs if epochs is not None else (curve[-1][0] if curve else None),
        }
        if told is not None:
            fid["told_loss"] = told
        return {**info["metrics"], "fidelity": fid}

    def _fid_collect(self, out: Any, in_flight: dict) -> None:
        """A rung's outcome: record it, report it, act on the scheduler's decisions."""
        job = in_flight.pop(out.key)
        n = out.key
        info = self._fid_info[n]
        status, reason = "ok", None
        value: float | None = None
        metrics: dict[str, Any] = {}
        seconds = out.seconds
        if out.status != "ok":
            status, reason = out.status, out.reason
        else:
            try:
                value, metrics = self.tasks.read(out.value)
                reported = metrics.get("seconds")
                if isinstance(reported, (int, float)) and math.isfinite(reported):
                    seconds = float(reported)
                if value is None or not math.isfinite(value):
                    status, reason = "failed", f"score {self.tasks.score_key} is {value!r}"
            except BadOutput as e:  # no score in what came back
                status, reason = "failed", str(e)
        loss = self.sign * value if status == "ok" and value is not None else None
        info["seconds"] += seconds
        info["worker"] = out.worker
        info["status"], info["reason"] = status, reason
        if status == "ok":
            info["curve"].append([job.epochs_to, value])
            info["metrics"] = metrics
        sched = self._sched
        sched.report(job.trial_id, job.rung, loss)
        self._fid_reports += 1
        if self.journal is not None:
            self.journal.fidelity.record_rung(
                n,
                job.rung,
                job.epochs_to,
                job.epochs_from,
                status,
                value if status == "ok" else None,
                loss,
                seconds,
                metrics,
                reason,
                out.worker,
            )
        self.consecutive_failures = 0 if status == "ok" else self.consecutive_failures + 1
        decisions = sched.pop_decisions()
        if status == "ok":
            # once this rung is committed, the checkpoints before it are of no use
            self._fid_delete.append((self._checkpoint_dir(n), job.epochs_to))
            if self.journal is not None and job.trial_id not in {d.trial_id for d in decisions}:
                # it goes on: the row shows the curve so far
                self.journal.fidelity.record_trial_state(self._fid_row(n, "running"), None)
        for d in decisions:
            self._fid_decide(d)
        self._fid_snapshot()
        k = self.consecutive_failures
        if self.max_failures and k >= self.max_failures and self.stop_reason is None:
            self.stop_reason = (
                f"{k} rungs in a row did not finish ok (last: {status}: "
                f"{(reason or '').splitlines()[0][:200] if reason else ''})"
            )

    def _fid_trial(self, tid: int, status: str, rung: int | None, loss: float | None, told: float | None) -> Trial:
        """The study's record of a stopped trial (``status`` the scheduler's)."""
        c = self._fid_cands[tid]
        n = c.id
        info = self._fid_info.setdefault(
            n,
            {"curve": [], "seconds": 0.0, "metrics": {}, "worker": None, "attempts": 1, "status": None, "reason": None},
        )
        epochs = None if rung is None else self._sched.rungs[rung]
        value = None if loss is None else self.sign * loss
        tl: float | None
        if status == "complete":
            st, tl = "ok", loss
        elif status == "pruned":
            st, tl = "pruned", told
        else:
            st = info["status"] if info["status"] in ("failed", "timeout") else "failed"
            value = tl = None
        metrics = self._fid_metrics(n, rung, epochs, told if st == "pruned" else None)
        return Trial(
            number=n,
            params=c.params,
            x=[float(v) for v in c.x],
            seed=self.tasks.seed(n),
            status=st,
            value=value,
            loss=tl,
            metrics=metrics,
            seconds=info["seconds"],
            reason=info["reason"] if st in ("failed", "timeout") else None,
            attempts=max(1, info["attempts"]),
            worker=info["worker"],
        )

    def _fid_decide(self, d: Decision, final: bool = False) -> None:
        """A trial stopped: record it, tell the optimizer (once), tidy its checkpoints."""
        c = self._fid_cands[d.trial_id]
        if d.status == "pruned" and d.told_loss is not None:
            self._fid_told[c.id] = d.told_loss
        trial = self._fid_trial(d.trial_id, d.status, d.rung, d.loss, d.told_loss)
        self.book.add(trial)
        if d.tell:
            if d.status == "failed":
                self.optimizer.tell([Result(c, trial.status)])
            else:
                self.optimizer.tell([Result(c, "ok", d.told_loss)])
        if self.journal is not None:
            self.journal.fidelity.record_trial_state(
                {
                    k: getattr(trial, k)
                    for k in ("number", "status", "value", "loss", "metrics", "seconds", "reason", "worker")
                },
                _EVENTS[trial.status],
                {"rung": d.rung, "epochs": d.epochs, "value": trial.value, "told_loss": d.told_loss, "tell": d.tell},
            )
        paused = d.status == "pruned" and isinstance(self._sched, ASHA) and not final
        if not paused and self.keep_models is not None:
            self._fid_delete.append((self._checkpoint_dir(c.id), None))
        if self.folder is not None:
            self.folder.prune_models(trial)
        if self._fid_bar:
            self._fid_bar.update(trial, self._fid_in_flight)
        for cb in self.callbacks:
            cb(trial)
        self._fid_board(trial)

    def _fid_board(self, trial: Trial) -> None:
        """Rewrite the leaderboard as the plain loop does: rarely enough to cost little."""
        if self.journal is None:
            return
        self.board.rewrite_if_due(trial.seconds)

    def _fid_snapshot(self) -> None:
        if self.journal is None:
            return
        self.journal.fidelity.record_state(
            self._fid_reports,
            {
                "version": 1,
                "scheduler": self._sched.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "epochs_started": self.epochs.started,
                "reports": self._fid_reports,
                "told": {str(k): v for k, v in self._fid_told.items()},
                "consecutive_failures": self.consecutive_failures,
            },
        )

    # --------------------------------------------------------------- resume
    def restore(self, budget_from: int | None) -> None:
        """A multi-fidelity resume (module doc); ``budget_from``: the run's old budget when
        the resume raises it (the optimizer's rises by the rise in configurations)."""
        j = self.journal
        assert j is not None and self.folder is not None  # a resume has a run folder
        j.fidelity.ensure_tables()
        sched = self._sched
        next_id = self._load_fidelity_state(sched, budget_from)
        j.forget_unfinished_after(next_id)
        dropped = j.fidelity.drop_rungs_after(self._fid_reports)
        for tid, t in sched.trials.items():
            if t["config"] is not None:
                self._fid_cands[tid] = Candidate.from_dict(t["config"])
        rows = {r["number"]: r for r in j.trials()}
        self._restore_rung_info(rows)
        self._restore_trials(sched, rows)
        self._fid_retry = sched.running_jobs()
        for job in self._fid_retry:
            if job.config is None:  # never attached (cannot be in a saved state)
                sched.decline(job.trial_id, finished=False)
        self._fid_retry = [job for job in self._fid_retry if job.config is not None]
        j.log(
            "resume",
            {
                "retries": [self._fid_cands[job.trial_id].id for job in self._fid_retry],
                "next_id": next_id,
                "rungs": self._fid_reports,
                "dropped_rungs": dropped,
            },
        )

    def _load_fidelity_state(self, sched: Any, budget_from: int | None) -> int:
        """The newest saved loop state into the optimizer, the scheduler and the counters;
        the optimizer's next trial number (0 without a state)."""
        assert self.journal is not None
        snap = self.journal.fidelity.latest_state()
        next_id = 0
        if snap is not None:
            st = snap[1]
            self.optimizer.load_state_dict(st["optimizer"])
            next_id = st["optimizer"]["next_id"]
            sched.load_state_dict(st["scheduler"])
            self.epochs.started = st["epochs_started"]
            self._fid_reports = st["reports"]
            self._fid_told = {int(k): v for k, v in st["told"].items()}
            self._fid_failures = st.get("consecutive_failures", 0)
        if budget_from is not None and self.optimizer.budget is not None:
            # the restored optimizer carries the old budget (plus asks given back): it
            # rises by the rise in configurations, budget x max_epochs // min_epochs
            rise = self.budget - budget_from
            self.optimizer.budget += rise * self.spec.max_epochs // self.spec.min_epochs
        return next_id

    def _restore_rung_info(self, rows: dict[int, dict]) -> None:
        """Each trial's curve, seconds and last rung outcome, from the journal's rungs."""
        assert self.journal is not None
        for r in self.journal.fidelity.rungs():
            info = self._fid_info.setdefault(
                r["number"],
                {
                    "curve": [],
                    "seconds": 0.0,
                    "metrics": {},
                    "worker": None,
                    "attempts": (rows.get(r["number"]) or {}).get("attempts") or 1,
                    "status": None,
                    "reason": None,
                },
            )
            info["seconds"] += r["seconds"] or 0.0
            info["worker"], info["status"], info["reason"] = r["worker"], r["status"], r["reason"]
            if r["status"] == "ok":
                info["curve"].append([r["epochs"], r["value"]])
                info["metrics"] = r["metrics"]

    def _restore_trials(self, sched: Any, rows: dict[int, dict]) -> None:
        """The scheduler's ended trials into the study; journal rows set to what it says."""
        j, folder = self.journal, self.folder
        assert j is not None and folder is not None
        for tid, t in sorted(sched.trials.items()):
            c = self._fid_cands.get(tid)
            if c is None:
                continue
            n = c.id
            row = rows.get(n)
            if t["status"] in ("complete", "pruned", "failed"):
                r = t["rung"]
                loss = t["losses"].get(str(r)) if r >= 0 else None
                trial = self._fid_trial(tid, t["status"], r if r >= 0 else None, loss, self._fid_told.get(n))
                self.book.add(trial)
                if row is not None and row["status"] != trial.status:
                    j.fidelity.record_trial_state(
                        {
                            k: getattr(trial, k)
                            for k in ("number", "status", "value", "loss", "metrics", "seconds", "reason", "worker")
                        },
                        "restore",
                        {"status": trial.status},
                    )
                folder.note_model(n)
            elif row is not None and row["status"] not in ("asked", "running"):
                j.fidelity.record_trial_state(self._fid_row(n, "running"), "restore", {"status": "running"})

    def finish_journal(self) -> None:
        """The run's last commit (batch mode off): every rung's snapshot went into the
        batch with its rung, so there is nothing to add before it."""
        if self.journal is not None:
            self.journal.batch(False)
