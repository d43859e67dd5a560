"""Replay of a multi-fidelity scheduler + any registered optimizer over a lookup table
of per-epoch validation curves, in epoch units (torch-free).

**Table** (:func:`curve_table`): a list of dicts ``{"config" | "params": {...},
"curve": [score at epoch 1, 2, ...]}`` -- or ``"curves": [[...], ...]`` or ``"seeds":
[{"curve": [...]}, ...]`` for several seeds -- or a version-2 table (a dict with
``"configs"``, or a :class:`vprsearch.replay.table.Table`, whose seeds carry
``curve``). The configurations must form a full grid; the replay space has each
parameter as a categorical of its levels (``grid.points`` = the largest level count),
so ``space.decode`` always lands on a table configuration.

**A simulated trial** of configuration c draws one of c's stored seeds, with a numpy
Generator seeded from (replay seed, trial id), and sees that seed's curve: its loss at
rung r is ``-curve[r - 1]`` (``maximize``) or ``curve[r - 1]``. A job from epoch e1 to e2
costs ``e2 - e1`` epochs (a promoted trial resumes from its checkpoint). Workers run
jobs in simulated time (1 epoch = 1 time unit); a job ends at its start + its cost, ties
in start order, so ASHA sees arrivals as parallel workers would. A repeated
configuration is trained again (both full and reduced fidelity pay for repeats).

**Scores.** The *incumbent* is the complete (``max_epochs``) trial with the best observed
loss, as the leaderboard ranks them. Its *regret* is on config means at max_epochs:
``s (mean_best - mean_c) >= 0`` (``s = +1`` for maximize). *Epochs to target* = the
epochs consumed when the incumbent's regret first is ``<= target`` (default: the best
config's standard error with 2+ seeds, else the pooled seed SD, else 0, as
:meth:`vprsearch.replay.table.Table.target`); consumed = finished jobs' epochs plus the
elapsed part of running ones. The baseline is the same optimizer at full fidelity
(scheduler ``none``: every trial trains max_epochs in one job).

**The optimizer** is told as the study does (:mod:`vprsearch.fidelity.schedulers`): complete trials
their max-fidelity loss, pruned trials the lexicographic surrogate ``told_loss`` as an
``ok`` result, failed ones ``failed``; population optimizers (``roa``) run in generation
mode. Its budget (configurations it may propose) defaults to ``epoch_budget //
min_epochs`` (``// max_epochs`` at full fidelity), i.e. more than can be spent.
"""

from __future__ import annotations

import heapq
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..fidelity.base import Scheduler
from ..fidelity.schedulers import make_scheduler, uses_generations
from ..fidelity.spec import FidelitySpec
from ..space.core import Space

__all__ = ["CurveTable", "FidelityRun", "compare_fidelity", "curve_table", "simulate_fidelity", "summarize"]

# the stream that picks the stored seed whose learning curve a trial sees:
# SeedSequence([replay seed, trial id, CURVE_DRAW_KEY])
CURVE_DRAW_KEY = 11


def _key(values: list) -> str:
    return json.dumps(values, sort_keys=True, default=str)


