"""The worker side of a trial: build the objective once per process, call it.

:func:`execute_trial` is what every executor runs, in a worker process, a Dask
worker or the driver itself. It is the only part of the study a worker imports.
"""
from __future__ import annotations

import importlib
import inspect
import os
import sys
from collections.abc import Callable
from typing import Any

from ..errors import TrialFailed
from ..runtime import applied
from ..space import Space

__all__ = ["accepts", "execute_trial"]

# key -> (objective, accepts seed, accepts trial_dir): built and inspected once per process
_WORKER_OBJECTIVES: dict[str, tuple[Callable, bool, bool]] = {}


def accepts(fn: Callable, name: str) -> bool:
    """Whether ``fn`` takes a keyword argument ``name`` (or any, through ``**kwargs``)."""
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
    they start a worker, or the user's own), applied once the objective is built;
    ``runtime``, the run's device settings (:mod:`vprsearch.runtime`), current
    while the objective runs.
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
            # looked up in the vprsearch.study namespace at call time, so that a
            # patched ``vprsearch.study.default_objective`` is the one a worker uses
            package = importlib.import_module(__package__)
            obj = package.default_objective(space, task["run_seed"], task.get("run_dir"))
            _WORKER_OBJECTIVES[key] = (obj, accepts(obj, "seed"), accepts(obj, "trial_dir"))
        fn, takes_seed, takes_dir = _WORKER_OBJECTIVES[key]
    elif task.get("accepts") is not None:
        takes_seed, takes_dir = task["accepts"]
    else:
        takes_seed, takes_dir = accepts(fn, "seed"), accepts(fn, "trial_dir")
    threads = task.get("threads") or os.environ.get("VPRSEARCH_THREADS")
    if threads and "torch" in sys.modules:   # loaded by now when the objective uses it
        sys.modules["torch"].set_num_threads(int(threads))
    kwargs: dict[str, Any] = {}
    if takes_seed:
        kwargs["seed"] = task["seed"]
    if task.get("trial_dir") and takes_dir:
        kwargs["trial_dir"] = task["trial_dir"]
    try:
        with applied(task.get("runtime")):
            return fn(task["params"], **kwargs)
    except TrialFailed as e:
        return {"__trial_failed__": str(e)}
