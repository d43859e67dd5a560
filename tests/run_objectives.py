"""Module-level objectives for the driver tests (spawned workers import them by name)."""

from __future__ import annotations

import math
import os
import signal
import time


def slow_sphere(params: dict, seed: int = 0) -> dict:
    """Sphere over the params, 0.15 s per trial; logs each completed evaluation."""
    time.sleep(0.15)
    value = sum(float(v) ** 2 for v in params.values())
    log = os.environ.get("VPRSEARCH_TEST_LOG")
    if log:
        with open(log, "a") as f:
            f.write(f"{seed}\n")
    return {"value": value, "seed_seen": seed}


def misbehave(params: dict) -> float:
    """Does what params['mode'] says: ok, raise, nan, sleep past the limit, or die."""
    mode = params["mode"]
    if mode == "raise":
        raise ValueError("injected failure")
    if mode == "nan":
        return math.nan
    if mode == "sleep":
        time.sleep(30)
    if mode == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    return float(params["x"])


def writes_model(params: dict, trial_dir: str | None = None) -> float:
    """Writes a stand-in model.vprs into the trial folder; the value is x."""
    if trial_dir:
        os.makedirs(trial_dir, exist_ok=True)
        with open(os.path.join(trial_dir, "model.vprs"), "wb") as f:
            f.write(b"stand-in")
    return float(params["x"])
