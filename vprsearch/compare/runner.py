"""``vprsearch compare``: which optimizer wins on one space, with honest statistics.

Input: run folders (``leaderboard.json`` each, schema version 1, see the run format)
of one or more optimizers and seeds on the *same* space (same
``run.space.fingerprint``). Internally every score is turned into a "goodness"
``g = s * value`` (``s = +1`` for ``maximize``, ``-1`` for ``minimize``) so larger
is better; every figure written is back in the score's own units.

Per run, in trial ``number`` order: best-so-far ``b_t = max_{i <= t, ok} g_i`` (undefined
before the first ok trial) and cumulative compute seconds ``c_t = sum_{i <= t}
seconds_i``. A run shorter than the longest one holds its last best-so-far (it
found nothing more), on both the trial and the seconds axis.

* final score: ``b_T``; per optimizer median, IQR (25 / 75 % quantiles), mean ± sd.
* target (default): ``max g - 0.01 (max g - min g)`` over every ok trial of every run
  (1 % of the observed range below the best any run reached); trials / seconds to
  reach it = the first ``t`` (1-based) with ``b_t >= target`` and its ``c_t``.
* average rank: at each ``t = 1..T_max`` all runs of all optimizers are ranked by
  ``b_t`` (1 = best, ties share the average rank, no ok trial yet = worst); the
  ranks of an optimizer's runs are averaged (curve; final = at ``T_max``).
* anytime curves: median and 25-75 % band over seeds of ``b`` on the trial axis and on a
  common grid of 101 compute-seconds points (step function, value at ``tau`` = best of
  trials with ``c_t <= tau``).
* Bayesian: BEST per pair of optimizers and, for 3+ optimizers, Plackett-Luce on the
  per-seed rankings (:mod:`vprsearch.compare.bayes`). ROPE default: 0.5 % of the observed
  score range (max - min over every ok trial of every run).

**Equal budgets.** The trial axis counts distinct evaluations (a free repeat is not an
evaluation, :mod:`vprsearch.compare.data`); every optimizer row gives the distinct
evaluations its runs spent (median, min, max) beside their budget, and the report warns
(a ``warnings`` entry, and a line on stderr) about a single run, an optimizer with one
run, runs that repeat a seed, unequal budgets, and runs whose distinct evaluations differ
from their budget (:func:`vprsearch.compare.stats.fairness_warnings`).

Output folder (default ``comparison-<YYYYmmdd-HHMMSS>/`` beside the runs, in the deepest
folder that holds them all; ``--out`` to choose): ``comparison.json``
(schema ``vprsearch/schemas/comparison.schema.json``), ``comparison.md``,
``anytime_trials.png``, ``anytime_seconds.png``, ``ranks.png``.

The runs are read by :mod:`vprsearch.compare.data`, the figures computed by
:mod:`vprsearch.compare.stats` and written by :mod:`vprsearch.compare.report`;
every name is importable from here as before.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

from .bayes import SamplerSettings
from .data import RunData, load_runs
from .report import FIGURES, comparison_markdown, write_comparison_files
from .stats import (
    TARGET_FRACTION,
    _anytime,
    _Frame,
    _frame,
    _num,
    _nums,
    _optimizer_row,
    _pairwise_best,
    _plackett_luce,
    _ranks,
    _run_row,
    fairness_warnings,
)

__all__ = ["compare_runs", "compare_main", "SCHEMA_PATH"]

SCHEMA_PATH = Path(__file__).parent.parent / "schemas" / "comparison.schema.json"


def compare_runs(
    run_dirs: list[str],
    *,
    target: float | None = None,
    rope: float | None = None,
    sampler: SamplerSettings = SamplerSettings(),
) -> tuple[dict, list[RunData]]:
    """Every figure of the comparison (the ``comparison.json`` dict) and the runs read."""
    runs = load_runs(run_dirs)
    direction, score = runs[0].direction, runs[0].score
    if any(r.direction != direction for r in runs):
        raise ValueError(f"runs disagree on the direction: { {r.dir: r.direction for r in runs} }")
    names = sorted({r.optimizer for r in runs})
    groups = {n: [r for r in runs if r.optimizer == n] for n in names}
    warn: list[str] = fairness_warnings(groups)
    frame = _frame(runs, target, rope)
    ranks = _ranks(runs, names)
    optimizers = [
        _optimizer_row(n, groups[n], frame.target_g, _num(float(ranks.mean_rank[n][-1])) if ranks.t_max else None)
        for n in names
    ]
    pairwise = _pairwise_best(groups, names, direction, frame.rope, sampler, warn)
    pl = _plackett_luce(groups, names, direction, sampler, warn)
    out = {
        "schema_version": 1,
        "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "space": {"name": runs[0].space, "fingerprint": runs[0].fingerprint},
        "score": score,
        "direction": direction,
        "runs": [_run_row(r) for r in runs],
        **_frame_rows(frame, runs[0].sign, target),
        "optimizers": optimizers,
        "ranks": {
            "trials": list(range(1, ranks.t_max + 1)),
            "mean_rank": {n: _nums(v) for n, v in ranks.mean_rank.items()},
        },
        "anytime": _anytime(runs, groups, names, ranks),
        "bayes": {"sampler": _sampler_row(sampler), "pairwise": pairwise, "plackett_luce": pl},
        "warnings": warn,
        "figures": dict(FIGURES),
    }
    return out, runs


def _frame_rows(frame: _Frame, sign: float, target: float | None) -> dict:
    """``score_range``, ``target`` and ``rope`` of ``comparison.json``, in the score's own units."""
    g_min, g_max = frame.g_min, frame.g_max
    return {
        "score_range": {
            "min": float(sign * (g_min if sign > 0 else g_max)),
            "max": float(sign * (g_max if sign > 0 else g_min)),
        },
        "target": {
            "value": float(sign * frame.target_g),
            "source": frame.target_src,
            "tolerance": float(TARGET_FRACTION * frame.span) if target is None else None,
        },
        "rope": {"value": frame.rope, "source": frame.rope_src},
    }


