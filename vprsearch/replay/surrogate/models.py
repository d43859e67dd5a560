"""The surrogate's candidate models, fitted with scikit-learn, stored as plain arrays.

* ``gp``: a Gaussian process, ``k(x, x') = c * Matern_5/2(x, x'; l_1..l_d) + w`` (one
  length scale per dimension: ARD, so a parameter that does not matter gets a long
  scale; ``WhiteKernel`` ``w`` absorbs the seed noise), targets normalised
  (``normalize_y``), hyperparameters by maximum marginal likelihood with seeded restarts.
  Smooth, and honest about few points (~50-100 trials of a design).
* ``warped_gp``: the same GP fitted to the targets' normal scores,
  ``z_i = Phi^-1(rank(y_i) / (n + 1))`` (average ranks for ties), and mapped back by the
  inverse of that warp, the piecewise-linear interpolation through the sorted pairs
  ``(z_(i), y_(i))`` (flat beyond the ends: no prediction leaves the observed range). A
  fixed, monotone output warping in the sense of Snelson, Rasmussen & Ghahramani (2004),
  "Warped Gaussian processes": a GP assumes Gaussian targets, and a training collapse
  (Recall@1 0.08 among neighbours at 0.48) is a heavy tail that pulls a plain GP's
  length scales and noise towards it; in ranks it is only the lowest. The order of the
  predictions is the GP's, which is what a benchmark of optimizers ranks by.
* ``forest``: a random forest (Breiman 2001) of 300 trees, leaves of at least 2 trials;
  the surrogate of Eggensperger et al. (2015) and HPOBench; piecewise constant, robust
  to the unscaled ints and categoricals.
* ``ensemble``: the mean of the ``warped_gp``'s and the ``forest``'s predictions (an
  ensemble of surrogates, Goel et al. 2007, "Ensemble of surrogates", Struct. Multidisc.
  Optim. 33): the two err in different places (the GP smooths across a collapse, the
  forest cuts the space into boxes), and their mean is smoother than the forest and
  less fooled by one trial than the GP.
* ``hurdle``: a two-part model of the training cliff (Cragg 1971; Mullahy 1986): a GP
  classifier of ``p(x) = P(collapse | x)`` on every trial, collapse = a score below the
  midpoint of the largest gap in the lower half of the sorted scores, and the
  ``warped_gp`` fitted on the trials that trained; it predicts the expected score
  ``p(x) * m_c + (1 - p(x)) * r(x)``, ``m_c`` the collapsed trials' mean
  (:mod:`vprsearch.replay.surrogate.hurdle`).

:func:`cross_validate` compares the candidates (:data:`CANDIDATES` unless told otherwise: the
hurdle is an available kind, not a default one) by repeated grouped K-fold cross-validation on the
fit set (all seeds of a configuration in one fold, so a model is never scored on a seed
of a configuration it saw; :data:`CV_REPEATS` seeded splits, because one split of ~100
configurations moves the score as much as the kinds differ) and :func:`choose` keeps the one with the higher Spearman of the
out-of-fold configuration means (what a benchmark of optimizers needs: the order of
configurations), RMSE breaking a tie.

**No pickle.** A fitted model is written as arrays (:func:`export_model`) and rebuilt
from them (:func:`load_predictor`): for the GP its training inputs, targets and fitted
kernel hyperparameters, refitted with ``optimizer=None`` (the same Cholesky solve, no
search); for the hurdle its classifier's inputs, labels and kernel hyperparameters (refitted the
same way) beside its regressor's arrays; for the forest every tree's ``children_left``, ``children_right``,
``feature``, ``threshold`` and leaf ``value``, walked in numpy as scikit-learn walks
them (inputs compared as float32, as its trees do). An untrusted file can hold only
numbers, never code.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from .hurdle import Hurdle, collapse_threshold, expected_score, export_classifier, fit_classifier, load_classifier

__all__ = [
    "CANDIDATES",
    "SURROGATE_KINDS",
    "choose",
    "cross_validate",
    "export_model",
    "fit_model",
    "load_predictor",
    "predict_every_kind",
]

SURROGATE_KINDS = ("gp", "warped_gp", "forest", "ensemble", "hurdle")  # every kind a file may hold
# the kinds the CV chooses among unless told otherwise: the hurdle is left out, because in the
# nested 20-split evaluation adding it lowered the chosen model's median (docs/benchmarks/surrogate.md)
CANDIDATES = ("gp", "warped_gp", "forest", "ensemble")
ENSEMBLE_MEMBERS = ("warped_gp", "forest")
HURDLE_REGRESSOR = "warped_gp"
GP_RESTARTS = 4
FOREST_TREES = 300
CV_FOLDS = 5
CV_REPEATS = 10  # one K-fold split of ~100 configurations moves the CV Spearman by +-0.03-0.07

Predictor = Callable[[np.ndarray], np.ndarray]


def fit_model(
    kind: str, X: np.ndarray, y: np.ndarray, seed: int, *, trees: int | None = None, restarts: int | None = None
) -> Any:
    """A fitted scikit-learn regressor of ``kind`` (module doc), on one BLAS thread (the
    fits are small; on a shared machine threads only contend) and without scikit-learn's
    warning that a length scale reached its upper bound (that is ARD saying a parameter
    does not matter; the scales are reported)."""
    import warnings

    from threadpoolctl import threadpool_limits

    with threadpool_limits(1), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The optimal value found for dimension")
        return _fit(
            kind, X, y, seed, FOREST_TREES if trees is None else trees, GP_RESTARTS if restarts is None else restarts
        )


def normal_scores(y: np.ndarray) -> np.ndarray:
    """``Phi^-1(rank(y) / (n + 1))``, average ranks for ties (the rank-based inverse normal
    transform; Blom-type offsets change nothing the GP sees but a scale)."""
    from scipy.stats import norm, rankdata

    y = np.asarray(y, dtype=float)
    return np.asarray(norm.ppf(rankdata(y) / (y.size + 1)), dtype=float)


class WarpedGP:
    """A GP on ``normal_scores(y)`` whose predictions are mapped back to the score's scale
    (module doc): ``predict(Z) = interp(gp(Z), z_sorted, y_sorted)``."""

    def __init__(self, gp: Any, z: np.ndarray, y: np.ndarray) -> None:
        order = np.argsort(z, kind="stable")
        self.gp, self.z = gp, np.asarray(z)  # z: the GP's targets, in the training order
        self.z_sorted, self.y_sorted = self.z[order], np.asarray(y, dtype=float)[order]

    def predict(self, Z: np.ndarray) -> np.ndarray:
        return unwarp(self.gp.predict(Z), self.z_sorted, self.y_sorted)


class Ensemble:
    """The mean of its members' predictions."""

    def __init__(self, members: list[Any]) -> None:
        self.members = members

    def predict(self, Z: np.ndarray) -> np.ndarray:
        return np.mean([m.predict(Z) for m in self.members], axis=0)


