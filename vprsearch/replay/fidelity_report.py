"""The report of ``vprsearch replay --fidelity``: a scheduler against full fidelity.

For every optimizer and replay seed ``0..S-1``, :func:`vprsearch.replay.fidelity.compare_fidelity`
simulates the optimizer twice over a table of per-epoch validation curves (in epoch
units, :mod:`vprsearch.replay.fidelity`): under the chosen scheduler (``sha``, ``asha``
or ``hyperband``) and at full fidelity (``none``: every trial trains ``max_epochs``).
Per optimizer and scheduler the report gives

* **epochs to target**: the epochs consumed until the incumbent (best complete trial)
  is within noise of the table's best (regret ``<= tol``; ``tol`` the best config's
  standard error at max_epochs, else the pooled seed SD, else 0:
  :meth:`vprsearch.replay.fidelity.CurveTable.target`); median and IQR over seeds, a
  seed that never gets there counting as infinite; **reached**: how many seeds get there;
* **ratio**: the scheduler's median epochs to target over full fidelity's
  (``epochs_ratio``; ``speedup`` is its inverse);
* **final regret** after the whole epoch budget: median and IQR;
* **Bayesian** (:func:`vprsearch.compare.bayes.best_pair`, BEST, Kruschke 2013) on
  ``log(epochs to target)`` of the scheduler (A) against full fidelity (B), lower is
  better, a seed that never reaches censored at the epoch budget (a lower bound, which
  favours the side that did not reach): ``p_fewer`` = P(the scheduler needs fewer epochs
  by more than the ROPE), ``p_equal``, ``p_more``; ``p_speedup_at_least`` = P(full
  fidelity's typical epochs are at least ``goal`` times the scheduler's) =
  P(d > log goal), d the posterior difference of the two locations on the log scale.
  ROPE: a factor ``1 + rope`` (default 0.1: within 10 % is practically equal).

:func:`fidelity_report` returns the JSON-ready dict, :func:`fidelity_markdown` its tables.
"""

from __future__ import annotations

import datetime as _dt
import math
from typing import Any

import numpy as np

from ..compare.bayes import SamplerSettings, best_pair, guarded
from ..compare.report import _f  # one number formatter for every report
from ..counts import count_error
from ..fidelity.spec import FidelitySpec
from .fidelity import CurveTable, compare_fidelity

__all__ = ["DEFAULT_GOAL", "DEFAULT_OPTIMIZERS", "DEFAULT_ROPE", "fidelity_report", "fidelity_markdown"]

DEFAULT_OPTIMIZERS = ("roa", "random", "sobol")
DEFAULT_ROPE = 0.1  # practically equal: epochs within a factor 1.1
DEFAULT_GOAL = 3.0  # issue 15: >= 3x fewer epochs than full fidelity


def _num(v: float | None) -> float | None:
    """JSON-safe number: nan / inf -> None."""
    return None if v is None or not math.isfinite(v) else float(v)


def _row(s: dict[str, Any]) -> dict[str, Any]:
    """A summarize() dict in the report's shape (inf -> None, JSON-ready)."""
    return {
        "runs": s["runs"],
        "epochs_to_target": {
            "median": _num(s["median_epochs_to_target"]),
            "q25": _num(s["q25_epochs_to_target"]),
            "q75": _num(s["q75_epochs_to_target"]),
            "values": [_num(v) for v in s["epochs_to_target"]],
        },
        "n_reached": sum(v is not None for v in s["epochs_to_target"]),
        # a seed with no complete trial within the budget has infinite regret: JSON null
        "final_regret": {
            "median": _num(s["median_final_regret"]),
            "q25": _num(s["q25_final_regret"]),
            "q75": _num(s["q75_final_regret"]),
            "values": [_num(v) for v in s["final_regret"]],
            "without_complete_trial": sum(not math.isfinite(v) for v in s["final_regret"]),
        },
        "epochs_total_mean": s["mean_epochs_total"],
        "trials_mean": s["mean_trials"],
        "complete_mean": s["mean_complete"],
        "pruned_mean": s["mean_pruned"],
    }


def _censored_log(values: list[float | None], budget: float) -> list[float]:
    """``log`` epochs to target, a seed that never reached censored at ``budget`` (and at least 1 epoch)."""
    return [math.log(max(1.0, budget if v is None else v)) for v in values]


