"""Benchmark every registered optimizer on the classic functions.

Usage (from the repository root)::

    python benchmarks/optimizers.py --quick
    python benchmarks/optimizers.py --dims 2,10,30 --budgets 200,2000,20000 --seeds 10 \\
        --functions sphere,rastrigin,ackley --optimizers random,roa,nlopt:bobyqa \\
        --variants origin,shifted,shifted_rotated,asymmetric --jobs 2
    python benchmarks/optimizers.py --driver-scaling     # Study overhead at 1e3..1e5 evals
    python benchmarks/optimizers.py --suite --suite-seeds 10 --jobs 2   # fixed-budget score, d 5

For each optimizer x function x variant x dim x budget x seed it runs an ask/tell
loop (``--batch`` candidates per ask, each told at once) on the error ``f - f*`` of
``vprsearch.objectives.functions`` (the problem's shift/rotation drawn from the run
seed) and records the best error, the evaluations used (an nlopt local method may
stop before the budget) and the optimizer's overhead: wall time inside ``ask`` and
``tell`` only, the function excluded, per evaluation, in microseconds. Every
candidate is evaluated (this loop does not de-duplicate; ``Study`` does).

Printed: median and IQR of the final error per cell, evaluations used, overhead, and
Kudela's centre-bias ratio per optimizer (Kudela 2022, Nature Machine Intelligence
4:1239): ``exp(mean_f log(mean_s max(e_shifted, 1e-8) / mean_s max(e_origin, 1e-8)))``
(geometric mean over functions of mean error shifted / mean error at the origin,
errors floored at 1e-8); above 10 the optimizer is centre-biased. Then the serial
framework overhead per trial of ``vprsearch.study.Study`` at d 10 (ask + tell +
de-duplication + records, i.e. its wall time minus the objective's; goal <= 1 ms).
Everything is written to ``--out`` (JSON). Not run by the tests.

Optimizers whose cost grows quickly with the number of trials are capped
(``--caps``, default ``optuna:tpe=500,optuna:cmaes=500``: through Optuna, TPE's
time per trial grows with its history and CMA-ES costs ~5-10 ms per trial here,
against ~20-200 us for the others, so 2000-20000 evaluations take minutes to hours
per run); skipped cells are listed, ``--caps none`` lifts the caps. ``grid`` gets ``grid.points`` = the largest p with p^d <= budget
(at least 2), so it runs a complete grid where the budget allows one.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import queue
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from vprsearch.objectives.functions import FUNCTIONS, VARIANTS, function_objective, make_function
from vprsearch.optimizers import OptimizerError, Result, available_optimizers, make_optimizer
from vprsearch.space.core import Space

FLOOR = 1e-8
BIAS_THRESHOLD = 10.0
QUICK = {"dims": "2,10", "budgets": "200,2000", "seeds": 5, "functions": "sphere,rastrigin,ackley,rosenbrock"}
DEFAULT_FUNCTIONS = "sphere,schwefel_2_22,schwefel_1_2,rosenbrock,rastrigin,ackley,griewank"


def grid_points(budget: int, dim: int) -> int:
    """The largest p >= 2 with p^d <= budget (2 if even 2^d exceeds it)."""
    p = max(2, int(math.floor(budget ** (1.0 / dim) + 1e-9)))
    while p > 2 and p**dim > budget:
        p -= 1
    return p


def function_space(function: str, variant: str, dim: int, budget: int) -> Space:
    """The space of a benchmark problem: the variant's default box, x0..x{d-1}.

    ``grid.points`` is the largest per-axis level count whose full grid fits the
    budget, so ``grid`` spends its budget on a complete grid where it can.
    """
    p = make_function(function, dim, variant, seed=0)  # only for its box
    return Space.from_dict(
        {
            "name": f"{function}_{variant}_{dim}",
            "objective": {"function": function, "variant": variant},
            "params": {"x": {"type": "float", "low": float(p.lb[0]), "high": float(p.ub[0]), "size": dim}},
            "grid": {"points": grid_points(budget, dim)},
        }
    )


def run_one(job: dict) -> dict:
    """One ask/tell run; returns the job with error, evals, overhead_us, seconds."""
    space = function_space(job["function"], job["variant"], job["dim"], job["budget"])
    f = function_objective(space, job["seed"])
    out = dict(job)
    t_wall = time.perf_counter()
    try:
        with warnings.catch_warnings():  # grid: "budget below the grid size" is expected
            warnings.simplefilter("ignore", UserWarning)
            opt = make_optimizer(job["optimizer"], space, seed=job["seed"], budget=job["budget"])
    except OptimizerError as e:
        out["skipped"] = str(e)
        return out
    best, evals, overhead, empty = math.inf, 0, 0.0, 0
    try:
        while not opt.finished:
            t0 = time.perf_counter()
            cands = opt.ask(job["batch"])
            overhead += time.perf_counter() - t0
            if not cands:
                empty += 1
                if empty > 3:
                    raise RuntimeError("ask() returned no candidate with nothing pending")
                continue
            empty = 0
            losses = [f(c.params) for c in cands]  # the function: not overhead
            evals += len(cands)
            best = min(best, *losses)
            t0 = time.perf_counter()
            opt.tell([Result(c, "ok", v) for c, v in zip(cands, losses)])
            overhead += time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - one broken optimizer must not stop the rest
        out["failed"] = f"{type(e).__name__}: {e}"
    finally:
        opt.close()
    out.update(
        error=float(best), evals=evals, seconds=time.perf_counter() - t_wall, overhead_us=1e6 * overhead / max(evals, 1)
    )
    return out


def study_overhead(optimizer: str, dim: int, budget: int) -> dict:
    """Serial framework overhead per trial: Study's wall time minus the objective's."""
    from vprsearch.study import Study

    space = function_space("sphere", "shifted", dim, budget)
    with warnings.catch_warnings():  # grid: "budget below the grid size" is expected here
        warnings.simplefilter("ignore", UserWarning)
        study = Study(space, optimizer=optimizer, budget=budget, seed=0)
    study.run()
    n = len(study.trials)
    return {
        "optimizer": optimizer,
        "dim": dim,
        "budget": budget,
        "trials": n,
        "evaluations": study.n_evaluations,
        "ms_per_trial": 1e3 * study.overhead_seconds / max(n, 1),
    }


def _cheap_sphere(params: dict) -> float:
    """Sum of squares of the decoded values: ~1 µs, so the driver's own cost dominates."""
    return sum(v * v for v in params.values())