def unwarp(z: np.ndarray, z_sorted: np.ndarray, y_sorted: np.ndarray) -> np.ndarray:
    """The inverse warp: piecewise linear through ``(z_sorted, y_sorted)``, flat beyond."""
    return np.interp(z, z_sorted, y_sorted)


def _fit_hurdle(X: np.ndarray, y: np.ndarray, seed: int, trees: int, restarts: int) -> Hurdle:
    """The hurdle (module doc): the classifier on every trial, the regressor on the trained ones."""
    t = collapse_threshold(y)
    collapsed = y < t
    m_c = float(y[collapsed].mean()) if collapsed.any() else float(y.min())  # unused when nothing collapsed
    gpc = fit_classifier(X, collapsed, seed, restarts)
    reg = _fit(HURDLE_REGRESSOR, X[~collapsed], y[~collapsed], seed, trees, restarts)
    return Hurdle(gpc, reg, t, m_c)


def _fit(kind: str, X: np.ndarray, y: np.ndarray, seed: int, trees: int, restarts: int) -> Any:
    if kind == "hurdle":
        return _fit_hurdle(X, y, seed, trees, restarts)
    if kind == "ensemble":
        return Ensemble([_fit(k, X, y, seed, trees, restarts) for k in ENSEMBLE_MEMBERS])
    if kind == "warped_gp":
        z = normal_scores(y)
        return WarpedGP(_fit("gp", X, z, seed, trees, restarts), z, y)
    if kind == "gp":
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

        d = X.shape[1]
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * Matern(np.full(d, 0.5), (1e-2, 1e2), nu=2.5) + WhiteKernel(
            0.1, (1e-6, 1e1)
        )
        gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=restarts, random_state=seed)
        return gp.fit(X, y)
    if kind == "forest":
        from sklearn.ensemble import RandomForestRegressor

        rf = RandomForestRegressor(n_estimators=trees, min_samples_leaf=2, random_state=seed, n_jobs=1)
        return rf.fit(X, y)
    raise ValueError(f"surrogate model {kind!r}: expected one of {SURROGATE_KINDS}")


