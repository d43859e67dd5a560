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
  per-seed rankings (:mod:`vprsearch.bayes`). ROPE default: 0.5 % of the observed
  score range (max - min over every ok trial of every run).

Output folder (default ``./comparison-<YYYYmmdd-HHMMSS>/``): ``comparison.json``
(schema ``vprsearch/schemas/comparison.schema.json``), ``comparison.md``,
``anytime_trials.png``, ``anytime_seconds.png``, ``ranks.png``.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import json
import math
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import rankdata

from .bayes import SamplerSettings, best_pair, plackett_luce

__all__ = [
    "RunData",
    "load_run",
    "load_runs",
    "compare_runs",
    "write_report",
    "compare_main",
    "SCHEMA_PATH",
    "TARGET_FRACTION",
    "ROPE_FRACTION",
]

SCHEMA_PATH = Path(__file__).with_name("schemas") / "comparison.schema.json"
TARGET_FRACTION = 0.01  # default target: 1 % of the observed range below the best
ROPE_FRACTION = 0.005  # default ROPE: 0.5 % of the observed range
SECONDS_POINTS = 101
FIGURES = {"anytime_trials": "anytime_trials.png", "anytime_seconds": "anytime_seconds.png", "ranks": "ranks.png"}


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
    values: np.ndarray  # [T] score per trial (nan if not ok)
    seconds: np.ndarray  # [T] compute seconds per trial
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def sign(self) -> float:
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


# --------------------------------------------------------------------- loading
def load_run(run_dir: str | Path) -> RunData:
    """Read ``<run_dir>/leaderboard.json``; a missing or invalid one names the folder."""
    path = Path(run_dir) / "leaderboard.json"
    if not path.is_file():
        raise ValueError(f"{run_dir}: no leaderboard.json (is it a run folder?)")
    try:
        lb = json.loads(path.read_text())
        run = lb["run"]
        opt = run["optimizer"]["name"]
        fp = run["space"]["fingerprint"]
        direction = run["direction"]
        trials = sorted(lb["trials"], key=lambda t: int(t["number"]))
        values = np.array(
            [float(t["value"]) if t.get("status") == "ok" and t.get("value") is not None else np.nan for t in trials]
        )
        seconds = np.array([float(t.get("seconds") or 0.0) for t in trials])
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
    )


def load_runs(run_dirs: list[str]) -> list[RunData]:
    """Load every run; all must share the space fingerprint (else the error lists them)."""
    if not run_dirs:
        raise ValueError("compare needs at least one run folder")
    dup = sorted({d for d in run_dirs if run_dirs.count(d) > 1})
    if dup:
        raise ValueError(f"run folder(s) given more than once: {dup}")
    runs = [load_run(d) for d in run_dirs]
    fps = {r.fingerprint for r in runs}
    if len(fps) > 1:
        listing = ", ".join(f"{r.dir} -> {r.fingerprint}" for r in runs)
        raise ValueError(f"runs are on different spaces (space fingerprints differ): {listing}")
    return runs


# ----------------------------------------------------------------- statistics
def _num(v: float | None) -> float | None:
    """JSON-safe number: nan / inf -> None."""
    return None if v is None or not math.isfinite(v) else float(v)


def _nums(a: np.ndarray) -> list[float | None]:
    return [_num(float(v)) for v in a]


def _summary(values: list[float]) -> dict[str, Any]:
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return {
            "n": 0,
            "median": None,
            "q25": None,
            "q75": None,
            "iqr": None,
            "mean": None,
            "sd": None,
            "min": None,
            "max": None,
        }
    q25, med, q75 = np.percentile(x, [25, 50, 75])
    return {
        "n": int(x.size),
        "median": float(med),
        "q25": float(q25),
        "q75": float(q75),
        "iqr": float(q75 - q25),
        "mean": float(x.mean()),
        "sd": float(x.std(ddof=1)) if x.size > 1 else None,
        "min": float(x.min()),
        "max": float(x.max()),
    }


def _held(runs: list[RunData], t_max: int) -> np.ndarray:
    """[R, t_max] best-so-far goodness, each run's last value held past its end."""
    out = np.full((len(runs), t_max), np.nan)
    for i, r in enumerate(runs):
        b = r.best_so_far
        if b.size:
            out[i, : b.size] = b
            out[i, b.size :] = b[-1]
    return out


