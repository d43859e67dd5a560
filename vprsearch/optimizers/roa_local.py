"""The local phase of ``roa`` ``mode: adaptive``: one step of a quadratic-model trust region.

Model-based derivative-free trust-region methods (Conn, Scheinberg & Vicente 2009,
"Introduction to Derivative-Free Optimization", SIAM, ch. 10-11; Powell 2009, "The
BOBYQA algorithm for bound constrained optimization without derivatives", Cambridge
NA Report 2009/06) fit a quadratic to evaluated points near the best point c and step
to the model's minimiser within a radius Delta:

    m(c + Delta s) = m0 + g's + s'Hs / 2,     step s* = argmin m over ||s|| <= 1, c + Delta s in the box

Here the model is a least-squares fit (minimum norm when there are fewer points than
the (d + 1)(d + 2)/2 coefficients, which is Powell's minimum-Frobenius-norm idea in its
simplest form) to the ``2 (d + 1)(d + 2)/2`` evaluated points nearest to c, in the
scaled coordinates s = (y - c)/Delta, losses centred on f(c) and scaled by their spread.
The ball subproblem is solved exactly through the eigendecomposition of H (More &
Sorensen 1983, SIAM J. Sci. Stat. Comput. 4(3)): s(lambda) = -(H + lambda I)^-1 g with the
smallest lambda >= max(0, -lambda_min(H)) that gives ||s|| <= 1, found by bisection;
the step is then clipped into the box. The radius follows the ratio of actual to
predicted decrease, rho (grow x2 for rho >= 0.75 on a step at the boundary, shrink x0.5
for rho < 0.1), as in every trust-region method (Conn, Gould & Toint 2000, "Trust-Region
Methods", SIAM, Algorithm 6.1.1).
"""

from __future__ import annotations

import numpy as np

__all__ = ["n_quadratic", "fit_quadratic", "trust_region_step", "update_radius"]


FULL_MODEL_MAX_DIM = 20  # above, a separable model: the full one has (d + 1)(d + 2)/2 coefficients


def n_quadratic(d: int) -> int:
    """Coefficients of the model: (d + 1)(d + 2)/2 for a full quadratic up to d = 20, else
    2d + 1 (a separable quadratic: no cross terms), so that the points kept and the
    least-squares fit stay small in high dimensions (d 1000: 2001, not 501 501)."""
    return (d + 1) * (d + 2) // 2 if d <= FULL_MODEL_MAX_DIM else 2 * d + 1


def _pairs(d: int) -> tuple[np.ndarray, np.ndarray]:
    """The (i, j) of the model's second-order terms: i <= j, or only i = j above 20 dimensions."""
    if d <= FULL_MODEL_MAX_DIM:
        return np.triu_indices(d)
    return np.arange(d), np.arange(d)


def _features(S: np.ndarray) -> np.ndarray:
    """[m, p]: 1, s_i, and s_i s_j for the model's pairs (squares halved, so H_ii is their coefficient)."""
    m, d = S.shape
    iu, ju = _pairs(d)
    quad = S[:, iu] * S[:, ju]  # [m, d(d+1)/2]
    quad[:, iu == ju] *= 0.5
    return np.hstack([np.ones((m, 1)), S, quad])


def fit_quadratic(S: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares quadratic through (S [m, d], f [m]): gradient g [d] and Hessian H [d, d] at 0.

    Points beyond the unit ball weigh 1/||s||^2 (a model of the neighbourhood, not of
    far points); lstsq gives the minimum-norm coefficients when m < p.
    """
    d = S.shape[1]
    r2 = np.sum(S * S, axis=1)
    w = 1.0 / np.maximum(1.0, r2)  # [m]
    coef = np.linalg.lstsq(_features(S) * w[:, None], f * w, rcond=None)[0]
    g = coef[1 : d + 1]
    H = np.zeros((d, d))
    iu, ju = _pairs(d)
    H[iu, ju] = coef[d + 1 :]
    H = H + np.triu(H, 1).T  # symmetric: H_ij = H_ji = the s_i s_j coefficient
    return g, H


def _ball_step(g: np.ndarray, H: np.ndarray) -> np.ndarray:
    """argmin g's + s'Hs/2 over ||s|| <= 1 (More-Sorensen through the eigendecomposition)."""
    lam, Q = np.linalg.eigh(H)  # ascending
    gq = Q.T @ g  # [d]
    if lam[0] > 1e-12:
        s = -gq / lam
        if np.linalg.norm(s) <= 1.0:
            return np.asarray(Q @ s)
    lo = max(0.0, -lam[0]) + 1e-12
    with np.errstate(
        divide="ignore", invalid="ignore"
    ):  # lam + lo == 0 in floating point: an infinite norm, not the hard case
        small = np.linalg.norm(gq / (lam + lo)) <= 1.0
    if small:  # the "hard case": go along the lowest curvature
        s = -gq / (lam + lo)
        t = np.sqrt(max(0.0, 1.0 - float(s @ s)))
        s[0] += t if gq[0] <= 0 else -t
        return np.asarray(Q @ s)
    hi = lo + np.linalg.norm(g) + 1.0
    for _ in range(40):  # ||s(lambda)|| falls monotonically in lambda
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(gq / (lam + mid)) > 1.0:
            lo = mid
        else:
            hi = mid
    return np.asarray(Q @ (-gq / (lam + hi)))


def trust_region_step(
    c: np.ndarray, fc: float, Y: np.ndarray, fY: np.ndarray, delta: float
) -> tuple[np.ndarray, float]:
    """The next point in [0, 1]^d from the points Y [m, d] (losses fY) around c; and the
    model's predicted decrease there (in loss units, > 0 when the model expects one)."""
    S = (Y - c) / delta  # [m, d]
    scale = float(np.std(fY)) or 1.0
    g, H = fit_quadratic(S, (fY - fc) / scale)
    s = _ball_step(g, H)
    x = np.clip(c + delta * s, 0.0, 1.0)
    s = (x - c) / delta  # what the box left of the step
    pred = -(float(g @ s) + 0.5 * float(s @ H @ s)) * scale
    return x, pred


def update_radius(delta: float, rho: float, step_norm: float) -> float:
    """Trust-region radius update from rho = actual / predicted decrease (step_norm in radii)."""
    if rho >= 0.75 and step_norm > 0.9:
        return min(2.0 * delta, 0.5)
    if rho < 0.1:
        return 0.5 * delta
    return delta
