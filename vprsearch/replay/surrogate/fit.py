"""``vprsearch surrogate``: a continuous benchmark fitted to real trials (Eggensperger et
al. 2015, "Efficient benchmarking of hyperparameter optimizers via surrogates"; HPOBench
and YAHPO Gym do the same), so optimizers can be compared over many seeds on the real
continuous space without training.

:func:`build_surrogate`, from run folders on one space (:mod:`vprsearch.replay.surrogate.data`):

1. **Hold out** a seeded fraction of the configurations (``holdout``, default 0.25;
   every seed of a held-out configuration together), never used to fit anything.
2. **Choose the model** on the rest: a GP with ARD Matern-5/2 + WhiteKernel, the same GP
   on the targets' normal scores (a warped GP), a random forest and the mean of the last
   two (an ensemble), by repeated grouped cross-validation (:mod:`vprsearch.replay.surrogate.models`); the better
   one is refitted on the whole fit set and kept.
3. **Noise model**: the pooled seed SD over the repeated configurations (all of them:
   the noise is a property of the training, not of the model), with the per-configuration
   SDs kept. The replay adds ``N(0, pooled SD^2)`` to every prediction.
4. **Validate** on the held-out configurations: Spearman of the predicted against the
   observed configuration means, with a 95 % bootstrap interval (configurations
   resampled, 2000 times, seeded), RMSE over their trials and over their means, and
   the noise ceiling (:func:`noise_ceiling`): what a perfect surrogate would score
   against the same noisy held-out means. With ``splits`` the whole procedure is
   repeated over that many hold-out draws (:mod:`vprsearch.replay.surrogate.holdout`):
   one quarter's Spearman moves a lot with which quarter it is.
5. **Where the real best is**: the best real configuration (by mean over its seeds) and,
   for every float and int parameter, its position on the cube and whether it is
   interior or on a bound (within :data:`BOUND_MARGIN` of 0 or 1).
6. **The surrogate's optimum**: a scrambled Sobol' sweep of :data:`SWEEP_POINTS` points,
   then Powell from the best :data:`REFINE_STARTS` of them (every point evaluated at
   ``encode(decode(u))``, so ints and categoricals take values a run can take); stored
   in the file with the range of the sweep, which the replay's regret is measured from.

:class:`Surrogate` is a loaded file: ``predict(params)`` (noiseless) and its noise.
The file format: :mod:`vprsearch.replay.surrogate.file`.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...space.core import Space
from ...space.shipped import surrogate_path
from .data import Rows, SurrogateError, noise_model, read_rows
from .file import load_file, write_file
from .holdout import repeated_holdout, split_holdout
from .models import CANDIDATES, Predictor, check_kinds, choose, cross_validate, export_model, fit_model, load_predictor

__all__ = [
    "BOUND_MARGIN",
    "Surrogate",
    "build_surrogate",
    "load_surrogate",
    "noise_ceiling",
    "optimum",
]

BOUND_MARGIN = 0.05  # a best trial within 5 % of the cube's edge is "on a bound"
SWEEP_POINTS = 2**13
REFINE_STARTS = 4
BOOTSTRAP = 2000
SIMULATIONS = 2000  # draws of the noise ceiling
ENCODING = (
    "the space's unit cube (Space.encode): floats by position in [low, high] (log scale where log), ints "
    "at the centre of the interval that decodes to them, categoricals at the centre of their bin, in "
    "their listed order (ordinal: the categoricals searched are ordered numbers)"
)


def _spearman_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Spearman's rho of each row pair of ``a``, ``b`` [B, n]: Pearson of the average ranks
    (what ``scipy.stats.spearmanr`` computes), nan for a row without spread."""
    from scipy.stats import rankdata

    ra, rb = rankdata(a, axis=1), rankdata(b, axis=1)
    ra, rb = ra - ra.mean(axis=1, keepdims=True), rb - rb.mean(axis=1, keepdims=True)
    den = np.sqrt((ra**2).sum(axis=1) * (rb**2).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (ra * rb).sum(axis=1) / den, np.nan)