def _on_seconds(run: RunData, grid: np.ndarray) -> np.ndarray:
    """Best-so-far goodness [len(grid)] of trials whose cumulative seconds <= tau."""
    b = run.best_so_far
    if b.size == 0:
        return np.full(grid.size, np.nan)
    c = np.cumsum(run.seconds)
    idx = np.searchsorted(c, grid, side="right") - 1  # last trial done by tau
    return np.where(idx >= 0, b[np.clip(idx, 0, None)], np.nan)


def _bands(mat: np.ndarray, sign: float) -> dict[str, list]:
    """Median and 25/75 % quantiles over rows (runs), in the score's own units."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan columns -> nan
        q = np.nanpercentile(mat, [25, 50, 75], axis=0)  # [3, T] goodness
    lo, med, hi = sign * q
    # in own units, for minimize the 25 % goodness quantile is the 75 % score quantile
    if sign < 0:
        lo, hi = hi, lo
    return {"median": _nums(med), "q25": _nums(lo), "q75": _nums(hi)}


def _reach(run: RunData, target_g: float) -> tuple[int | None, float | None]:
    b = run.best_so_far
    hit = np.nonzero(b >= target_g)[0]  # nan compares False
    if hit.size == 0:
        return None, None
    i = int(hit[0])
    return i + 1, float(np.cumsum(run.seconds)[i])


def _pl_blocks(groups: dict[str, list[RunData]], names: list[str], worst: float) -> tuple[list[dict[int, float]], str]:
    """Per-seed blocks if every optimizer has the same seeds once each, else replicates."""
    seeds = [[r.seed for r in groups[n]] for n in names]
    aligned = all(len(set(s)) == len(s) and None not in s for s in seeds) and all(
        set(s) == set(seeds[0]) for s in seeds
    )
    blocks: list[dict[int, float]] = []
    if aligned:
        for seed in sorted(seeds[0]):
            blocks.append(
                {
                    k: (r.final if r.final is not None else worst)
                    for k, n in enumerate(names)
                    for r in groups[n]
                    if r.seed == seed
                }
            )
        return blocks, "seed"
    reps = max(len(groups[n]) for n in names)
    for j in range(reps):
        block = {}
        for k, n in enumerate(names):
            ordered = sorted(groups[n], key=lambda r: (r.seed is None, r.seed, r.dir))
            if j < len(ordered):
                block[k] = ordered[j].final if ordered[j].final is not None else worst
        blocks.append(block)
    return blocks, "replicate"


@dataclass
class _Frame:
    """What every figure is measured against: the goodness range, target and ROPE."""

    g_min: float
    g_max: float
    target_g: float  # the target in goodness units (sign * score)
    target_src: str  # "default" or "given"
    rope: float
    rope_src: str

    @property
    def span(self) -> float:
        return self.g_max - self.g_min


def _frame(runs: list[RunData], target: float | None, rope: float | None) -> _Frame:
    """The range of goodness over every ok trial, and the target and ROPE (given or default)."""
    sign = runs[0].sign
    all_g = np.concatenate([r.sign * r.values for r in runs])
    all_g = all_g[np.isfinite(all_g)]
    if all_g.size == 0:
        raise ValueError(f"no run has an ok trial: {[r.dir for r in runs]}")
    g_min, g_max = float(all_g.min()), float(all_g.max())
    span = g_max - g_min
    if target is None:
        target_g, target_src = g_max - TARGET_FRACTION * span, "default"
    else:
        if not math.isfinite(target):
            raise ValueError(f"--target must be a finite number, got {target!r}")
        target_g, target_src = sign * float(target), "given"
    if rope is None:
        rope_v, rope_src = ROPE_FRACTION * span, "default"
    else:
        if not (math.isfinite(rope) and rope >= 0):
            raise ValueError(f"--rope must be a finite number >= 0, got {rope!r}")
        rope_v, rope_src = float(rope), "given"
    return _Frame(g_min, g_max, target_g, target_src, rope_v, rope_src)


def _optimizer_row(name: str, g: list[RunData], target_g: float, final_rank: float | None) -> dict[str, Any]:
    """One optimizer's runs: final scores, reaching the target, failures, compute."""
    finals = [r.final for r in g if r.final is not None]
    reach = [_reach(r, target_g) for r in g]
    r_trials = [t for t, _ in reach if t is not None]
    r_secs = [s for _, s in reach if s is not None]
    return {
        "name": name,
        "n_runs": len(g),
        "seeds": [r.seed for r in g],
        "runs": [r.dir for r in g],
        "final": {**_summary(finals), "values": finals, "runs_without_ok": sum(r.final is None for r in g)},
        "reach": {
            "fraction": len(r_trials) / len(g),
            "n_reached": len(r_trials),
            "trials": [t for t, _ in reach],
            "seconds": [s for _, s in reach],
            "median_trials": float(np.median(r_trials)) if r_trials else None,
            "median_seconds": float(np.median(r_secs)) if r_secs else None,
        },
        "failures": {
            key: int(sum(int(r.counts.get(key, 0)) for r in g))
            for key in ("trials", "failed", "timeout", "pruned", "repeats")
        },
        "compute_seconds": _summary([float(r.seconds.sum()) for r in g]),
        "final_rank": final_rank,
    }


