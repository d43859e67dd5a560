"""Rank stability of the trial objective: does a second training seed keep the order?

Usage (from the repository root)::

    python benchmarks/objective_noise.py                                   # forestsnet, 12 configs x seeds 0 1
    python benchmarks/objective_noise.py --space search_spaces/capsnet.yaml --workers 2
    python benchmarks/objective_noise.py --data ../shared/datasets/nordland64 --data-format sequence \\
        --set epochs=4 --out benchmarks/figures/objective_noise_nordland.jsonl

It draws ``--configs`` configurations from the space with the project's own seeded
``sobol`` (default) or ``random`` optimizer (``--sampler``, ``--sample-seed``; the
points are decoded by :meth:`vprsearch.space.core.Space.decode`), trains every configuration
with every seed of ``--seeds`` through the real trial objective
(:class:`vprsearch.objectives.vpr.trial.vpr_objective`, the full-precision twin and its cache
included) in ``--workers`` spawned processes (``torch`` threads = cores / workers), and
appends one JSON line per (config, seed) to ``--out`` as each one finishes. Lines
already in ``--out`` are not trained again, so an interrupted run resumes where it
stopped; a file made from another space, sampler or configuration list is refused.

Then, for each score -- BCR with the space's floor (default: the noise-aware floor,
metric ``bcr``), BCR with the paper-literal ``eps = 0.001`` (recomputed from the stored
R_F, R_B, S_F, S_B by :func:`vprsearch.scores.bcr`), Recall@1 and MAE -- it prints the
Spearman rank correlation of the per-configuration scores between the seeds (the mean
over seed pairs when there are more than two), a seeded 95 % percentile bootstrap
interval over configurations, and the goal of issue 12 (>= 0.8) with pass / missed and
by how much. A configuration enters the table only when every seed of it trained.

The non-I/O parts (:func:`score_value`, :func:`score_matrix`, :func:`mean_pairwise_spearman`,
:func:`bootstrap_interval`, :func:`spearman_table`, :func:`format_table`) are plain
functions of a list of records, tested in ``tests/test_objective_noise.py``.
Not run by the test suite at full size.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import statistics
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

GOAL = 0.8
# (key, label): "bcr" is the trial's own BCR (the space's floor, noise-aware by default);
# "bcr_paper" is recomputed with the literal eps = 0.001 of ForestsNet Eq. 13.
SCORES = (
    ("bcr", "BCR, default floor (metric bcr)"),
    ("bcr_paper", "BCR, paper eps = 0.001"),
    ("recall@1", "Recall@1"),
    ("mae", "MAE"),
)
PAPER_EPS = 1e-3
RECORD_VERSION = 1


# ---------------------------------------------------------------- pure functions
def score_value(metrics: dict, score: str) -> float:
    """One score of a trial's metrics dict.

    ``score`` is a metric name (``"bcr"``, ``"recall@1"``, ``"mae"``, ...) or
    ``"bcr_paper"``: ForestsNet Eq. 13 with the paper-literal floor, recomputed from the
    stored ``S_F``, ``S_B``, ``R_F``, ``R_B`` as
    ``vprsearch.scores.bcr(S_F, S_B, R_F, R_B, eps=0.001, floor="paper").value``, i.e.
    ``max((S_F - S_B) / S_F, 0) / max(R_F - R_B, 0.001)``.
    """
    if score == "bcr_paper":
        from vprsearch.scores import bcr

        return float(
            bcr(metrics["S_F"], metrics["S_B"], metrics["R_F"], metrics["R_B"], eps=PAPER_EPS, floor="paper").value
        )
    return float(metrics[score])


def score_matrix(
    records: Sequence[dict], score: str, seeds: Sequence[int] | None = None
) -> tuple[list[int], list[int], np.ndarray]:
    """``(configs, seeds, values)``: the score of every complete configuration per seed.

    ``records`` are result lines (``config``, ``seed``, ``status``, ``metrics``); the
    seeds default to every seed present, in increasing order. A configuration is kept
    only when it has an ``ok`` record with a finite score for every seed (the first such
    record of a (config, seed) wins). ``values`` has shape [n_configs, n_seeds], rows in
    increasing config order.
    """
    seen: dict[tuple[int, int], float] = {}
    for r in records:
        if r.get("status") != "ok":
            continue
        key = (int(r["config"]), int(r["seed"]))
        if key in seen:
            continue
        v = score_value(r["metrics"], score)
        if math.isfinite(v):
            seen[key] = v
    if seeds is None:
        seeds = sorted({s for _, s in seen})
    seeds = [int(s) for s in seeds]
    configs = sorted({c for c, _ in seen if all((c, s) in seen for s in seeds)})
    values = np.array([[seen[(c, s)] for s in seeds] for c in configs], dtype=float)
    return configs, seeds, values.reshape(len(configs), len(seeds))


def mean_pairwise_spearman(values: np.ndarray) -> float:
    """Mean over seed pairs of ``scipy.stats.spearmanr`` between the columns of ``values``.

    ``values`` is [n_configs, n_seeds] with n_seeds >= 2; with two seeds this is their
    Spearman rho. NaN when fewer than two configurations or when a column is constant
    (a rank correlation is then undefined).
    """
    from scipy.stats import spearmanr

    values = np.asarray(values, dtype=float)
    if values.ndim != 2 or values.shape[1] < 2:
        raise ValueError(f"need [n_configs, n_seeds >= 2] scores, got shape {values.shape}")
    if values.shape[0] < 2:
        return float("nan")
    rhos = []
    for i, j in itertools.combinations(range(values.shape[1]), 2):
        a, b = values[:, i], values[:, j]
        if np.all(a == a[0]) or np.all(b == b[0]):
            return float("nan")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rhos.append(float(spearmanr(a, b).statistic))
    return float(np.mean(rhos))


def bootstrap_interval(
    values: np.ndarray, n_boot: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, int]:
    """Percentile bootstrap interval of :func:`mean_pairwise_spearman` over configurations.

    Rows (configurations) are resampled with replacement, the same rows for every seed;
    resamples where the correlation is undefined (a constant column, e.g. one config
    drawn n times) are dropped. Returns ``(lo, hi, n_valid)``; ``(nan, nan, 0)`` when no
    resample is defined. Deterministic in ``seed``.
    """
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    if n < 2:
        return float("nan"), float("nan"), 0
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(int(n_boot), n))
    rhos = np.array([mean_pairwise_spearman(values[row]) for row in idx])
    rhos = rhos[np.isfinite(rhos)]
    if rhos.size == 0:
        return float("nan"), float("nan"), 0
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(rhos, [alpha, 1.0 - alpha])
    return float(lo), float(hi), int(rhos.size)


def spearman_table(
    records: Sequence[dict],
    scores: Sequence[tuple[str, str]] = SCORES,
    seeds: Sequence[int] | None = None,
    goal: float = GOAL,
    n_boot: int = 2000,
    boot_seed: int = 0,
) -> list[dict]:
    """One row per score: seed-to-seed Spearman of the per-config scores, its interval, the goal.

    Each row: ``score``, ``label``, ``n_configs`` (complete configurations), ``seeds``,
    ``rho`` (mean pairwise Spearman), ``ci`` ([lo, hi], 95 % bootstrap over configs, seed
    ``boot_seed``), ``n_boot_valid``, ``goal``, ``passed`` (rho >= goal; None when rho is
    undefined), ``margin`` (rho - goal) and ``ci_vs_goal`` (``"above"``: the whole
    interval clears the goal, ``"below"``: none of it does, ``"straddles"``).
    """
    rows = []
    for key, label in scores:
        configs, used_seeds, values = score_matrix(records, key, seeds)
        if len(used_seeds) < 2:
            raise ValueError(f"{key}: need results for at least two seeds, got {used_seeds}")
        rho = mean_pairwise_spearman(values)
        lo, hi, n_valid = bootstrap_interval(values, n_boot=n_boot, seed=boot_seed)
        defined = math.isfinite(rho)
        if math.isfinite(lo):
            where = "above" if lo >= goal else "below" if hi < goal else "straddles"
        else:
            where = None
        rows.append(
            {
                "score": key,
                "label": label,
                "n_configs": len(configs),
                "seeds": used_seeds,
                "rho": rho,
                "ci": [lo, hi],
                "n_boot_valid": n_valid,
                "goal": goal,
                "passed": (rho >= goal) if defined else None,
                "margin": (rho - goal) if defined else None,
                "ci_vs_goal": where,
            }
        )
    return rows


def format_table(rows: Sequence[dict]) -> str:
    """The Spearman table as aligned text, one line per score."""

    def num(v: float) -> str:
        return "  n/a" if v is None or not math.isfinite(v) else f"{v:+.2f}"

    width = max(len(r["label"]) for r in rows)
    lines = [f"{'score':<{width}}  {'Spearman':>8}  {'95 % CI (bootstrap)':>19}  goal     result"]
    for r in rows:
        lo, hi = r["ci"]
        ci = f"[{num(lo)}, {num(hi)}]"
        if r["passed"] is None:
            verdict = "undefined (a constant score)"
        elif r["passed"]:
            verdict = f"pass by {r['margin']:.2f}"
        else:
            verdict = f"missed by {-r['margin']:.2f}"
        if r["ci_vs_goal"] is not None:
            verdict += f"; CI {r['ci_vs_goal']} the goal"
        lines.append(f"{r['label']:<{width}}  {num(r['rho']):>8}  {ci:>19}  >= {r['goal']:.1f}  {verdict}")
    return "\n".join(lines)


def plan_configs(space, n: int, sampler: str = "sobol", seed: int = 0) -> list[dict]:
    """``n`` configurations (parameter dicts) drawn by the project's ``sampler`` optimizer.

    ``sampler`` is ``"sobol"`` (scrambled, seeded) or ``"random"``; the points are asked
    from :func:`vprsearch.optimizers.make_optimizer` and decoded by the space, so the
    draw is the same one a ``vprsearch run --optimizer <sampler> --seed <seed>`` makes.
    """
    from vprsearch.optimizers import make_optimizer

    if sampler not in ("sobol", "random"):
        raise ValueError(f"--sampler {sampler!r}: allowed sobol, random")
    opt = make_optimizer(sampler, space, seed=int(seed), budget=int(n))
    return [dict(c.params) for c in opt.ask(int(n))]


def machine_line(workers: int, threads: int) -> str:
    """Cores, platform, load average now and the worker layout (timings depend on other load)."""
    try:
        load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        load = "n/a"
    return (
        f"machine: {os.cpu_count()} cores, {platform.machine()} {platform.system()}, "
        f"python {platform.python_version()}; {workers} worker(s) x {threads} torch thread(s); "
        f"load average now {load} (timings depend on whatever else runs on the machine)"
    )


# ------------------------------------------------------------------- I/O and runs
def _worker_init(threads: int) -> None:
    os.environ["VPRSEARCH_THREADS"] = str(threads)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    import torch

    torch.set_num_threads(threads)


def run_one(space, params: dict, seed: int, run_dir: str | None) -> dict:
    """Train one (configuration, seed) with the real trial objective; the record's result part."""
    from vprsearch.objectives.vpr.trial import vpr_objective
    from vprsearch.study import TrialFailed

    obj = vpr_objective(space, run_dir=run_dir)
    t0 = time.perf_counter()
    try:
        metrics = obj(params, seed=int(seed), trial_dir=None)
        status, error = "ok", None
    except TrialFailed as e:
        metrics, status, error = None, "failed", str(e)
    return {
        "status": status,
        "error": error,
        "metrics": metrics,
        "wall_seconds": time.perf_counter() - t0,
        "pid": os.getpid(),
    }