def _spearman_ci(pred: np.ndarray, obs: np.ndarray, seed: int) -> dict[str, Any]:
    """Spearman of predicted vs observed means and its 95 % percentile bootstrap interval."""
    if pred.size < 3:
        return {"spearman": None, "ci95": [None, None], "n": int(pred.size)}
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 21]))
    idx = rng.integers(0, pred.size, (BOOTSTRAP, pred.size))
    boots = _spearman_rows(pred[idx], obs[idx])
    b = boots[np.isfinite(boots)]
    r = float(_spearman_rows(pred[None, :], obs[None, :])[0])
    ci = [float(np.percentile(b, 2.5)), float(np.percentile(b, 97.5))] if b.size else [None, None]
    return {"spearman": r if math.isfinite(r) else None, "ci95": ci, "n": int(pred.size), "bootstrap": BOOTSTRAP}


def noise_ceiling(obs_means: np.ndarray, seeds: np.ndarray, sd: float | None, seed: int) -> dict[str, Any] | None:
    """The held-out Spearman a *perfect* surrogate would be expected to reach: the true
    configuration means can only be compared with observed means that carry seed noise.

    Truth is taken as the observed means shrunk towards their mean by the method of
    moments, ``m + (o - m) * sqrt(max(var(o) - s2, 0) / var(o))`` with
    ``s2 = mean(sd^2 / n_c)`` (the noise's share of the observed spread, ``n_c`` the
    configuration's seeds); ``SIMULATIONS`` seeded draws of ``truth + N(0, sd^2 / n_c)``
    give the median and 95 % range of Spearman(truth, draw). A held-out Spearman near the
    ceiling is as good as these held-out trials can show; the gap below it is the model's.
    None without a noise model or with fewer than 3 configurations.
    """
    if sd is None or obs_means.size < 3:
        return None
    var = float(np.var(obs_means, ddof=1))
    s2 = float(np.mean(sd**2 / seeds))
    shrink = math.sqrt(max(var - s2, 0.0) / var) if var > 0 else 0.0
    if shrink == 0.0:  # the spread is all noise: no order for any surrogate to get right
        return {"median": 0.0, "range95": [0.0, 0.0], "noise_share": 1.0, "simulations": 0}
    truth = obs_means.mean() + (obs_means - obs_means.mean()) * shrink
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 22]))
    draws = truth + rng.standard_normal((SIMULATIONS, truth.size)) * (sd / np.sqrt(seeds))
    rho = _spearman_rows(np.broadcast_to(truth, draws.shape), draws)
    rho = rho[np.isfinite(rho)]
    if rho.size == 0:
        return None
    return {
        "median": float(np.median(rho)),
        "range95": [float(np.percentile(rho, 2.5)), float(np.percentile(rho, 97.5))],
        "noise_share": s2 / var,
        "simulations": SIMULATIONS,
    }


def _validation(rows: Rows, held: np.ndarray, predict: Predictor, seed: int, sd: float | None) -> dict[str, Any]:
    """How the kept model predicts the held-out configurations (module doc, step 4)."""
    if held.size == 0:
        return {"configs": 0, "trials": 0, "note": "nothing held out (--holdout 0)"}
    mask = np.isin(rows.groups, held)
    pred = predict(rows.X[mask])
    obs_m = np.array([rows.y[rows.groups == c].mean() for c in held])
    pred_m = np.array([pred[rows.groups[mask] == c].mean() for c in held])
    seeds = np.array([np.sum(rows.groups == c) for c in held], dtype=float)
    return {
        "configs": int(held.size),
        "trials": int(mask.sum()),
        "held_out": [rows.configs[c] for c in held],
        **_spearman_ci(pred_m, obs_m, seed),
        "noise_ceiling": noise_ceiling(obs_m, seeds, sd, seed),
        "rmse": float(math.sqrt(np.mean((pred - rows.y[mask]) ** 2))),
        "rmse_means": float(math.sqrt(np.mean((pred_m - obs_m) ** 2))),
        "observed_means": obs_m.tolist(),
        "predicted_means": pred_m.tolist(),
    }


