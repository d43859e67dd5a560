"""Throughput of the trial executors: trials per minute for an objective that sleeps.

Usage (from the repository root)::

    python benchmarks/study.py                       # process and dask, 1 and 2 workers
    python benchmarks/study.py --executors process --workers 1,2,4 --tasks 16 --sleep 0.5

For each executor x worker count it starts the executor (start-up time reported
apart), then keeps ``capacity`` tasks in flight — the way the driver does — until
``--tasks`` tasks of ``time.sleep(--sleep)`` have come back, and reports
``trials/min = 60 * tasks / wall``, next to the ideal ``60 * workers / sleep`` and
the efficiency (their ratio; the rest is the executor's per-task overhead).

``--driver`` also measures the driver's own overhead per trial (ask, tell,
de-duplication, the SQLite journal with its commit, leaderboard rewrites; the
objective's time excluded) with and without a run folder, on a 10-d Sphere; and
``--vpr`` the trials per minute of a tiny VPR space (ForestsNet-18, 32x32, width 8,
2 epochs) with 1 and 2 process workers.
Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import time

from vprsearch.executors import make_executor
from vprsearch.executors.base import EXECUTOR_KINDS


def run_sleep_tasks(kind: str, workers: int, tasks: int, sleep: float) -> dict:
    """Start a ``kind`` executor with ``workers`` workers, run ``tasks`` sleeps; timings."""
    t0 = time.perf_counter()
    ex = make_executor(kind, workers)
    startup = time.perf_counter() - t0
    try:
        # one warm-up task per worker, so a lazily started worker does not count
        for k in range(ex.capacity):
            ex.submit(-1 - k, time.sleep, 0.0)
        while ex.in_flight:
            ex.wait()
        done, next_key, statuses = 0, 0, {}
        t0 = time.perf_counter()
        while done < tasks:
            while next_key < tasks and ex.in_flight < ex.capacity:
                ex.submit(next_key, time.sleep, sleep)
                next_key += 1
            for o in ex.wait():
                done += 1
                statuses[o.status] = statuses.get(o.status, 0) + 1
        wall = time.perf_counter() - t0
    finally:
        ex.shutdown()
    ideal = 60.0 * workers / sleep
    rate = 60.0 * tasks / wall
    return {
        "executor": kind,
        "workers": workers,
        "tasks": tasks,
        "sleep_s": sleep,
        "startup_s": startup,
        "wall_s": wall,
        "trials_per_min": rate,
        "ideal_per_min": ideal,
        "efficiency": rate / ideal,
        "statuses": statuses,
    }


def driver_overhead(trials: int = 400) -> list[dict]:
    """Milliseconds of driver time per trial, serial executor, with and without a journal."""
    import tempfile

    from vprsearch.space.core import Space
    from vprsearch.study import Study

    space = Space.from_dict(
        {
            "name": "sph10",
            "objective": {"function": "sphere"},
            "params": {"x": {"type": "float", "low": -5, "high": 5, "size": 10}},
        }
    )
    rows = []
    for journal in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            study = Study(
                space, "random", budget=trials, seed=0, plots=False, run_dir=f"{tmp}/run" if journal else None
            )
            study.run()
            rows.append({"journal": journal, "trials": trials, "ms_per_trial": 1000 * study.overhead_seconds / trials})
    return rows


TINY_VPR = """
name: tiny-vpr
objective: {model: forestsnet, score: bcr, direction: maximize}
data: {dataset: synthetic, places: 40}
fixed: {image_size: [32, 32], epochs: 2, width: 8, stem: small, depth: 18, batch_size: 16}
reference: {keys: [depth], lr: 1.0e-3, batch_size: 16}
params:
  lr:           {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
  mixer_layers: {type: int, low: 0, high: 4}
"""


def vpr_throughput(workers: list[int], trials: int = 8) -> list[dict]:
    """Trials per minute of the tiny VPR space on the process executor."""
    import os
    import tempfile

    from vprsearch.space.core import Space
    from vprsearch.study import Study

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("VPRSEARCH_CACHE", f"{tmp}/cache")
        space_file = f"{tmp}/tiny.yaml"
        with open(space_file, "w") as fh:
            fh.write(TINY_VPR)
        space = Space.from_yaml(space_file)
        # warm the data and reference caches once, outside the timing
        Study(space, "random", budget=1, seed=99, plots=False, run_dir=f"{tmp}/warm").run()
        for w in workers:
            study = Study(
                space,
                "random",
                budget=trials,
                seed=w,
                workers=w,
                executor="process",
                plots=False,
                test_best=False,
                run_dir=f"{tmp}/w{w}",
            )
            t0 = time.perf_counter()
            study.run()
            wall = time.perf_counter() - t0
            rows.append({"workers": w, "trials": trials, "wall_s": wall, "trials_per_min": 60 * trials / wall})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--executors",
        default="process,dask",
        help=f"comma-separated, of {', '.join(EXECUTOR_KINDS)} (default: process,dask)",
    )
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts (default: 1,2)")
    p.add_argument("--tasks", type=int, default=8, help="tasks per cell (default: 8)")
    p.add_argument("--sleep", type=float, default=1.0, help="seconds each task sleeps (default: 1)")
    p.add_argument("--out", default=None, help="also write the rows as JSON to this path")
    p.add_argument("--driver", action="store_true", help="also measure driver overhead per trial")
    p.add_argument("--vpr", action="store_true", help="also measure the tiny VPR space")
    p.add_argument("--skip-sleep", action="store_true", help="skip the sleep-task table")
    a = p.parse_args(argv)
    kinds = [k.strip() for k in a.executors.split(",") if k.strip()]
    for k in kinds:
        if k not in EXECUTOR_KINDS:
            p.error(f"--executors: unknown executor {k!r}; allowed: {', '.join(EXECUTOR_KINDS)}")
    try:
        counts = [int(w) for w in a.workers.split(",")]
    except ValueError:
        p.error(f"--workers must be comma-separated integers, got {a.workers!r}")
    if a.tasks < 1 or a.sleep <= 0:
        p.error(f"--tasks must be >= 1 and --sleep > 0, got {a.tasks} and {a.sleep}")

    out: dict = {}
    if a.driver:
        out["driver"] = driver_overhead()
        print("driver overhead per trial (serial, 10-d sphere, random search):")
        for r in out["driver"]:
            print(f"  journal={str(r['journal']):5}  {r['ms_per_trial']:.2f} ms/trial")
    if a.vpr:
        out["vpr"] = vpr_throughput(counts)
        print("tiny VPR space (ForestsNet-18, 32x32, width 8, 2 epochs), process executor:")
        for r in out["vpr"]:
            print(
                f"  workers={r['workers']}  {r['trials']} trials in {r['wall_s']:.1f} s = "
                f"{r['trials_per_min']:.1f} trials/min"
            )
    if a.skip_sleep:
        if a.out:
            with open(a.out, "w") as fh:
                json.dump(out, fh, indent=2)
        return 0
    rows = [run_sleep_tasks(k, w, a.tasks, a.sleep) for k in kinds for w in counts if not (k == "serial" and w != 1)]
    out["sleep"] = rows
    print(
        f"{'executor':<9} {'workers':>7} {'tasks':>5} {'start s':>8} {'wall s':>7} "
        f"{'trials/min':>10} {'ideal':>6} {'eff':>5}  statuses"
    )
    for r in rows:
        print(
            f"{r['executor']:<9} {r['workers']:>7} {r['tasks']:>5} {r['startup_s']:>8.2f} "
            f"{r['wall_s']:>7.2f} {r['trials_per_min']:>10.1f} {r['ideal_per_min']:>6.0f} "
            f"{r['efficiency']:>5.1%}  {r['statuses']}"
        )
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
