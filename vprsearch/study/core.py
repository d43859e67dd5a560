"""The study: a driver composed of a run folder, a leaderboard and a loop.

:class:`Study` checks its settings, makes the optimizer, and composes the parts that do
the work, each made with what it needs (as Optuna composes a storage and a sampler):

* :class:`~vprsearch.study.records.TrialBook`, the trials, their counters and the best;
  :class:`~vprsearch.study.tasks.TrialTasks`, what a worker gets and how a score is read;
* :class:`~vprsearch.study.run_folder.RunFolder`, the run folder (lock, journal, resume
  checks, packed models, finish hooks), with a ``run_dir`` only;
* :class:`~vprsearch.study.board.RunBoard`, ``leaderboard.json``;
* the loop that drives asks and tells: :class:`~vprsearch.study.loop.PlainLoop`, or
  :class:`~vprsearch.study.fidelity_loop.FidelityLoop` when the space has a fidelity.

:meth:`Study.run` makes the executor and the progress display, runs the loop, and ends
the run however the loop ended (the last commit, the test report on the best trial, the
final leaderboard, the finish hooks, the lock released). The rules (numbers and seeds,
repeats, budget, failures, resume) are in the package docstring, :mod:`vprsearch.study`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..counts import count_error
from ..executors.base import ExecutorLost
from ..optimizers.base import Candidate, Optimizer, make_optimizer
from ..space.core import Space
from .board import RunBoard
from .devices import plan_study_devices, task_runtime
from .fidelity_loop import FidelityLoop, fidelity_spec, optimizer_budget
from .loop import PlainLoop
from .progress import Progress, ProgressLabel
from .records import EpochBudget, RunClock, RunSettings, TrialBook
from .resume import parse_keep
from .run_folder import RunFolder
from .tasks import TrialTasks
from .trial import Trial

if TYPE_CHECKING:
    from ..journal.core import Journal

__all__ = ["Study"]


class Study:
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
    (:func:`~vprsearch.study.hooks.register_finish_hook`), each called with the
    final leaderboard and the run folder.

    A study is composed of parts, each made with what it needs (module doc): ``book``
    (its trials), ``tasks`` (what a worker gets), ``folder`` (the run folder; None
    without a ``run_dir``), ``board`` (the leaderboard) and ``loop``, a
    :class:`~vprsearch.study.loop.PlainLoop` or, when the space has a fidelity, a
    :class:`~vprsearch.study.fidelity_loop.FidelityLoop`.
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
        # where trials run (None: nothing set, as before): checked before the run folder
        runtime: dict[str, Any] = {"device": device, "precision": precision, "deterministic": deterministic}
        self.devices = plan_study_devices(
            space, executor=executor, workers=workers, scheduler=scheduler, trials_per_gpu=trials_per_gpu, **runtime
        )
        self.trial_timeout = trial_timeout
        self.max_failures = max_failures
        self.keep_models = parse_keep(keep_models)
        self.progress = progress
        self.plots = plots
        # end-of-run hooks by name (hooks.FINISH_HOOKS): the plots are one, attached
        # by the top package, so that the study itself draws nothing
        default_hooks = ["plot", "report"] if plots else []
        self.finish_hooks = default_hooks + [h for h in finish_hooks or [] if h not in default_hooks]
        self.test_best = test_best
        self.callbacks = list(callbacks or [])
        self.objective = objective
        # the space's fidelity: a multi-fidelity run (fidelity_loop.py), checked before the optimizer
        self.fidelity = fidelity_spec(space, objective)
        self._set_optimizer(optimizer, optimizer_options)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self._shared_parts(task_runtime(self.devices, **runtime))
        self.budget_extended_from: int | None = None  # a resume that raised the budget
        self.folder: RunFolder | None = None
        if self.run_dir is None:
            self._compose(None)
        else:
            self._open(self.run_dir, resume)

    def _shared_parts(self, runtime: dict[str, Any] | None) -> None:
        """The settings, the trial book, the clock, the epochs and the tasks: what the
        parts share, made once the optimizer is (``runtime``: what each task carries)."""
        space = self.space
        self.score_key = space.objective.get("score", "value")
        self.sign = -1.0 if space.direction == "maximize" else 1.0
        self.settings = RunSettings(
            space,
            self.optimizer_name,
            self.optimizer_options,
            self.seed,
            self.budget,
            self.executor_kind,
            self.workers,
            self.devices,
        )
        self.book = TrialBook(space, self.score_key)
        self.clock = RunClock()
        self.epochs = None if self.fidelity is None else EpochBudget(self.budget * self.fidelity.max_epochs)
        self.tasks = TrialTasks(
            space,
            run_seed=self.seed,
            run_dir=self.run_dir,
            objective=self.objective,
            # torch threads per task; an existing Dask scheduler's workers keep their own
            threads=None if self.executor_kind == "dask" and self.scheduler else self.threads_per_worker,
            runtime=runtime,
        )

    def _open(self, run_dir: Path, resume: bool) -> None:
        """The run folder opened (or resumed: the loop restores its state from the journal,
        refusing one it cannot load, before anything is written), then the parts over it;
        on any failure the folder is released again."""
        self.folder = RunFolder(
            run_dir,
            self.settings,
            self.book,
            keep_models=self.keep_models,
            finish_hooks=self.finish_hooks,
            objective=self.objective,
        )
        try:
            self._compose(self.folder.open(resume))
            if resume:
                self.loop.restore(self.folder.budget_from)
                self.board.resumed()
                self.folder.resumed()
                self.budget_extended_from = self.folder.budget_from
        except BaseException:
            self.close()
            raise

    def _compose(self, journal: Journal | None) -> None:
        """The leaderboard and the loop over ``journal`` (None without a run folder)."""
        self.journal = journal
        self.board = RunBoard(
            self.settings,
            self.book,
            self.clock,
            run_dir=self.run_dir,
            journal=journal,
            fidelity=self.fidelity,
            epochs=self.epochs,
        )
        parts: dict[str, Any] = {
            "budget": self.budget,
            "book": self.book,
            "tasks": self.tasks,
            "board": self.board,
            "folder": self.folder,
            "journal": journal,
            "callbacks": self.callbacks,
            "sign": self.sign,
            "max_failures": self.max_failures,
            "trial_timeout": self.trial_timeout,
        }
        self.loop: PlainLoop | FidelityLoop
        if self.fidelity is None or self.epochs is None:
            self.loop = PlainLoop(self.optimizer, optimizer_name=self.optimizer_name, **parts)
        else:
            self.loop = FidelityLoop(self.fidelity, self.epochs, self.optimizer, keep_models=self.keep_models, **parts)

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
            budget = optimizer_budget(self.budget, self.fidelity)
            self.optimizer = make_optimizer(
                optimizer, self.space, seed=self.seed, budget=budget, **self.optimizer_options
            )

    # ------------------------------------------------------------ its record
    @property
    def trials(self) -> dict[int, Trial]:
        """The trials told so far, by number."""
        return self.book.trials

    @property
    def history(self) -> list[Trial]:
        """The trials in number order."""
        return self.book.history

    @property
    def n_evaluations(self) -> int:
        """Trials evaluated (repeats not counted)."""
        return self.book.n_evaluations

    @property
    def n_repeats(self) -> int:
        """Trials answered from an earlier trial of the same configuration."""
        return self.book.n_repeats

    @property
    def best(self) -> Trial | None:
        """The best trial, ranked by the leaderboard's own sort (None: no trial ok)."""
        return self.book.best

    @property
    def stop_reason(self) -> str | None:
        """Why the run stopped before its end (None: it did not)."""
        return self.loop.stop_reason

    @property
    def wall_seconds(self) -> float:
        """Wall seconds the study's runs took."""
        return self.clock.wall_seconds

    @property
    def overhead_seconds(self) -> float:
        """Driver time not spent in the objective (serial executor: ask, tell, records)."""
        return self.wall_seconds - sum(t.seconds for t in self.trials.values() if t.repeat_of is None)

    def trial_seed(self, number: int) -> int:
        """:func:`~vprsearch.study.seeds.trial_seed` of this run's seed (trial ``number``'s seed)."""
        return self.tasks.trial_seed(number)

    def leaderboard(self, finished: bool = False) -> dict:
        """The leaderboard dict, derived from the journal (or memory without a run dir)."""
        return self.board.leaderboard(finished=finished)

    def close(self) -> None:
        """Release the run folder (its lock); the journal stays open for reading. Safe twice."""
        if self.folder is not None:
            self.folder.close()

    # --------------------------------------------------------------- the run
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
        bar = self._make_progress()  # the bar, the trial lines and run.log (study/progress.py)
        if self.journal is not None:
            self.journal.batch(True)  # the loop's writes go in one transaction per wait
        in_flight: dict[int, Any] = {}
        try:
            self.loop.run(ex, bar, in_flight)
        except ExecutorLost as e:  # a Dask scheduler gone, no live worker: stop, resumable
            self._executor_lost(e, in_flight)
        finally:
            self._end_run(ex, bar, in_flight, t_start)
        return self.best

    def _make_progress(self) -> Progress | None:
        """The run's progress display and log lines (None when nothing would see them)."""
        label = ProgressLabel(
            self.space, self.optimizer_name, self.seed, self.budget, self.score_key, self.run_dir, self.progress
        )
        return Progress.for_run(label, self.book, self.epochs)

    def _executor_lost(self, e: ExecutorLost, in_flight: dict[int, Candidate]) -> None:
        """The run stops with one line; the trials in flight got no outcome, so they stay
        unfinished in the journal (``running``) and a resume runs them again, same seeds."""
        n = len(set(e.keys) | set(in_flight))
        again = f" and stay in the journal: resume with --resume {self.run_dir} to run them" if self.run_dir else ""
        self.loop.stop_reason = f"{e}; {n} trial(s) in flight were not finished{again}"
        if self.journal is not None:
            self.journal.log("executor_lost", {"error": str(e), "in_flight": sorted(set(e.keys) | set(in_flight))})

    def _end_run(self, ex: Any, bar: Progress | None, in_flight: dict, t_start: float) -> None:
        """However the loop ended: commit, shut down, then the end-of-run outputs and the lock.

        Interrupted (Ctrl-C, SIGTERM) it stops in bounded time: the final leaderboard is
        written, the finish hooks (the plots) are skipped with a line saying so. A lost
        lease (:mod:`vprsearch.journal.lease`) writes nothing more: the run is another's.
        """
        interrupted = isinstance(sys.exc_info()[1], KeyboardInterrupt)
        try:
            self.loop.finish_journal()  # commits what is pending: true facts, in order
        except BaseException:
            self._shut_down(ex, bar, t_start)
            self.close()
            if bar:
                bar.finish(self.stop_reason)  # the study's last line, then run.log closed
            raise
        self._shut_down(ex, bar, t_start)
        try:
            if self.folder is not None and self.journal is not None:
                if self.stop_reason:
                    self.journal.log("stop", {"reason": self.stop_reason})
                done = self.stop_reason is None and not in_flight
                if done and self.test_best:
                    self.folder.evaluate_best_on_test()
                self.board.write_final(done, interrupted)  # bounded when interrupted
                self.folder.run_finish_hooks(skip="the run was interrupted" if interrupted else None)
        finally:
            self.close()  # the run folder is free for the next driver
            if bar:
                bar.finish(self.stop_reason)  # the study's last line, then run.log closed: after the hooks' warnings

    def _shut_down(self, ex: Any, bar: Progress | None, t_start: float) -> None:
        """The executor and the optimizer's threads stopped, the wall time counted."""
        try:
            ex.shutdown()
        finally:
            self.optimizer.close()
            self.clock.wall_seconds += time.perf_counter() - t_start
            if bar:
                bar.close()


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