@dataclass
class CurveTable:
    """Configurations with per-seed curves on a full grid (see the module docstring)."""

    space: Space
    configs: list[dict[str, Any]]
    curves: list[np.ndarray]  # per config [n_seeds, epochs]
    direction: str
    index: dict[str, int] = field(default_factory=dict)
    _means: dict[int, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def sign(self) -> float:
        return 1.0 if self.direction == "maximize" else -1.0

    @property
    def epochs(self) -> int:
        """Epochs every curve covers."""
        return min(c.shape[1] for c in self.curves)

    def lookup(self, params: dict[str, Any]) -> int:
        k = _key([params.get(n) for n in self.space.names])
        if k not in self.index:
            raise ValueError(f"configuration {params} is not in the table")
        return self.index[k]

    def means(self, epochs: int) -> np.ndarray:
        """Mean score over seeds at ``epochs``, per config [n_configs]."""
        if epochs not in self._means:
            self._means[epochs] = np.array([c[:, epochs - 1].mean() for c in self.curves])
        return self._means[epochs]

    def regret(self, i: int, epochs: int) -> float:
        m = self.sign * self.means(epochs)
        return float(max(0.0, m.max() - m[i]))

    def target(self, epochs: int) -> float:
        """Within noise of the best: the best's SE (2+ seeds), else pooled SD, else 0."""
        m = self.means(epochs)
        best = self.curves[int(np.argmax(self.sign * m))][:, epochs - 1]
        if len(best) > 1:
            return float(best.std(ddof=1) / math.sqrt(len(best)))
        ss = sum((len(c) - 1) * c[:, epochs - 1].var(ddof=1) for c in self.curves if len(c) > 1)
        df = sum(len(c) - 1 for c in self.curves if len(c) > 1)
        return float(math.sqrt(ss / df)) if df else 0.0


def _entry_curves(e: dict, i: int) -> tuple[dict, list[list[float]]]:
    params = e.get("config", e.get("params"))
    if not isinstance(params, dict):
        raise ValueError(f"table entry {i}: needs 'config' (or 'params'), a mapping")  # noqa: TRY004
    if "curve" in e:
        curves = [e["curve"]]
    elif "curves" in e:
        curves = list(e["curves"])
    elif "seeds" in e:
        curves = [s.get("curve") if isinstance(s, dict) else getattr(s, "curve", None) for s in e["seeds"]]
    else:
        raise ValueError(f"table entry {i}: needs 'curve', 'curves' or 'seeds' with curves")
    if not curves or any(not isinstance(c, (list, tuple)) or not c for c in curves):
        raise ValueError(f"table entry {i}: every seed needs a non-empty per-epoch 'curve'")
    return params, [[float(v) for v in c] for c in curves]


def _levels(values: list) -> list:
    uniq: list = []
    for v in values:
        if all(type(u) is not type(v) or u != v for u in uniq):
            uniq.append(v)
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in uniq):
        uniq.sort()
    return uniq


def curve_table(source: Any, direction: str | None = None, name: str = "curves") -> CurveTable:
    """Read a table of per-epoch curves (list of dicts, a v2 table dict or Table)."""
    if hasattr(source, "configs") and hasattr(source, "direction"):  # replay_table.Table
        direction = direction or source.direction
        entries = [c.to_dict() for _, c in sorted(source.configs.items())]
    elif isinstance(source, dict) and "configs" in source:
        direction = direction or source.get("direction")
        entries = source["configs"]
    else:
        entries = list(source)
    direction = direction or "maximize"
    if direction not in ("maximize", "minimize"):
        raise ValueError(f"direction must be maximize or minimize, got {direction!r}")
    if not entries:
        raise ValueError("the table has no entries")
    parsed = [_entry_curves(e, i) for i, e in enumerate(entries)]
    names = list(parsed[0][0])
    for i, (params, _) in enumerate(parsed):
        if sorted(params) != sorted(names):
            raise ValueError(f"table entry {i}: parameters {sorted(params)} differ from {sorted(names)}")
    levels = [_levels([p.get(n) for p, _ in parsed]) for n in names]
    space = Space.from_dict(
        {
            "name": name,
            "objective": {
                "model": "forestsnet",
                "score": "recall@1",
                "direction": direction,
            },  # a placeholder: never run
            "params": {n: {"type": "categorical", "choices": lv} for n, lv in zip(names, levels)},
            "grid": {"points": max(len(lv) for lv in levels)},
        },
        source=f"curve table {name}",
    )
    configs, curves, index = [], [], {}
    for i, (params, cs) in enumerate(parsed):
        if len({len(c) for c in cs}) != 1:
            raise ValueError(f"table entry {i}: its seeds' curves differ in length")
        k = _key([params[n] for n in names])
        if k in index:
            raise ValueError(f"table entry {i}: configuration {params} appears twice")
        index[k] = len(configs)
        configs.append({n: params[n] for n in names})
        curves.append(np.asarray(cs, dtype=float))
    size = math.prod(len(lv) for lv in levels)
    if len(configs) != size:
        raise ValueError(
            f"the table's {len(configs)} configurations are not the full grid of {size} ({dict(zip(names, levels))})"
        )
    return CurveTable(space, configs, curves, direction, index)


@dataclass
class FidelityRun:
    """One simulated run: trace of (epochs consumed, incumbent regret) at each report."""

    scheduler: str
    optimizer: str
    seed: int
    epochs: list[float]
    regret: list[float]
    epochs_total: float
    epochs_to_target: float | None
    final_regret: float
    trials: int
    complete: int
    pruned: int
    incumbent: dict[str, Any] | None = None  # the best complete trial's configuration