def driver_overhead(optimizer: str, evaluations: int, journal: bool, space_file: str) -> dict:
    """The Study's own cost per evaluation: ``Study.run`` wall time minus the objective's.

    ``journal``: with a run folder (journal.sqlite, leaderboard.json; plots off, since
    matplotlib at the end would swamp the per-evaluation figure), else none. The
    objective's time is measured by calling it again on every trial's parameters in a
    plain loop (the executor's own timing would also count ``execute_trial``'s
    work, which is driver overhead). Study construction is left out; the final
    leaderboard write is in.
    """
    import tempfile

    from vprsearch.study import Study

    space = Space.from_yaml(space_file)
    with tempfile.TemporaryDirectory(prefix="vprsearch-driver-") as tmp:
        # a short warm-up run first: imports and first calls (executors, journal,
        # leaderboard) would otherwise weigh on the smallest budget only
        Study(
            space,
            optimizer=optimizer,
            budget=50,
            seed=1,
            objective=_cheap_sphere,
            plots=False,
            test_best=False,
            run_dir=Path(tmp) / "warm-up" if journal else None,
        ).run()
        study = Study(
            space,
            optimizer=optimizer,
            budget=evaluations,
            seed=0,
            objective=_cheap_sphere,
            plots=False,
            test_best=False,
            run_dir=Path(tmp) / "run" if journal else None,
        )
        t0 = time.perf_counter()
        study.run()
        wall = time.perf_counter() - t0
        evals = [t.params for t in study.trials.values() if t.repeat_of is None]
        t0 = time.perf_counter()
        for params in evals:
            _cheap_sphere(params)
        objective = time.perf_counter() - t0
    return {
        "optimizer": optimizer,
        "evaluations": len(evals),
        "trials": len(study.trials),
        "journal": journal,
        "seconds": wall,
        "objective_seconds": objective,
        "us_per_eval": 1e6 * (wall - objective) / max(len(evals), 1),
        "us_per_trial": 1e6 * (wall - objective) / max(len(study.trials), 1),
    }


