"""A comparison written down: ``comparison.json``, the Markdown tables a person reads, the figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..fileio import atomic_write_text

FIGURES = {"anytime_trials": "anytime_trials.png", "anytime_seconds": "anytime_seconds.png", "ranks": "ranks.png"}


def _plot_bands(ax, grid: list, curves: dict[str, dict]) -> None:
    """Each optimizer's median as a step line and its 25-75 % band, in the line's colour."""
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
    """One number formatter for every report: None as an em dash, a float to ``digits`` significant digits."""
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def comparison_markdown(cmp: dict) -> str:
    """The tables a person reads: summary, pairwise probabilities, P(best)."""
    L = _summary_table(cmp) + _pairwise_table(cmp["bayes"]["pairwise"]) + _p_best_table(cmp["bayes"]["plackett_luce"])
    if cmp["warnings"]:
        L += ["", "## Warnings", ""] + [f"- {w}" for w in cmp["warnings"]]
    L += ["", "Figures: " + ", ".join(f"![{k}]({v})" for k, v in cmp["figures"].items()), ""]
    return "\n".join(L)


def _summary_table(cmp: dict) -> list[str]:
    """The title, the target and ROPE, and one row per optimizer: final scores, reaching the target, failures."""
    L = [
        f"# Comparison on `{cmp['space']['name']}` ({cmp['space']['fingerprint']})",
        "",
        f"Score `{cmp['score']}`, {cmp['direction']}. Target {_f(cmp['target']['value'])} "
        f"({cmp['target']['source']}); ROPE {_f(cmp['rope']['value'])} "
        f"({cmp['rope']['source']}).",
        "",
        "| optimizer | runs | evaluations: median (min–max) / budget | final median | IQR | mean ± sd "
        "| reached | median trials | median seconds | failed | repeats | final avg rank |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in cmp["optimizers"]:
        fi, re_, fa = o["final"], o["reach"], o["failures"]
        L.append(
            f"| {o['name']} | {o['n_runs']} | {evaluations_cell(o)} | {_f(fi['median'])} | "
            f"{_f(fi['q25'])} – {_f(fi['q75'])} | {_f(fi['mean'])} ± {_f(fi['sd'])} | "
            f"{re_['n_reached']}/{o['n_runs']} | {_f(re_['median_trials'])} | "
            f"{_f(re_['median_seconds'])} | {fa['failed'] + fa['timeout']} | "
            f"{fa['repeats']} | {_f(o['final_rank'], 3)} |"
        )
    return L


def evaluations_cell(o: dict) -> str:
    """``median (min–max) / budget`` of an optimizer row's distinct evaluations (``/ mixed`` for
    unequal budgets, ``/ ?`` when none was recorded)."""
    e = o["evaluations"]
    budget = o["budget"] if o["budget"] is not None else ("mixed" if o.get("budgets") else "?")
    return f"{_f(e['median'], 4)} ({e['min']}–{e['max']}) / {budget}"


def _pairwise_table(pw: list[dict]) -> list[str]:
    """BEST's probabilities for every pair of optimizers (nothing when no pair was compared)."""
    if not pw:
        return []
    L = [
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
    return L


def _p_best_table(pl: dict | None) -> list[str]:
    """Plackett-Luce's P(best) per optimizer, most likely first (nothing for fewer than three)."""
    if not pl:
        return []
    L = [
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
    return L


def write_comparison_files(cmp: dict, out_dir: str | Path) -> Path:
    """Write comparison.json, comparison.md and the PNGs into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "comparison.json", json.dumps(cmp, indent=1, allow_nan=False) + "\n", fsync=False)
    atomic_write_text(out / "comparison.md", comparison_markdown(cmp), fsync=False)
    write_figures(cmp, out)
    return out
