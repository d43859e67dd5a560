"""The study driver: optimizer <-> executor <-> journal; budget, seeds, failures, resume.

One driver process owns the optimizer, the journal and the leaderboard; trials
run on an executor (``serial``, ``process`` or ``dask``). The framework minimises
``loss``; for a ``maximize`` objective ``loss = -value``.

* **Numbers and seeds.** A trial's number is the optimizer's candidate id (ask
  order, from 0), so a resumed optimizer asks the same numbers again; its seed
  derives from (run seed, number).
* **Repeats.** Identical decoded configurations are evaluated once: a repeat is
  answered from the first trial's result, recorded as a repeat, costs no compute
  and does not count as a new evaluation (the optimizer still spent an ask).
* **Budget.** At most ``budget`` new evaluations. The optimizer gets the same
  budget for its asks, plus one ask back for every repeat (up to 5x the budget in
  all), so repeats are free and never shorten a run.
* **Failures.** An exception, a non-finite score, a time-out or a dead worker is a
  trial with that status and reason; the optimizer is told per its own policy and
  the study goes on. ``max_failures`` consecutive non-ok trials stop it.
* **Journal and resume.** With a ``run_dir`` every ask, start, finish and the
  optimizer's ``state_dict`` after each tell go to ``journal.sqlite``.
  ``resume=True`` reloads the optimizer state, re-runs trials that had started but
  not finished (same parameters, same seed) and loses nothing that finished. The
  journal keeps the space's parameter order and :func:`run_space` gives back exactly
  the space a run started with (the order maps cube dimensions to parameters). A
  resume may raise the budget (never lower it).
* **One driver per run folder.** The driver holds an exclusive ``flock`` on
  ``<run_dir>/driver.lock`` (which holds its pid) from the moment it opens the
  folder until :meth:`Study.run` ends; a second driver is refused with that pid.
"""
from __future__ import annotations

import datetime as _dt
import fcntl
import inspect
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .errors import TrialFailed, VprsearchError
from .objectives import best_trial_hook, default_objective
from .optimizers.base import Candidate, Optimizer, Result, make_optimizer, seed_sequence
from .space import Space
from .status import TrialStatus

__all__ = ["Trial", "Study", "StudyError", "trial_seed", "config_key", "TrialFailed",
           "execute_trial", "default_objective", "default_run_dir", "run_space", "LOCK_FILE"]

LOCK_FILE = "driver.lock"


class StudyError(RuntimeError, VprsearchError):
    """A study that cannot start, resume or go on (the message says why)."""


_M32 = 0xFFFFFFFF
# numpy's SeedSequence (numpy/random/bit_generator.pyx): hashmix(value) xors value
# with a running multiplier h, steps h *= MULT_A, multiplies, folds the high half.
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43b0d7e5, 0x931e8875, 0x8b51f9dd, 0x58f38ded
_MIX_L, _MIX_R = 0xca01f9dd, 0x4973f715


def _hash_steps() -> tuple[list[tuple[int, int]], list[tuple[int, int, int, int]]]:
    """The data-independent part of mix_entropy on a pool of 4 words, precomputed.

    h follows the same sequence whatever the entropy, so each hashmix is (xor x,
    times m): 4 to fill the pool, then 12 to mix word src into word dst.
    """
    h, hm = _INIT_A, []
    for _ in range(16):
        x = h
        h = (h * _MULT_A) & _M32
        hm.append((x, h))
    mix = [(src, dst) for src in range(4) for dst in range(4) if src != dst]
    return hm[:4], [(src, dst, *hm[4 + i]) for i, (src, dst) in enumerate(mix)]


_FILL, _MIX = _hash_steps()
_GEN_MULT = (_INIT_B * _MULT_B) & _M32   # generate_state's multiplier for word 0