def driver_scaling(a: argparse.Namespace) -> int:
    """``--driver-scaling``: Study overhead per evaluation at growing budgets, printed as a table.

    Each cell runs in a fresh child process (killed after ``--run-timeout`` s, then
    reported as such), so one cell's memory and caches do not bleed into the next.
    """
    sizes = [int(v) for v in a.driver_evals.split(",")]
    opts = a.driver_optimizers.split(",")
    rows: list[dict] = []
    print(
        f"\n### Study overhead per evaluation ({a.driver_space}, cheap objective, serial "
        f"executor; goal <= 30 µs without a run folder, <= 60 µs with the journal, "
        f"ratio to {sizes[0]} <= 1.5)\n"
    )
    # A repeat (an identical decoded configuration) is a trial but not an evaluation:
    # an optimizer that converges (roa) spends many trials per evaluation, so µs per
    # trial is printed too.
    print(
        f"| optimizer | evaluations | µs/eval no run folder | µs/eval with journal | "
        f"ratio to {sizes[0]} (no run folder / journal) | trials | µs/trial (no run "
        f"folder / journal) |"
    )
    print("|---|---|---|---|---|---|---|")
    first: dict[tuple, float] = {}
    for opt in opts:
        for n in sizes:
            cells, per_trial, trials = [], [], "-"
            for journal in (False, True):
                r = _killable(driver_overhead, (opt, n, journal, a.driver_space), a.run_timeout)
                if isinstance(r, str):
                    rows.append({"optimizer": opt, "evaluations": n, "journal": journal, "failed": r})
                    cells.append((None, r))
                    continue
                rows.append(r)
                per_trial.append(f"{r['us_per_trial']:.1f}")
                trials = str(r["trials"]) if not journal else trials
                first.setdefault((opt, journal), r["us_per_eval"])
                cells.append((r["us_per_eval"], r["us_per_eval"] / first[(opt, journal)]))
            us = [f"{u:.1f}" if u is not None else f"({why})" for u, why in cells]
            ratio = [f"{q:.2f}" if u is not None else "-" for u, q in cells]
            print(
                f"| {opt} | {n} | {us[0]} | {us[1]} | {ratio[0]} / {ratio[1]} | {trials} | "
                f"{' / '.join(per_trial) or '-'} |",
                flush=True,
            )
    out = Path(a.driver_out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"argv": sys.argv[1:], "space": a.driver_space, "rows": rows}, indent=1))
    print(f"\nwrote {out}", file=sys.stderr)
    return 0


def _worker(inbox: Any, outbox: Any) -> None:
    for job in iter(inbox.get, None):
        outbox.put(run_one(job))


def run_all(jobs: list[dict], n_workers: int, timeout: float) -> list[dict]:
    """Run the jobs in ``n_workers`` processes, killing any run over ``timeout`` s.

    A hard kill is the only guard that works: a library stuck in C code that holds
    the GIL (seen with nlopt's NEWUOA on a function made piecewise constant by the
    12-digit decoding) ignores signals and never returns.
    """
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    outbox = ctx.Queue()
    todo = list(enumerate(jobs))[::-1]
    workers: dict[int, tuple] = {}  # slot -> (process, inbox, job index, start)
    runs: list[dict] = []
    t0 = time.perf_counter()

    def start(slot: int) -> None:
        inbox = ctx.Queue()
        proc = ctx.Process(target=_worker, args=(inbox, outbox), daemon=True)
        proc.start()
        workers[slot] = (proc, inbox, None, 0.0)

    def feed(slot: int) -> None:
        proc, inbox, _, _ = workers[slot]
        if todo:
            i, job = todo.pop()
            inbox.put(dict(job, index=i, slot=slot))
            workers[slot] = (proc, inbox, i, time.perf_counter())
        else:
            inbox.put(None)
            workers[slot] = (proc, inbox, None, 0.0)

    for slot in range(max(1, n_workers)):
        start(slot)
        feed(slot)
    while any(w[2] is not None for w in workers.values()):
        try:
            r = outbox.get(timeout=1.0)
        except queue.Empty:
            r = None
        if r is not None:
            slot = r.pop("slot")
            r.pop("index")
            runs.append(r)
            feed(slot)
            if len(runs) % 200 == 0:
                print(f"  {len(runs)}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        now = time.perf_counter()
        for slot, (proc, _, i, since) in list(workers.items()):
            if i is not None and now - since > timeout:
                proc.kill()
                proc.join()
                runs.append(dict(jobs[i], failed=f"timeout: killed after {timeout:.0f} s"))
                start(slot)
                feed(slot)
    for proc, *_ in workers.values():
        proc.join(timeout=5)
    return runs


def _call_into(fn: Any, args: tuple, outbox: Any) -> None:
    try:
        outbox.put(fn(*args))
    except Exception as e:  # noqa: BLE001
        outbox.put(f"{type(e).__name__}: {e}")


def _killable(fn: Any, args: tuple, timeout: float) -> Any:
    """fn(*args) in a child process, killed after ``timeout`` s (then a message)."""
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    outbox = ctx.Queue()
    proc = ctx.Process(target=_call_into, args=(fn, args, outbox), daemon=True)
    proc.start()
    try:
        return outbox.get(timeout=timeout)
    except queue.Empty:
        return f"timeout: killed after {timeout:.0f} s"
    finally:
        proc.kill()
        proc.join()


# ------------------------------------------------------------- summaries
def _fmt(v: float) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.2g}"