def _pairwise_best(
    groups: dict[str, list[RunData]],
    names: list[str],
    direction: str,
    rope: float,
    sampler: SamplerSettings,
    warn: list[str],
) -> list[dict]:
    """BEST for every pair of optimizers on their final scores (warnings appended to ``warn``)."""
    pairwise = []
    for a, b in itertools.combinations(names, 2):
        ya = [r.final for r in groups[a] if r.final is not None]
        yb = [r.final for r in groups[b] if r.final is not None]
        if not ya or not yb:
            warn.append(f"BEST {a} vs {b} skipped: a group has no run with an ok trial")
            continue
        if min(len(ya), len(yb)) < 3:
            # with 2 scores a group's posterior of (mu, sigma) keeps mass out to the
            # prior's bounds (the integral over sigma of sigma^-n * sigma diverges slowly)
            warn.append(
                f"BEST {a} vs {b}: fewer than 3 runs in a group, the posterior is "
                f"dominated by the vague prior; run more seeds"
            )
        res = best_pair(ya, yb, direction=direction, rope=rope, settings=sampler)
        pairwise.append({"a": a, "b": b, **res})
        d = res["diagnostics"]
        if d and d["warning"]:
            warn.append(f"BEST {a} vs {b}: {d['warning']}")
    return pairwise


def _plackett_luce(
    groups: dict[str, list[RunData]], names: list[str], direction: str, sampler: SamplerSettings, warn: list[str]
) -> dict | None:
    """Plackett-Luce over three or more optimizers (None for two, or when it cannot run)."""
    if len(names) < 3:
        return None
    worst = -np.inf if direction == "maximize" else np.inf
    blocks, kind = _pl_blocks(groups, names, worst)
    try:
        res = plackett_luce(blocks, len(names), direction=direction, settings=sampler)
    except ValueError as e:
        warn.append(f"Plackett-Luce skipped: {e}")
        return None
    if res["diagnostics"]["warning"]:
        warn.append(f"Plackett-Luce: {res['diagnostics']['warning']}")
    return {
        "blocks": kind,
        "n_blocks": res["n_blocks"],
        "p_best": dict(zip(names, res["p_best"])),
        "worth_mean": dict(zip(names, res["worth_mean"])),
        "expected_rank": dict(zip(names, res["expected_rank"])),
        "diagnostics": res["diagnostics"],
    }


