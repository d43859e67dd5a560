"""``vprsearch replay``: optimizers run against a lookup table instead of training (as
NAS-Bench and HPOBench do), so they can be compared over many seeds in seconds.

Tables (format, noise estimate, "within noise of the best"): :mod:`vprsearch.replay.table`;
built from run folders by :mod:`vprsearch.replay.build`.

**Replay space.** The table's space with every parameter turned into a categorical of
its grid levels (``grid.points`` = the largest level count, so the grid optimizer
enumerates every level): ``space.decode`` always lands on a table config.

**A replayed trial** runs in a normal :class:`vprsearch.study.Study` (same budget,
repeat and failure rules as a real run) whose objective answers from the table. A
config with several stored seeds answers with *one* of them, drawn by a numpy
Generator seeded from the trial's seed, which the study derives from (replay seed,
trial number): two replays with the same seed draw the same results, other seeds
other draws, and replay sees the table's noise. The answer is that seed's metrics,
its score and its ``seconds`` (the study's compute seconds). A repeated config is
answered from its first draw at no cost, as in a real run.

**Optimizer specs** name an optimizer and options: ``NAME`` or
``NAME@key=value[@key=value...]`` (values parsed as YAML scalars), e.g.
``grid@order=shuffled``, ``roa@frame=unit``. ``all`` (:func:`all_specs`) is every
installed optimizer: ROA in both frames, grid in both orders, random, sobol, every
nlopt algorithm, mcmc, and optuna:tpe / optuna:cmaes when optuna is importable.

**Budget** = new evaluations, as in ``vprsearch run``. A budget larger than the table
is refused for grid (it asks each config once); the other optimizers ask with
replacement and are allowed, but a run evaluates at most every config once (the
report says so). The report (trials to reach within noise, regret on config means,
Bayesian probabilities) is :mod:`vprsearch.replay.report`.
"""

from __future__ import annotations

import importlib.util
import inspect
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..counts import count_error
from ..space.core import Space
from .build import load_table
from .table_model import Table

__all__ = [
    "OptimizerSpec",
    "ReplayRun",
    "all_specs",
    "check_specs",
    "draw_index",
    "parse_pair",
    "parse_spec",
    "replay_objective",
    "replay_space",
    "replay_study",
    "run_replay",
    "simulate_table",
]

SEED_DRAW_KEY = 7  # the stream that picks a trial's stored seed: SeedSequence([trial seed, SEED_DRAW_KEY])


# ------------------------------------------------------------------ specs
@dataclass(frozen=True)
class OptimizerSpec:
    """An optimizer name with options, and the label the report uses."""

    name: str
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return "@".join([self.name] + [f"{k}={v}" for k, v in self.options.items()])


def parse_spec(text: str) -> OptimizerSpec:
    """``NAME`` or ``NAME@key=value@...`` -> :class:`OptimizerSpec` (ValueError if malformed)."""
    name, *parts = [p.strip() for p in text.strip().split("@")]
    if not name:
        raise ValueError(f"optimizer spec {text!r}: no optimizer name")
    opts: dict[str, Any] = {}
    for p in parts:
        k, sep, v = p.partition("=")
        if not sep or not k:
            raise ValueError(f"optimizer spec {text!r}: {p!r} is not key=value")
        try:
            opts[k] = yaml.safe_load(v) if v else ""
        except yaml.YAMLError:
            opts[k] = v
    return OptimizerSpec(name, opts)


def _installed(package: str, name: str) -> bool:
    """Whether optuna (and, for optuna:cmaes, the cmaes package) can be imported."""
    need = [package] + (["cmaes"] if name == "optuna:cmaes" else [])
    return all(importlib.util.find_spec(p) is not None for p in need)


def parse_pair(text: str) -> tuple[str, str]:
    """``A/B`` (two spec labels; ``/`` since labels hold ``:``) -> ``(A, B)``."""
    a, sep, b = text.partition("/")
    if not sep or not a.strip() or not b.strip():
        raise ValueError(f"pair {text!r}: expected A/B, two optimizer labels")
    return a.strip(), b.strip()