def best_position(rows: Rows) -> dict[str, Any]:
    """The best real configuration by mean, and where each float/int parameter of it sits."""
    means = rows.config_means()
    b = int(np.argmax(rows.sign * means))
    u = rows.space.encode(rows.configs[b])
    where = {}
    for p, ui in zip(rows.space.params, u):
        kind, v = p.to_dict()["type"], rows.configs[b][p.name]
        if kind == "int":  # an int is on a bound when it is the bound
            side = "low bound" if v == p.low else "high bound" if v == p.high else "interior"
        elif kind == "float":
            side = "low bound" if ui <= BOUND_MARGIN else "high bound" if ui >= 1 - BOUND_MARGIN else "interior"
        else:
            continue
        where[p.name] = {"value": v, "u": float(ui), "position": side}
    seeds = int(np.sum(rows.groups == b))
    return {"params": rows.configs[b], "mean": float(means[b]), "seeds": seeds, "parameters": where}


def _canonical(space: Space, U: np.ndarray) -> np.ndarray:
    """Each cube point at the values a run would take there: ``encode(decode(u))``."""
    return np.array([space.encode(space.decode(u)) for u in np.atleast_2d(U)])


def optimum(space: Space, predict: Predictor, sign: float, seed: int, refine: bool = True) -> dict[str, Any]:
    """The surrogate's best point (module doc, step 6) and the range of the sweep; ``refine``
    False skips Powell (a forest is piecewise constant: the sweep is its search)."""
    from scipy.optimize import minimize
    from scipy.stats import qmc

    U = qmc.Sobol(space.dim, scramble=True, seed=np.random.default_rng([int(seed), 22])).random(SWEEP_POINTS)
    g = sign * np.concatenate([predict(_canonical(space, c)) for c in np.array_split(U, 16)])
    best_u, best_g = U[int(np.argmax(g))], float(g.max())
    for i in np.argsort(-g)[: REFINE_STARTS if refine else 0]:
        res = minimize(
            lambda u: -sign * float(predict(_canonical(space, np.clip(u, 0, 1)))[0]),
            U[i],
            method="Powell",
            bounds=[(0.0, 1.0)] * space.dim,
            options={"maxfev": 400, "xtol": 1e-4},
        )
        if -res.fun > best_g:
            best_u, best_g = np.clip(res.x, 0, 1), float(-res.fun)
    params = space.decode(best_u)
    return {
        "u": space.encode(params).tolist(),
        "params": params,
        "value": float(sign * best_g),
        "range": {"min": float(np.min(sign * g)), "max": float(np.max(sign * g)), "sweep": SWEEP_POINTS},
        "method": f"scrambled Sobol' sweep of {SWEEP_POINTS} points"
        + (f", Powell from the best {REFINE_STARTS}" if refine else ""),
    }


def _candidates(kinds: tuple[str, ...]) -> tuple[str, ...]:
    try:
        return check_kinds(tuple(kinds))
    except ValueError as e:
        raise SurrogateError(f"--kinds: {e}") from None


