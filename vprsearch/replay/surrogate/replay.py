"""``vprsearch replay --surrogate FILE``: optimizers on a surrogate's continuous space.

Every optimizer runs in a normal :class:`vprsearch.study.Study` (same budget, repeat and
failure rules as a real run) on the file's own space, unchanged: floats stay continuous,
ints and categoricals decode as in a real run; nothing is snapped to a grid. A trial
answers ``prediction(params) + N(0, pooled SD^2)``, the noise drawn by a numpy Generator
on (trial seed, :data:`NOISE_DRAW_KEY`), the trial seed being the study's, derived from
(replay seed, trial number): the same replay seed gives the same run.

**Outcome of a run**: the optimizer's incumbent, the trial it would report (its best
*observed*, noisy trial: the study's own rule), scored by its *noiseless* prediction:
``regret = s (optimum - prediction(incumbent))``, the optimum the file's (a dense Sobol'
sweep plus local refinement, :func:`vprsearch.replay.surrogate.fit.optimum`). "Within noise" is a
regret of at most the pooled seed SD; the ROPE of the Bayesian figures is the seed noise
too (else 0.5 % of the surrogate's range). The report has the table replay's format
(:mod:`vprsearch.replay.report`), labelled "benchmark: surrogate (continuous)".
"""

from __future__ import annotations

import datetime as _dt
import math
import warnings
from typing import Any

import numpy as np

from ...compare.bayes import SamplerSettings
from ...compare.stats import ROPE_FRACTION
from ...counts import count_error
from ...space.core import Space
from ...space.shipped import shipped_label
from ..report import (
    _optimizer_table,
    _pairwise_table,
    _summary,
    bayes_figures,
    budget_warnings,
    check_seeds_and_pairs,
)
from ..runner import OptimizerSpec, ReplayRun
from .fit import Surrogate

__all__ = [
    "NOISE_DRAW_KEY",
    "check_surrogate_specs",
    "surrogate_space",
    "simulate_surrogate",
    "surrogate_report",
    "surrogate_markdown",
]

NOISE_DRAW_KEY = 11  # the trial noise's stream: SeedSequence([trial seed, NOISE_DRAW_KEY])
BENCHMARK = "surrogate (continuous)"


def surrogate_space(sur: Surrogate) -> Space:
    """The file's space, scored by the surrogate's score and direction (no tiebreak: the
    surrogate predicts one number)."""
    d = sur.space.to_dict()
    d["objective"] = {
        **{k: v for k, v in d["objective"].items() if k != "tiebreak"},
        "score": sur.score,
        "direction": sur.direction,
    }
    return Space.from_dict(d, source=f"surrogate:{shipped_label(sur.path)}")


def surrogate_objective(sur: Surrogate):
    """``(params, seed) -> metrics``: the noisy score, ``surrogate_mean`` and ``seconds``."""
    sd, secs = sur.noise_sd, float(sur.doc.get("seconds_per_trial") or 0.0)

    def objective(params: dict[str, Any], seed: int = 0) -> dict[str, float]:
        mean = sur.predict(params)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), NOISE_DRAW_KEY]))
        return {sur.score: mean + sd * float(rng.standard_normal()), "surrogate_mean": mean, "seconds": secs}

    return objective


def _study(sur: Surrogate, space: Space, spec: OptimizerSpec, seed: int, budget: int, callbacks: list):
    from ...study.core import Study

    return Study(
        space,
        spec.name,
        budget=budget,
        seed=seed,
        objective=surrogate_objective(sur),
        optimizer_options=dict(spec.options),
        callbacks=callbacks,
        plots=False,
        test_best=False,
    )


def check_surrogate_specs(sur: Surrogate, specs: list[OptimizerSpec], budget: int) -> None:
    """Refuse bad names, options or budgets before anything runs (one line, naming the spec)."""
    from ...optimizers.base import make_optimizer

    if not specs:
        raise ValueError("replay needs at least one optimizer")
    if problem := count_error("--budget", budget):
        raise ValueError(problem)
    space = surrogate_space(sur)
    for s in specs:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                make_optimizer(s.name, space, seed=0, budget=budget, **s.options).close()
        except ValueError as e:
            raise ValueError(f"{s.label}: {e}") from None


def simulate_surrogate(
    sur: Surrogate, spec: OptimizerSpec, seed: int, budget: int, space: Space | None = None
) -> ReplayRun:
    """One (optimizer, seed) run, with the incumbent's noiseless regret after every distinct evaluation."""
    space = space or surrogate_space(sur)
    regret: list[float] = []
    seconds: list[float] = []
    holder: dict[str, Any] = {}

    def track(trial) -> None:
        if trial.repeat_of is not None:  # a free repeat is not an evaluation
            return
        best = holder["study"].best
        regret.append(math.inf if best is None else sur.regret(best.params))
        seconds.append((seconds[-1] if seconds else 0.0) + float(trial.seconds or 0.0))

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="grid search on space")
        study = _study(sur, space, spec, seed, budget, [track])
        holder["study"] = study
        study.run()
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
        final_regret=None if best is None else sur.regret(best.params),
    )


