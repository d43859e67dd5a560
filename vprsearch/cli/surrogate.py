"""The surrogate's two CLI entries: ``vprsearch surrogate`` (fit and write a file) and
``vprsearch replay --surrogate`` (optimizers on it)."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from ..compare.report import _f

__all__ = ["surrogate_main", "surrogate_replay_main"]


def surrogate_main(
    run_dirs: list[str],
    out: str,
    *,
    holdout: float = 0.25,
    seed: int = 0,
    score: str | None = None,
    command: str = "",
    splits: int = 0,
    kinds: tuple[str, ...] | None = None,
) -> int:
    """Fit a surrogate to ``run_dirs``, write ``out``, print what it is and how well it predicts."""
    from ..replay.surrogate.fit import build_surrogate, load_surrogate, save_surrogate
    from .replay import _git_commit

    prov = {"command": command, "git_commit": _git_commit()}
    if isinstance(splits, bool) or not isinstance(splits, int) or splits < 0:
        raise ValueError(f"--splits {splits!r}: must be an integer >= 0")
    more = {} if kinds is None else {"kinds": kinds}
    doc = build_surrogate(run_dirs, holdout=holdout, seed=seed, score=score, provenance=prov, splits=splits, **more)
    path = save_surrogate(doc, out)
    load_surrogate(path)  # the file as a reader sees it: the checksum holds
    print("\n".join(summary_lines(doc)))
    print(f"written to {path}")
    return 0


def _spread(r: dict) -> str:
    """`` (0.63-0.71 over 10 splits)``: how much the CV score moves with the split."""
    rhos = [x for x in r.get("spearman_repeats") or [] if x is not None]
    return f" ({min(rhos):.2f}-{max(rhos):.2f} over the splits)" if len(rhos) > 1 else ""


def summary_lines(doc: dict) -> list[str]:
    """What a person reads after ``vprsearch surrogate``: data, model choice, noise, validation, best."""
    d, cv, nz, v, bt = doc["data"], doc["cv"], doc["noise"], doc["validation"], doc["best_trial"]
    L = [
        f"surrogate of {doc['score']} ({doc['direction']}) on {d['trials']} trials of {d['configs']} configurations "
        f"({d['fit_trials']} trials to fit)",
        "cross-validation on the fit set (grouped by configuration):",
    ]
    L += [
        f"  {k:9s} Spearman of means {_f(r['spearman'], 3)}{_spread(r)}, RMSE {_f(r['rmse'], 4)} "
        f"({r['folds']} folds x {r.get('repeats', 1)})"
        for k, r in cv.items()
    ]
    L.append(f"kept: {doc['kept']['kind']} ({doc['kept']['rule']})")
    L.append(
        f"noise: pooled seed SD {_f(nz['pooled_sd'], 4)} over {nz['configs']} configurations, {nz['seeds']} seeds"
        if nz["pooled_sd"] is not None
        else "noise: no configuration has 2+ seeds, so no noise model (the replay adds none)"
    )
    if v.get("configs"):
        lo, hi = v["ci95"]
        L.append(
            f"held out: {v['configs']} configurations ({v['trials']} trials): Spearman {_f(v['spearman'], 3)} "
            f"[{_f(lo, 3)}, {_f(hi, 3)}], RMSE {_f(v['rmse'], 4)} (of means {_f(v['rmse_means'], 4)})"
        )
        ceil = v.get("noise_ceiling")
        if ceil:
            L.append(
                f"  noise ceiling (a perfect surrogate against these noisy means): Spearman {_f(ceil['median'], 3)} "
                f"[{_f(ceil['range95'][0], 3)}, {_f(ceil['range95'][1], 3)}]"
            )
        rep = v.get("repeated")
        if rep and rep.get("chosen"):
            c = rep["chosen"]
            L.append(
                f"  over {rep['splits']} hold-out splits (the model chosen inside each): Spearman median "
                f"{_f(c['median'], 3)} (IQR {_f(c['q1'], 3)}-{_f(c['q3'], 3)}, range {_f(c['min'], 3)}-{_f(c['max'], 3)})"
            )
    else:
        L.append("held out: none (--holdout 0): no validation")
    where = ", ".join(f"{n} {p['value']} ({p['position']})" for n, p in bt["parameters"].items())
    L.append(f"best real configuration: mean {_f(bt['mean'], 4)} over {bt['seeds']} seed(s): {where}")
    o = doc["optimum"]
    L.append(f"surrogate optimum {o['params']}: {_f(o['value'], 4)} ({o['method']})")
    return L


def surrogate_replay_main(
    surrogate: str,
    optimizers: list[str],
    seeds: int,
    budget: int,
    out: str | None,
    *,
    rope: float | None = None,
    pairs: list[str] | None = None,
    as_json: bool = False,
    steps: int | None = None,
) -> int:
    """CLI entry of ``vprsearch replay --surrogate``: ``<out>/replay.json`` and ``replay.md``, printed."""
    from ..replay.runner import _specs, parse_pair
    from ..replay.surrogate.fit import load_surrogate
    from ..replay.surrogate.replay import check_surrogate_specs, surrogate_markdown, surrogate_report
    from .replay import _print_report, _write_report, sampler_settings

    sur = load_surrogate(surrogate)
    specs = _specs(optimizers or ["all"])
    check_surrogate_specs(sur, specs, budget)
    sampler = sampler_settings(steps)
    pair_list = None if pairs is None else [parse_pair(p) for p in pairs]
    if out is None:
        out = f"runs/replay-surrogate-{sur.space.name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    rep = surrogate_report(sur, specs, seeds=seeds, budget=budget, rope=rope, pairs=pair_list, sampler=sampler)
    outp = Path(out)
    text, md = _write_report(outp, "replay", rep, surrogate_markdown)
    _print_report(text if as_json else md, rep["warnings"], outp)
    return 0