def _told(opt: Any, cand: Any, d: Any) -> None:
    from ..optimizers.base import Result

    if d.status == "failed":
        opt.tell([Result(cand, "failed")])
    else:
        opt.tell([Result(cand, "ok", d.told_loss)])


def simulate_fidelity(
    table: CurveTable,
    spec: FidelitySpec,
    optimizer: str,
    seed: int,
    epoch_budget: int,
    *,
    workers: int = 1,
    target: float | None = None,
    optimizer_options: dict[str, Any] | None = None,
    optimizer_budget: int | None = None,
    generation: bool | None = None,
) -> FidelityRun:
    """Run ``optimizer`` under ``spec``'s scheduler for ``epoch_budget`` epochs."""
    from ..optimizers.base import make_optimizer

    E = spec.max_epochs
    if E > table.epochs:
        raise ValueError(f"fidelity.max_epochs {E} exceeds the table's curves ({table.epochs} epochs)")
    if optimizer_budget is None:
        per = spec.max_epochs if spec.scheduler == "none" else spec.min_epochs
        optimizer_budget = max(1, epoch_budget // per)
    opt = make_optimizer(optimizer, table.space, seed=seed, budget=optimizer_budget, **(optimizer_options or {}))
    gen = uses_generations(opt) if generation is None else generation
    sched: Scheduler = make_scheduler(spec, generation=gen)
    tol = table.target(E) if target is None else float(target)
    sim = _Simulation(table, sched, opt, seed, E, tol)
    sim.run(workers, epoch_budget)
    sched.close()
    sched.pop_decisions()
    opt.close()
    return FidelityRun(
        spec.scheduler,
        optimizer,
        seed,
        sim.trace_e,
        sim.trace_r,
        sim.done_epochs,
        sim.reached,
        sim.inc_regret,
        len(sched.trials),
        len(sched.complete),
        len(sched.pruned),
        sim.inc_params,
    )


class _Simulation:
    """One replayed run in simulated time (module doc): the scheduler's jobs on the
    workers, each trial's drawn seed curve, and the incumbent's regret trace.

    ``E`` is max_epochs (the incumbent's regret is on config means there); ``tol`` the
    regret that counts as reaching the target.
    """

    def __init__(self, table: CurveTable, sched: Scheduler, opt: Any, seed: int, E: int, tol: float) -> None:
        self.table, self.sched, self.opt, self.seed, self.E, self.tol = table, sched, opt, seed, E, tol
        self.cands: dict[int, Any] = {}
        self.draws: dict[int, tuple[int, np.ndarray]] = {}  # trial id -> (config, its seed's curve)
        self.running: list[tuple[float, int, float, Any]] = []  # (end, order, start, job)
        self.now = self.done_epochs = 0.0
        self.started = 0.0  # epochs of every job started
        self.order = 0  # start order: ties in end time finish in it
        self.inc_loss, self.inc_regret = math.inf, math.inf
        self.inc_params: dict[str, Any] | None = None
        self.trace_e: list[float] = []
        self.trace_r: list[float] = []
        self.reached: float | None = None

    def run(self, workers: int, epoch_budget: int) -> None:
        """Fill the free workers, then finish the job that ends first; until no job runs."""
        while True:
            self._start_jobs(workers, epoch_budget)
            if not self.running:
                break
            self._finish_next()

    def _start_jobs(self, workers: int, epoch_budget: int) -> None:
        """Start the scheduler's next jobs (a new trial asks the optimizer) while a worker is
        free and less than ``epoch_budget`` epochs have been started."""
        while len(self.running) < workers and self.started < epoch_budget:
            job = self.sched.next_job()
            if job is None:
                break
            if job.config is None and not self._new_trial(job):
                continue
            cost = job.epochs_to - job.epochs_from
            self.started += cost
            heapq.heappush(self.running, (self.now + cost, self.order, self.now, job))
            self.order += 1

    def _new_trial(self, job: Any) -> bool:
        """Ask the optimizer for the job's configuration and draw the seed whose curve the
        trial sees; False (the trial declined) when the optimizer has none to give."""
        got = self.opt.ask(1)
        if not got:
            self.sched.decline(job.trial_id, finished=self.opt.finished)
            return False
        c = got[0]
        self.cands[job.trial_id] = c
        self.sched.attach(job.trial_id, c.to_dict())
        i = self.table.lookup(c.params)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, job.trial_id, CURVE_DRAW_KEY]))
        self.draws[job.trial_id] = (i, self.table.curves[i][rng.integers(len(self.table.curves[i]))])
        return True

    def _finish_next(self) -> None:
        """The job that ends first reports its rung; the decisions update the incumbent and
        tell the optimizer; the trace gets the epochs consumed so far and the regret."""
        end, _, start, job = heapq.heappop(self.running)
        self.now = end
        self.done_epochs += end - start
        _, curve = self.draws[job.trial_id]
        self.sched.report(job.trial_id, job.rung, -self.table.sign * curve[job.epochs_to - 1])
        for d in self.sched.pop_decisions():
            if d.status == "complete" and d.loss < self.inc_loss:
                i = self.draws[d.trial_id][0]
                self.inc_loss, self.inc_regret = d.loss, self.table.regret(i, self.E)
                self.inc_params = self.table.configs[i]
            if d.tell:
                _told(self.opt, self.cands[d.trial_id], d)
        consumed = self.done_epochs + sum(self.now - s for _, _, s, _ in self.running)
        self.trace_e.append(consumed)
        self.trace_r.append(self.inc_regret)
        if self.reached is None and self.inc_regret <= self.tol:
            self.reached = consumed


