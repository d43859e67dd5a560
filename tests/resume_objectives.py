"""Module-level stand-in objectives for the resume and signal tests (workers import them)."""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any


def function_kind_building(objective: Callable) -> tuple[dict, str, Any]:
    """The objective registry's table, the key ``"function"`` and a function kind whose
    trials call ``objective``: ``table[key] = kind`` (or ``monkeypatch.setitem``) makes every
    function space, the CLI's included, run it (the serial executor builds it in this process)."""
    from vprsearch.registry import objectives as registry

    kind = registry.objective_kinds()["function"]
    return registry._KINDS, "function", replace(kind, build=lambda space, seed, run_dir=None: objective)


def order_sensitive(params: dict, seed: int = 0) -> dict:
    """A cheap score that changes if any value lands on another parameter name.

    Each (name, value) pair adds its own pseudo-random amount, so a resume that
    decodes the optimizer's dimensions into the wrong parameters gives other values.
    Sleeps ``VPRSEARCH_TEST_SLEEP`` seconds (default 0.1) so a test can kill mid-run.
    """
    time.sleep(float(os.environ.get("VPRSEARCH_TEST_SLEEP", "0.1")))
    value = 0.0
    for name, v in params.items():
        digest = hashlib.sha256(json.dumps([name, v]).encode()).hexdigest()
        value += int(digest[:8], 16) / 2**32
    log = os.environ.get("VPRSEARCH_TEST_LOG")
    if log:
        with open(log, "a") as f:
            f.write(f"{seed}\n")
    return {"value": value, "recall@1": value, "bcr": value, "mae": value}


def slow_writer(params: dict, seed: int = 0, trial_dir: str | None = None) -> float:
    """Logs its pid, sleeps 3 s, then writes model.vprs into its trial folder."""
    log = os.environ.get("VPRSEARCH_TEST_LOG")
    if log:
        with open(log, "a") as f:
            f.write(f"{os.getpid()}\n")
    time.sleep(3.0)
    if trial_dir:
        os.makedirs(trial_dir, exist_ok=True)
        with open(os.path.join(trial_dir, "model.vprs"), "wb") as f:
            f.write(b"late")
    return float(sum(float(v) ** 2 for v in params.values()))


def exits(params: dict) -> float:
    """Calls sys.exit() for x < 0.5 (an objective that ends the process it runs in)."""
    if params["x"] < 0.5:
        sys.exit(3)
    return float(params["x"])