def _spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(spearmanr(a, b).statistic)


def check_kinds(kinds: tuple[str, ...]) -> tuple[str, ...]:
    """``kinds`` in :data:`SURROGATE_KINDS`'s order (ValueError naming an unknown or a missing one)."""
    bad = [k for k in kinds if k not in SURROGATE_KINDS]
    if bad or not kinds:
        raise ValueError(f"surrogate kinds {list(kinds)}: expected some of {list(SURROGATE_KINDS)}")
    return tuple(k for k in SURROGATE_KINDS if k in kinds)


def predict_every_kind(
    X: np.ndarray, y: np.ndarray, Z: np.ndarray, seed: int, kinds: tuple[str, ...] = CANDIDATES, **effort: int
) -> dict[str, np.ndarray]:
    """Every kind of ``kinds`` fitted to ``X, y`` and predicting ``Z``; the ensemble as its
    members' mean (what fitting it gives: the members are seeded), so no member is fitted twice."""
    kinds = check_kinds(kinds)
    need = [k for k in kinds if k != "ensemble"]
    if "ensemble" in kinds:
        need += [k for k in ENSEMBLE_MEMBERS if k not in need]
    pred = {k: fit_model(k, X, y, seed, **effort).predict(Z) for k in SURROGATE_KINDS if k in need}
    if "ensemble" in kinds:
        pred["ensemble"] = np.mean([pred[k] for k in ENSEMBLE_MEMBERS], axis=0)
    return {k: pred[k] for k in kinds}


def cross_validate(
    X: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    seed: int,
    repeats: int = CV_REPEATS,
    kinds: tuple[str, ...] = CANDIDATES,
    **effort: int,
) -> dict[str, dict[str, Any]]:
    """Repeated grouped K-fold (``repeats`` seeded splits of the configurations into
    K = min(5, configurations) folds, every seed of a configuration in one fold; the same
    splits for every kind, so the comparison is paired) of every kind of ``kinds``: the mean over the
    repeats of the Spearman of out-of-fold configuration means against the observed means
    (each repeat's kept), and the RMSE over trials (:func:`predict_every_kind` in each fold)."""
    uniq = np.unique(groups)
    folds = min(CV_FOLDS, uniq.size)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 23]))
    obs_m = np.array([y[groups == g].mean() for g in uniq])
    kinds = check_kinds(kinds)
    rhos: dict[str, list[float | None]] = {k: [] for k in kinds}
    sq: dict[str, list[float]] = {k: [] for k in kinds}
    for _ in range(repeats):
        fold_of = dict(zip(rng.permutation(uniq).tolist(), np.arange(uniq.size) % folds))
        fold = np.array([fold_of[g] for g in groups.tolist()])
        pred = {k: np.empty_like(y) for k in kinds}
        for f in range(folds):
            test = fold == f
            for k, p in predict_every_kind(X[~test], y[~test], X[test], seed, kinds, **effort).items():
                pred[k][test] = p
        for k in kinds:
            rhos[k].append(_spearman(np.array([pred[k][groups == g].mean() for g in uniq]), obs_m))
            sq[k].append(float(np.mean((pred[k] - y) ** 2)))
    out: dict[str, dict[str, Any]] = {}
    for k in kinds:
        ok = [r for r in rhos[k] if r is not None]
        out[k] = {
            "folds": folds,
            "repeats": repeats,
            "rmse": float(math.sqrt(np.mean(sq[k]))),
            "spearman": float(np.mean(ok)) if ok else None,
            "spearman_repeats": rhos[k],
        }
    return out


