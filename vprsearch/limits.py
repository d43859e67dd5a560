"""Upper bounds on every size a user can type, in one place (``docs/guide/limits.md``).

Every count, size and file a user gives has a lower bound where it is parsed; this module
holds the upper ones, so that a typo (``--workers 1000``, ``size: 100000000``,
``--set width=100000``) is one line naming the key, the value and the limit, said
before anything is allocated, and not a machine swapping for minutes. The limits are
generous for real work (the largest shipped space has 10 dimensions and a width of 64
at most; the audit's cases are 10^3 to 10^9 times over them). Each ``*_problem``
function returns None or the sentence of the refusal; the caller raises its own error
type with it (a ``SpaceError`` in a space file, a ``UsageError`` for a flag, ...).

The machine-relative limits read the machine when they are checked: cores from
``os.cpu_count()``, memory from ``sysconf`` (physical pages times page size).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "LOCAL_WORKERS_PER_CORE",
    "MAX_AGENTS",
    "MAX_BUDGET",
    "MAX_CHOICES",
    "MAX_EPOCHS",
    "MAX_MODEL_PARAMS",
    "MAX_PARAMS",
    "MAX_POPULATION_VALUES",
    "MAX_REMOTE_WORKERS",
    "MAX_SPACE_FILE_BYTES",
    "MAX_SPACE_NAME_CHARS",
    "MEMORY_FRACTION",
    "budget_problem",
    "cores",
    "gib",
    "memory_limit",
    "path_problem",
    "threads_problem",
    "workers_problem",
]

MAX_SPACE_FILE_BYTES = 2**20  # 1 MiB; the largest shipped space file is about 2 KiB
MAX_PARAMS = 1000  # dimensions of a space (a `size:` vector counts each); CEC's large-scale suites stop at 1000
MAX_CHOICES = 1000  # choices of one categorical parameter
MAX_SPACE_NAME_CHARS = 100  # a space's name goes into the run folder's name
MAX_BUDGET = 10_000_000  # evaluations of one run (the journal holds a row per trial)
MAX_AGENTS = 10_000  # ROA's n_agents
MAX_POPULATION_VALUES = 10_000_000  # agents x dimensions: 80 MB per float64 population array
LOCAL_WORKERS_PER_CORE = 4  # workers this machine runs (process, or a local Dask cluster) per core
MAX_REMOTE_WORKERS = 4096  # trials in flight on an existing Dask scheduler (its machines are not this one)
MAX_EPOCHS = 10_000
MAX_MODEL_PARAMS = 200_000_000  # 8x a ResNet-50; the shipped spaces build 0.1-3 M
MEMORY_FRACTION = 0.5  # of this machine's memory: the most that a trial's estimate or a data set may need


def cores() -> int:
    """This machine's cores (``os.cpu_count()``; 1 when it cannot tell)."""
    return os.cpu_count() or 1


def memory_limit() -> int | None:
    """``MEMORY_FRACTION`` of this machine's physical memory in bytes (None when unknown)."""
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None
    return int(total * MEMORY_FRACTION) if total > 0 else None


def gib(n: float) -> str:
    """Bytes as GiB for a message (``'3.2 GiB'``)."""
    return f"{n / 2**30:.3g} GiB"


def budget_problem(budget: int) -> str | None:
    """A budget above ``MAX_BUDGET``."""
    if budget > MAX_BUDGET:
        return f"budget {budget} is above the limit of {MAX_BUDGET:,} evaluations per run"
    return None


def workers_problem(workers: int, executor: str, scheduler: str | None) -> str | None:
    """More workers than this machine can run: ``LOCAL_WORKERS_PER_CORE`` per core when they
    run here (serial, process, a local Dask cluster), ``MAX_REMOTE_WORKERS`` on a scheduler."""
    if executor == "dask" and scheduler:
        if workers > MAX_REMOTE_WORKERS:
            return f"workers {workers} is above the limit of {MAX_REMOTE_WORKERS} trials in flight on a Dask scheduler"
        return None
    limit = LOCAL_WORKERS_PER_CORE * cores()
    if workers > limit:
        return (
            f"workers {workers} is above the limit of {limit} for this machine "
            f"({LOCAL_WORKERS_PER_CORE} per core, {cores()} cores); more only queue for the same cores"
        )
    return None


def threads_problem(threads: int) -> str | None:
    """More torch threads per worker than this machine has cores."""
    if threads > cores():
        return f"threads {threads} is above this machine's {cores()} cores (more threads than cores only slow a trial)"
    return None


def path_problem(path: str | os.PathLike) -> str | None:
    """A path the file system cannot hold: a component over ``NAME_MAX`` bytes (255 on most
    file systems) or the whole over ``PATH_MAX`` (4096), or a NUL character."""
    text = os.fspath(path)
    if "\0" in text:
        return "contains a NUL character"
    full = os.path.abspath(text)
    where = next((p for p in Path(full).parents if p.exists()), Path("/"))
    try:
        name_max = os.pathconf(where, "PC_NAME_MAX")
        path_max = os.pathconf(where, "PC_PATH_MAX")
    except (AttributeError, OSError, ValueError):
        name_max, path_max = 255, 4096
    long = [part for part in Path(full).parts if len(os.fsencode(part)) > name_max]
    if long:
        return f"a folder name of {len(os.fsencode(long[0]))} bytes is longer than the file system's {name_max}"
    if len(os.fsencode(full)) >= path_max:
        return f"the path is {len(os.fsencode(full))} bytes, the file system's limit is {path_max}"
    return None