def fidelity_report(
    table: CurveTable,
    spec: FidelitySpec,
    *,
    optimizers: list[str] | tuple[str, ...] = DEFAULT_OPTIMIZERS,
    seeds: int = 30,
    epoch_budget: int,
    workers: int = 1,
    rope: float | None = None,
    goal: float = DEFAULT_GOAL,
    sampler: SamplerSettings | None = None,
    source: str = "",
) -> dict[str, Any]:
    """Replay ``spec``'s scheduler and full fidelity for every optimizer (module doc)."""
    rope_v = _checked_rope(table, spec, seeds, epoch_budget, rope)
    sampler = sampler or SamplerSettings()
    E = spec.max_epochs
    tol = table.target(E)
    means = table.sign * table.means(E)
    best = int(np.argmax(means))
    res = compare_fidelity(
        table, spec, list(optimizers), ["none", spec.scheduler], seeds, epoch_budget, workers=workers, target=tol
    )
    warnings: list[str] = []
    opts = [
        _optimizer_entry(name, res[name], spec.scheduler, epoch_budget, rope_v, goal, sampler, warnings)
        for name in optimizers
    ]
    return {
        "schema": "vprsearch-fidelity-replay-report",
        "version": 1,
        "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "table": _table_block(table, source),
        "fidelity": {**spec.to_dict(), "rungs": spec.rungs},
        "target": {
            "tolerance": tol,
            "best_params": table.configs[best],
            "best_mean": float(table.means(E)[best]),
            "at_epochs": E,
        },
        "epoch_budget": epoch_budget,
        "seeds": seeds,
        "workers": workers,
        "rope": {"relative": rope_v, "log": math.log1p(rope_v)},
        "goal": goal,
        "bayes": {
            "sampler": {"walkers": sampler.walkers, "steps": sampler.steps, "burn": sampler.burn, "seed": sampler.seed},
            "censoring": "a seed that never reaches counts as the epoch budget",
        },
        "optimizers": opts,
        "warnings": warnings,
    }


def _checked_rope(table: CurveTable, spec: FidelitySpec, seeds: int, epoch_budget: int, rope: float | None) -> float:
    """Refuse what the replay cannot compare (one line naming the option); the relative ROPE to use."""
    if spec.scheduler == "none":
        raise ValueError("--fidelity: give a scheduler (sha, asha or hyperband) to compare with full fidelity")
    if problem := count_error("--seeds", seeds):
        raise ValueError(problem)
    if not isinstance(epoch_budget, int) or epoch_budget < spec.max_epochs:
        raise ValueError(f"--budget must be at least max_epochs ({spec.max_epochs}) epochs, got {epoch_budget!r}")
    if spec.max_epochs > table.epochs:
        raise ValueError(f"--max-epochs {spec.max_epochs} exceeds the table's curves ({table.epochs} epochs)")
    rope_v = DEFAULT_ROPE if rope is None else float(rope)
    if not (math.isfinite(rope_v) and rope_v >= 0):
        raise ValueError(f"--rope must be a finite number >= 0 (a relative ROPE on epochs), got {rope!r}")
    return rope_v


def _optimizer_entry(
    name: str,
    res: dict[str, dict[str, Any]],
    scheduler: str,
    epoch_budget: int,
    rope_v: float,
    goal: float,
    sampler: SamplerSettings,
    warnings: list[str],
) -> dict[str, Any]:
    """One optimizer: its rows under the scheduler and at full fidelity, their ratio and
    BEST on log epochs to target (a sampler warning appended to ``warnings``)."""
    full, sch = _row(res["none"]), _row(res[scheduler])
    fm, sm = full["epochs_to_target"]["median"], sch["epochs_to_target"]["median"]
    ratio = sm / fm if fm and sm is not None else None
    ya = _censored_log(sch["epochs_to_target"]["values"], epoch_budget)
    yb = _censored_log(full["epochs_to_target"]["values"], epoch_budget)
    what = f"BEST {name} {scheduler} vs none"
    eq = guarded(what, warnings, best_pair, ya, yb, direction="minimize", rope=math.log1p(rope_v), settings=sampler)
    gl = None if eq is None else best_pair(ya, yb, direction="minimize", rope=math.log(goal), settings=sampler)
    if eq is not None and eq["diagnostics"] and eq["diagnostics"]["warning"]:  # gl: the same chain
        warnings.append(f"{what}: {eq['diagnostics']['warning']}")
    return {
        "name": name,
        "none": full,
        scheduler: sch,
        "epochs_ratio": ratio,
        "speedup": None if ratio is None or ratio == 0 else 1.0 / ratio,
        "bayes": _bayes_block(eq, gl),
    }