def summarise(runs: list[dict]) -> dict[tuple, dict]:
    cells: dict[tuple, list[dict]] = {}
    for r in runs:
        if "error" in r and "failed" not in r:
            key = (r["optimizer"], r["function"], r["variant"], r["dim"], r["budget"])
            cells.setdefault(key, []).append(r)
    out = {}
    for key, rs in cells.items():
        e = np.array([r["error"] for r in rs])
        q25, med, q75 = np.percentile(e, [25, 50, 75])
        out[key] = {
            "median": float(med),
            "q25": float(q25),
            "q75": float(q75),
            "mean_floored": float(np.mean(np.maximum(e, FLOOR))),
            "evals": float(np.median([r["evals"] for r in rs])),
            "overhead_us": float(np.median([r["overhead_us"] for r in rs])),
            "seeds": len(rs),
        }
    return out


def bias_ratio(
    summary: dict, optimizer: str, dim: int, budget: int, functions: list[str], variant: str = "shifted"
) -> float | None:
    """Kudela's ratio: geometric mean over functions of mean error variant / origin."""
    logs = []
    for fn in functions:
        a = summary.get((optimizer, fn, variant, dim, budget))
        b = summary.get((optimizer, fn, "origin", dim, budget))
        if a is None or b is None:
            return None
        logs.append(math.log(a["mean_floored"] / b["mean_floored"]))
    return float(math.exp(np.mean(logs))) if logs else None