def load_records(path: Path) -> list[dict]:
    """The records of ``path`` (none when it does not exist).

    A last line cut off by an interrupted write (no newline, not JSON) is dropped from
    the file; any other unreadable line is an error.
    """
    if not path.is_file():
        return []
    text = path.read_text()
    lines = text.split("\n")
    records = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # the interrupted tail: cut it off
                with open(path, "r+") as f:
                    f.truncate(len(text) - len(line))
                break
            raise SystemExit(f"{path}: line {i + 1} is not JSON; not resuming over it") from None
    return records


def _append(path: Path, record: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record, sort_keys=True, default=str) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _check_resume(path: Path, records: list[dict], header: dict, configs: list[dict]) -> None:
    for r in records:
        for k, v in header.items():
            if r.get(k) != v:
                raise SystemExit(
                    f"{path}: made with {k}={r.get(k)!r}, this run has {v!r}; "
                    f"pass another --out (or remove the file) to start afresh"
                )
        c = int(r["config"])
        if c < len(configs) and r.get("params") != configs[c]:
            raise SystemExit(
                f"{path}: config {c} there is {r.get('params')}, this draw gives {configs[c]}; pass another --out"
            )


def run_benchmark(
    space,
    *,
    configs: int,
    seeds: Sequence[int],
    workers: int,
    out: Path,
    sampler: str = "sobol",
    sample_seed: int = 0,
    run_dir: str | None = None,
    threads: int | None = None,
    quiet: bool = False,
) -> dict:
    """Train every missing (config, seed) and append its record to ``out``.

    Returns ``{"records": [...] (every record of this plan, old and new), "trained": n,
    "skipped": n, "threads": t, "configs": [...]}``.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plan = plan_configs(space, configs, sampler, sample_seed)
    # everything a record's result depends on besides (config, seed)
    header = {
        "version": RECORD_VERSION,
        "space": space.name,
        "space_fingerprint": space.fingerprint(),
        "sampler": sampler,
        "sample_seed": int(sample_seed),
    }
    old = load_records(out)
    _check_resume(out, old, header, plan)
    done = {(int(r["config"]), int(r["seed"])) for r in old}
    todo = [(c, int(s)) for c in range(len(plan)) for s in seeds if (c, int(s)) not in done]
    threads = threads or max(1, (os.cpu_count() or 1) // workers)
    new: list[dict] = []
    if todo:
        import multiprocessing as mp

        pool = ProcessPoolExecutor(
            max_workers=min(workers, len(todo)),
            mp_context=mp.get_context("spawn"),
            initializer=_worker_init,
            initargs=(threads,),
        )
        try:
            futures = {pool.submit(run_one, space, plan[c], s, run_dir): (c, s) for c, s in todo}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    c, s = futures[fut]
                    rec = {
                        **header,
                        "config": c,
                        "seed": s,
                        "params": plan[c],
                        "threads": threads,
                        "workers": workers,
                        **fut.result(),
                    }
                    _append(out, rec)
                    new.append(rec)
                    if not quiet:
                        m = rec["metrics"] or {}
                        what = (
                            f"bcr {m.get('bcr', float('nan')):.3g}  recall@1 {m.get('recall@1', float('nan')):.3f}"
                            if rec["status"] == "ok"
                            else f"FAILED: {rec['error']}"
                        )
                        print(
                            f"[{len(done) + len(new)}/{len(plan) * len(seeds)}] config {c} seed {s}: "
                            f"{what}  ({rec['wall_seconds']:.1f} s)",
                            flush=True,
                        )
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    wanted = {(c, int(s)) for c in range(len(plan)) for s in seeds}
    records = [r for r in old + new if (int(r["config"]), int(r["seed"])) in wanted]
    return {
        "records": records,
        "trained": len(new),
        "skipped": len(wanted) - len(todo),
        "threads": threads,
        "configs": plan,
    }


def report(result: dict, seeds: Sequence[int], workers: int, out: Path, n_boot: int = 2000, boot_seed: int = 0) -> str:
    """The printed summary: counts, timings, raw-pixel baseline, machine, the Spearman table."""
    records = result["records"]
    ok = [r for r in records if r["status"] == "ok"]
    failed = [r for r in records if r["status"] != "ok"]
    walls = [r["wall_seconds"] for r in ok]
    raw = sorted(
        {
            round(r["metrics"]["raw_pixels_recall_at_1"], 6)
            for r in ok
            if r["metrics"].get("raw_pixels_recall_at_1") is not None
        }
    )
    lines = [
        (
            f"objective noise: {len(result['configs'])} configs x {len(seeds)} seeds {list(seeds)} "
            f"({len(records)} records in {out}; trained now {result['trained']}, "
            f"from the file {len(records) - result['trained']}; failed {len(failed)})"
        ),
        (
            f"median seconds per trial: {statistics.median(walls):.1f} s (wall, incl. waiting for the "
            f"full-precision twin; min {min(walls):.1f}, max {max(walls):.1f})"
            if walls
            else "median seconds per trial: n/a (no trial trained)"
        ),
        f"raw-pixel baseline Recall@1 (validation): {', '.join(f'{v:.3f}' for v in raw) or 'n/a'}",
        machine_line(workers, result["threads"]),
    ]
    if ok:
        rows = spearman_table(records, seeds=seeds, n_boot=n_boot, boot_seed=boot_seed)
        n = rows[0]["n_configs"]
        lines.append(
            f"Spearman rank correlation between seeds over {n} complete configs"
            + (" (mean over seed pairs)" if len(seeds) > 2 else "")
            + f", 95 % percentile bootstrap over configs ({n_boot} resamples, seed {boot_seed}):"
        )
        lines.append(format_table(rows))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--space", default="search_spaces/forestsnet.yaml")
    p.add_argument("--configs", type=int, default=12, help="configurations drawn (default 12)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="training seeds (default 0 1)")
    p.add_argument("--workers", type=int, default=2, help="parallel trial processes (default 2)")
    p.add_argument("--threads", type=int, help="torch threads per worker (default cores / workers)")
    p.add_argument("--sampler", default="sobol", choices=("sobol", "random"))
    p.add_argument("--sample-seed", type=int, default=0, help="seed of the configuration draw")
    p.add_argument("--out", help="JSONL results (default benchmarks/figures/objective_noise_<space>.jsonl)")
    p.add_argument("--run-dir", help="folder for the twins' reference records besides the user cache")
    p.add_argument("--data", help="a dataset folder (replaces the space's data)")
    p.add_argument("--data-format", help="its layout: sequence, vprbench, utm or places")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="fix a setting (or pin a searched parameter), repeatable",
    )
    p.add_argument("--n-boot", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--boot-seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the benchmark from command-line arguments; prints the report, returns the run's result."""
    args = build_parser().parse_args(argv)
    from vprsearch.cli.common import UsageError, parse_assignments
    from vprsearch.cli.plan import _load_space

    try:
        space = _load_space(args.space, parse_assignments(args.set, "--set"), args.data, args.data_format)
    except UsageError as e:
        raise SystemExit(f"objective_noise: {e}") from None
    if "model" not in space.objective:
        raise SystemExit(f"objective_noise: {args.space} is not a model space (objective.model)")
    seeds = list(dict.fromkeys(args.seeds))
    if len(seeds) < 2:
        raise SystemExit("objective_noise: --seeds needs at least two distinct seeds")
    if args.configs < 2 or args.workers < 1:
        raise SystemExit("objective_noise: --configs must be >= 2 and --workers >= 1")
    out = Path(args.out or f"benchmarks/figures/objective_noise_{space.name}.jsonl")
    result = run_benchmark(
        space,
        configs=args.configs,
        seeds=seeds,
        workers=args.workers,
        out=out,
        sampler=args.sampler,
        sample_seed=args.sample_seed,
        run_dir=args.run_dir,
        threads=args.threads,
        quiet=args.quiet,
    )
    print(report(result, seeds, args.workers, out, n_boot=args.n_boot, boot_seed=args.boot_seed), flush=True)
    return result


if __name__ == "__main__":
    main()