def all_specs() -> list[OptimizerSpec]:
    """Every installed optimizer, ROA in both frames and grid in both orders."""
    from ..optimizers.base import available_optimizers

    out = []
    for name in available_optimizers():
        if name == "roa":
            out += [OptimizerSpec("roa", {"frame": f}) for f in ("centered", "unit")]
        elif name == "grid":
            out += [OptimizerSpec("grid", {"order": o}) for o in ("lexicographic", "shuffled")]
        elif name.startswith("optuna:") and not _installed("optuna", name):
            continue
        else:
            out.append(OptimizerSpec(name))
    return out


def _specs(optimizers: list[str | OptimizerSpec]) -> list[OptimizerSpec]:
    out: list[OptimizerSpec] = []
    for o in optimizers:
        if isinstance(o, OptimizerSpec):
            out.append(o)
        elif o.strip() == "all":
            out += all_specs()
        else:
            out.append(parse_spec(o))
    labels = [s.label for s in out]
    dup = sorted({lb for lb in labels if labels.count(lb) > 1})
    if dup:
        raise ValueError(f"optimizer(s) given more than once: {dup}")
    return out


def check_specs(table: Table, specs: list[OptimizerSpec], budget: int) -> None:
    """Refuse, before anything runs: bad names or options, a grid budget over the table."""
    from ..optimizers.base import make_optimizer

    if not specs:
        raise ValueError("replay needs at least one optimizer")
    if problem := count_error("--budget", budget):
        raise ValueError(problem)
    n = len(table.configs)
    space = replay_space(table)
    for s in specs:
        if s.name == "grid" and budget > n:
            raise ValueError(
                f"{s.label}: --budget {budget} is larger than the table's {n} "
                f"configurations and a grid asks each once; use --budget <= {n}"
            )
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                make_optimizer(s.name, space, seed=0, budget=budget, **s.options).close()
        except ValueError as e:
            raise ValueError(f"{s.label}: {e}") from None


# ------------------------------------------------------------- simulation
def draw_index(trial_seed: int, n: int) -> int:
    """Which of ``n`` stored seeds a trial draws: a Generator on (trial seed, SEED_DRAW_KEY)."""
    if n == 1:
        return 0
    rng = np.random.default_rng(np.random.SeedSequence([int(trial_seed), SEED_DRAW_KEY]))
    return int(rng.integers(n))


def replay_space(table: Table) -> Space:
    """The table's space with every parameter a categorical of its grid levels."""
    d = table.space.to_dict()
    d["params"] = {n: {"type": "categorical", "choices": list(lv)} for n, lv in zip(table.space.names, table.levels)}
    d["grid"] = {"points": max(len(lv) for lv in table.levels)}
    d["description"] = f"replay of table {table.source} ({table.fingerprint})"
    return Space.from_dict(d, source=f"replay:{table.source}")


def replay_objective(table: Table):
    """Objective ``(params, seed) -> metrics`` answering with one drawn seed of the config.

    Besides the seed's metrics, score and ``seconds`` it returns ``replay_draw`` (the
    index of the stored seed) and ``replay_seed`` (that entry's own seed). Misses
    (impossible on the replay space) are collected in ``objective.misses`` and fail
    the trial; :func:`replay_study` turns them into an error after the run.
    """
    from ..errors import TrialFailed

    def objective(params: dict[str, Any], seed: int = 0) -> dict:
        try:
            conf = table.lookup(params)
        except ValueError as err:
            objective.misses.append(str(err))
            raise TrialFailed(str(err)) from None
        i = draw_index(seed, len(conf.seeds))
        e = conf.seeds[i]
        return {**e.metrics, table.score: e.value, "seconds": e.seconds, "replay_draw": i, "replay_seed": e.seed}

    objective.misses = []
    return objective


def _make_study(
    table: Table,
    spec: OptimizerSpec,
    *,
    seed: int,
    budget: int,
    run_dir: str | Path | None = None,
    callbacks: list | None = None,
):
    """A replay Study (not run yet) and its objective."""
    from ..study.core import Study

    accepted = inspect.signature(Study.__init__).parameters
    kwargs: dict[str, Any] = {k: v for k, v in (("plots", False), ("test_best", False)) if k in accepted}
    if callbacks:
        kwargs["callbacks"] = callbacks
    if run_dir is not None:
        kwargs["run_dir"] = str(run_dir)
    objective = replay_objective(table)
    study = Study(
        replay_space(table),
        spec.name,
        budget=budget,
        seed=seed,
        objective=objective,
        optimizer_options=dict(spec.options),
        **kwargs,
    )
    return study, objective