def trial_seed(run_seed: int, number: int) -> int:
    """The seed of trial ``number`` of a run: a 31-bit integer from (run seed, number).

    Defined as the first uint32 of ``SeedSequence([run_seed, 1, number])``, shifted
    right by one. For seeds and numbers below 2^32 (one entropy word each) that hash
    is computed here in plain integers: numpy's object costs ~10 us per call and the
    driver needs one per trial. Other values go through numpy itself.
    """
    run_seed, number = int(run_seed), int(number)
    if not (0 <= run_seed <= _M32 and 0 <= number <= _M32):
        return int(seed_sequence(run_seed, 1, number).generate_state(1, dtype=np.uint32)[0] >> 1)
    pool = [run_seed, 1, number, 0]          # the entropy, padded with 0 to the pool size
    for i, (x, m) in enumerate(_FILL):
        v = ((pool[i] ^ x) * m) & _M32
        pool[i] = v ^ (v >> 16)
    for src, dst, x, m in _MIX:              # mix(pool[dst], hashmix(pool[src]))
        v = ((pool[src] ^ x) * m) & _M32
        r = (_MIX_L * pool[dst] - _MIX_R * (v ^ (v >> 16))) & _M32
        pool[dst] = r ^ (r >> 16)
    v = ((pool[0] ^ _INIT_B) * _GEN_MULT) & _M32   # generate_state(1)
    return (v ^ (v >> 16)) >> 1


def config_key(params: dict[str, Any]) -> str:
    """Canonical JSON of a decoded configuration (the de-duplication key)."""
    return json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)


def run_space(run_dir: str | Path, meta: dict[str, Any]) -> Space:
    """The space a run started with, parameter order included, from its journal ``meta``.

    Journals keep the order in ``param_order``. Older ones stored the space with
    sorted keys; there ``space.yaml`` (written in the run's own order) gives it.
    Raises :class:`StudyError` when the order cannot be recovered.
    """
    run_dir = Path(run_dir)
    try:
        space = Space.from_dict(meta["space"], source=str(run_dir / "space.yaml"))
        order = meta.get("param_order")
        if order is None:
            import yaml   # a journal from before param_order: space.yaml has the order

            order = list(yaml.safe_load((run_dir / "space.yaml").read_text())["params"])
        return space.reordered(order)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise StudyError(f"cannot resume {run_dir}: the space it started with cannot be "
                         f"recovered from its journal ({type(e).__name__}: {e})") from None


