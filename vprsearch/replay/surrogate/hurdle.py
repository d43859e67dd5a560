"""The ``hurdle`` surrogate: a two-part model of a landscape with a training cliff.

Some configurations *collapse* in training (Recall@1 0.05-0.2 among neighbours at 0.45):
a second mode of the outcome, not the tail of one smooth surface. A hurdle model (Cragg
1971, "Some statistical models for limited dependent variables with application to the
demand for durable goods", Econometrica 39; Mullahy 1986, "Specification and testing of
some modified count data models", J. Econometrics 33) fits the two parts separately:

* **which part**: a trial collapsed when its score is below :func:`collapse_threshold`,
  and a Gaussian-process classifier gives ``p(x) = P(collapse | x)``, fitted on every
  trial (binary GP classification with the Laplace approximation and the probit
  approximation of the predictive probability, Rasmussen & Williams 2006, *Gaussian
  Processes for Machine Learning*, ch. 3, algorithms 3.1-3.2; scikit-learn's
  ``GaussianProcessClassifier``), kernel ``c * Matern_5/2(x, x'; l_1..l_d)`` (ARD, as
  the regressor's), hyperparameters by maximum marginal likelihood with seeded restarts;
* **how well it trains if it trains**: the regressor ``r(x)`` (the warped GP of
  :mod:`vprsearch.replay.surrogate.models`) fitted on the trials that did not collapse;
* **prediction**: the expected score ``p(x) * m_c + (1 - p(x)) * r(x)``, ``m_c`` the
  mean of the collapsed trials' scores.

The collapse is the *low* tail: the kind is meant for a maximised score whose failures
are low (Recall@1, BCR). It is stored as arrays like the other kinds: the classifier's
training inputs, 0/1 labels and fitted kernel hyperparameters, refitted at load with
``optimizer=None`` (the same Newton iteration to the posterior mode from zero, no search).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["Hurdle", "collapse_threshold", "export_classifier", "fit_classifier", "load_classifier"]


def collapse_threshold(y: np.ndarray) -> float:
    """The score below which a trial counts as collapsed: the midpoint of the largest gap
    between consecutive sorted scores at or below the median,
    ``t = (s_i + s_(i+1)) / 2`` with ``i = argmax_{s_(i+1) <= median} (s_(i+1) - s_i)``
    (the first on ties).

    A collapse is a failed training, a separate mode (near raw pixels' level), so the
    boundary between the modes is where the sorted scores jump, the emptiest interval of
    the lower half (the largest-gap split of one-dimensional data, single-linkage
    clustering cut into two). Only the lower half is searched, so the rule never calls a
    good half collapsed; with no gap (all scores equal below the median) it returns the
    lowest score and nothing is below it."""
    s = np.sort(np.asarray(y, dtype=float))
    if s.size < 2:
        raise ValueError(f"a collapse threshold needs 2+ scores, got {s.size}")
    med = float(np.median(s))
    upper = np.flatnonzero(s[1:] <= med)  # gap i lies between s[i] and s[i + 1]
    if upper.size == 0:
        return float(s[0])
    gaps = s[upper + 1] - s[upper]
    i = int(upper[int(np.argmax(gaps))])
    if gaps.max() <= 0:
        return float(s[0])
    return float((s[i] + s[i + 1]) / 2)


def fit_classifier(X: np.ndarray, labels: np.ndarray, seed: int, restarts: int) -> Any | None:
    """A fitted ``GaussianProcessClassifier`` of ``labels`` (module doc), or None when the
    labels hold one class (nothing collapsed: ``p = 0``)."""
    if np.unique(labels).size < 2:
        return None
    from sklearn.gaussian_process import GaussianProcessClassifier
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern

    d = X.shape[1]
    kernel = ConstantKernel(1.0, (1e-2, 1e3)) * Matern(np.full(d, 0.5), (1e-2, 1e2), nu=2.5)
    gpc = GaussianProcessClassifier(kernel, n_restarts_optimizer=restarts, random_state=seed)
    return gpc.fit(X, labels.astype(int))


def _gpc_kernel(constant: float, length_scale: np.ndarray, nu: float) -> Any:
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern

    return ConstantKernel(constant, "fixed") * Matern(length_scale, "fixed", nu=nu)


def export_classifier(gpc: Any | None) -> dict[str, Any] | None:
    """The arrays that rebuild the classifier (None for ``p = 0``)."""
    if gpc is None:
        return None
    est = gpc.base_estimator_  # the binary Laplace GPC
    k = est.kernel_
    return {
        "kind": "gp_classifier",
        "X": est.X_train_.tolist(),
        "labels": np.asarray(est.y_train_, dtype=int).tolist(),
        "constant": float(k.k1.constant_value),
        "length_scale": np.atleast_1d(k.k2.length_scale).astype(float).tolist(),
        "nu": float(k.k2.nu),
        "log_marginal_likelihood": float(gpc.log_marginal_likelihood_value_),
        "rule": "Laplace approximation, probit predictive probability (Rasmussen & Williams 2006, ch. 3)",
    }


def load_classifier(m: dict[str, Any] | None) -> Any:
    """``X -> P(collapse | x)`` from :func:`export_classifier`'s arrays."""
    if m is None:
        return lambda Z: np.zeros(np.atleast_2d(Z).shape[0])
    from sklearn.gaussian_process import GaussianProcessClassifier

    X, lab = np.asarray(m["X"], dtype=float), np.asarray(m["labels"], dtype=int)
    ls = np.asarray(m["length_scale"], dtype=float)
    if X.ndim != 2 or lab.shape != (X.shape[0],) or ls.shape != (X.shape[1],) or set(lab.tolist()) != {0, 1}:
        raise ValueError(f"classifier arrays disagree: X {X.shape}, labels {lab.shape}, length_scale {ls.shape}")
    gpc = GaussianProcessClassifier(_gpc_kernel(float(m["constant"]), ls, float(m["nu"])), optimizer=None)
    gpc.fit(X, lab)
    return lambda Z: gpc.predict_proba(np.atleast_2d(np.asarray(Z, dtype=float)))[:, 1]


class Hurdle:
    """``predict(Z) = p(Z) * collapsed_mean + (1 - p(Z)) * regressor.predict(Z)`` (module doc)."""

    def __init__(self, classifier: Any | None, regressor: Any, threshold: float, collapsed_mean: float) -> None:
        self.classifier, self.regressor = classifier, regressor
        self.threshold, self.collapsed_mean = float(threshold), float(collapsed_mean)

    def collapse_probability(self, Z: np.ndarray) -> np.ndarray:
        """``P(collapse | z)`` (0 everywhere when nothing collapsed)."""
        if self.classifier is None:
            return np.zeros(np.atleast_2d(Z).shape[0])
        return self.classifier.predict_proba(Z)[:, 1]

    def predict(self, Z: np.ndarray) -> np.ndarray:
        return expected_score(self.collapse_probability(Z), self.collapsed_mean, self.regressor.predict(Z))


def expected_score(p: np.ndarray, collapsed_mean: float, trained: np.ndarray) -> np.ndarray:
    """The hurdle's mean: ``p * m_c + (1 - p) * r``."""
    return p * collapsed_mean + (1.0 - p) * trained
