"""The worker side of a trial: build the objective once per process, call it.

:func:`execute_trial` is what every executor runs, in a worker process, a Dask
worker or the driver itself. It is the only part of the study a worker imports.
"""

from __future__ import annotations

import inspect
import os
import sys
from collections.abc import Callable
from typing import Any

from ..errors import TrialFailed
from ..objectives import default_objective
from ..runtime import applied
from ..space.core import Space
from .repeats import FAILED, repeat_count, run_repeats

__all__ = ["accepts", "execute_rung", "execute_trial"]

# key -> (objective, accepts seed, accepts trial_dir): built and inspected once per process
_WORKER_OBJECTIVES: dict[str, tuple[Callable, bool, bool]] = {}


def accepts(fn: Callable, name: str) -> bool:
    """Whether ``fn`` takes a keyword argument ``name`` (or any, through ``**kwargs``)."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind == p.VAR_KEYWORD for p in params.values())


def _space_objective(task: dict) -> tuple[Callable, bool, bool]:
    """The space's own objective, built once per process, and whether it takes
    ``seed`` and ``trial_dir``."""
    space = None
    fp = task.get("fingerprint")
    if fp is None:
        space = Space.from_dict(task["space"], source="<run space>")
        fp = space.fingerprint()
    key = f"{fp}:{task['run_seed']}:{task.get('run_dir')}"
    if key not in _WORKER_OBJECTIVES:
        if space is None:
            space = Space.from_dict(task["space"], source="<run space>")
        # the space's objective kind builds it (vprsearch.objectives.registry)
        obj = default_objective(space, task["run_seed"], task.get("run_dir"))
        _WORKER_OBJECTIVES[key] = (obj, accepts(obj, "seed"), accepts(obj, "trial_dir"))
    return _WORKER_OBJECTIVES[key]


def execute_trial(task: dict) -> Any:
    """Run one trial (in a worker process, a Dask worker or the driver).

    ``task``: ``space`` (resolved dict), ``run_seed``, ``params``, ``seed``,
    ``trial_dir``, ``run_dir`` and ``objective`` (a picklable callable, or None for
    the space's own objective, built once per process). Optional, from the driver,
    so that nothing is re-parsed per trial: ``fingerprint`` (of ``space``),
    ``repeats`` (its ``objective.repeats``) and ``accepts`` (whether ``objective``
    takes ``seed`` and ``trial_dir``); ``threads``,
    the torch threads of this trial (the study's ``threads_per_worker``; None: the
    worker's ``VPRSEARCH_THREADS``, which the process and Dask executors set when
    they start a worker, or the user's own), applied once the objective is built;
    ``runtime``, the run's device settings (:mod:`vprsearch.runtime`), current
    while the objective runs.

    ``space["objective"]["repeats"]`` = N > 1 (custom objectives too): the objective
    runs N times, repeat r with :func:`~.repeats.repeat_seed` (trial seed, r) and
    ``<trial_dir>/repeats/<r>`` (repeat 0: the trial's own seed and folder), and the
    trial's result is their mean with the spread (:mod:`vprsearch.study.repeats`).
    """
    n = task["repeats"] if "repeats" in task else repeat_count(task.get("space"))  # the driver's tasks carry it
    if n == 1:
        return _run_once(task)
    score = task["space"]["objective"].get("score", "value")

    def once(seed: int, trial_dir: str | None) -> Any:
        return _run_once({**task, "seed": seed, "trial_dir": trial_dir})

    return run_repeats(once, n, task["seed"], task.get("trial_dir"), score)


def _run_once(task: dict) -> Any:
    """One call of the objective for ``task`` (:func:`execute_trial`'s keys)."""
    fn = task.get("objective")
    if fn is None:
        fn, takes_seed, takes_dir = _space_objective(task)
    elif task.get("accepts") is not None:
        takes_seed, takes_dir = task["accepts"]
    else:
        takes_seed, takes_dir = accepts(fn, "seed"), accepts(fn, "trial_dir")
    if "torch" in sys.modules:  # loaded by now when the objective uses it
        threads = task.get("threads") or os.environ.get("VPRSEARCH_THREADS")
        if threads:
            sys.modules["torch"].set_num_threads(int(threads))
    kwargs: dict[str, Any] = {}
    if takes_seed:
        kwargs["seed"] = task["seed"]
    if task.get("trial_dir") and takes_dir:
        kwargs["trial_dir"] = task["trial_dir"]
    runtime = task.get("runtime")
    try:
        if not runtime:  # the CPU default: nothing to make current
            return fn(task["params"], **kwargs)
        with applied(runtime):
            return fn(task["params"], **kwargs)
    except TrialFailed as e:
        return {FAILED: str(e)}


class _RungCall:
    """One rung of a trial as an ordinary objective call ``(params, seed, trial_dir)``."""

    def __init__(self, fn: Callable, rung: dict):
        self.fn, self.rung = fn, rung

    def __call__(self, params: dict, seed: int = 0, trial_dir: str | None = None) -> Any:
        r, fn = self.rung, self.fn
        method = getattr(fn, "rung", None)
        if callable(method):  # the VPR objective: train [from, to) from its checkpoint
            return method(
                params,
                seed=seed,
                trial_dir=trial_dir,
                from_epoch=r["from_epoch"],
                to_epoch=r["to_epoch"],
                max_epochs=r["max_epochs"],
                checkpoint_dir=r["checkpoint_dir"],
            )
        kwargs: dict[str, Any] = {"epochs": r["to_epoch"]}
        for k, v in (
            ("seed", seed),
            ("trial_dir", trial_dir),
            ("from_epoch", r["from_epoch"]),
            ("max_epochs", r["max_epochs"]),
            ("checkpoint_dir", r["checkpoint_dir"]),
        ):
            if v is not None and accepts(fn, k):
                kwargs[k] = v
        return fn(params, **kwargs)


def execute_rung(task: dict) -> Any:
    """Run one rung of a multi-fidelity trial (:mod:`vprsearch.study.fidelity_loop`).

    ``task`` is :func:`execute_trial`'s with ``rung``: ``from_epoch``, ``to_epoch``,
    ``max_epochs`` and ``checkpoint_dir``. An objective with a ``rung`` method (the VPR
    objective) trains epochs [from_epoch, to_epoch) of a max_epochs-long schedule from
    the checkpoint in checkpoint_dir; any other is called with ``epochs=to_epoch`` (and
    ``from_epoch``, ``max_epochs``, ``checkpoint_dir`` where it takes them) and returns
    its score after that many epochs. Threads, runtime settings and TrialFailed as in
    :func:`execute_trial`. ``objective.repeats`` > 1 is not run by rungs (a promotion
    resumes one checkpoint, not N): such a rung fails, saying so.
    """
    n = repeat_count(task.get("space"))
    if n > 1:
        return {FAILED: f"objective.repeats: {n} is not supported with a fidelity scheduler; drop one of the two"}
    fn = task.get("objective")
    if fn is None:
        fn = _space_objective(task)[0]
    return _run_once({**task, "objective": _RungCall(fn, task["rung"]), "accepts": (True, True)})