def _run_row(r: RunData) -> dict[str, Any]:
    """One run as ``comparison.json`` lists it."""
    return {
        "dir": r.dir,
        "name": r.name,
        "optimizer": r.optimizer,
        "seed": r.seed,
        "trials": int(r.values.size),
        "final": r.final,
        "compute_seconds": float(r.seconds.sum()),
        "counts": {k: int(v) for k, v in r.counts.items() if isinstance(v, (int, np.integer))},
    }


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
    sign = runs[0].sign
    names = sorted({r.optimizer for r in runs})
    groups = {n: [r for r in runs if r.optimizer == n] for n in names}
    warn: list[str] = []
    frame = _frame(runs, target, rope)

    # ranks over time: all runs of all optimizers ranked at each t
    t_max = max(r.values.size for r in runs)
    held = _held(runs, t_max)  # [R, T]
    if t_max:
        ranks = rankdata(-np.nan_to_num(held, nan=-np.inf), axis=0, method="average")
    else:
        ranks = np.zeros((len(runs), 0))
    opt_of = np.array([names.index(r.optimizer) for r in runs])
    mean_rank = {n: ranks[opt_of == k].mean(axis=0) for k, n in enumerate(names)}

    total_s = max(float(r.seconds.sum()) for r in runs)
    s_grid = np.linspace(0.0, total_s, SECONDS_POINTS) if total_s > 0 else np.array([0.0])

    optimizers, curves_t, curves_s = [], {}, {}
    for k, n in enumerate(names):
        final_rank = _num(float(mean_rank[n][-1])) if t_max else None
        optimizers.append(_optimizer_row(n, groups[n], frame.target_g, final_rank))
        curves_t[n] = _bands(held[opt_of == k], sign)
        curves_s[n] = _bands(np.array([_on_seconds(r, s_grid) for r in groups[n]]), sign)

    pairwise = _pairwise_best(groups, names, direction, frame.rope, sampler, warn)
    pl = _plackett_luce(groups, names, direction, sampler, warn)
    g_min, g_max = frame.g_min, frame.g_max
    out = {
        "schema_version": 1,
        "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "space": {"name": runs[0].space, "fingerprint": runs[0].fingerprint},
        "score": score,
        "direction": direction,
        "runs": [_run_row(r) for r in runs],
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
        "optimizers": optimizers,
        "ranks": {"trials": list(range(1, t_max + 1)), "mean_rank": {n: _nums(v) for n, v in mean_rank.items()}},
        "anytime": {
            "trials": {"grid": list(range(1, t_max + 1)), "curves": curves_t},
            "seconds": {"grid": [float(v) for v in s_grid], "curves": curves_s},
        },
        "bayes": {
            "sampler": {
                "walkers": sampler.walkers,
                "steps": sampler.steps,
                "burn": sampler.burn,
                "seed": sampler.seed,
                "moves": "emcee.moves.DEMove",
            },
            "pairwise": pairwise,
            "plackett_luce": pl,
        },
        "warnings": warn,
        "figures": dict(FIGURES),
    }
    return out, runs


# ------------------------------------------------------------------- writing
def _plot_bands(ax, grid: list, curves: dict[str, dict]) -> None:
    x = np.asarray(grid, dtype=float)
    for n, c in curves.items():
        med = np.array([np.nan if v is None else v for v in c["median"]], dtype=float)
        lo = np.array([np.nan if v is None else v for v in c["q25"]], dtype=float)
        hi = np.array([np.nan if v is None else v for v in c["q75"]], dtype=float)
        (line,) = ax.step(x, med, where="post", label=n)
        ax.fill_between(x, lo, hi, step="post", alpha=0.2, color=line.get_color())


def _log_y(cmp: dict) -> bool:
    """Log y axis for a minimised positive score spanning more than two decades."""
    lo, hi = cmp["score_range"]["min"], cmp["score_range"]["max"]
    return cmp["direction"] == "minimize" and lo > 0 and hi / lo > 100


