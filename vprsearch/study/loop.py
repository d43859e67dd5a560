"""The study loop: ask, de-duplicate, submit, wait, tell; the budget and the failure policy.

:class:`Study` keeps an executor full of trials the optimizer asks for and tells it
what came back; its run folder half (journal, resume, models, leaderboard) is
:class:`~vprsearch.study.run_folder.RunFolder`. The rules (numbers and seeds,
repeats, budget, failures) are in the package docstring, :mod:`vprsearch.study`.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..counts import count_error
from ..errors import VprsearchError
from ..executors.base import ExecutorLost
from ..optimizers.base import Candidate, Optimizer, Result, make_optimizer
from ..space.core import Space
from .devices import plan_study_devices, task_runtime
from .fidelity_loop import FidelityLoop
from .progress import Progress
from .resume import parse_keep
from .run_folder import RunFolder
from .seeds import TrialSeeds, config_key, dedup_key
from .trial import StudyError, Trial, trial_rank_key
from .worker import accepts, execute_trial

__all__ = ["COMMIT_CHEAP_SECONDS", "COMMIT_INTERVAL_SECONDS", "Study"]

# A trial under COMMIT_CHEAP_SECONDS does not make the driver commit the journal
# before its next wait while the open batch is younger than COMMIT_INTERVAL_SECONDS
# (Study._commit_if_due): the most a kill can lose is that interval of cheap trials.
COMMIT_CHEAP_SECONDS = 0.01
COMMIT_INTERVAL_SECONDS = 0.05


class Study(FidelityLoop, RunFolder):
    """Drive an optimizer against an objective for a budget of evaluations.

    ``objective(params[, seed][, trial_dir]) -> float | dict``: a float is the score;
    a dict holds the space's score key (e.g. ``"bcr"``) or ``"value"`` and any other
    metrics; ``metrics["seconds"]``, when given, is the trial's compute time (replays
    use it). Default: the space's own objective. With ``executor="process"`` or
    ``"dask"`` a custom objective must be picklable (a module-level function).
    ``threads_per_worker``: torch threads per trial, passed with each task (nothing
    is left in the process environment); None: the executor's default. An existing
    Dask scheduler's workers keep their own. ``device``, ``precision``,
    ``deterministic`` and ``trials_per_gpu``: runtime settings, like the threads
    (see :mod:`vprsearch.study.devices`); checked here, before the run folder exists.
    ``progress``: ``True`` / ``"bar"`` a tqdm bar on stderr, ``"lines"`` a line per
    finished trial through the ``vprsearch.progress`` logger; with a ``run_dir`` those
    lines go to its ``run.log`` whatever is shown (:mod:`vprsearch.study.progress`).
    ``plots``: draw the run's figures and write its ``report.html`` at its end (the
    ``"plot"`` and ``"report"`` finish hooks);
    ``finish_hooks``: more hooks by the name they were registered under
    (:func:`~vprsearch.study.run_folder.register_finish_hook`), each called with the
    final leaderboard and the run folder.
    """

    def __init__(
        self,
        space: Space,
        optimizer: str | Optimizer = "roa",
        *,
        budget: int,
        seed: int = 0,
        objective: Callable | None = None,
        optimizer_options: dict[str, Any] | None = None,
        workers: int = 1,
        executor: str = "serial",
        scheduler: str | None = None,
        threads_per_worker: int | None = None,
        trial_timeout: float | None = None,
        max_failures: int | None = 10,
        run_dir: str | Path | None = None,
        resume: bool = False,
        keep_models: str | int = 5,
        progress: bool | str = False,
        plots: bool = True,
        test_best: bool = True,
        callbacks: list[Callable[[Trial], None]] | None = None,
        finish_hooks: list[str] | None = None,
        device: str | None = None,
        precision: str | int | None = None,
        deterministic: bool | None = None,
        trials_per_gpu: int = 1,
    ):
        _check_limits(budget, workers, trial_timeout)
        _check_sizes(budget, workers, executor, scheduler, threads_per_worker)
        self.space, self.budget, self.seed = space, int(budget), int(seed)
        self.workers, self.executor_kind, self.scheduler = workers, executor, scheduler
        self.threads_per_worker = threads_per_worker
        # torch threads per task; an existing Dask scheduler's workers keep their own
        self._task_threads = None if executor == "dask" and scheduler else threads_per_worker
        # where trials run (None: nothing set, as before): checked before the run folder
        runtime: dict[str, Any] = {"device": device, "precision": precision, "deterministic": deterministic}
        self.devices = plan_study_devices(
            space, executor=executor, workers=workers, scheduler=scheduler, trials_per_gpu=trials_per_gpu, **runtime
        )
        self._task_runtime = task_runtime(self.devices, **runtime)
        self.trial_timeout = trial_timeout
        self.max_failures = max_failures
        self.keep_models = parse_keep(keep_models)
        self.progress = progress
        self.plots = plots
        # end-of-run hooks by name (run_folder.FINISH_HOOKS): the plots are one, attached
        # by the top package, so that the study itself draws nothing
        default_hooks = ["plot", "report"] if plots else []
        self.finish_hooks = default_hooks + [h for h in finish_hooks or [] if h not in default_hooks]
        self.test_best = test_best
        self.callbacks = list(callbacks or [])
        self.objective = objective
        self._fidelity_init()  # the space's fidelity: a multi-fidelity run (fidelity_loop.py)
        self._set_optimizer(optimizer, optimizer_options)
        self._init_bookkeeping()
        self.run_dir = Path(run_dir) if run_dir is not None else None
        if self.run_dir is not None:
            try:
                self._open_run_dir(resume)
            except BaseException:
                self.close()
                raise

    def _set_optimizer(self, optimizer: str | Optimizer, options: dict[str, Any] | None) -> None:
        """The optimizer: made from its name (with the study's seed and budget) or given."""
        self.optimizer_name = optimizer.name if isinstance(optimizer, Optimizer) else optimizer
        self.optimizer_options = dict(options or {})
        if isinstance(optimizer, Optimizer):
            self.optimizer = optimizer
            self.optimizer_options = {
                k: v for k, v in optimizer.options.items() if v != optimizer.option_defaults.get(k)
            }
        else:
            self.optimizer = make_optimizer(
                optimizer, self.space, seed=self.seed, budget=self._optimizer_budget(), **self.optimizer_options
            )

    def _init_bookkeeping(self) -> None:
        """The loop's records and counters, empty; what every task carries, worked out once."""
        space = self.space
        self.score_key = space.objective.get("score", "value")
        self.sign = -1.0 if space.direction == "maximize" else 1.0
        self.trials: dict[int, Trial] = {}
        self._by_key: dict[tuple | str, int] = {}  # dedup_key -> the first trial of it
        # counters kept as trials are added (_add_trial), never recounted per trial
        self._n_evaluations = 0
        self._n_repeats = 0
        self._seeds: dict[int, int] = {}  # trial number -> seed, from ask to finish
        self._seed_table = TrialSeeds(self.seed)
        # the space dict, its fingerprint and which keyword arguments a custom objective takes
        self._space_dict = space.to_dict()
        self._fingerprint = space.fingerprint()
        obj = self.objective
        self._objective_accepts = None if obj is None else (accepts(obj, "seed"), accepts(obj, "trial_dir"))
        self.wall_seconds = 0.0
        self.stop_reason: str | None = None
        self.journal = None
        self._retries: list[dict] = []
        # the run's leaderboard rewrites (RunFolder._rewrite_leaderboard_if_due)
        self._board_last = -math.inf  # time.monotonic() of the last rewrite
        self._board_cost = 0.0  # seconds the last rewrite took
        self._board_trials = 0  # trials it listed
        self._board_spent = 0.0  # seconds all rewrites took
        self._board_since = time.monotonic()  # when the study began
        self._with_model: set[int] = set()
        self._attempts: dict[int, int] = {}  # trial number -> attempt in flight
        self._started = time.time()
        self._state_pending = False  # a tell since the optimizer state was last journaled
        self._committed_at = -math.inf  # time.monotonic() of the journal's last commit
        self._last_trial_seconds = math.inf  # the last finished trial's seconds (inf: none yet)
        self._lock: Any = None  # the open driver.lock while we drive
        self.budget_extended_from: int | None = None  # a resume that raised the budget

    # ------------------------------------------------------------ counters
    @property
    def history(self) -> list[Trial]:
        return [self.trials[n] for n in sorted(self.trials)]

    @property
    def n_evaluations(self) -> int:
        return self._n_evaluations

    @property
    def n_repeats(self) -> int:
        return self._n_repeats

    def _add_trial(self, t: Trial) -> None:
        """Every trial enters ``self.trials`` here, so the counters stay exact."""
        old = self.trials.get(t.number)
        if old is not None:  # never happens in a run; keeps the counts right if it did
            if old.repeat_of is None:
                self._n_evaluations -= 1
            else:
                self._n_repeats -= 1
        self.trials[t.number] = t
        if t.repeat_of is None:
            self._n_evaluations += 1
        else:
            self._n_repeats += 1

    @property
    def best(self) -> Trial | None:
        ok = [t for t in self.trials.values() if t.status == "ok" and t.repeat_of is None and t.value is not None]
        if not ok:
            return None
        return min(ok, key=self._rank_key)

    def _rank_key(self, t: Trial) -> tuple:
        """The leaderboard's one sort (noise-aware BCR included), so best = its first row."""
        return trial_rank_key(t, self.space.objective, self.space.direction, self.score_key)

    @property
    def overhead_seconds(self) -> float:
        """Driver time not spent in the objective (serial executor: ask, tell, records)."""
        return self.wall_seconds - sum(t.seconds for t in self.trials.values() if t.repeat_of is None)

    # --------------------------------------------------------------- the loop
    def run(self) -> Trial | None:
        """Run until the optimizer finishes or the budget is spent; return the best trial."""
        from ..executors import make_executor

        t_start = time.perf_counter()
        worker_env, gpu_resource = None, False  # a GPU run's pinned workers (not in the driver)
        if self.devices is not None and self.executor_kind != "serial":
            worker_env, gpu_resource = self.devices.worker_env(), self.devices.gpu_resource
        ex = make_executor(
            self.executor_kind,
            self.workers,
            scheduler=self.scheduler,
            threads_per_worker=self.threads_per_worker,
            worker_env=worker_env,
            gpu_resource=gpu_resource,
        )
        bar = Progress.for_study(self)  # the bar, the trial lines and run.log (study/progress.py)
        if self.journal is not None:
            self.journal.batch(True)  # the loop's writes go in one transaction per wait
        in_flight: dict[int, Candidate] = {}
        held: dict[int, list[Candidate]] = {}  # original number -> repeats waiting for it
        self._consecutive_failures = 0
        try:
            if self.fidelity is not None:  # the scheduler's loop (study/fidelity_loop.py)
                self._fidelity_loop(ex, bar, in_flight)
                return self.best
            self._submit_retries(ex, in_flight)
            while True:
                self._fill(ex, in_flight, held)
                if ex.in_flight == 0:
                    if self.optimizer.finished or self.stop_reason or self.n_evaluations >= self.budget:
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
        except ExecutorLost as e:  # a Dask scheduler gone, no live worker: stop, resumable
            self._executor_lost(e, in_flight)
        finally:
            self._end_run(ex, bar, in_flight, t_start)
        return self.best

    def _executor_lost(self, e: ExecutorLost, in_flight: dict[int, Candidate]) -> None:
        """The run stops with one line; the trials in flight got no outcome, so they stay
        unfinished in the journal (``running``) and a resume runs them again, same seeds."""
        n = len(set(e.keys) | set(in_flight))
        again = f" and stay in the journal: resume with --resume {self.run_dir} to run them" if self.run_dir else ""
        self.stop_reason = f"{e}; {n} trial(s) in flight were not finished{again}"
        if self.journal is not None:
            self.journal.log("executor_lost", {"error": str(e), "in_flight": sorted(set(e.keys) | set(in_flight))})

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
        """
        assert self.journal is not None
        now = time.monotonic()
        if self._last_trial_seconds < COMMIT_CHEAP_SECONDS and now - self._committed_at < COMMIT_INTERVAL_SECONDS:
            return
        self._save_state()
        self.journal.flush()
        self._committed_at = now

    def _save_state(self) -> None:
        """The optimizer's state into the open batch, once per commit (not per tell)."""
        if self._state_pending and self.journal is not None:
            self.journal.record_state(self.optimizer.n_told, self.optimizer.state_dict())
            self._state_pending = False

    def _submit_retries(self, ex: Any, in_flight: dict[int, Candidate]) -> None:
        """Submit again the trials a resume found asked or running, with their own seeds."""
        for row in self._retries:
            cand = Candidate.from_dict(row["candidate"])
            self._seeds[cand.id] = row["seed"]
            self._submit(ex, cand, retry=row["attempts"] > 0, attempts=row["attempts"])
            in_flight[cand.id] = cand
        self._retries = []

    def _fill(self, ex: Any, in_flight: dict[int, Candidate], held: dict[int, list[Candidate]]) -> None:
        """Keep the workers busy, never over-asking; answer repeats from their first trial."""
        while ex.in_flight < ex.capacity and self.stop_reason is None:
            n_new = self.n_evaluations + len(in_flight)
            if n_new >= self.budget:
                break
            cands = self.optimizer.ask(min(ex.capacity - ex.in_flight, self.budget - n_new))
            if not cands:
                break
            for c in cands:  # every ask journaled before any submit: a lost executor loses none
                seed = self._seeds[c.id] = self.trial_seed(c.id)  # once per trial
                if self.journal:
                    self.journal.record_ask(c.id, c.to_dict(), config_key(c.params), seed)
            for c in cands:
                key = dedup_key(c.params)
                first = self._by_key.get(key)
                if first is None:
                    self._by_key[key] = c.id
                    self._submit(ex, c)
                    in_flight[c.id] = c
                elif first in in_flight:
                    held.setdefault(first, []).append(c)
                else:
                    self._finish_repeat(c, self.trials[first])

    def _collect(
        self, out: Any, in_flight: dict[int, Candidate], held: dict[int, list[Candidate]], bar: Progress | None
    ) -> None:
        """One outcome back from the executor: finish it, its repeats, the failure policy."""
        cand = in_flight.pop(out.key)
        trial = self._finish(cand, out)
        self._consecutive_failures = 0 if trial.status == "ok" else self._consecutive_failures + 1
        for rep in held.pop(cand.id, []):
            self._finish_repeat(rep, trial)
        if bar:
            bar.update(trial, in_flight)
        n = self._consecutive_failures
        if self.max_failures and n >= self.max_failures and self.stop_reason is None:
            self.stop_reason = (
                f"{n} trials in a row did not finish "
                f"ok (last: {trial.status}: "
                f"{(trial.reason or '').splitlines()[0][:200]})"
            )

    def _end_run(self, ex: Any, bar: Progress | None, in_flight: dict[int, Candidate], t_start: float) -> None:
        """However the loop ended: commit, shut down, then the end-of-run outputs and the lock.

        Interrupted (Ctrl-C, SIGTERM) it stops in bounded time: the final leaderboard is
        written, the finish hooks (the plots) are skipped with a line saying so. A lost
        lease (:mod:`vprsearch.journal.lease`) writes nothing more: the run is another's.
        """
        interrupted = isinstance(sys.exc_info()[1], KeyboardInterrupt)
        try:
            if self.journal is not None:
                self._save_state()
                self.journal.batch(False)  # commits what is pending: true facts, in order
        except BaseException:
            self._shut_down(ex, bar, t_start)
            self.close()
            if bar:
                bar.finish()  # the study's last line, then run.log closed
            raise
        self._shut_down(ex, bar, t_start)
        try:
            if self.journal is not None:
                if self.stop_reason:
                    self.journal.log("stop", {"reason": self.stop_reason})
                done = self.stop_reason is None and not in_flight
                if done and self.test_best:
                    self._evaluate_best_on_test()
                self.write_final_leaderboard(done, interrupted)  # bounded when interrupted
                self._run_finish_hooks(skip="the run was interrupted" if interrupted else None)
        finally:
            self.close()  # the run folder is free for the next driver
            if bar:
                bar.finish()  # the study's last line, then run.log closed: after the hooks' warnings

    def _shut_down(self, ex: Any, bar: Progress | None, t_start: float) -> None:
        """The executor and the optimizer's threads stopped, the wall time counted."""
        try:
            ex.shutdown()
        finally:
            self.optimizer.close()
            self.wall_seconds += time.perf_counter() - t_start
            if bar:
                bar.close()

    # --------------------------------------------------------------- a trial
    def _task(self, cand: Candidate) -> dict:
        trial_dir = None
        if self.run_dir is not None:
            trial_dir = os.path.join(self.run_dir, "trials", str(cand.id))  # str: no pathlib per trial
        return {
            "space": self._space_dict,
            "fingerprint": self._fingerprint,
            "run_seed": self.seed,
            "params": cand.params,
            "seed": self._seed(cand.id),
            "trial_dir": trial_dir,
            "run_dir": None if self.run_dir is None else str(self.run_dir),
            "objective": self.objective,
            "accepts": self._objective_accepts,
            "threads": self._task_threads,
            "runtime": self._task_runtime,
        }

    def _seed(self, number: int, done: bool = False) -> int:
        """Trial ``number``'s seed, computed once at its ask (``done``: forget it after)."""
        seed = self._seeds.pop(number, None) if done else self._seeds.get(number)
        return self.trial_seed(number) if seed is None else seed

    def trial_seed(self, number: int) -> int:
        """:func:`~vprsearch.study.seeds.trial_seed` of this run's seed, from a block table."""
        if self._seed_table.run_seed != self.seed:
            self._seed_table = TrialSeeds(self.seed)
        return self._seed_table(number)

    def _submit(self, ex: Any, cand: Candidate, retry: bool = False, attempts: int = 0) -> None:
        if self.journal:
            self.journal.record_start(cand.id, retry=retry)
        self._attempts[cand.id] = attempts + 1
        ex.submit(cand.id, execute_trial, self._task(cand), timeout=self.trial_timeout)

    def _finish(self, cand: Candidate, out: Any) -> Trial:
        trial = Trial(
            number=cand.id,
            params=cand.params,
            x=_floats(cand.x),
            seed=self._seed(cand.id, done=True),
            seconds=out.seconds,
            attempts=self._attempts.pop(cand.id, 1),
            worker=out.worker,
        )
        self._last_trial_seconds = out.seconds
        if out.status != "ok":
            trial.status, trial.reason = out.status, out.reason
        else:
            try:
                value, metrics = self._read(out.value)
                trial.metrics = metrics
                reported = metrics.get("seconds")
                if isinstance(reported, (int, float)) and math.isfinite(reported):
                    trial.seconds = float(reported)  # e.g. a replay's recorded time
                if value is None or not math.isfinite(value):
                    trial.status, trial.reason = "failed", f"score {self.score_key} is {value!r}"
                else:
                    trial.value, trial.loss = value, self.sign * value
            except _Failed as e:
                trial.status, trial.reason = "failed", str(e)
        self._record(cand, trial)
        self._prune_models(trial)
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
            x=_floats(cand.x),
            seed=self._seed(cand.id, done=True),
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
        self._add_trial(trial)
        self.optimizer.tell([Result(cand, trial.status, trial.loss if trial.status == "ok" else None)])
        if self.journal is not None:
            # record_finish reads these fields only; Trial.to_dict (a deep asdict) is slow
            # the state follows at the batch's commit (_commit_if_due), not per tell
            self.journal.record_finish({k: getattr(trial, k) for k in _FINISH_FIELDS}, None, self.optimizer.n_told)
            self._state_pending = True
            self._rewrite_leaderboard_if_due(trial.seconds)
        for cb in self.callbacks:
            cb(trial)

    def _read(self, out: Any) -> tuple[float | None, dict]:
        if isinstance(out, dict):
            if "__trial_failed__" in out:
                raise _Failed(out["__trial_failed__"])
            key = self.score_key if self.score_key in out else "value"
            if key not in out:
                raise _Failed(f"objective returned keys {sorted(out)[:12]} without the score {self.score_key!r}")
            v = out[key]
            return (None if v is None else float(v)), {k: v for k, v in out.items()}
        try:
            return float(out), {}
        except (TypeError, ValueError):
            raise _Failed(f"objective returned {type(out).__name__}, not a number or a dict") from None


def _check_limits(budget: Any, workers: Any, trial_timeout: float | None) -> None:
    """The study's counts and time-out, checked before anything is made."""
    for problem in (count_error("budget", budget, numpy_ints=True), count_error("workers", workers)):
        if problem:
            raise ValueError(problem)
    if trial_timeout is not None and trial_timeout <= 0:
        raise ValueError(f"trial_timeout must be > 0 seconds, got {trial_timeout!r}")


def _check_sizes(budget: int, workers: int, executor: str, scheduler: str | None, threads: int | None) -> None:
    """The upper bounds of :mod:`vprsearch.limits` on the counts, against this machine."""
    from ..limits import budget_problem, threads_problem, workers_problem

    problems = (
        budget_problem(int(budget)),
        workers_problem(workers, executor, scheduler),
        None if threads is None else threads_problem(threads),
    )
    for problem in problems:
        if problem:
            raise ValueError(problem)


class _Failed(VprsearchError):
    pass


# the Trial fields Journal.record_finish stores
_FINISH_FIELDS = ("number", "status", "value", "loss", "metrics", "seconds", "repeat_of", "reason", "worker")


def _floats(x: Any) -> list[float]:
    """A candidate's point as a list of Python floats (tolist: no per-item float())."""
    return x.tolist() if isinstance(x, np.ndarray) and x.dtype == np.float64 else [float(v) for v in x]