def choose(cv: dict[str, dict[str, Any]]) -> str:
    """The kind of ``cv`` with the higher CV Spearman (a missing one counts as -1), then the
    lower RMSE, then the first in :data:`SURROGATE_KINDS`."""
    return max(
        [k for k in SURROGATE_KINDS if k in cv],
        key=lambda k: (cv[k]["spearman"] if cv[k]["spearman"] is not None else -1.0, -cv[k]["rmse"]),
    )


def export_model(kind: str, model: Any, y: np.ndarray) -> dict[str, Any]:
    """The arrays that rebuild ``model`` (module doc), JSON-ready; ``y`` the targets it was fitted to."""
    if kind == "hurdle":
        trained = np.asarray(y, dtype=float) >= model.threshold
        return {
            "kind": "hurdle",
            "threshold": model.threshold,
            "collapsed_mean": model.collapsed_mean,
            "classifier": export_classifier(model.classifier),
            "regressor": export_model(HURDLE_REGRESSOR, model.regressor, np.asarray(y, dtype=float)[trained]),
            "rule": "p * collapsed_mean + (1 - p) * regressor; collapse: score below threshold, the midpoint of "
            "the largest gap between sorted scores at or below the median",
        }
    if kind == "ensemble":
        return {
            "kind": "ensemble",
            "members": [export_model(k, m, y) for k, m in zip(ENSEMBLE_MEMBERS, model.members)],
            "rule": "mean of the members' predictions",
        }
    if kind == "warped_gp":
        return {
            **export_model("gp", model.gp, model.z),
            "kind": "warped_gp",
            "warp": {"z": model.z_sorted.tolist(), "y": model.y_sorted.tolist(), "rule": "normal scores of ranks"},
        }
    if kind == "gp":
        k = model.kernel_
        return {
            "kind": "gp",
            "X": model.X_train_.tolist(),
            "y": np.asarray(y, dtype=float).tolist(),
            "constant": float(k.k1.k1.constant_value),
            "length_scale": np.atleast_1d(k.k1.k2.length_scale).astype(float).tolist(),
            "nu": float(k.k1.k2.nu),
            "noise_level": float(k.k2.noise_level),
            "alpha": float(model.alpha),
            "normalize_y": True,
            "log_marginal_likelihood": float(model.log_marginal_likelihood_value_),
        }
    trees = []
    for est in model.estimators_:
        t = est.tree_
        trees.append(
            {
                "children_left": t.children_left.tolist(),
                "children_right": t.children_right.tolist(),
                "feature": t.feature.tolist(),
                "threshold": t.threshold.tolist(),
                "value": t.value[:, 0, 0].tolist(),
            }
        )
    return {"kind": "forest", "trees": trees, "n_features": int(model.n_features_in_)}


def load_predictor(m: dict[str, Any]) -> Predictor:
    """``X [n, d] -> mean prediction [n]`` from :func:`export_model`'s arrays (KeyError,
    TypeError or ValueError when they are malformed)."""
    if m["kind"] == "gp":
        return _gp_predictor(m)
    if m["kind"] == "ensemble":
        members = m["members"]
        if not isinstance(members, list) or [x.get("kind") for x in members] != list(ENSEMBLE_MEMBERS):
            raise ValueError(f"an ensemble's members must be {list(ENSEMBLE_MEMBERS)}")
        preds = [load_predictor(x) for x in members]
        return lambda Z: np.mean([p(Z) for p in preds], axis=0)
    if m["kind"] == "warped_gp":
        gp = _gp_predictor(m)
        z, y = np.asarray(m["warp"]["z"], dtype=float), np.asarray(m["warp"]["y"], dtype=float)
        if z.shape != y.shape or z.ndim != 1 or z.size < 2 or np.any(np.diff(z) < 0) or np.any(np.diff(y) < 0):
            raise ValueError(f"warp arrays z {z.shape} and y {y.shape} must be equally long and non-decreasing")
        return lambda Z: unwarp(gp(Z), z, y)
    if m["kind"] == "forest":
        return _forest_predictor(m)
    if m["kind"] == "hurdle":
        return _hurdle_predictor(m)
    raise ValueError(f"model kind {m['kind']!r}: expected one of {SURROGATE_KINDS}")