def default_run_dir(space: Space, optimizer: str, seed: int, root: str | Path = "runs") -> Path:
    """``runs/<space>-<optimizer>-s<seed>-<YYYYmmdd-HHMMSS>``."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path(root) / f"{space.name}-{optimizer.replace(':', '_')}-s{seed}-{stamp}"


@dataclass
class Trial:
    """One evaluated (or repeated) configuration."""
    number: int
    params: dict[str, Any]
    x: list[float]
    seed: int
    status: str = TrialStatus.OK.value   # a vprsearch.status.FINISHED value
    value: float | None = None       # the score, in the objective's own direction
    loss: float | None = None        # what the optimizer minimises
    metrics: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0             # compute seconds (0 for a repeat)
    repeat_of: int | None = None     # number of the trial this one repeats
    reason: str | None = None        # why a trial failed
    attempts: int = 1
    worker: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------- worker side
# key -> (objective, accepts seed, accepts trial_dir): built and inspected once per process
_WORKER_OBJECTIVES: dict[str, tuple[Callable, bool, bool]] = {}


def _accepts(fn: Callable, name: str) -> bool:
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind == p.VAR_KEYWORD for p in params.values())


def execute_trial(task: dict) -> Any:
    """Run one trial (in a worker process, a Dask worker or the driver).

    ``task``: ``space`` (resolved dict), ``run_seed``, ``params``, ``seed``,
    ``trial_dir``, ``run_dir`` and ``objective`` (a picklable callable, or None for
    the space's own objective, built once per process). Optional, from the driver,
    so that nothing is re-parsed per trial: ``fingerprint`` (of ``space``) and
    ``accepts`` (whether ``objective`` takes ``seed`` and ``trial_dir``); ``threads``,
    the torch threads of this trial (the study's ``threads_per_worker``; None: the
    worker's ``VPRSEARCH_THREADS``, which the process and Dask executors set when
    they start a worker, or the user's own), applied once the objective is built.
    """
    fn = task.get("objective")
    if fn is None:
        space = None
        fp = task.get("fingerprint")
        if fp is None:
            space = Space.from_dict(task["space"], source="<run space>")
            fp = space.fingerprint()
        key = f"{fp}:{task['run_seed']}:{task.get('run_dir')}"
        if key not in _WORKER_OBJECTIVES:
            if space is None:
                space = Space.from_dict(task["space"], source="<run space>")
            obj = default_objective(space, task["run_seed"], task.get("run_dir"))
            _WORKER_OBJECTIVES[key] = (obj, _accepts(obj, "seed"), _accepts(obj, "trial_dir"))
        fn, takes_seed, takes_dir = _WORKER_OBJECTIVES[key]
    elif task.get("accepts") is not None:
        takes_seed, takes_dir = task["accepts"]
    else:
        takes_seed, takes_dir = _accepts(fn, "seed"), _accepts(fn, "trial_dir")
    threads = task.get("threads") or os.environ.get("VPRSEARCH_THREADS")
    if threads and "torch" in sys.modules:   # loaded by now when the objective uses it
        sys.modules["torch"].set_num_threads(int(threads))
    kwargs: dict[str, Any] = {}
    if takes_seed:
        kwargs["seed"] = task["seed"]
    if task.get("trial_dir") and takes_dir:
        kwargs["trial_dir"] = task["trial_dir"]
    try:
        return fn(task["params"], **kwargs)
    except TrialFailed as e:
        return {"__trial_failed__": str(e)}


# ------------------------------------------------------------------ driver
class Study:
    """Drive an optimizer against an objective for a budget of evaluations.

    ``objective(params[, seed][, trial_dir]) -> float | dict``: a float is the score;
    a dict holds the space's score key (e.g. ``"bcr"``) or ``"value"`` and any other
    metrics; ``metrics["seconds"]``, when given, is the trial's compute time (replays
    use it). Default: the space's own objective. With ``executor="process"`` or
    ``"dask"`` a custom objective must be picklable (a module-level function).
    ``threads_per_worker``: torch threads per trial, passed with each task (nothing
    is left in the process environment); None: the executor's default. An existing
    Dask scheduler's workers keep their own.
    """

    def __init__(self, space: Space, optimizer: str | Optimizer = "roa", *, budget: int,
                 seed: int = 0, objective: Callable | None = None,
                 optimizer_options: dict[str, Any] | None = None, workers: int = 1,
                 executor: str = "serial", scheduler: str | None = None,
                 threads_per_worker: int | None = None, trial_timeout: float | None = None,
                 max_failures: int | None = 10, run_dir: str | Path | None = None,
                 resume: bool = False, keep_models: str | int = 5, progress: bool = False,
                 plots: bool = True, test_best: bool = True,
                 callbacks: list[Callable[[Trial], None]] | None = None):
        if not isinstance(budget, (int, np.integer)) or budget < 1:
            raise ValueError(f"budget must be an integer >= 1, got {budget!r}")
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if trial_timeout is not None and trial_timeout <= 0:
            raise ValueError(f"trial_timeout must be > 0 seconds, got {trial_timeout!r}")
        self.space = space
        self.budget = int(budget)
        self.seed = int(seed)
        self.workers = workers
        self.executor_kind = executor
        self.scheduler = scheduler
        self.threads_per_worker = threads_per_worker
        # torch threads each task carries; an existing Dask scheduler's workers keep
        # their own (threads_per_worker applies to the private cluster only)
        self._task_threads = None if executor == "dask" and scheduler else threads_per_worker
        self.trial_timeout = trial_timeout
        self.max_failures = max_failures
        self.keep_models = _parse_keep(keep_models)
        self.progress = progress
        self.plots = plots
        self.test_best = test_best
        self.callbacks = list(callbacks or [])
        self.objective = objective
        self.optimizer_name = optimizer.name if isinstance(optimizer, Optimizer) else optimizer
        self.optimizer_options = dict(optimizer_options or {})
        if isinstance(optimizer, Optimizer):
            self.optimizer = optimizer
            self.optimizer_options = {k: v for k, v in optimizer.options.items()
                                      if v != optimizer.option_defaults.get(k)}
        else:
            self.optimizer = make_optimizer(optimizer, space, seed=self.seed, budget=self.budget,
                                            **self.optimizer_options)
        self.score_key = space.objective.get("score", "value")
        self.sign = -1.0 if space.direction == "maximize" else 1.0
        self.trials: dict[int, Trial] = {}
        self._by_key: dict[str, int] = {}
        # counters kept as trials are added (_add_trial), never recounted per trial
        self._n_evaluations = 0
        self._n_repeats = 0
        self._seeds: dict[int, int] = {}          # trial number -> seed, from ask to finish
        # what every task carries, worked out once: the space dict, its fingerprint and
        # which keyword arguments a custom objective takes
        self._space_dict = space.to_dict()
        self._fingerprint = space.fingerprint()
        self._objective_accepts = None if objective is None else (
            _accepts(objective, "seed"), _accepts(objective, "trial_dir"))
        self.wall_seconds = 0.0
        self.stop_reason: str | None = None
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.journal = None
        self._retries: list[dict] = []
        self._last_board = 0.0
        self._board_interval = 1.0
        self._board_cost = 0.0                    # seconds the last leaderboard rewrite took
        self._with_model: set[int] = set()
        self._attempts: dict[int, int] = {}       # trial number -> attempt in flight
        self._started = time.time()
        self._lock: Any = None                    # the open driver.lock while we drive
        self.budget_extended_from: int | None = None   # a resume that raised the budget
        if self.run_dir is not None:
            try:
                self._open_run_dir(resume)
            except BaseException:
                self.close()
                raise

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
        if old is not None:   # never happens in a run; keeps the counts right if it did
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
        ok = [t for t in self.trials.values()
              if t.status == "ok" and t.repeat_of is None and t.value is not None]
        if not ok:
            return None
        return min(ok, key=self._rank_key)

    def _rank_key(self, t: Trial) -> tuple:
        """The leaderboard's one sort (noise-aware BCR included), so best = its first row."""
        from .leaderboard import rank_key

        tb = self.space.objective.get("tiebreak")
        return rank_key(t.value, t.metrics.get(tb), t.number, t.metrics, score=self.score_key,
                        direction=self.space.direction, tiebreak=tb)

    @property
    def overhead_seconds(self) -> float:
        """Driver time not spent in the objective (serial executor: ask, tell, records)."""
        return self.wall_seconds - sum(t.seconds for t in self.trials.values() if t.repeat_of is None)

    # ------------------------------------------------------------ run folder
    def _meta(self) -> dict:
        return {"space": self.space.to_dict(), "fingerprint": self.space.fingerprint(),
                "space_file": self.space.source, "optimizer": self.optimizer_name,
                "param_order": self.space.names,
                "optimizer_options": self.optimizer_options, "seed": self.seed,
                "budget": self.budget, "executor": self.executor_kind, "workers": self.workers,
                "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds")}

    def _open_run_dir(self, resume: bool) -> None:
        from .journal import Journal

        jpath = self.run_dir / "journal.sqlite"
        if jpath.exists() and not resume:
            raise StudyError(f"run folder {self.run_dir} already holds a run; resume it with "
                             f"--resume {self.run_dir} or choose another --run-dir")
        if resume and not jpath.exists():
            raise StudyError(f"{self.run_dir}: no journal.sqlite to resume")
        if resume:   # validated read-only before anything is written
            from .journal import JournalError, read_meta

            try:
                meta = read_meta(jpath)
            except JournalError as e:
                raise StudyError(str(e)) from None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._acquire_lock()
        self.journal = Journal(jpath, create=not resume)
        if not resume:
            self.journal.set_meta(**self._meta())
            (self.run_dir / "space.yaml").write_text(self.space.to_yaml())
            return
        saved = run_space(self.run_dir, meta)
        if saved.fingerprint() != self.space.fingerprint():
            diff = "; ".join(saved.differences(self.space)[:8])
            raise StudyError(f"cannot resume {self.run_dir}: the space changed since the run "
                             f"started ({diff})")
        for k, mine in (("optimizer", self.optimizer_name), ("seed", self.seed)):
            if meta.get(k) != mine:
                raise StudyError(f"cannot resume {self.run_dir}: it was started with {k}="
                                 f"{meta.get(k)!r}, not {mine!r}")
        if self.budget < meta["budget"]:
            raise StudyError(f"cannot resume {self.run_dir} with budget {self.budget}: it was "
                             f"started with budget {meta['budget']} (a resume can only raise it)")
        self._restore()
        if self.budget > meta["budget"]:
            # the restored optimizer carries the old budget (plus asks given back for
            # repeats): raise it by the same amount the run's budget goes up
            if self.optimizer.budget is not None:
                self.optimizer.budget += self.budget - meta["budget"]
            self.budget_extended_from = meta["budget"]
            self.journal.set_meta(budget=self.budget)
            self.journal.log("budget", {"from": meta["budget"], "to": self.budget})

    def _acquire_lock(self) -> None:
        """Take ``driver.lock`` (exclusive, non-blocking) and write our pid into it.

        The file is opened without truncating it, so a refused driver can still read
        the pid of the one that holds it; the kernel drops the lock when we exit,
        however we exit.
        """
        path = self.run_dir / LOCK_FILE
        f = open(os.open(path, os.O_RDWR | os.O_CREAT, 0o644), "r+", encoding="ascii")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = f.read().strip() or "unknown"
            f.close()
            raise StudyError(f"run folder {self.run_dir} is in use by another vprsearch driver "
                             f"(pid {holder}); wait for it to end or stop it, then resume with "
                             f"--resume {self.run_dir}") from None
        f.truncate(0)
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._lock = f

    def close(self) -> None:
        """Release the run folder (its lock); the journal stays open for reading. Safe twice."""
        if self._lock is not None:
            self._lock.close()   # closing the file releases the flock
            self._lock = None

    def _restore(self) -> None:
        state = self.journal.latest_state()
        next_id = 0
        if state is not None:
            self.optimizer.load_state_dict(state[1])
            next_id = state[1]["next_id"]
        self.journal.forget_unfinished_after(next_id)
        for row in self.journal.trials():
            t = Trial(number=row["number"], params=row["params"], x=row["x"], seed=row["seed"],
                      status=row["status"], value=row["value"], loss=row["loss"],
                      metrics=row["metrics"], seconds=row["seconds"] or 0.0,
                      repeat_of=row["repeat_of"], reason=row["reason"],
                      attempts=row["attempts"], worker=row["worker"])
            if row["status"] in ("asked", "running"):
                self._retries.append(row)   # told to nobody yet: run it again, same seed
                continue
            self._add_trial(t)
            if t.repeat_of is None:
                self._by_key.setdefault(row["config_key"], t.number)
            if (self.run_dir / "trials" / str(t.number) / "model.vprs").exists():
                self._with_model.add(t.number)
        self.journal.log("resume", {"retries": [r["number"] for r in self._retries],
                                    "next_id": next_id})

    # --------------------------------------------------------------- the loop
    def run(self) -> Trial | None:
        """Run until the optimizer finishes or the budget is spent; return the best trial."""
        from .executors import make_executor

        t_start = time.perf_counter()
        ex = make_executor(self.executor_kind, self.workers, scheduler=self.scheduler,
                           threads_per_worker=self.threads_per_worker)
        bar = _Progress(self) if self.progress else None
        if self.journal is not None:
            self.journal.batch(True)   # the loop's writes go in one transaction per wait
        in_flight: dict[int, Candidate] = {}
        held: dict[int, list[Candidate]] = {}     # original number -> repeats waiting for it
        consecutive_failures = 0
        try:
            for row in self._retries:
                cand = Candidate.from_dict(row["candidate"])
                self._seeds[cand.id] = row["seed"]
                self._submit(ex, cand, retry=row["attempts"] > 0, attempts=row["attempts"])
                in_flight[cand.id] = cand
            self._retries = []
            while True:
                # keep the workers busy, never over-asking
                while ex.in_flight < ex.capacity and self.stop_reason is None:
                    n_new = self.n_evaluations + len(in_flight)
                    if n_new >= self.budget:
                        break
                    cands = self.optimizer.ask(min(ex.capacity - ex.in_flight, self.budget - n_new))
                    if not cands:
                        break
                    for c in cands:
                        key = config_key(c.params)
                        seed = self._seeds[c.id] = trial_seed(self.seed, c.id)   # once per trial
                        if self.journal:
                            self.journal.record_ask(c.id, c.to_dict(), key, seed)
                        first = self._by_key.get(key)
                        if first is None:
                            self._by_key[key] = c.id
                            self._submit(ex, c)
                            in_flight[c.id] = c
                        elif first in in_flight:
                            held.setdefault(first, []).append(c)
                        else:
                            self._finish_repeat(c, self.trials[first])
                if ex.in_flight == 0:
                    if self.optimizer.finished or self.stop_reason or \
                            self.n_evaluations >= self.budget:
                        break
                    raise StudyError(f"optimizer {self.optimizer_name!r} asks nothing and is not "
                                     f"finished, with no trial in flight to wait for")
                if self.journal is not None:
                    # one transaction for everything since the last wait (finishes, asks,
                    # starts), committed before waiting: a kill loses at most what is in flight
                    self.journal.flush()
                for out in ex.wait(timeout=0.5):
                    cand = in_flight.pop(out.key)
                    trial = self._finish(cand, out)
                    consecutive_failures = 0 if trial.status == "ok" else consecutive_failures + 1
                    for rep in held.pop(cand.id, []):
                        self._finish_repeat(rep, trial)
                    if bar:
                        bar.update(trial, len(in_flight))
                    if (self.max_failures and consecutive_failures >= self.max_failures
                            and self.stop_reason is None):
                        self.stop_reason = (f"{consecutive_failures} trials in a row did not finish "
                                            f"ok (last: {trial.status}: "
                                            f"{(trial.reason or '').splitlines()[0][:200]})")
                if bar:
                    bar.refresh(len(in_flight))
        finally:
            if self.journal is not None:
                self.journal.batch(False)   # commits what is pending: true facts, in order
            ex.shutdown()
            self.optimizer.close()
            self.wall_seconds += time.perf_counter() - t_start
            if bar:
                bar.close()
            try:
                if self.journal is not None:
                    if self.stop_reason:
                        self.journal.log("stop", {"reason": self.stop_reason})
                    done = self.stop_reason is None and not in_flight
                    if done and self.test_best:
                        self._evaluate_best_on_test()
                    self.write_leaderboard(finished=done)
                    if self.plots:
                        self._write_plots()
            finally:
                self.close()   # the run folder is free for the next driver
        return self.best

    def _evaluate_best_on_test(self) -> None:
        """The objective's report on the best trial, once (model spaces: the test split).

        The objective kind provides it (:func:`vprsearch.objectives.best_trial_hook`),
        so the study never imports an objective itself.
        """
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

    def _task(self, cand: Candidate) -> dict:
        trial_dir = None
        if self.run_dir is not None:
            trial_dir = str(self.run_dir / "trials" / str(cand.id))
        return {"space": self._space_dict, "fingerprint": self._fingerprint,
                "run_seed": self.seed, "params": cand.params, "seed": self._seed(cand.id),
                "trial_dir": trial_dir, "run_dir": None if self.run_dir is None else str(self.run_dir),
                "objective": self.objective, "accepts": self._objective_accepts,
                "threads": self._task_threads}

    def _seed(self, number: int, done: bool = False) -> int:
        """Trial ``number``'s seed, computed once at its ask (``done``: forget it after)."""
        seed = self._seeds.pop(number, None) if done else self._seeds.get(number)
        return trial_seed(self.seed, number) if seed is None else seed

    def _submit(self, ex: Any, cand: Candidate, retry: bool = False, attempts: int = 0) -> None:
        if self.journal:
            self.journal.record_start(cand.id, retry=retry)
        self._attempts[cand.id] = attempts + 1
        ex.submit(cand.id, execute_trial, self._task(cand), timeout=self.trial_timeout)

    def _finish(self, cand: Candidate, out: Any) -> Trial:
        trial = Trial(number=cand.id, params=cand.params, x=_floats(cand.x),
                      seed=self._seed(cand.id, done=True), seconds=out.seconds,
                      attempts=self._attempts.pop(cand.id, 1), worker=out.worker)
        if out.status != "ok":
            trial.status, trial.reason = out.status, out.reason
        else:
            try:
                value, metrics = self._read(out.value)
                trial.metrics = metrics
                reported = metrics.get("seconds")
                if isinstance(reported, (int, float)) and math.isfinite(reported):
                    trial.seconds = float(reported)   # e.g. a replay's recorded time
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
        trial = Trial(number=cand.id, params=cand.params, x=_floats(cand.x),
                      seed=self._seed(cand.id, done=True), status=first.status, value=first.value,
                      loss=first.loss, metrics={}, seconds=0.0, repeat_of=first.number,
                      reason=first.reason, attempts=0)
        self._record(cand, trial)

    def _record(self, cand: Candidate, trial: Trial) -> None:
        self._add_trial(trial)
        self.optimizer.tell([Result(cand, trial.status,
                                    trial.loss if trial.status == "ok" else None)])
        if self.journal is not None:
            # record_finish reads these fields only; Trial.to_dict (a deep asdict) is slow
            self.journal.record_finish(
                {k: getattr(trial, k) for k in _FINISH_FIELDS}, self.optimizer.state_dict(),
                self.optimizer.n_told)
            now = time.monotonic()
            # A rewrite reads every trial (O(trials)), so it may cost at most ~10 % of
            # the run: after a trial that took >= max(1 s, 10x the last rewrite), else
            # at most once per interval (>= 10x the cost of one rewrite).
            if (now - self._last_board >= self._board_interval
                    or trial.seconds >= max(1.0, 10 * self._board_cost)):
                self.write_leaderboard()
                self._last_board = time.monotonic()
                self._board_cost = self._last_board - now
                self._board_interval = max(1.0, 10 * self._board_cost)
        for cb in self.callbacks:
            cb(trial)

    def _read(self, out: Any) -> tuple[float | None, dict]:
        if isinstance(out, dict):
            if "__trial_failed__" in out:
                raise _Failed(out["__trial_failed__"])
            key = self.score_key if self.score_key in out else "value"
            if key not in out:
                raise _Failed(f"objective returned keys {sorted(out)[:12]} without the score "
                              f"{self.score_key!r}")
            v = out[key]
            return (None if v is None else float(v)), {k: v for k, v in out.items()}
        try:
            return float(out), {}
        except (TypeError, ValueError):
            raise _Failed(f"objective returned {type(out).__name__}, not a number or a dict") from None

    # ------------------------------------------------------------- outputs
    def _prune_models(self, trial: Trial) -> None:
        """Keep the packed models of the best ``keep_models`` trials (``--keep-models``)."""
        if self.run_dir is None or self.keep_models is None:
            return
        if (self.run_dir / "trials" / str(trial.number) / "model.vprs").exists():
            self._with_model.add(trial.number)
        if len(self._with_model) <= self.keep_models:
            return
        ranked = sorted((self.trials[n] for n in self._with_model),
                        key=lambda t: (0, self._rank_key(t)) if t.status == "ok" and t.value is not None
                        else (1, (t.number,)))
        for t in ranked[self.keep_models:]:
            f = self.run_dir / "trials" / str(t.number) / "model.vprs"
            f.unlink(missing_ok=True)
            self._with_model.discard(t.number)

    def leaderboard(self, finished: bool = False) -> dict:
        """The leaderboard dict, derived from the journal (or memory without a run dir)."""
        from .leaderboard import build_leaderboard

        if self.journal is not None:
            rows = self.journal.trials()
            meta = self.journal.meta()
            started = meta.get("started")
        else:
            rows = [dict(t.to_dict(), retry_of=None, started=None, finished=None)
                    for t in self.history]
            started = _dt.datetime.fromtimestamp(self._started).astimezone().isoformat(timespec="seconds")
        trials = []
        for r in rows:
            status = "running" if r["status"] in ("asked", "running") else r["status"]
            trials.append({k: r.get(k) for k in (
                "number", "params", "x", "seed", "value", "loss", "metrics", "seconds", "started",
                "finished", "repeat_of", "retry_of", "reason", "worker")} |
                {"status": status, "attempts": r.get("attempts") or 0,
                 "seconds": r.get("seconds") or 0.0, "metrics": r.get("metrics") or {}})
        refs = []
        if self.run_dir is not None and (self.run_dir / "references").is_dir():
            for f in sorted((self.run_dir / "references").glob("*.json")):
                refs.append(json.loads(f.read_text()))
        obj = self.space.objective
        meta_block = {
            "name": self.run_dir.name if self.run_dir else self.space.name,
            "dir": str(self.run_dir) if self.run_dir else None,
            "space": {"name": self.space.name, "fingerprint": self.space.fingerprint(),
                      "file": self.space.source},
            "objective": obj, "score": self.score_key, "direction": self.space.direction,
            "tiebreak": obj.get("tiebreak"),
            "optimizer": {"name": self.optimizer_name, "options": self.optimizer_options},
            "seed": self.seed, "budget": self.budget, "executor": self.executor_kind,
            "workers": self.workers, **self._environment(),
            "started": started, "finished": finished, "wall_seconds": self.wall_seconds,
        }
        return build_leaderboard(meta_block, trials, refs)

    def _environment(self) -> dict:
        """Versions, git commit and machine: looked up once per study (a git call is slow)."""
        if not hasattr(self, "_env_cache"):
            from .leaderboard import git_commit, machine_info, runtime_versions

            self._env_cache = {"versions": runtime_versions(),
                               "git_commit": git_commit(Path(__file__).parent),
                               "machine": machine_info()}
        return self._env_cache

    def write_leaderboard(self, finished: bool = False) -> Path | None:
        from .leaderboard import write_leaderboard

        if self.run_dir is None:
            return None
        path = self.run_dir / "leaderboard.json"
        write_leaderboard(self.leaderboard(finished=finished), path)
        return path

    def _write_plots(self) -> None:
        try:
            from .plots import plot_run

            plot_run(json.loads((self.run_dir / "leaderboard.json").read_text()), self.run_dir)
        except Exception as e:  # noqa: BLE001 - a plot must never lose a run
            self.journal.log("plot_error", {"error": f"{type(e).__name__}: {e}"})


