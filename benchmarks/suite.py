"""A COCO-style fixed-budget score on vprsearch's own function suite (``optimizers.py --suite``).

The score of an optimizer at a budget is the fraction of (function, instance, target)
triples it reaches: a run reaches target t when its best error ``f - f*`` within the
budget is <= t, targets log-spaced 1e2, 1e1, ..., 1e-8 (11), as COCO's fixed-budget
view (Hansen et al. 2021, "COCO: a platform for comparing continuous optimizers in a
black-box setting", Optimization Methods and Software 36(1); the runtime ECDF over
targets read at one budget). A problem is a function of
:mod:`vprsearch.objectives.functions` in a variant (``shifted_rotated``: a shift and a
rotation drawn from the instance seed; ``asymmetric``: the box [0.25 lb, ub]); instance
k is seed k of the problem and of the optimizer. The interval is a percentile
bootstrap over (function, variant, instance) units (2000 resamples, seeded).

Runs are written as JSON lines to ``--suite-out`` as they finish; a run already in the
file is not run again, so an interrupted benchmark resumes where it stopped. The
optimizers are vprsearch names, ``NAME@key=value+key=value`` for options (e.g.
``roa@mode=adaptive``), the aliases in :data:`ALIASES`, and ``nevergrad:cma`` (Nevergrad's
``CMA`` through its own ask/tell, installed for the benchmark only).
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

SUITE_FUNCTIONS = (
    "sphere,schwefel_2_22,schwefel_1_2,rosenbrock,rastrigin,ackley,griewank,step,quartic,schwefel_2_26,styblinski_tang"
)
SUITE_VARIANTS = "shifted_rotated,asymmetric"
TARGETS = tuple(10.0**k for k in range(2, -9, -1))  # 1e2 .. 1e-8
ORIGINAL = {"update": "sequential", "clamp": "original", "best": "original"}
ALIASES: dict[str, tuple[str, dict]] = {
    "roa-original": ("roa", ORIGINAL),
    "roa-adaptive": ("roa", {"mode": "adaptive"}),
    **{
        f"roa-adaptive-no-{a}": ("roa", {"mode": "adaptive", "ablate": [a]})
        for a in ("lhs", "invariant", "jade", "greedy", "local", "restart", "flat", "stall")
    },
    "roa-adaptive-no-flat-stall": ("roa", {"mode": "adaptive", "ablate": ["flat", "stall"]}),  # the mode before them
}


def parse_optimizer(spec: str) -> tuple[str, dict]:
    """``NAME@k=v+k=v`` or an alias -> (registered name, options); values as JSON where they parse."""
    if spec in ALIASES:
        return ALIASES[spec]
    name, _, rest = spec.partition("@")
    opts: dict[str, Any] = {}
    for item in filter(None, rest.split("+")):
        k, _, v = item.partition("=")
        try:
            opts[k] = json.loads(v)
        except json.JSONDecodeError:
            opts[k] = v
    return name, opts


def _nevergrad_cma(problem: Any, seed: int, budget: int) -> tuple[float, int]:
    """Nevergrad's CMA on the unit cube (mapped to the problem's box), its ask/tell loop."""
    import nevergrad as ng

    param = ng.p.Array(shape=(problem.dim,), lower=0.0, upper=1.0)
    param.random_state = np.random.RandomState(seed)
    opt = ng.optimizers.CMA(parametrization=param, budget=budget, num_workers=1)
    best = math.inf
    for _ in range(budget):
        cand = opt.ask()
        x = problem.lb + np.clip(cand.value, 0.0, 1.0) * (problem.ub - problem.lb)
        e = float(problem(x))
        best = min(best, e)
        opt.tell(cand, e)
    return best, budget


def _vprsearch(problem: Any, spec: str, seed: int, budget: int) -> tuple[float, int]:
    """A registered optimizer's ask/tell loop (one candidate per ask) on the problem."""
    from vprsearch.optimizers import Result, make_optimizer
    from vprsearch.space.core import Space

    name, opts = parse_optimizer(spec)
    space = Space.from_dict(
        {
            "name": problem.name,
            "objective": {"function": problem.name},
            "params": {
                f"x{i}": {"type": "float", "low": float(lo), "high": float(hi)}
                for i, (lo, hi) in enumerate(zip(problem.lb, problem.ub))
            },
        }
    )
    opt = make_optimizer(name, space, seed=seed, budget=budget, **opts)
    best, evals, empty = math.inf, 0, 0
    try:
        while not opt.finished and evals < budget:
            cands = opt.ask(1)
            if not cands:
                empty += 1
                if empty > 3:
                    raise RuntimeError(f"{spec}: ask() returned nothing with nothing pending")
                continue
            empty = 0
            losses = [float(problem(np.array([c.params[f"x{i}"] for i in range(problem.dim)]))) for c in cands]
            evals += len(cands)
            best = min(best, *losses)
            opt.tell([Result(c, "ok", v) for c, v in zip(cands, losses)])
    finally:
        opt.close()
    return best, evals