def _bayes_block(eq: dict | None, gl: dict | None) -> dict[str, Any]:
    """The BEST figures of one optimizer; every figure None when the sampler failed (warned)."""
    if eq is None or gl is None:
        keys = (
            "p_fewer",
            "p_equal",
            "p_more",
            "p_speedup_at_least",
            "log_speedup_mean",
            "speedup_hdi95",
            "diagnostics",
        )
        return {**dict.fromkeys(keys), "note": "BEST failed: see warnings"}
    return {
        "p_fewer": eq["p_a_better"],
        "p_equal": eq["p_equal"],
        "p_more": eq["p_b_better"],
        "p_speedup_at_least": gl["p_a_better"],
        "log_speedup_mean": eq["diff_mean"],
        "speedup_hdi95": [math.exp(v) for v in eq["diff_hdi95"]],
        "note": eq["note"],
        "diagnostics": eq["diagnostics"],
    }


def _table_block(table: CurveTable, source: str) -> dict[str, Any]:
    """What the curve table replayed is: its source, size, direction and seeds per config."""
    return {
        "source": source,
        "configs": len(table.configs),
        "epochs": table.epochs,
        "direction": table.direction,
        "seeds_min": int(min(len(c) for c in table.curves)),
        "seeds_max": int(max(len(c) for c in table.curves)),
    }


def _e(v: float | None) -> str:
    """Epochs to target for the table: None (some seeds never reach) is infinite."""
    return "∞" if v is None else _f(v, 4)


def _mode_row(o: dict[str, Any], mode: str, sch: str) -> str:
    """One optimizer's table row under ``mode`` (the scheduler, or ``none``: full fidelity,
    which carries no Bayesian columns and a ratio of 1)."""
    r = o[mode]
    e, fr = r["epochs_to_target"], r["final_regret"]
    iqr = f"{_e(e['median'])} ({_e(e['q25'])}–{_e(e['q75'])})"
    b = o["bayes"]
    probs = (
        "| "
        + " | ".join(
            "—" if b[k] is None else f"{b[k]:.3f}" for k in ("p_fewer", "p_equal", "p_more", "p_speedup_at_least")
        )
        + " |"
        if mode == sch
        else "| | | | |"
    )
    ratio = _f(o["epochs_ratio"], 3) if mode == sch else "1"
    return (
        f"| {o['name']} | {'full' if mode == 'none' else mode} | "
        f"{r['n_reached']}/{r['runs']} | {iqr} | {ratio} | {_f(fr['median'])} "
        f"({_f(fr['q25'])}–{_f(fr['q75'])}) | {_f(r['trials_mean'], 4)} {probs}"
    )


def fidelity_markdown(rep: dict[str, Any]) -> str:
    """The report as markdown: a summary paragraph and one table row per optimizer and mode."""
    t, fd, tg = rep["table"], rep["fidelity"], rep["target"]
    sch = fd["scheduler"]
    L = [
        f"### Fidelity replay: {sch} against full fidelity on `{t['source'] or 'table'}`",
        "",
        (
            f"{t['configs']} configurations, curves of {t['epochs']} epochs "
            f"({t['seeds_min']}-{t['seeds_max']} seeds per config), {t['direction']}. "
            f"Scheduler {sch}: rungs {fd['rungs']} (eta {fd['eta']}). Target: the incumbent "
            f"(best complete trial) within noise of the table's best {tg['best_params']} "
            f"(mean {_f(tg['best_mean'])} at {tg['at_epochs']} epochs; regret <= "
            f"{_f(tg['tolerance'])}). Budget {rep['epoch_budget']} epochs per run, "
            f"{rep['seeds']} seeds, {rep['workers']} worker(s)."
        ),
        "",
        (
            "| optimizer | mode | reached | epochs to target: median (IQR) | ratio to full "
            "| final regret: median (IQR) | trials (mean) | P(fewer epochs) | P(equal) "
            "| P(more) | P(speed-up >= {g:g}x) |"
        ).format(g=rep["goal"]),
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    L += [_mode_row(o, mode, sch) for o in rep["optimizers"] for mode in (sch, "none")]
    L += [
        "",
        (
            f"Epochs to target: ∞ where too many seeds never reach it. Bayesian columns: "
            f"BEST on log epochs to target ({sch} vs full; unreached seeds censored at the "
            f"budget), ROPE a factor {1 + rep['rope']['relative']:g}."
        ),
    ]
    if rep["warnings"]:
        L += ["", "Warnings:", ""] + [f"- {w}" for w in rep["warnings"]]
    return "\n".join(L) + "\n"
