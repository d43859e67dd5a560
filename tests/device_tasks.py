"""Module-level objectives for tests/test_device_cli.py (spawned workers import them by name)."""

from __future__ import annotations

import os

from vprsearch.runtime import current


def where_am_i(params: dict) -> dict:
    """The trial's view of its machine: its CUDA_VISIBLE_DEVICES and runtime settings."""
    return {
        "value": float(params["x"]) ** 2,
        "cvd": os.environ.get("CUDA_VISIBLE_DEVICES"),
        "cublas": os.environ.get("CUBLAS_WORKSPACE_CONFIG"),
        "runtime": current(),
        "pid": os.getpid(),
    }


def env_after(name: str, seconds: float) -> str | None:
    """An environment variable of the worker, read after holding it for ``seconds``."""
    import time

    time.sleep(seconds)
    return os.environ.get(name)