def run_suite_job(job: dict) -> dict:
    """One run: the best error within the budget, the evaluations and the seconds."""
    from vprsearch.objectives.functions import make_function

    problem = make_function(job["function"], job["dim"], job["variant"], seed=job["seed"])
    t0 = time.perf_counter()
    out = dict(job)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if job["optimizer"] == "nevergrad:cma":
                best, evals = _nevergrad_cma(problem, job["seed"], job["budget"])
            else:
                best, evals = _vprsearch(problem, job["optimizer"], job["seed"], job["budget"])
        out.update(error=best, evals=evals)
    except Exception as e:  # noqa: BLE001 - one broken optimizer must not stop the rest
        out["failed"] = f"{type(e).__name__}: {e}"
    out["seconds"] = time.perf_counter() - t0
    return out


def job_key(job: dict) -> tuple:
    return (job["optimizer"], job["function"], job["variant"], job["dim"], job["budget"], job["seed"])


def suite_jobs(
    optimizers: list[str], functions: list[str], variants: list[str], dim: int, budgets: list[int], seeds: range
) -> list[dict]:
    """Seed-major order, so a run cut short has every optimizer on the same first instances."""
    return [
        {"optimizer": o, "function": f, "variant": v, "dim": dim, "budget": b, "seed": s}
        for s in seeds
        for b in budgets
        for o in optimizers
        for f in functions
        for v in variants
    ]


def read_done(path: Path) -> dict[tuple, dict]:
    """The runs already in the JSON-lines file (a torn last line is ignored)."""
    done: dict[tuple, dict] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[job_key(r)] = r
    return done


def score(runs: list[dict], targets: tuple[float, ...] = TARGETS) -> float:
    """Fraction of (run, target) pairs with error <= target (a failed run reaches none)."""
    hits = [sum(r.get("error", math.inf) <= t for t in targets) for r in runs]
    return float(np.mean(hits)) / len(targets) if hits else math.nan