def _sampler_row(sampler: SamplerSettings) -> dict:
    """The MCMC settings every Bayesian figure was sampled with."""
    return {
        "walkers": sampler.walkers,
        "steps": sampler.steps,
        "burn": sampler.burn,
        "seed": sampler.seed,
        "moves": "emcee.moves.DEMove",
    }


def compare_main(
    run_dirs: list[str],
    out: str | None,
    target: float | None,
    rope: float | None,
    as_json: bool,
    *,
    seed: int = 0,
    steps: int = 3000,
    burn: int | None = None,
    walkers: int = 32,
    page: Callable[[dict, Path], object] | None = None,
) -> int:
    """CLI entry: compare, write the report, print the tables (or the JSON) to stdout.

    ``burn`` default: a third of ``steps`` (1000 of the default 3000). ``page(cmp, path)``,
    when given, writes the HTML page ``comparison.html`` too (the CLI passes the report's)."""
    sampler = SamplerSettings(walkers=walkers, steps=steps, burn=steps // 3 if burn is None else burn, seed=seed)
    cmp, _ = compare_runs(list(run_dirs), target=target, rope=rope, sampler=sampler)
    if out is None:
        out = str(default_out(run_dirs))
    try:
        path = write_comparison_files(cmp, out)
        if page is not None:
            page(cmp, Path(path) / "comparison.html")
    except OSError as e:
        raise ValueError(
            f"cannot write the comparison to {out}: {e.strerror or e}; choose a folder with --out"
        ) from None
    print(json.dumps(cmp, indent=1, allow_nan=False) if as_json else comparison_markdown(cmp))
    for w in cmp["warnings"]:
        print(f"WARNING: {w}", file=sys.stderr)
    print(f"written to {path}/", file=sys.stderr if as_json else sys.stdout)
    return 0


def default_out(run_dirs: list[str]) -> Path:
    """``<folder>/comparison-<YYYYmmdd-HHMMSS>``, ``<folder>`` the deepest one holding every run
    (the runs' parent when they are siblings), never the current folder by accident."""
    parents = [str(Path(d).resolve().parent) for d in run_dirs]
    return Path(os.path.commonpath(parents)) / f"comparison-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
