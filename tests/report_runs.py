"""Run folders for the report and trials-table tests, built in well under a second.

``vpr_run``: a model-shaped run written from synthetic trials through the real
leaderboard builder (intervals, the test split, val curves, a failure, a repeat, a
reference twin, a PR curve), so that every section of the page has data without
training anything. ``hostile_run``: a real function-space study whose categorical
choice and failure message carry HTML/JS payloads, with a space name that does too.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import yaml

from vprsearch.leaderboard.build import build_leaderboard
from vprsearch.space.core import Space
from vprsearch.study import Study

# each would change the page if it ran: the title, a new element, a global
PAYLOADS = {
    "name": "<script>document.title='pwned-name'</script>",
    "choice": "<img src=x onerror=\"document.body.appendChild(document.createElement('pwned-choice'))\">",
    "reason": "</script><script>window.pwnedReason=1</script><svg onload=\"document.title='pwned-reason'\">",
}

SPACE = {
    "name": "tiny_vpr",
    "objective": {"model": "forestsnet", "score": "recall@1", "direction": "maximize", "tiebreak": "size_mib"},
    "params": {
        "lr": {"type": "float", "low": 1e-4, "high": 1e-2, "log": True},
        "depth": {"type": "categorical", "choices": [18, 34]},
        "mixer_layers": {"type": "int", "low": 1, "high": 8},
    },
}


def _meta(run_dir: Path, space: dict, budget: int) -> dict:
    return {
        "name": run_dir.name,
        "dir": str(run_dir),
        "space": {"name": space["name"], "fingerprint": "0123456789abcdef", "file": None},
        "objective": space["objective"],
        "optimizer": {"name": "random", "options": {"scramble": True}},
        "seed": 3,
        "budget": budget,
        "executor": "serial",
        "workers": 1,
        "versions": {k: None for k in ("vprsearch", "python", "numpy", "torch", "nlopt", "emcee", "faiss", "scipy")},
        "git_commit": None,
        "machine": {"cores": 1, "platform": "p", "hostname": "h"},
        "started": "2026-01-01T00:00:00+00:00",
        "finished": True,
    }


def _wilson(p: float, n: int = 200) -> list[float]:
    z = 1.96
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [centre - half, centre + half]


def vpr_trials(n: int, seed: int = 0) -> list[dict]:
    """``n`` model-like trials: trial 2 failed, trial 4 a repeat of 1, the rest scored."""
    rng = np.random.default_rng(seed)
    space = Space.from_dict(SPACE)
    trials = []
    for i in range(n):
        u = rng.random(3)
        params = space.decode(u)
        recall = float(np.clip(0.2 + 0.5 * u[0] - 0.1 * u[2] + 0.05 * rng.standard_normal(), 0.01, 0.99))
        size = 0.5 + 0.3 * u[2] + (0.4 if params["depth"] == 34 else 0.0)
        metrics = {
            "recall@1": recall,
            "recall@1_ci": _wilson(recall),
            "size_mib": size,
            "mae": recall / size * 100,
            "raw_pixels_recall_at_1": 0.25,
            "val_curve": [recall * f for f in (0.5, 0.8, 1.0)],
            "test": {"recall@1": recall - 0.03, "recall@1_ci": _wilson(recall - 0.03), "queries": 200},
            "precision_at_recall": {"0": 1.0, "100": recall},
            "val_queries": 200,
        }
        t = {"number": i, "params": params, "x": [float(v) for v in u], "seed": 100 + i, "status": "ok"}
        t |= {"value": recall, "loss": -recall, "metrics": metrics, "seconds": 1.0 + i % 7}
        if i == 2:
            t |= {"status": "failed", "value": None, "loss": None, "metrics": {}, "reason": "ValueError: diverged"}
        if i == 4 and n > 4:
            t |= {"params": trials[1]["params"], "x": trials[1]["x"], "repeat_of": 1, "seconds": 0.0}
            t |= {"value": trials[1]["value"], "loss": trials[1]["loss"], "metrics": trials[1]["metrics"]}
        trials.append(t)
    return trials


def vpr_run(root: Path, n: int = 12, fidelity: bool = False) -> Path:
    """A run folder (leaderboard.json, space.yaml, the best trial's pr_curve.csv) of ``n`` trials."""
    run = root / f"tiny_vpr-random-s3-{n}"
    run.mkdir(parents=True)
    trials = vpr_trials(n)
    if fidelity:
        for t in trials:
            if t["status"] == "ok" and t.get("repeat_of") is None:
                t["metrics"] = dict(t["metrics"], fidelity={"curve": [[1, t["value"] * 0.6], [3, t["value"]]]})
        trials[3] |= {"status": "pruned", "value": None, "loss": None}
    refs = [
        {
            "key": "ref0",
            "model": "forestsnet",
            "config": {"lr": 1e-3},
            "seed": 0,
            "data_fingerprint": "f",
            "keys": {"depth": 18},
            "metrics": {"recall@1": 0.41, "recall@1_ci": [0.34, 0.48]},
        }
    ]
    lb = build_leaderboard(_meta(run, SPACE, n), trials, refs)
    if fidelity:
        lb["fidelity"] = {
            "scheduler": "asha",
            "min_epochs": 1,
            "max_epochs": 3,
            "eta": 3,
            "rungs": [1, 3],
            "epochs_trained": 20,
            "complete": n - 1,
            "pruned": [{"number": 3, "rung": 0, "epochs": 1, "value": 0.2}],
        }
    (run / "leaderboard.json").write_text(json.dumps(lb, indent=1))
    (run / "space.yaml").write_text(yaml.safe_dump(SPACE, sort_keys=False))
    best = run / "trials" / str(lb["best"]["number"])
    best.mkdir(parents=True)
    r = np.linspace(0, 1, 11)
    np.savetxt(
        best / "pr_curve.csv",
        np.column_stack([r, 1 - 0.5 * r**2]),
        delimiter=",",
        header="recall,precision",
        comments="",
    )
    return run


def _hostile_objective(params: dict) -> float:
    if params["mode"] != "ok":
        raise ValueError(PAYLOADS["reason"])
    return float(params["x"])


def hostile_run(root: Path) -> Path:
    """A function-space study (6 trials, some failing with a payload as the reason) whose
    space name in the run folder is a payload too (as a hand-edited folder would have)."""
    space = Space.from_dict(
        {
            "name": "hostile",
            "description": PAYLOADS["choice"],
            "objective": {"function": "sphere", "direction": "minimize"},
            "params": {
                "x": {"type": "float", "low": 0.0, "high": 1.0},
                "mode": {"type": "categorical", "choices": ["ok", PAYLOADS["choice"]]},
            },
        }
    )
    run = root / "hostile"
    Study(space, "random", budget=8, seed=1, objective=_hostile_objective, run_dir=run, plots=False).run()
    lb = json.loads((run / "leaderboard.json").read_text())
    assert any(t["status"] == "failed" for t in lb["trials"]) and lb["best"] is not None
    lb["run"]["name"] = lb["run"]["space"]["name"] = PAYLOADS["name"]
    (run / "leaderboard.json").write_text(json.dumps(lb))
    text = (run / "space.yaml").read_text().replace("name: hostile", f"name: {json.dumps(PAYLOADS['name'])}")
    (run / "space.yaml").write_text(text)
    return run