def _run(study, objective) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="grid search on space")
        study.run()
    if objective.misses:
        raise ValueError(objective.misses[0])


def replay_study(
    table: Table,
    optimizer: str | OptimizerSpec,
    *,
    seed: int,
    budget: int,
    run_dir: str | Path | None = None,
    optimizer_options: dict[str, Any] | None = None,
):
    """Run one replay study (``run_dir`` writes a run folder that ``compare`` reads)."""
    spec = optimizer if isinstance(optimizer, OptimizerSpec) else parse_spec(optimizer)
    if optimizer_options:
        spec = OptimizerSpec(spec.name, {**spec.options, **optimizer_options})
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="grid search on space")
        study, objective = _make_study(table, spec, seed=seed, budget=budget, run_dir=run_dir)
    _run(study, objective)
    return study


@dataclass
class ReplayRun:
    """One (optimizer, seed) replay, on the table's config means.

    ``regret[t]`` is the regret (:meth:`Table.regret`) of the config the study reports
    best after ``t + 1`` evaluations (repeats do not count), ``seconds[t]`` the compute
    seconds spent by then; ``final_*`` describe the config reported at the end.
    """

    label: str
    seed: int
    evaluations: int
    repeats: int
    regret: list[float]
    seconds: list[float]
    final_params: dict[str, Any] | None
    final_observed: float | None  # the draw the optimizer saw for it
    final_regret: float | None

    def reach(self, tol: float) -> tuple[int | None, float | None]:
        """First evaluation count (1-based) with regret <= tol, and its seconds."""
        for t, r in enumerate(self.regret):
            if r <= tol:
                return t + 1, self.seconds[t]
        return None, None


def simulate_table(table: Table, spec: OptimizerSpec, seed: int, budget: int) -> ReplayRun:
    """Replay ``spec`` with ``seed`` in memory and track the reported config's regret."""
    regret: list[float] = []
    seconds: list[float] = []
    holder: dict[str, Any] = {}

    def track(trial) -> None:
        if trial.repeat_of is not None:
            return
        spent = (seconds[-1] if seconds else 0.0) + float(trial.seconds or 0.0)
        best = holder["study"].best
        regret.append(float("inf") if best is None else table.regret(table.key(best.params)))
        seconds.append(spent)

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="grid search on space")
        study, objective = _make_study(table, spec, seed=seed, budget=budget, callbacks=[track])
    holder["study"] = study
    _run(study, objective)
    best = study.best
    return ReplayRun(
        label=spec.label,
        seed=seed,
        evaluations=study.n_evaluations,
        repeats=study.n_repeats,
        regret=regret,
        seconds=seconds,
        final_params=None if best is None else dict(best.params),
        final_observed=None if best is None else float(best.value),
        final_regret=None if best is None else table.regret(table.key(best.params)),
    )


def run_replay(
    table: str | Path | Table, optimizers: list[str | OptimizerSpec], seeds: int, budget: int, out_dir: str | Path
) -> list[str]:
    """Replay every optimizer for seeds ``0..seeds-1`` into run folders; return them."""
    if problem := count_error("--seeds", seeds):
        raise ValueError(problem)
    tab = table if isinstance(table, Table) else load_table(table)
    specs = _specs(optimizers) if optimizers else []
    check_specs(tab, specs, budget)  # fail before any replay runs
    out = Path(out_dir)
    dirs = []
    for spec in specs:
        for s in range(seeds):
            d = out / f"{tab.space.name}-{spec.label.replace(':', '_')}-s{s}"
            if d.exists() and any(d.iterdir()):
                raise ValueError(
                    f"replay folder {d} already exists and is not empty: choose another --out or remove it"
                )
            replay_study(tab, spec, seed=s, budget=budget, run_dir=d)
            dirs.append(str(d))
    return dirs