def write_figures(cmp: dict, out_dir: Path) -> None:
    """``anytime_trials.png``, ``anytime_seconds.png``, ``ranks.png`` (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label = f"best-so-far {cmp['score']} ({cmp['direction']})"
    for key, xlabel in (("trials", "trials"), ("seconds", "compute seconds")):
        fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
        _plot_bands(ax, cmp["anytime"][key]["grid"], cmp["anytime"][key]["curves"])
        ax.axhline(cmp["target"]["value"], color="grey", lw=0.8, ls="--", label="target")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        if _log_y(cmp):
            ax.set_yscale("log")
        ax.set_title(f"{cmp['space']['name']}: median and 25-75 % over seeds")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / FIGURES[f"anytime_{key}"])
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    for n, v in cmp["ranks"]["mean_rank"].items():
        ax.step(cmp["ranks"]["trials"], [np.nan if x is None else x for x in v], where="post", label=n)
    ax.set_xlabel("trials")
    ax.set_ylabel(f"average rank among {len(cmp['runs'])} runs (1 = best)")
    ax.invert_yaxis()
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / FIGURES["ranks"])
    plt.close(fig)


def _f(v: Any, digits: int = 4) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def to_markdown(cmp: dict) -> str:
    """The tables a person reads: summary, pairwise probabilities, P(best)."""
    L = [
        f"# Comparison on `{cmp['space']['name']}` ({cmp['space']['fingerprint']})",
        "",
        f"Score `{cmp['score']}`, {cmp['direction']}. Target {_f(cmp['target']['value'])} "
        f"({cmp['target']['source']}); ROPE {_f(cmp['rope']['value'])} "
        f"({cmp['rope']['source']}).",
        "",
        "| optimizer | runs | final median | IQR | mean ± sd | reached | median trials "
        "| median seconds | failed | repeats | final avg rank |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in cmp["optimizers"]:
        fi, re_, fa = o["final"], o["reach"], o["failures"]
        L.append(
            f"| {o['name']} | {o['n_runs']} | {_f(fi['median'])} | "
            f"{_f(fi['q25'])} – {_f(fi['q75'])} | {_f(fi['mean'])} ± {_f(fi['sd'])} | "
            f"{re_['n_reached']}/{o['n_runs']} | {_f(re_['median_trials'])} | "
            f"{_f(re_['median_seconds'])} | {fa['failed'] + fa['timeout']} | "
            f"{fa['repeats']} | {_f(o['final_rank'], 3)} |"
        )
    pw = cmp["bayes"]["pairwise"]
    if pw:
        L += [
            "",
            "## Pairwise (BEST, Kruschke 2013)",
            "",
            "| A | B | P(A better) | P(equal within ROPE) | P(B better) | diff (A-B, better>0) "
            "| 95 % HDI | acceptance | max tau |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for p in pw:
            d = p["diagnostics"] or {}
            L.append(
                f"| {p['a']} | {p['b']} | {p['p_a_better']:.3f} | {p['p_equal']:.3f} | "
                f"{p['p_b_better']:.3f} | {_f(p['diff_mean'])} | "
                f"[{_f(p['diff_hdi95'][0])}, {_f(p['diff_hdi95'][1])}] | "
                f"{_f(d.get('acceptance'), 3)} | {_f(d.get('autocorr_time_max'), 3)} |"
            )
    pl = cmp["bayes"]["plackett_luce"]
    if pl:
        L += [
            "",
            f"## P(best) (Plackett–Luce over {pl['n_blocks']} {pl['blocks']} blocks)",
            "",
            "| optimizer | P(best) | expected rank | mean log-worth |",
            "|---|---|---|---|",
        ]
        for n in sorted(pl["p_best"], key=lambda n: -pl["p_best"][n]):
            L.append(f"| {n} | {pl['p_best'][n]:.3f} | {pl['expected_rank'][n]:.2f} | {pl['worth_mean'][n]:.3f} |")
        d = pl["diagnostics"]
        L.append(f"\nacceptance {d['acceptance']:.3f}, max autocorrelation time {_f(d['autocorr_time_max'], 3)}")
    if cmp["warnings"]:
        L += ["", "## Warnings", ""] + [f"- {w}" for w in cmp["warnings"]]
    L += ["", "Figures: " + ", ".join(f"![{k}]({v})" for k, v in cmp["figures"].items()), ""]
    return "\n".join(L)


def write_report(cmp: dict, out_dir: str | Path) -> Path:
    """Write comparison.json, comparison.md and the PNGs into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.json").write_text(json.dumps(cmp, indent=1, allow_nan=False) + "\n")
    (out / "comparison.md").write_text(to_markdown(cmp))
    write_figures(cmp, out)
    return out


def compare_main(
    run_dirs: list[str],
    out: str | None,
    target: float | None,
    rope: float | None,
    as_json: bool,
    *,
    seed: int = 0,
    steps: int = 3000,
    burn: int = 1000,
    walkers: int = 32,
) -> int:
    """CLI entry: compare, write the report, print the tables (or the JSON) to stdout."""
    sampler = SamplerSettings(walkers=walkers, steps=steps, burn=burn, seed=seed)
    cmp, _ = compare_runs(list(run_dirs), target=target, rope=rope, sampler=sampler)
    if out is None:
        out = f"comparison-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    path = write_report(cmp, out)
    if as_json:
        print(json.dumps(cmp, indent=1, allow_nan=False))
        for w in cmp["warnings"]:
            print(f"WARNING: {w}", file=sys.stderr)
    else:
        print(to_markdown(cmp))
        for w in cmp["warnings"]:
            print(f"WARNING: {w}")
        print(f"written to {path}/")
    return 0