def build_surrogate(
    run_dirs: list[str | Path],
    *,
    holdout: float = 0.25,
    seed: int = 0,
    score: str | None = None,
    provenance: dict[str, Any] | None = None,
    effort: dict[str, int] | None = None,
    splits: int = 0,
    kinds: tuple[str, ...] = CANDIDATES,
) -> dict[str, Any]:
    """The surrogate file's document (module doc); ``effort``: ``trees`` / ``restarts`` of the
    models and ``repeats`` of the cross-validation; ``splits`` > 0 adds the validation
    repeated over that many hold-out splits (:mod:`vprsearch.replay.surrogate.holdout`,
    3 CV splits inside each unless ``effort`` says ``repeats``); ``kinds``: the candidate
    models (:data:`~vprsearch.replay.surrogate.models.CANDIDATES` by default)."""
    import sklearn

    if splits and holdout <= 0:
        raise SurrogateError(f"--splits {splits}: needs a hold-out fraction above 0 (got --holdout {holdout})")
    kinds = _candidates(kinds)
    rows = read_rows(run_dirs, score)
    held = split_holdout(len(rows.configs), holdout, seed)
    fit = ~np.isin(rows.groups, held)
    X, y, groups = rows.X[fit], rows.y[fit], rows.groups[fit]
    effort = dict(effort or {})
    cv = cross_validate(X, y, groups, seed, kinds=kinds, **effort)
    inner = effort.pop("repeats", 3)
    kept = choose(cv)
    model = export_model(kept, fit_model(kept, X, y, seed, **effort), y)
    predict = load_predictor(model)  # what a loaded file will use, so the checksum is exact
    opt = optimum(rows.space, predict, rows.sign, seed, refine=kept != "forest")
    noise = noise_model(rows)
    sec = [s for s in rows.seconds if s > 0]
    validation = _validation(rows, held, predict, seed, noise["pooled_sd"])
    if splits:
        validation["repeated"] = repeated_holdout(rows, splits, holdout, inner, kinds=kinds, **effort)
    return {
        "space": rows.space.to_yaml(),
        "fingerprint": rows.space.fingerprint(),
        "score": rows.score,
        "direction": rows.direction,
        "provenance": {
            "runs": rows.runs,
            "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
            "versions": {"scikit-learn": sklearn.__version__, "numpy": np.__version__},
            "holdout": holdout,
            "seed": seed,
            **(provenance or {}),
        },
        "data": {"trials": int(rows.y.size), "configs": len(rows.configs), "fit_trials": int(fit.sum())},
        "encoding": ENCODING,
        "cv": cv,
        "kept": {
            "kind": kept,
            "rule": "higher CV Spearman of configuration means, then lower RMSE",
            "candidates": list(kinds),
        },
        "model": model,
        "noise": noise,
        "validation": validation,
        "best_trial": best_position(rows),
        "optimum": opt,
        "seconds_per_trial": float(np.median(sec)) if sec else 0.0,
        "checksum": {"X": X.tolist(), "predictions": predict(X).tolist()},
    }


@dataclass
class Surrogate:
    """A loaded surrogate file: its space, noiseless ``predict`` and noise SD."""

    path: str
    doc: dict[str, Any]
    space: Space
    _predict: Predictor

    @property
    def score(self) -> str:
        return str(self.doc["score"])

    @property
    def direction(self) -> str:
        return str(self.doc["direction"])

    @property
    def sign(self) -> float:
        return 1.0 if self.direction == "maximize" else -1.0

    @property
    def noise_sd(self) -> float:
        """The pooled seed SD (0 when the runs had no repeated configuration)."""
        return float(self.doc["noise"].get("pooled_sd") or 0.0)

    def predict(self, params: dict[str, Any]) -> float:
        """The noiseless surrogate score of one configuration."""
        return float(self._predict(self.space.encode(params)[None, :])[0])

    def regret(self, params: dict[str, Any]) -> float:
        """``s (optimum - predict(params))``: how far below the surrogate's best (>= 0 up to the search)."""
        return self.sign * (float(self.doc["optimum"]["value"]) - self.predict(params))


def load_surrogate(path: str | Path) -> Surrogate:
    """Read and check a surrogate file (:func:`vprsearch.replay.surrogate.file.load_file`);
    ``path`` may be a shipped surrogate's name (``nordland_surrogate``: ``vprsearch spaces``)."""
    path = surrogate_path(path)
    doc, space, predict = load_file(path)
    return Surrogate(str(path), doc, space, predict)


def save_surrogate(doc: dict[str, Any], path: str | Path) -> Path:
    """Write :func:`build_surrogate`'s document (:func:`vprsearch.replay.surrogate.file.write_file`)."""
    return write_file(doc, path)