def _benchmark_block(sur: Surrogate) -> dict[str, Any]:
    d = sur.doc
    val = d.get("validation") or {}
    return {
        "kind": "surrogate",
        "label": f"benchmark: {BENCHMARK}",
        "source": shipped_label(sur.path),
        "space": sur.space.name,
        "fingerprint": d.get("fingerprint"),
        "score": sur.score,
        "direction": sur.direction,
        "model": d["model"]["kind"],
        "pooled_sd": sur.noise_sd,
        "noise_configs": d["noise"].get("configs"),
        "validation_spearman": val.get("spearman"),
        "validation_ci95": val.get("ci95"),
        "validation_noise_ceiling": (val.get("noise_ceiling") or {}).get("median"),
        "optimum": d["optimum"],
        "runs": d["provenance"].get("runs"),
    }


def surrogate_report(
    sur: Surrogate,
    specs: list[OptimizerSpec],
    *,
    seeds: int = 30,
    budget: int,
    rope: float | None = None,
    pairs: list[tuple[str, str]] | None = None,
    sampler: SamplerSettings | None = None,
) -> dict[str, Any]:
    """Replay every spec for seeds ``0..seeds-1`` on the surrogate; the report (module doc)."""
    sampler = sampler or SamplerSettings()
    check_seeds_and_pairs(seeds, specs, pairs)
    check_surrogate_specs(sur, specs, budget)
    labels = [s.label for s in specs]
    rng_ = sur.doc["optimum"]["range"]
    worst = float(rng_["max"] - rng_["min"])
    tol = sur.noise_sd
    if rope is not None and not (math.isfinite(rope) and rope >= 0):
        raise ValueError(f"--rope must be a finite number >= 0, got {rope!r}")
    rope_v, rope_src = (
        (float(rope), "given")
        if rope is not None
        else (tol, "seed noise (pooled SD)")
        if tol > 0
        else (ROPE_FRACTION * worst, "0.5 % of the surrogate's range")
    )
    space = surrogate_space(sur)
    runs = {s.label: [simulate_surrogate(sur, s, k, budget, space) for k in range(seeds)] for s in specs}
    opts = [_summary(lb, runs[lb], tol, worst) for lb in labels]
    warn = budget_warnings(opts, budget, seeds)
    pl, pairwise = bayes_figures(specs, opts, seeds, rope_v, sampler, pairs, warn)
    return {
        "schema": "vprsearch-replay-report",
        "version": 1,
        "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "benchmark": _benchmark_block(sur),
        "target": {"tolerance": tol, "rule": "regret <= pooled seed SD", "regret_range": worst},
        "budget": budget,
        "seeds": seeds,
        "budget_notes": [],
        "rope": {"value": rope_v, "source": rope_src},
        "optimizers": opts,
        "bayes": {
            "sampler": {"walkers": sampler.walkers, "steps": sampler.steps, "burn": sampler.burn, "seed": sampler.seed},
            "plackett_luce": pl,
            "pairwise": pairwise,
        },
        "warnings": warn,
    }


def surrogate_markdown(rep: dict[str, Any]) -> str:
    """The surrogate replay as markdown, in the table replay's layout."""
    from ...compare.report import _f

    b, o = rep["benchmark"], rep["benchmark"]["optimum"]
    L = [
        f"### Replay on `{b['space']}` ({b['label']}: {b['source']})",
        "",
        (
            f"A {b['model']} surrogate of `{b['score']}` ({b['direction']}) fitted to {len(b['runs'] or [])} run(s); "
            f"held-out Spearman {_f(b['validation_spearman'], 3)}; noise N(0, {_f(b['pooled_sd'])}^2) "
            f"(pooled seed SD over {b['noise_configs']} configurations). Optimum {o['params']}: {_f(o['value'])}. "
            f"Within noise = regret <= {_f(rep['target']['tolerance'])}. Budget {rep['budget']} evaluations, "
            f"{rep['seeds']} replay seeds per optimizer, on the continuous space (no snapping). Regret = "
            f"optimum - noiseless prediction of the incumbent (the best observed noisy trial)."
        ),
        "",
    ]
    L += _optimizer_table(rep) + _pairwise_table(rep)
    if rep["warnings"]:
        L += ["", "Warnings:", ""] + [f"- {w}" for w in rep["warnings"]]
    return "\n".join(L) + "\n"
