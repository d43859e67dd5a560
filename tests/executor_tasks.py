"""Module-level task functions for tests/test_executors.py.

They live in an importable module (not the test file) so that spawned process
workers and Dask workers can unpickle them by reference.
"""

from __future__ import annotations

import os
import signal
import time

COUNTER = 0  # module state: survives between tasks in a long-lived worker


def add(a: float, b: float = 0.0) -> float:
    return a + b


def boom(message: str) -> None:
    raise ValueError(message)


def nap(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def count() -> tuple[int, int]:
    """Increment the module counter; return (counter, pid)."""
    global COUNTER
    COUNTER += 1
    return COUNTER, os.getpid()


def env(name: str) -> str | None:
    return os.environ.get(name)


def pid() -> int:
    return os.getpid()


def hard_exit(code: int) -> None:
    os._exit(code)


def sigkill_self() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def pid_file_then_sleep(path: str, seconds: float) -> None:
    """Write this worker's pid to ``path``, then sleep (a task to be killed)."""
    with open(path, "w") as fh:
        fh.write(str(os.getpid()))
    time.sleep(seconds)


def shout(text: str) -> str:
    print(text, flush=True)
    return text