def bootstrap(runs: list[dict], reps: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % percentile interval of the score, resampling (function, variant, instance) units."""
    if not runs:
        return math.nan, math.nan
    per = np.array([sum(r.get("error", math.inf) <= t for t in TARGETS) / len(TARGETS) for r in runs])
    rng = np.random.default_rng(seed)
    means = per[rng.integers(len(per), size=(reps, len(per)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def unit_scores(runs: list[dict]) -> dict[tuple, float]:
    """(function, variant, seed) -> the fraction of targets that run reached."""
    return {
        (r["function"], r["variant"], r["seed"]): sum(r.get("error", math.inf) <= t for t in TARGETS) / len(TARGETS)
        for r in runs
    }


def paired(runs: list[dict], reference: str, optimizers: list[str], budgets: list[int], reps: int = 2000) -> None:
    """Each optimizer minus ``reference`` on the same units: mean difference and a 95 % paired bootstrap."""
    print(f"\nPaired differences against {reference} (same function, variant and seed; 95 % bootstrap):\n")
    print("| optimizer | " + " | ".join(f"budget {b}" for b in budgets) + " |")
    print("|---|" + "---|" * len(budgets))
    for o in optimizers:
        if o == reference:
            continue
        cells = []
        for b in budgets:
            ref = unit_scores([r for r in runs if r["optimizer"] == reference and r["budget"] == b])
            mine = unit_scores([r for r in runs if r["optimizer"] == o and r["budget"] == b])
            keys = sorted(set(ref) & set(mine))
            if not keys:
                cells.append("-")
                continue
            diff = np.array([mine[k] - ref[k] for k in keys])
            means = diff[np.random.default_rng(0).integers(len(diff), size=(reps, len(diff)))].mean(axis=1)
            lo, hi = np.percentile(means, [2.5, 97.5])
            cells.append(f"{diff.mean():+.3f} [{lo:+.3f}, {hi:+.3f}]")
        print(f"| {o} | " + " | ".join(cells) + " |")


def report(runs: list[dict], optimizers: list[str], budgets: list[int]) -> list[dict]:
    """One row per optimizer and budget: score, interval, runs and seeds; printed as a table.

    Only the (function, variant, seed) units that every optimizer finished at a budget
    are scored, so the rows compare the same problems.
    """
    rows = []
    print("\n| optimizer | " + " | ".join(f"budget {b}" for b in budgets) + " |")
    print("|---|" + "---|" * len(budgets))
    common: dict[int, set] = {}
    for b in budgets:
        sets = [
            {(r["function"], r["variant"], r["seed"]) for r in runs if r["optimizer"] == o and r["budget"] == b}
            for o in optimizers
        ]
        common[b] = set.intersection(*sets) if sets else set()
    for o in optimizers:
        cells = []
        for b in budgets:
            mine = [
                r
                for r in runs
                if r["optimizer"] == o and r["budget"] == b and (r["function"], r["variant"], r["seed"]) in common[b]
            ]
            s, (lo, hi) = score(mine), bootstrap(mine)
            seeds = len({r["seed"] for r in mine})
            rows.append(
                {
                    "optimizer": o,
                    "budget": b,
                    "score": s,
                    "low": lo,
                    "high": hi,
                    "runs": len(mine),
                    "seeds": seeds,
                    "failed": sum("failed" in r for r in mine),
                    "seconds": sum(r.get("seconds", 0.0) for r in mine),
                }
            )
            cells.append(f"{s:.3f} [{lo:.3f}, {hi:.3f}]" if mine else "-")
        print(f"| {o} | " + " | ".join(cells) + " |")
    for b in budgets:
        seeds = sorted({u[2] for u in common[b]})
        print(f"budget {b}: {len(common[b])} (function, variant, seed) units, seeds {seeds[:1]}..{seeds[-1:]}")
    return rows


def run_suite(a: Any) -> int:
    """``--suite``: run what is missing (JSON lines, resumable), then print the scores."""
    import multiprocessing as mp

    optimizers = a.suite_optimizers.split(",")
    functions, variants = a.suite_functions.split(","), a.suite_variants.split(",")
    # "20d" is 20 x the dimension (COCO's budgets per dimension), else a count
    budgets = [int(float(b[:-1]) * a.suite_dim) if b.endswith("d") else int(b) for b in a.suite_budgets.split(",")]
    out = Path(a.suite_out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = read_done(out)
    first = int(getattr(a, "suite_seed_start", 0))
    if first < 0:
        sys.exit(f"--suite-seed-start: must be >= 0, got {first}")
    seeds = range(first, first + a.suite_seeds)
    jobs = [
        j for j in suite_jobs(optimizers, functions, variants, a.suite_dim, budgets, seeds) if job_key(j) not in done
    ]
    print(f"{len(jobs)} runs to do, {len(done)} in {out}", file=sys.stderr)
    t0 = time.perf_counter()
    if jobs and not a.suite_report_only:
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(max(1, a.jobs)) as pool, out.open("a") as fh:
            for i, r in enumerate(pool.imap_unordered(run_suite_job, jobs)):
                fh.write(json.dumps(r) + "\n")
                fh.flush()
                done[job_key(r)] = r
                if (i + 1) % 100 == 0:
                    print(f"  {i + 1}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    runs = [
        r
        for r in done.values()
        if r["optimizer"] in optimizers
        and r["budget"] in budgets
        and r["function"] in functions
        and r["variant"] in variants
        and r["dim"] == a.suite_dim
        and r["seed"] in seeds
    ]
    for r in runs:
        if "failed" in r:
            print(f"  failed: {job_key(r)}: {r['failed']}", file=sys.stderr)
    print(f"\n### Fixed-budget score, d {a.suite_dim}, targets 1e2..1e-8 (fraction reached, 95 % bootstrap)")
    rows = report(runs, optimizers, budgets)
    if a.suite_paired:
        paired(runs, a.suite_paired, optimizers, budgets)
    if a.suite_table:
        Path(a.suite_table).write_text(json.dumps({"argv": sys.argv[1:], "rows": rows}, indent=1))
    return 0