def compare_fidelity(
    table: CurveTable,
    spec: FidelitySpec,
    optimizers: list[str],
    schedulers: list[str],
    seeds: int,
    epoch_budget: int,
    *,
    workers: int = 1,
    target: float | None = None,
) -> dict[str, Any]:
    """Every (optimizer, scheduler) over seeds 0..seeds-1; :func:`summarize`d, with the
    ratio of full fidelity's median epochs to target over each scheduler's."""
    out: dict[str, Any] = {}
    for name in optimizers:
        rows = {}
        for sch in schedulers:
            s = FidelitySpec(
                sch,
                spec.min_epochs,
                spec.max_epochs,
                spec.eta,
                spec.brackets if sch == "hyperband" else None,
                spec.n_configs if sch == "sha" else None,
            )
            rows[sch] = summarize(
                [
                    simulate_fidelity(table, s, name, k, epoch_budget, workers=workers, target=target)
                    for k in range(seeds)
                ]
            )
        if "none" in rows:
            base = rows["none"]["median_epochs_to_target"]
            for r in rows.values():
                m = r["median_epochs_to_target"]
                r["speedup_vs_full"] = base / m if math.isfinite(base) and m > 0 else math.nan
        out[name] = rows
    return out


def _quantile(x: np.ndarray, q: float) -> float:
    """``np.percentile`` (linear) where inf (an unreached seed) stays inf, never NaN."""
    big = np.where(np.isfinite(x), x, 1e300)
    v = float(np.percentile(big, q))
    return math.inf if v >= 1e299 else v


def summarize(runs: list[FidelityRun]) -> dict[str, Any]:
    """Median (and quartiles) of epochs to target (unreached: inf), reached fraction,
    final regret; ``epochs_to_target`` / ``final_regret`` / ``epochs_total`` per seed."""
    e = np.array([math.inf if r.epochs_to_target is None else r.epochs_to_target for r in runs])
    fr = np.array([r.final_regret for r in runs])
    return {
        "runs": len(runs),
        "median_epochs_to_target": float(np.median(e)),
        "q25_epochs_to_target": _quantile(e, 25),
        "q75_epochs_to_target": _quantile(e, 75),
        "reached": float(np.mean(np.isfinite(e))),
        "median_final_regret": float(np.median(fr)),
        "q25_final_regret": float(np.percentile(fr, 25)),
        "q75_final_regret": float(np.percentile(fr, 75)),
        "mean_epochs_total": float(np.mean([r.epochs_total for r in runs])),
        "mean_trials": float(np.mean([r.trials for r in runs])),
        "mean_complete": float(np.mean([r.complete for r in runs])),
        "mean_pruned": float(np.mean([r.pruned for r in runs])),
        "epochs_to_target": [r.epochs_to_target for r in runs],
        "final_regret": [float(v) for v in fr],
        "epochs_total": [float(r.epochs_total) for r in runs],
    }
