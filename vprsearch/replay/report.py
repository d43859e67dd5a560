"""The replay report: which optimizer finds a config within noise of the table's best.

For every optimizer spec and replay seed ``0..S-1`` (:func:`vprsearch.replay.runner.simulate_table`)
the report follows the config the study *reports* best (the best observed draw, the
study's own rule) and scores it by the table's config **means**, not by the draw:

* **regret** of a config ``c``: ``s (mean_best - mean_c)`` (:meth:`Table.regret`);
  **final regret**: of the config reported after the whole budget;
* **target** "within noise of the table's best": regret ``<= tol``, ``tol`` the best
  config's standard error, else the pooled seed SD, else 0 (:meth:`Table.target`);
* **trials to reach**: the first number of evaluations (repeats are free and do not
  count) after which the reported config is within noise, with its compute seconds
  (the table's); **reached**: the fraction of seeds that ever get there; **final
  within noise**: the fraction whose final config is;
* **Bayesian** (:mod:`vprsearch.compare.bayes`): Plackett-Luce on the per-seed final regrets
  (one block per replay seed, lower is better) gives P(best) and, for every pair,
  P(A ranks above B) = P(worth_A > worth_B); BEST on final regret gives P(A better),
  P(practically equal) and P(B better) for the ``pairs`` (default: every pair of the
  replayed specs of the :data:`HEADLINE` optimizers, ROA and grid in every mode given).
  ROPE: ``tol``, or 0.5 % of the range of the config means when ``tol`` is 0.

:func:`replay_report` returns the JSON-ready dict, :func:`replay_markdown` its tables.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import math
from typing import Any

import numpy as np

from ..compare.bayes import SamplerSettings, best_pair, guarded, plackett_luce
from ..compare.report import _f  # one number formatter for both reports
from ..compare.stats import ROPE_FRACTION
from ..counts import count_error
from .runner import OptimizerSpec, ReplayRun, simulate_table
from .table_model import Table

__all__ = ["HEADLINE", "replay_report", "replay_markdown"]

HEADLINE = ("roa", "grid", "random")  # default BEST pairs: every pair of these optimizers


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _quartiles(x: list[float]) -> dict[str, float | None]:
    if not x:
        return {"median": None, "q25": None, "q75": None}
    q25, med, q75 = np.percentile(np.asarray(x, dtype=float), [25, 50, 75])
    return {"median": float(med), "q25": float(q25), "q75": float(q75)}


def _extremes(x: list[int]) -> dict[str, int | None]:
    return {"min": min(x) if x else None, "max": max(x) if x else None}


def budget_warnings(opts: list[dict], budget: int, seeds: int, configs: int | None = None) -> list[str]:
    """One line per optimizer whose runs spent fewer distinct evaluations than the budget
    (beyond what a table of ``configs`` allows), and one for a single replay seed."""
    warn = [] if seeds > 1 else ["a single replay seed per optimizer: the probabilities rest on one run each"]
    cap = budget if configs is None else min(budget, configs)
    for o in opts:
        e = o["evaluations"]
        if e["min"] is not None and e["min"] < cap:
            warn.append(
                f"{o['name']} spent {_f(e['median'], 4)} distinct evaluations (median; {e['min']}–{e['max']}) "
                f"of the budget {budget}: it was compared at a smaller budget than the others"
            )
    return warn


def _summary(label: str, runs: list[ReplayRun], tol: float, worst: float) -> dict[str, Any]:
    finals = [worst if r.final_regret is None else r.final_regret for r in runs]
    reach = [r.reach(tol) for r in runs]
    hit = [t for t, _ in reach if t is not None]
    secs = [s for _, s in reach if s is not None]
    f = np.asarray(finals)
    return {
        "name": label,
        "runs": len(runs),
        "seeds": [r.seed for r in runs],
        # distinct evaluations (a free repeat is not one): median, min, max beside the budget
        "evaluations": {**_quartiles([r.evaluations for r in runs]), **_extremes([r.evaluations for r in runs])},
        "repeats": int(sum(r.repeats for r in runs)),
        "reach": {
            "n_reached": len(hit),
            "fraction": len(hit) / len(runs),
            "trials": [t for t, _ in reach],
            "seconds": [s for _, s in reach],
            **{f"trials_{k}": v for k, v in _quartiles(hit).items()},
            "seconds_median": _quartiles(secs)["median"],
        },
        "final_regret": {
            "values": [float(v) for v in finals],
            **_quartiles(finals),
            "mean": float(f.mean()),
            "se": float(f.std(ddof=1) / math.sqrt(f.size)) if f.size > 1 else None,
        },
        "final_within_noise": float(np.mean(f <= tol)),
        "final_configs": [r.final_params for r in runs],
        "anytime_regret_median": [
            _num(v)
            for v in np.median(
                [
                    r.regret + [r.regret[-1]] * (max(len(q.regret) for q in runs) - len(r.regret))
                    for r in runs
                    if r.regret
                ],
                axis=0,
            )
        ]
        if any(r.regret for r in runs)
        else [],
    }


def _rope(rope: float | None, tol: float, worst: float) -> tuple[float, str]:
    """(ROPE on regret, where it came from): given, else the table's noise tolerance, else
    0.5 % of the config-mean range."""
    if rope is None:
        return (tol, "tolerance") if tol > 0 else (ROPE_FRACTION * worst, "0.5 % of the config-mean range")
    if not (math.isfinite(rope) and rope >= 0):
        raise ValueError(f"--rope must be a finite number >= 0, got {rope!r}")
    return float(rope), "given"


def _budget_notes(budget: int, n: int) -> list[str]:
    """What the report says about a budget larger than the table (asks with replacement)."""
    if budget <= n:
        return []
    return [
        f"budget {budget} is larger than the table's {n} configurations: the "
        f"optimizers ask with replacement; a repeated config is answered from its "
        f"first draw at no cost (as in a real run), so a run evaluates at most {n}"
    ]


def _plackett_luce(
    labels: list[str], opts: list[dict], seeds: int, sampler: SamplerSettings, warn: list[str]
) -> dict | None:
    """The Plackett-Luce ranking of the optimizers over the seeds (one block per seed, by
    final regret); None, with a warning, when it cannot be fitted."""
    k = len(labels)
    walkers = max(sampler.walkers, 2 * k + 2 - (k % 2))
    walkers += walkers % 2
    pl_sampler = SamplerSettings(walkers=walkers, steps=sampler.steps, burn=sampler.burn, seed=sampler.seed)
    blocks = [{i: opts[i]["final_regret"]["values"][s] for i in range(k)} for s in range(seeds)]
    res = guarded("Plackett-Luce", warn, plackett_luce, blocks, k, direction="minimize", settings=pl_sampler)
    if res is None:
        return None
    if res["diagnostics"]["warning"]:
        warn.append(f"Plackett-Luce: {res['diagnostics']['warning']}")
    return {
        "n_blocks": res["n_blocks"],
        "p_best": dict(zip(labels, res["p_best"])),
        "expected_rank": dict(zip(labels, res["expected_rank"])),
        "p_above": {a: dict(zip(labels, row)) for a, row in zip(labels, res["p_greater"])},
        "diagnostics": res["diagnostics"],
    }


def _pairwise(
    pairs: list[tuple[str, str]],
    labels: list[str],
    opts: list[dict],
    rope: float,
    sampler: SamplerSettings,
    pl: dict | None,
    warn: list[str],
) -> list[dict]:
    """BEST of each pair's final regrets (with Plackett-Luce's P(a above b) beside it)."""
    pairwise = []
    for a, b in pairs:
        ya = opts[labels.index(a)]["final_regret"]["values"]
        yb = opts[labels.index(b)]["final_regret"]["values"]
        res = guarded(f"BEST {a} vs {b}", warn, best_pair, ya, yb, direction="minimize", rope=rope, settings=sampler)
        if res is None:
            continue
        pairwise.append({"a": a, "b": b, **res, "pl_p_a_above": None if pl is None else pl["p_above"][a][b]})
        if res["diagnostics"] and res["diagnostics"]["warning"]:
            warn.append(f"BEST {a} vs {b}: {res['diagnostics']['warning']}")
    return pairwise


def bayes_figures(
    specs: list[OptimizerSpec],
    opts: list[dict],
    seeds: int,
    rope: float,
    sampler: SamplerSettings,
    pairs: list[tuple[str, str]] | None,
    warn: list[str],
) -> tuple[dict | None, list[dict]]:
    """Plackett-Luce over the optimizers and BEST for the pairs (default: every pair of the
    :data:`HEADLINE` optimizers' specs); a step that fails is a warning, not an error."""
    labels = [s.label for s in specs]
    pl = _plackett_luce(labels, opts, seeds, sampler, warn) if len(labels) >= 2 else None
    if pairs is None:
        head = [s.label for s in specs if s.name in HEADLINE]
        pairs = list(itertools.combinations(head, 2))
    return pl, _pairwise(pairs, labels, opts, rope, sampler, pl, warn)


def _table_block(table: Table) -> dict[str, Any]:
    """The report's ``table``: where the table came from and its noise figures."""
    return {
        "source": table.source,
        "version": table.version,
        "space": table.space.name,
        "fingerprint": table.fingerprint,
        "score": table.score,
        "direction": table.direction,
        **{k: v for k, v in table.noise().items() if k != "target"},
    }


def check_seeds_and_pairs(seeds: int, specs: list[OptimizerSpec], pairs: list[tuple[str, str]] | None) -> None:
    """Refuse a bad ``--seeds`` or a BEST pair naming an optimizer that is not replayed."""
    if problem := count_error("--seeds", seeds):
        raise ValueError(problem)
    labels = [s.label for s in specs]
    for a, b in pairs or ():
        if a not in labels or b not in labels:
            raise ValueError(f"pair {a}/{b}: both must be replayed optimizers {labels}")


def replay_report(
    table: Table,
    specs: list[OptimizerSpec],
    *,
    seeds: int = 30,
    budget: int,
    rope: float | None = None,
    pairs: list[tuple[str, str]] | None = None,
    sampler: SamplerSettings | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Replay every spec for seeds ``0..seeds-1``; every figure of the report (module doc)."""
    from .runner import check_specs

    sampler = sampler or SamplerSettings()
    check_seeds_and_pairs(seeds, specs, pairs)
    check_specs(table, specs, budget)
    labels = [s.label for s in specs]
    tgt = table.target()
    tol = float(tgt["tolerance"])
    means = np.array([c.mean for c in table.configs.values()])
    worst = float(means.max() - means.min())
    rope_v, rope_src = _rope(rope, tol, worst)
    notes = _budget_notes(budget, len(table.configs))
    all_runs: dict[str, list[ReplayRun]] = {}
    for spec in specs:
        all_runs[spec.label] = [simulate_table(table, spec, s, budget) for s in range(seeds)]
        if progress:
            print(f"  replayed {spec.label} x {seeds}", flush=True)
    opts = [_summary(lb, all_runs[lb], tol, worst) for lb in labels]

    warn: list[str] = budget_warnings(opts, budget, seeds, len(table.configs))
    pl, pairwise = bayes_figures(specs, opts, seeds, rope_v, sampler, pairs, warn)
    return {
        "schema": "vprsearch-replay-report",
        "version": 1,
        "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "benchmark": {"kind": "table", "label": "benchmark: grid table (discrete)", "source": table.source},
        "table": _table_block(table),
        "target": {**tgt, "regret_range": worst},
        "budget": budget,
        "seeds": seeds,
        "budget_notes": notes,
        "rope": {"value": rope_v, "source": rope_src},
        "optimizers": opts,
        "bayes": {
            "sampler": {"walkers": sampler.walkers, "steps": sampler.steps, "burn": sampler.burn, "seed": sampler.seed},
            "plackett_luce": pl,
            "pairwise": pairwise,
        },
        "warnings": warn,
    }


def replay_markdown(rep: dict[str, Any]) -> str:
    """The report as markdown: a summary line, the optimizer table, the pairwise table."""
    t, tg = rep["table"], rep["target"]
    seeds_txt = (
        f"{t['seeds_min']} seed each"
        if t["seeds_max"] == 1
        else f"{t['seeds_min']}-{t['seeds_max']} seeds per config, "
        f"{t['repeated_configs']} configs repeated, pooled seed SD {_f(t['pooled_sd'])}"
    )
    L = [
        f"### Replay on `{t['space']}` (benchmark: grid table (discrete): {t['source']}, table v{t['version']})",
        "",
        (
            f"{t['configs']} configurations ({seeds_txt}); score `{t['score']}` ({t['direction']}). "
            f"Best config {tg['best_params']}: mean {_f(tg['best_mean'])} over {tg['best_seeds']} "
            f"seed(s). Within noise = regret <= {_f(tg['tolerance'])} ({tg['rule']}). "
            f"Budget {rep['budget']} evaluations, {rep['seeds']} replay seeds per optimizer. "
            f"Regret = best config mean - mean of the config the optimizer reports best "
            f"(lower is better; range of config means {_f(tg['regret_range'])})."
        ),
        "",
    ]
    L += [f"Note: {n}." for n in rep["budget_notes"]]
    L += _optimizer_table(rep) + _pairwise_table(rep)
    if rep["warnings"]:
        L += ["", "Warnings:", ""] + [f"- {w}" for w in rep["warnings"]]
    return "\n".join(L) + "\n"


def _optimizer_table(rep: dict[str, Any]) -> list[str]:
    """The markdown table of the optimizers, lowest mean final regret first."""
    L: list[str] = []
    pl = rep["bayes"]["plackett_luce"]
    L += [
        (
            "| optimizer | reached | trials to reach: median (IQR) | seconds to reach (median) "
            "| final regret: median (IQR) | mean ± se | final within noise "
            "| evaluations: median (min–max) / budget | P(best) |"
        ),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    order = sorted(rep["optimizers"], key=lambda o: (o["final_regret"]["mean"], -o["reach"]["fraction"]))
    for o in order:
        r, fr = o["reach"], o["final_regret"]
        iqr = (
            f"{_f(r['trials_median'], 3)} ({_f(r['trials_q25'], 3)}–{_f(r['trials_q75'], 3)})"
            if r["n_reached"]
            else "—"
        )
        L.append(
            f"| {o['name']} | {r['n_reached']}/{o['runs']} | {iqr} | "
            f"{_f(r['seconds_median'])} | {_f(fr['median'])} ({_f(fr['q25'])}–"
            f"{_f(fr['q75'])}) | {_f(fr['mean'])} ± {_f(fr['se'], 2)} | "
            f"{o['final_within_noise']:.2f} | {_evaluations(o['evaluations'], rep['budget'])} | "
            f"{'—' if pl is None else format(pl['p_best'][o['name']], '.3f')} |"
        )
    return L


def _evaluations(e: dict, budget: int) -> str:
    return f"{_f(e['median'], 4)} ({e['min']}–{e['max']}) / {budget}"


def _pairwise_table(rep: dict[str, Any]) -> list[str]:
    """The markdown table of the BEST pairs (none without pairs)."""
    L: list[str] = []
    if rep["bayes"]["pairwise"]:
        L += [
            "",
            (
                f"Pairwise on final regret (BEST, ROPE {_f(rep['rope']['value'])}, "
                f"{rep['rope']['source']}; P-L: P(A ranks above B)):"
            ),
            "",
            "| A | B | P(A better) | P(equal) | P(B better) | P-L P(A above B) |",
            "|---|---|---|---|---|---|",
        ]
        for p in rep["bayes"]["pairwise"]:
            L.append(
                f"| {p['a']} | {p['b']} | {p['p_a_better']:.3f} | {p['p_equal']:.3f} | "
                f"{p['p_b_better']:.3f} | {_f(p['pl_p_a_above'], 3)} |"
            )
    return L
