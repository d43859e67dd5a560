"""The surrogate's two candidate models, fitted with scikit-learn, stored as plain arrays.

* ``gp``: a Gaussian process, ``k(x, x') = c * Matern_5/2(x, x'; l_1..l_d) + w`` (one
  length scale per dimension: ARD, so a parameter that does not matter gets a long
  scale; ``WhiteKernel`` ``w`` absorbs the seed noise), targets normalised
  (``normalize_y``), hyperparameters by maximum marginal likelihood with seeded restarts.
  Smooth, and honest about few points (~50-100 trials of a design).
* ``forest``: a random forest (Breiman 2001) of 300 trees, leaves of at least 2 trials;
  the surrogate of Eggensperger et al. (2015) and HPOBench; piecewise constant, robust
  to the unscaled ints and categoricals.

:func:`cross_validate` compares them by grouped K-fold cross-validation on the fit set
(all seeds of a configuration in one fold, so a model is never scored on a seed of a
configuration it saw) and :func:`choose` keeps the one with the higher Spearman of the
out-of-fold configuration means (what a benchmark of optimizers needs: the order of
configurations), RMSE breaking a tie.

**No pickle.** A fitted model is written as arrays (:func:`export_model`) and rebuilt
from them (:func:`load_predictor`): for the GP its training inputs, targets and fitted
kernel hyperparameters, refitted with ``optimizer=None`` (the same Cholesky solve, no
search); for the forest every tree's ``children_left``, ``children_right``,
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

__all__ = ["SURROGATE_KINDS", "choose", "cross_validate", "export_model", "fit_model", "load_predictor"]

SURROGATE_KINDS = ("gp", "forest")
GP_RESTARTS = 4
FOREST_TREES = 300
CV_FOLDS = 5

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


def _fit(kind: str, X: np.ndarray, y: np.ndarray, seed: int, trees: int, restarts: int) -> Any:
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


def cross_validate(
    X: np.ndarray, y: np.ndarray, groups: np.ndarray, seed: int, **effort: int
) -> dict[str, dict[str, Any]]:
    """Grouped K-fold (K = min(5, configurations)) of every kind: RMSE over trials and the
    Spearman of out-of-fold configuration means against the observed means."""
    from sklearn.model_selection import GroupKFold

    uniq = np.unique(groups)
    folds = min(CV_FOLDS, uniq.size)
    out: dict[str, dict[str, Any]] = {}
    for kind in SURROGATE_KINDS:
        pred = np.empty_like(y)
        for train, test in GroupKFold(n_splits=folds).split(X, y, groups):
            pred[test] = fit_model(kind, X[train], y[train], seed, **effort).predict(X[test])
        obs_m = np.array([y[groups == g].mean() for g in uniq])
        pred_m = np.array([pred[groups == g].mean() for g in uniq])
        out[kind] = {
            "folds": folds,
            "rmse": float(math.sqrt(np.mean((pred - y) ** 2))),
            "spearman": _spearman(pred_m, obs_m),
        }
    return out


def choose(cv: dict[str, dict[str, Any]]) -> str:
    """The kind with the higher CV Spearman (a missing one counts as -1), then the lower RMSE."""
    return max(
        SURROGATE_KINDS, key=lambda k: (cv[k]["spearman"] if cv[k]["spearman"] is not None else -1.0, -cv[k]["rmse"])
    )


def export_model(kind: str, model: Any, y: np.ndarray) -> dict[str, Any]:
    """The arrays that rebuild ``model`` (module doc), JSON-ready; ``y`` the targets it was fitted to."""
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
    if m["kind"] == "forest":
        return _forest_predictor(m)
    raise ValueError(f"model kind {m['kind']!r}: expected one of {SURROGATE_KINDS}")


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
    trees = []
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
        trees.append((left.astype(np.int64), right.astype(np.int64), feat.astype(np.int64), thr.astype(float), val))

    def predict(Z: np.ndarray) -> np.ndarray:
        Z = np.atleast_2d(np.asarray(Z, dtype=float)).astype(np.float32).astype(float)  # sklearn's float32 inputs
        rows = np.arange(Z.shape[0])
        total = np.zeros(Z.shape[0])
        for left, right, feat, thr, val in trees:
            node = np.zeros(Z.shape[0], dtype=np.int64)
            while True:
                inner = left[node] >= 0
                if not inner.any():
                    break
                f = np.where(inner, feat[node], 0)
                go_left = Z[rows, f] <= thr[node]
                node = np.where(inner, np.where(go_left, left[node], right[node]), node)
            total += val[node]
        return total / len(trees)

    return predict