def print_tables(summary: dict, cfg: dict) -> dict:
    ratios = {}
    cols = [(f, v) for f in cfg["functions"] for v in cfg["variants"]]
    for dim in cfg["dims"]:
        for budget in cfg["budgets"]:
            print(
                f"\n### d = {dim}, budget = {budget} evaluations, {cfg['seeds']} seeds: "
                f"median (IQR) of the final error f - f*\n"
            )
            head = ["optimizer"] + [f"{f} {v}" for f, v in cols] + ["evals", "µs/eval", "bias ratio"]
            print("| " + " | ".join(head) + " |")
            print("|" + "---|" * len(head))
            for opt in cfg["optimizers"]:
                row, evals, over = [opt], [], []
                for f, v in cols:
                    s = summary.get((opt, f, v, dim, budget))
                    if s is None:
                        row.append("skipped")
                        continue
                    row.append(f"{_fmt(s['median'])} ({_fmt(s['q75'] - s['q25'])})")
                    evals.append(s["evals"])
                    over.append(s["overhead_us"])
                if not evals:
                    continue
                r = bias_ratio(summary, opt, dim, budget, cfg["functions"])
                ratios[f"{opt}|{dim}|{budget}"] = r
                flag = " (biased)" if r is not None and r > BIAS_THRESHOLD else ""
                row += [f"{np.median(evals):.0f}", f"{np.median(over):.0f}", (_fmt(r) + flag) if r is not None else "-"]
                print("| " + " | ".join(row) + " |")
    # The README table: one line per optimizer, the ratio at every (dim, budget).
    print("\n### Centre-bias ratio (Kudela 2022; > 10 = centre-biased) and overhead\n")
    keys = [(d, b) for d in cfg["dims"] for b in cfg["budgets"]]
    head = ["optimizer"] + [f"ratio d{d} n{b}" for d, b in keys] + ["µs/eval (median)"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for opt in cfg["optimizers"]:
        over = [s["overhead_us"] for k, s in summary.items() if k[0] == opt]
        if not over:
            continue
        row = [opt] + [_fmt(ratios.get(f"{opt}|{d}|{b}") or math.nan) for d, b in keys]
        print("| " + " | ".join(row + [f"{np.median(over):.0f}"]) + " |")
    return ratios


# ------------------------------------------------------------------ main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--dims", default=None, help="comma list (default 2,10,30)")
    p.add_argument("--budgets", default=None, help="function evaluations, comma list (default 200,2000,20000)")
    p.add_argument("--seeds", type=int, default=None, help="seeds 0..n-1 (default 10)")
    p.add_argument(
        "--functions", default=None, help=f"comma list from {sorted(FUNCTIONS)} (default {DEFAULT_FUNCTIONS})"
    )
    p.add_argument("--optimizers", default=None, help="comma list (default: every registered)")
    p.add_argument(
        "--variants",
        default="origin,shifted",
        help=f"comma list from {VARIANTS}; origin and shifted are needed for the bias ratio",
    )
    p.add_argument("--batch", type=int, default=1, help="candidates per ask (default 1)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument(
        "--run-timeout",
        type=float,
        default=120.0,
        help="seconds before a run is killed and recorded as failed (default 120)",
    )
    p.add_argument(
        "--caps", default="optuna:tpe=500,optuna:cmaes=500", help="optimizer=max budget, comma list, or 'none'"
    )
    p.add_argument("--study-budget", type=int, default=1000, help="trials for the Study overhead measurement at d 10")
    p.add_argument("--out", default="benchmarks/results/optimizers.json")
    p.add_argument("--quick", action="store_true", help=f"defaults {QUICK}")
    p.add_argument(
        "--driver-scaling",
        action="store_true",
        help="only measure the Study's overhead per evaluation at --driver-evals "
        "evaluations, without and with a run folder (journal), and print a table",
    )
    p.add_argument(
        "--driver-evals",
        default="1000,10000,100000",
        help="evaluations for --driver-scaling (comma list; the first is the reference of the ratio)",
    )
    p.add_argument("--driver-optimizers", default="roa,random", help="optimizers for --driver-scaling (comma list)")
    p.add_argument(
        "--driver-space",
        default="search_spaces/functions/sphere.yaml",
        help="space file for --driver-scaling (its objective is replaced by a cheap sum of squares)",
    )
    p.add_argument("--driver-out", default="benchmarks/results/driver_scaling.json")
    _suite_args(p)
    return p.parse_args(argv)


def _suite_args(p: argparse.ArgumentParser) -> None:
    """The flags of ``--suite`` (benchmarks/suite.py): a COCO-style fixed-budget score."""
    from suite import SUITE_FUNCTIONS, SUITE_VARIANTS

    g = p.add_argument_group("--suite: fixed-budget score (fraction of function x instance x target reached)")
    g.add_argument("--suite", action="store_true", help="run the suite (benchmarks/suite.py) instead")
    g.add_argument(
        "--suite-optimizers",
        default="random,roa,roa-original,roa-adaptive,optuna:tpe,optuna:cmaes,nevergrad:cma,nlopt:bobyqa",
        help="comma list; NAME@key=value+key=value for options; nevergrad:cma needs nevergrad",
    )
    g.add_argument("--suite-functions", default=SUITE_FUNCTIONS)
    g.add_argument("--suite-variants", default=SUITE_VARIANTS)
    g.add_argument("--suite-dim", type=int, default=5)
    g.add_argument("--suite-budgets", default="20d,100d", help="comma list; Nd = N x dim")
    g.add_argument("--suite-seeds", type=int, default=30, help="instances S..S+n-1 (each a problem and a seed)")
    g.add_argument(
        "--suite-seed-start",
        type=int,
        default=0,
        help="S, the first instance: 0 for the evaluation instances, e.g. 100 for development ones",
    )
    g.add_argument("--suite-out", default="benchmarks/results/suite.jsonl", help="JSON lines, appended; resumes")
    g.add_argument("--suite-table", default="benchmarks/results/suite_scores.json", help="the scores (JSON)")
    g.add_argument("--suite-paired", default=None, help="also print every optimizer's paired difference to this one")
    g.add_argument("--suite-report-only", action="store_true", help="score what --suite-out holds, run nothing")


def _config(a: argparse.Namespace) -> dict:
    def pick(name: str, full: Any) -> Any:
        v = getattr(a, name)
        return v if v is not None else (QUICK[name] if a.quick else full)

    avail = list(available_optimizers())
    cfg = {
        "dims": [int(v) for v in str(pick("dims", "2,10,30")).split(",")],
        "budgets": [int(v) for v in str(pick("budgets", "200,2000,20000")).split(",")],
        "seeds": int(pick("seeds", 10)),
        "functions": str(pick("functions", DEFAULT_FUNCTIONS)).split(","),
        "optimizers": a.optimizers.split(",") if a.optimizers else avail,
        "variants": a.variants.split(","),
        "batch": a.batch,
        "caps": {} if a.caps == "none" else {k: int(v) for k, v in (c.split("=") for c in a.caps.split(",") if c)},
    }
    for f in cfg["functions"]:
        if f not in FUNCTIONS:
            sys.exit(f"--functions: unknown function {f!r}; allowed: {sorted(FUNCTIONS)}")
    for v in cfg["variants"]:
        if v not in VARIANTS:
            sys.exit(f"--variants: unknown variant {v!r}; allowed: {list(VARIANTS)}")
    for o in cfg["optimizers"]:
        if o not in avail:
            sys.exit(f"--optimizers: unknown optimizer {o!r}; registered: {avail}")
    return cfg


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    if a.driver_scaling:
        return driver_scaling(a)
    if a.suite:
        from suite import run_suite

        return run_suite(a)
    cfg = _config(a)
    jobs, skipped = [], []
    for opt in cfg["optimizers"]:
        for budget in cfg["budgets"]:
            cap = cfg["caps"].get(opt)
            if cap is not None and budget > cap:
                skipped.append(f"{opt} at budget {budget} (cap {cap})")
                continue
            for fn in cfg["functions"]:
                for variant in cfg["variants"]:
                    for dim in cfg["dims"]:
                        if dim < FUNCTIONS[fn].min_dim:
                            continue
                        for seed in range(cfg["seeds"]):
                            jobs.append(
                                {
                                    "optimizer": opt,
                                    "function": fn,
                                    "variant": variant,
                                    "dim": dim,
                                    "budget": budget,
                                    "seed": seed,
                                    "batch": cfg["batch"],
                                }
                            )
    print(f"{len(jobs)} runs, {a.jobs} process(es); skipped by caps: {skipped or 'none'}", file=sys.stderr)
    t0 = time.perf_counter()
    runs = run_all(jobs, a.jobs, a.run_timeout)
    for r in runs:
        if "failed" in r or "skipped" in r:
            print(
                f"  {r['optimizer']} {r['function']} {r['variant']} d{r['dim']} "
                f"n{r['budget']} seed {r['seed']}: {r.get('failed') or r.get('skipped')}",
                file=sys.stderr,
            )
    summary = summarise(runs)
    ratios = print_tables(summary, cfg)

    # Serial framework overhead per trial (Study), d 10, one run per optimizer.
    study_rows: list[dict] | str = []
    try:
        import vprsearch.study  # noqa: F401
    except ImportError as e:
        study_rows = f"skipped: vprsearch.study not importable ({e})"
        print(f"\nStudy overhead {study_rows}")
    else:
        print(
            f"\n### Serial framework overhead per trial (Study, d 10, shifted sphere, "
            f"budget {a.study_budget}; goal <= 1 ms)\n"
        )
        print("| optimizer | trials | evaluations | ms/trial |")
        print("|---|---|---|---|")
        for opt in cfg["optimizers"]:
            budget = min(a.study_budget, cfg["caps"].get(opt, a.study_budget))
            row = _killable(study_overhead, (opt, 10, budget), a.run_timeout)
            if isinstance(row, str):
                print(f"| {opt} | - | - | failed: {row} |")
                continue
            study_rows.append(row)
            ok = "" if row["ms_per_trial"] <= 1.0 else " (over 1 ms)"
            print(f"| {opt} | {row['trials']} | {row['evaluations']} | {row['ms_per_trial']:.3f}{ok} |")

    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "config": cfg,
                "argv": sys.argv[1:] if argv is None else argv,
                "seconds": time.perf_counter() - t0,
                "skipped_by_caps": skipped,
                "summary": [
                    dict(zip(("optimizer", "function", "variant", "dim", "budget"), k), **v)
                    for k, v in sorted(summary.items())
                ],
                "bias_ratio": ratios,
                "study_overhead": study_rows,
                "runs": runs,
            },
            indent=1,
        )
    )
    print(f"\nwrote {out} ({len(runs)} runs, {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