class _Failed(VprsearchError):
    pass


# the Trial fields Journal.record_finish stores
_FINISH_FIELDS = ("number", "status", "value", "loss", "metrics", "seconds", "repeat_of",
                  "reason", "worker")


def _floats(x: Any) -> list[float]:
    """A candidate's point as a list of Python floats (tolist: no per-item float())."""
    return x.tolist() if isinstance(x, np.ndarray) and x.dtype == np.float64 else [float(v) for v in x]


def _parse_keep(v: str | int) -> int | None:
    """``all`` -> None (keep every model), ``none`` -> 0, ``best`` -> 1, N -> N."""
    if v == "all":
        return None
    if v == "none":
        return 0
    if v == "best":
        return 1
    try:
        n = int(v)
    except (TypeError, ValueError):
        raise ValueError(f"keep_models must be best, all, none or a count, got {v!r}") from None
    if n < 0:
        raise ValueError(f"keep_models must be >= 0, got {n}")
    return n


class _Progress:
    """A live line on a terminal: done/budget, running, failed, best and its trial, ETA."""

    def __init__(self, study: Study):
        from tqdm import tqdm

        self.study = study
        self.bar = tqdm(total=study.budget, initial=study.n_evaluations, unit="trial",
                        dynamic_ncols=True, file=sys.stderr, leave=True)
        # best and failed count kept up to date trial by trial (a recount per trial
        # made the line O(trials) per trial); the trials of a resume are counted once
        self.best = study.best
        self.failed = sum(t.status != "ok" for t in study.trials.values())
        self._drawn = 0.0
        self._running = 0

    def update(self, trial: Trial, running: int) -> None:
        self.failed += trial.status != "ok"
        if trial.status == "ok" and trial.repeat_of is None and trial.value is not None and (
                self.best is None
                or self.study._rank_key(trial) < self.study._rank_key(self.best)):
            self.best = trial   # the same trial as Study.best: the same key, a running min
        self.bar.update(1 if trial.repeat_of is None else 0)
        self.refresh(running)

    def refresh(self, running: int) -> None:
        self._running = running
        now = time.monotonic()
        if now - self._drawn < 0.1:   # a redraw costs more than a fast trial: 10 per second
            return
        self._drawn = now
        post = {"running": running, "failed": self.failed}
        if self.best is not None:
            post["best"] = f"{self.best.value:.4g} (#{self.best.number})"
        self.bar.set_postfix(post, refresh=True)

    def close(self) -> None:
        self._drawn = 0.0
        self.refresh(self._running)   # the final figures, whatever the redraw rate
        self.bar.close()