def _hurdle_predictor(m: dict[str, Any]) -> Predictor:
    if m["regressor"].get("kind") != HURDLE_REGRESSOR:
        raise ValueError(f"a hurdle's regressor must be a {HURDLE_REGRESSOR}")
    p, reg, m_c = load_classifier(m["classifier"]), load_predictor(m["regressor"]), float(m["collapsed_mean"])
    return lambda Z: expected_score(p(Z), m_c, reg(Z))


def _gp_predictor(m: dict[str, Any]) -> Predictor:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    X, y = np.asarray(m["X"], dtype=float), np.asarray(m["y"], dtype=float)
    ls = np.asarray(m["length_scale"], dtype=float)
    if X.ndim != 2 or y.shape != (X.shape[0],) or ls.shape != (X.shape[1],):
        raise ValueError(f"GP arrays disagree: X {X.shape}, y {y.shape}, length_scale {ls.shape}")
    kernel = ConstantKernel(float(m["constant"]), "fixed") * Matern(ls, "fixed", nu=float(m["nu"])) + WhiteKernel(
        float(m["noise_level"]), "fixed"
    )
    gp = GaussianProcessRegressor(kernel, alpha=float(m["alpha"]), normalize_y=bool(m["normalize_y"]), optimizer=None)
    gp.fit(X, y)
    return lambda Z: gp.predict(np.atleast_2d(np.asarray(Z, dtype=float)))


def _forest_predictor(m: dict[str, Any]) -> Predictor:
    d = int(m["n_features"])
    lefts, rights, feats, thrs, vals, roots = [], [], [], [], [], []
    offset = 0
    for t in m["trees"]:
        arr = tuple(np.asarray(t[k]) for k in ("children_left", "children_right", "feature", "threshold", "value"))
        left, right, feat, thr, val = arr
        n = left.size
        if not all(a.shape == (n,) for a in arr) or n == 0:
            raise ValueError("a tree's arrays have different lengths")
        # children come after their parent (scikit-learn builds depth first): no cycles
        idx, inner = np.arange(n), left >= 0
        bad = inner & ((left <= idx) | (right <= idx) | (left >= n) | (right >= n) | (feat < 0) | (feat >= d))
        if bad.any():
            raise ValueError(f"a tree has an invalid node {int(np.argmax(bad))}")
        # every tree's nodes in one array: a leaf points at itself, so a walk can stop anywhere
        lefts.append(np.where(inner, left + offset, idx + offset))
        rights.append(np.where(inner, right + offset, idx + offset))
        feats.append(np.where(inner, feat, 0))
        thrs.append(thr.astype(float))
        vals.append(val.astype(float))
        roots.append(offset)
        offset += n
    if not roots:
        raise ValueError("a forest without trees")
    L, R, F, T, V = (np.concatenate(a) for a in (lefts, rights, feats, thrs, vals))
    L, R, F = L.astype(np.int64), R.astype(np.int64), F.astype(np.int64)
    leaf = L == np.arange(L.size)
    root = np.asarray(roots, dtype=np.int64)

    def predict(Z: np.ndarray) -> np.ndarray:
        Z = np.atleast_2d(np.asarray(Z, dtype=float)).astype(np.float32).astype(float)  # sklearn's float32 inputs
        node = np.broadcast_to(root, (Z.shape[0], root.size)).copy()  # [n, trees]
        rows = np.arange(Z.shape[0])[:, None]
        while not leaf[node].all():  # all trees at once, one level a step
            node = np.where(Z[rows, F[node]] <= T[node], L[node], R[node])
        return V[node].mean(axis=1)  # [n]

    return predict
