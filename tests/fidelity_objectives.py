"""Module-level objectives with epochs for the multi-fidelity study tests (process
workers and the SIGKILL subprocess import them)."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path


def curve_value(params: dict, epochs: int) -> float:
    """A learning curve per configuration: a (1 - exp(-epochs / tau)), no two configs
    alike; x, y are 0..5 (a grid) or floats in [0, 1]."""
    x, y = float(params["x"]), float(params["y"])
    if x > 1 or y > 1:
        x, y = x / 5.0, y / 5.0
    a = 0.4 + 0.5 * math.exp(-4.0 * ((x - 0.6) ** 2 + (y - 0.2) ** 2)) + 0.01 * x * y
    tau = 1.0 + 3.0 * ((x * 7.3 + y * 3.1) % 1.0)
    return a * (1.0 - math.exp(-epochs / tau))


def curve(params: dict, epochs: int, seed: int = 0) -> dict:
    """The score after ``epochs`` epochs; sleeps VPRSEARCH_TEST_SLEEP per epoch trained."""
    time.sleep(float(os.environ.get("VPRSEARCH_TEST_SLEEP", "0")) * epochs)
    return {"value": curve_value(params, epochs)}


def checkpointed(params: dict, epochs: int, from_epoch: int, checkpoint_dir: str, seed: int = 0) -> dict:
    """Like :func:`curve`, resuming "training" from the checkpoint of from_epoch (which
    must exist) and leaving one at ``epochs``, named as objectives/vpr/trial.py names them."""
    time.sleep(float(os.environ.get("VPRSEARCH_TEST_SLEEP", "0")) * (epochs - from_epoch))
    d = Path(checkpoint_dir)
    if from_epoch > 0:
        state = d / f"epoch_{from_epoch:04d}.pt"
        if not state.is_file():
            raise RuntimeError(f"no checkpoint {state}")
        if int(state.read_text()) != from_epoch:
            raise RuntimeError(f"checkpoint {state} holds another epoch")
    d.mkdir(parents=True, exist_ok=True)
    (d / f"epoch_{epochs:04d}.pt").write_text(str(epochs))
    return {"value": curve_value(params, epochs)}


def no_epochs(params: dict, seed: int = 0) -> float:
    return float(params["x"])
