"""The runs a comparison reads: one :class:`RunData` per run folder, from its ``leaderboard.json``.

Only what the comparison needs is kept (the scores and compute seconds of the distinct
evaluations in trial ``number`` order, the budget, the counts), and every way a folder
can fail to be a run of the same space is reported naming the folder.

**The trial axis counts distinct evaluations.** A repeat (``repeat_of`` set: an ask the
study answered from the journal at no cost, and handed back to the optimizer) is not an
evaluation, so it is left out of ``values`` and ``seconds``: "trials to reach" and every
curve are in evaluations, the unit of the budget, and a run that repeated itself is not
credited with trials it never paid for. The repeats are still counted (``counts``).

**An optimizer's label** is its name, with its options when the run had any
(``grid@order=shuffled``, as ``vprsearch replay`` spells them): two settings of one
optimizer are two contestants.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class RunData:
    """One run folder, read from its leaderboard: trials in ``number`` order."""

    dir: str
    name: str
    optimizer: str
    seed: int | None
    space: str
    fingerprint: str
    score: str
    direction: str
    values: np.ndarray  # [T] score per distinct evaluation (nan if not ok), repeats left out
    seconds: np.ndarray  # [T] compute seconds per distinct evaluation
    counts: dict[str, int] = field(default_factory=dict)
    budget: int | None = None  # the run's budget of evaluations (run.budget), None if not recorded

    @property
    def evaluations(self) -> int:
        """Distinct evaluations the run spent (trials that are not repeats)."""
        return int(self.values.size)

    @property
    def sign(self) -> float:
        """+1 for a maximized score, -1 for a minimized one: goodness is ``sign * value``."""
        return 1.0 if self.direction == "maximize" else -1.0

    @property
    def best_so_far(self) -> np.ndarray:
        """[T] best-so-far goodness ``g`` (nan before the first ok trial)."""
        g = self.sign * self.values
        return np.fmax.accumulate(g) if g.size else g

    @property
    def final(self) -> float | None:
        """Best score of the run (own units), None without an ok trial."""
        b = self.best_so_far
        return None if b.size == 0 or math.isnan(b[-1]) else float(self.sign * b[-1])


def load_run_data(run_dir: str | Path) -> RunData:
    """Read ``<run_dir>/leaderboard.json``; a missing or invalid one names the folder."""
    path = Path(run_dir) / "leaderboard.json"
    if not path.is_file():
        raise ValueError(f"{run_dir}: no leaderboard.json (is it a run folder?)")
    try:
        lb = json.loads(path.read_text())
        run = lb["run"]
        opt = optimizer_label(run["optimizer"])
        fp = run["space"]["fingerprint"]
        direction = run["direction"]
        trials = sorted(lb["trials"], key=lambda t: int(t["number"]))
        evaluated = [t for t in trials if t.get("repeat_of") is None]
        values = np.array(
            [float(t["value"]) if t.get("status") == "ok" and t.get("value") is not None else np.nan for t in evaluated]
        )
        seconds = np.array([float(t.get("seconds") or 0.0) for t in evaluated])
        budget = run.get("budget")
        budget = None if budget is None or isinstance(budget, bool) else int(budget)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{run_dir}: leaderboard.json is not a valid leaderboard ({type(e).__name__}: {e})") from None
    if direction not in ("minimize", "maximize"):
        raise ValueError(f"{run_dir}: run.direction must be 'minimize' or 'maximize', got {direction!r}")
    counts = dict(lb.get("counts") or {})
    counts.setdefault("trials", len(trials))
    for k in ("failed", "timeout", "pruned"):
        counts.setdefault(k, sum(t.get("status") == k for t in trials))
    counts.setdefault("repeats", sum(t.get("repeat_of") is not None for t in trials))
    return RunData(
        dir=str(run_dir),
        name=str(run.get("name", Path(run_dir).name)),
        optimizer=str(opt),
        seed=run.get("seed"),
        space=str(run["space"].get("name", "")),
        fingerprint=str(fp),
        score=str(run.get("score", "value")),
        direction=direction,
        values=values,
        seconds=seconds,
        counts=counts,
        budget=budget,
    )


def optimizer_label(optimizer: dict) -> str:
    """``NAME`` or ``NAME@key=value@...`` (the run's options in their order) of a leaderboard's ``run.optimizer``."""
    name = str(optimizer["name"])
    opts = optimizer.get("options") or {}
    if not isinstance(opts, dict):
        raise TypeError(f"run.optimizer.options must be a mapping, got {type(opts).__name__}")
    return "@".join([name] + [f"{k}={v}" for k, v in opts.items()])


def load_runs(run_dirs: list[str]) -> list[RunData]:
    """Load every run; all must share the space fingerprint (else the error lists them)."""
    if not run_dirs:
        raise ValueError("compare needs at least one run folder")
    dup = sorted({d for d in run_dirs if run_dirs.count(d) > 1})
    if dup:
        raise ValueError(f"run folder(s) given more than once: {dup}")
    runs = [load_run_data(d) for d in run_dirs]
    fps = {r.fingerprint for r in runs}
    if len(fps) > 1:
        listing = ", ".join(f"{r.dir} -> {r.fingerprint}" for r in runs)
        raise ValueError(f"runs are on different spaces (space fingerprints differ): {listing}")
    return runs
