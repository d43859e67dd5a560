"""Bayesian comparison of optimizers, sampled with emcee (no pymc/stan).

Two models, both sampled with emcee's affine-invariant ensemble sampler (Goodman &
Weare 2010; Foreman-Mackey et al. 2013) with a vectorised log-probability:

**BEST** (Kruschke 2013, "Bayesian estimation supersedes the t test", J. Exp.
Psychol. Gen. 142(2):573, Fig. 1 / Eq. 1). Final scores ``y_A``, ``y_B`` of two
optimizers (one per seed)::

    y_gi ~ StudentT(nu, mu_g, sigma_g)                 g in {A, B}
    mu_g ~ N(M, (1000 S)^2)                            M, S: pooled mean and sd
    sigma_g ~ U(S / 1000, 1000 S)                      sampled as log sigma_g (+ Jacobian)
    nu - 1 ~ Exp(mean 29)                              sampled as log(nu - 1) (+ Jacobian)

From posterior samples of ``d = s (mu_A - mu_B)``, with ``s = +1`` for ``maximize``
and ``-1`` for ``minimize`` (so ``d > 0`` always means A is better), with a region of
practical equivalence (ROPE) ``r``: ``P(A better) = P(d > r)``, ``P(equal) =
P(|d| <= r)``, ``P(B better) = P(d < -r)``.

**Plackett–Luce** (Luce 1959; Plackett 1975) on per-block rankings (a block = one
seed, or "replicate j"). Log-worths ``theta`` (K optimizers, sum-to-zero: K-1 free,
``theta_K = -sum theta_{1..K-1}``), prior ``theta_k ~ N(0, 1.5^2)`` on all K. A block
ranking best-first in tie groups ``G_1, G_2, ...`` (ties handled as Breslow's
approximation does for the Cox model)::

    log L = sum_g [ sum_{i in G_g} theta_i - |G_g| log sum_{j in R_g} exp(theta_j) ]

with ``R_g`` the items not yet placed before group g (``G_g`` included). ``P(k is
best)`` = fraction of posterior samples in which ``theta_k`` is the largest.

Sampler: emcee's ``EnsembleSampler`` with ``vectorize=True`` and differential-evolution
moves (``emcee.moves.DEMove``), seeded from ``SamplerSettings.seed``. Diagnostics: emcee's mean acceptance fraction and integrated autocorrelation time
(``get_autocorr_time(quiet=True)``) of the kept chain; a warning when the kept chain
is shorter than 50 autocorrelation times (emcee's own rule of thumb).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import emcee
import numpy as np
from scipy.special import gammaln, logsumexp

__all__ = ["SamplerSettings", "best_pair", "guarded", "plackett_luce", "hdi", "run_emcee"]

NU_MEAN_MINUS_ONE = 29.0  # Kruschke 2013: nu - 1 ~ Exp(mean 29)
PL_PRIOR_SD = 1.5
AUTOCORR_FACTOR = 50  # warn when kept steps < 50 tau


@dataclass(frozen=True)
class SamplerSettings:
    """emcee settings: walkers, total steps, burn-in steps discarded, and the seed."""

    walkers: int = 32
    steps: int = 3000
    burn: int = 1000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.walkers < 4 or self.steps < 2 or not 0 <= self.burn < self.steps:
            raise ValueError(
                f"sampler settings need walkers >= 4 and 0 <= burn < steps, got "
                f"walkers={self.walkers}, steps={self.steps}, burn={self.burn}"
            )


def hdi(samples: np.ndarray, mass: float = 0.95) -> list[float]:
    """Shortest interval holding ``mass`` of the samples (highest density interval)."""
    x = np.sort(np.asarray(samples, dtype=float))
    n = x.size
    k = max(1, int(math.floor(mass * n)))
    if k >= n:
        return [float(x[0]), float(x[-1])]
    widths = x[k:] - x[: n - k]
    i = int(np.argmin(widths))
    return [float(x[i]), float(x[i + k])]


def run_emcee(log_prob, p0: np.ndarray, settings: SamplerSettings) -> tuple[np.ndarray, dict]:
    """Sample ``log_prob`` (vectorised: [W, D] -> [W]) from ``p0`` [W, D].

    Returns the flat kept samples [W * (steps - burn), D] and the diagnostics dict.
    """
    walkers, ndim = p0.shape
    # Differential-evolution proposals (ter Braak 2006): about 3x shorter autocorrelation
    # times than the default stretch move on these small models, at the same cost.
    sampler = emcee.EnsembleSampler(walkers, ndim, log_prob, vectorize=True, moves=emcee.moves.DEMove())
    state = emcee.State(p0, random_state=np.random.RandomState(settings.seed).get_state())
    sampler.run_mcmc(state, settings.steps, progress=False)
    kept = settings.steps - settings.burn
    # quiet=True still logs a warning through the root logger; we report our own.
    logging.disable(logging.WARNING)
    try:
        with np.errstate(invalid="ignore", divide="ignore"):  # a stuck walker: acf[0] = 0
            tau = np.atleast_1d(sampler.get_autocorr_time(discard=settings.burn, quiet=True))
    finally:
        logging.disable(logging.NOTSET)
    finite = np.isfinite(tau)
    tau_max = float(np.max(tau)) if finite.all() else float("nan")
    stuck = int(np.sum(sampler.acceptance_fraction == 0))
    warning = None
    if not finite.all():
        warning = (
            f"autocorrelation time not estimable for parameter(s) "
            f"{np.nonzero(~finite)[0].tolist()} ({stuck} of {walkers} walkers never "
            f"moved): the posterior is degenerate (e.g. identical scores in a group); "
            f"read these probabilities with care"
        )
    elif kept < AUTOCORR_FACTOR * tau_max:
        warning = (
            f"chain of {kept} kept steps is shorter than {AUTOCORR_FACTOR} "
            f"autocorrelation times ({AUTOCORR_FACTOR} x {tau_max:.1f} = "
            f"{AUTOCORR_FACTOR * tau_max:.0f}): use more steps"
        )
    diag = {
        "walkers": walkers,
        "steps": settings.steps,
        "burn": settings.burn,
        "seed": settings.seed,
        "kept_steps": kept,
        "acceptance": float(np.mean(sampler.acceptance_fraction)),
        "autocorr_time": [float(t) if math.isfinite(t) else None for t in tau],
        "autocorr_time_max": tau_max if math.isfinite(tau_max) else None,
        "stuck_walkers": stuck,
        "warning": warning,
    }
    return sampler.get_chain(discard=settings.burn, flat=True), diag


def guarded(what: str, warn: list[str], fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, or None with one line appended to ``warn`` when it fails.

    A statistics step must not lose a replay or a comparison that took minutes: emcee
    refuses a degenerate start ("Initial state has a large condition number") when a
    group's scores agree to rounding, a linear-algebra step can fail on such data, and
    so on. The report is written without that figure and says why.
    """
    try:
        return fn(*args, **kwargs)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
        warn.append(
            f"{what} skipped ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else e!r}); the rest is reported"
        )
        return None


# ------------------------------------------------------------------ BEST
def _t_logpdf(y: np.ndarray, mu: np.ndarray, sigma: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Student-t log density summed over observations: y [n], params [W] -> [W]."""
    z = (y[None, :] - mu[:, None]) / sigma[:, None]  # [W, n]
    const = gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * np.log(nu * np.pi) - np.log(sigma)
    return y.size * const - (nu + 1) / 2 * np.log1p(z * z / nu[:, None]).sum(axis=1)


def best_pair(
    y_a: Sequence[float],
    y_b: Sequence[float],
    *,
    direction: str,
    rope: float,
    settings: SamplerSettings = SamplerSettings(),
) -> dict[str, Any]:
    """BEST comparison of two groups of final scores (Kruschke 2013), see module doc.

    Returns P(A better by more than ROPE), P(practically equal), P(B better), the
    posterior mean and 95 % HDI of the sign-adjusted difference ``d``, and diagnostics.
    """
    ya, yb = _best_inputs(y_a, y_b, direction, rope)
    sign = 1.0 if direction == "maximize" else -1.0
    pooled = np.concatenate([ya, yb])
    m = float(pooled.mean())
    s = float(pooled.std(ddof=1)) if pooled.size > 1 else 0.0
    base = {"n_a": int(ya.size), "n_b": int(yb.size), "rope": float(rope)}
    if not s > 0:
        # Every score identical: the difference is exactly 0, no sampling needed.
        return {
            **base,
            "p_a_better": 0.0,
            "p_equal": 1.0,
            "p_b_better": 0.0,
            "diff_mean": 0.0,
            "diff_hdi95": [0.0, 0.0],
            "diagnostics": None,
            "note": "all scores identical: difference is 0",
        }
    p0 = _best_start(ya, yb, s, np.random.default_rng(settings.seed), settings.walkers)
    chain, diag = run_emcee(_best_log_prob(ya, yb, m, s), p0, settings)
    d = sign * (chain[:, 0] - chain[:, 1])
    return {
        **base,
        "p_a_better": float(np.mean(d > rope)),
        "p_equal": float(np.mean(np.abs(d) <= rope)),
        "p_b_better": float(np.mean(d < -rope)),
        "diff_mean": float(d.mean()),
        "diff_hdi95": hdi(d),
        "diagnostics": diag,
        "note": None,
    }


def _best_inputs(
    y_a: Sequence[float], y_b: Sequence[float], direction: str, rope: float
) -> tuple[np.ndarray, np.ndarray]:
    """The two groups as float arrays; ValueError for a bad direction, ROPE or group."""
    if direction not in ("minimize", "maximize"):
        raise ValueError(f"direction must be 'minimize' or 'maximize', got {direction!r}")
    if not (isinstance(rope, (int, float)) and math.isfinite(rope) and rope >= 0):
        raise ValueError(f"rope must be a finite number >= 0, got {rope!r}")
    ya, yb = np.asarray(y_a, dtype=float), np.asarray(y_b, dtype=float)
    if ya.size < 1 or yb.size < 1 or not (np.isfinite(ya).all() and np.isfinite(yb).all()):
        raise ValueError(f"BEST needs at least one finite score per group, got {ya.size} and {yb.size}")
    return ya, yb


def _log_sigma_bounds(s: float) -> tuple[float, float]:
    """log of sigma's uniform prior's bounds, U(S / 1000, 1000 S)."""
    return math.log(s / 1000), math.log(s * 1000)


def _best_log_prob(ya: np.ndarray, yb: np.ndarray, m: float, s: float) -> Callable[[np.ndarray], np.ndarray]:
    """BEST's log posterior (module doc) over walkers p [W, 5] = (mu_a, mu_b, log sigma_a,
    log sigma_b, log(nu - 1)), up to a constant; -inf outside the priors' support."""
    lo_s, hi_s = _log_sigma_bounds(s)
    mu_sd = 1000 * s

    def log_prob(p: np.ndarray) -> np.ndarray:  # p [W, 5]
        mu_a, mu_b, ls_a, ls_b, lnu = p.T
        inside = (ls_a > lo_s) & (ls_a < hi_s) & (ls_b > lo_s) & (ls_b < hi_s)
        ls_a_c, ls_b_c = np.clip(ls_a, lo_s, hi_s), np.clip(ls_b, lo_s, hi_s)
        nu = 1.0 + np.exp(np.clip(lnu, -20, 20))
        lp = (
            -0.5 * ((mu_a - m) / mu_sd) ** 2
            - 0.5 * ((mu_b - m) / mu_sd) ** 2
            + ls_a_c
            + ls_b_c  # U(sigma) in log sigma: Jacobian
            - (nu - 1) / NU_MEAN_MINUS_ONE
            + lnu
        )  # Exp(nu - 1) in log: Jacobian
        lp = lp + _t_logpdf(ya, mu_a, np.exp(ls_a_c), nu) + _t_logpdf(yb, mu_b, np.exp(ls_b_c), nu)
        return np.where(inside & (np.abs(lnu) < 20), lp, -np.inf)

    return log_prob


def _best_start(ya: np.ndarray, yb: np.ndarray, s: float, rng: np.random.Generator, walkers: int) -> np.ndarray:
    """Initial walkers [walkers, 5], a small ball near the data (the vague priors do not
    help an initial guess); ``s`` is the pooled sd."""
    lo_s, hi_s = _log_sigma_bounds(s)
    sd_a = float(ya.std(ddof=1)) if ya.size > 1 else s
    sd_b = float(yb.std(ddof=1)) if yb.size > 1 else s
    centre = np.array(
        [
            ya.mean(),
            yb.mean(),
            np.clip(math.log(max(sd_a, s / 100)), lo_s + 1, hi_s - 1),
            np.clip(math.log(max(sd_b, s / 100)), lo_s + 1, hi_s - 1),
            math.log(NU_MEAN_MINUS_ONE),
        ]
    )
    scale = np.array([s / math.sqrt(ya.size), s / math.sqrt(yb.size), 0.3, 0.3, 0.5]) * 0.1
    return centre + scale * rng.standard_normal((walkers, 5))


# ---------------------------------------------------------- Plackett-Luce
def _stages(blocks: Sequence[dict[int, float]], k: int, sign: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per stage (block, tie group): member counts [S, K], remaining mask [S, K], |G| [S]."""
    num, mask, size = [], [], []
    for block in blocks:
        items = sorted(block)
        vals = {i: sign * block[i] for i in items}  # larger = better
        remaining = set(items)
        for v in sorted(set(vals.values()), reverse=True):
            group = [i for i in items if vals[i] == v]
            row = np.zeros(k)
            row[group] = 1.0
            m = np.zeros(k, dtype=bool)
            m[list(remaining)] = True
            if len(remaining) > len(group):  # a last group adds 0
                num.append(row)
                mask.append(m)
                size.append(len(group))
            remaining -= set(group)
    if not num:
        return np.zeros((0, k)), np.zeros((0, k), dtype=bool), np.zeros(0)
    return np.array(num), np.array(mask), np.array(size, dtype=float)


def plackett_luce(
    blocks: Sequence[dict[int, float]], k: int, *, direction: str, settings: SamplerSettings = SamplerSettings()
) -> dict[str, Any]:
    """Plackett–Luce posterior over ``k`` optimizers from per-block scores.

    ``blocks``: one dict per block mapping optimizer index (0..k-1) -> final score;
    a block may hold a subset (a partial ranking). Returns ``p_best`` [k],
    ``worth_mean`` [k] (posterior mean log-worth), ``expected_rank`` [k], ``p_greater``
    [k][k] (``P(theta_i > theta_j)``: i ranks above j in more than half of the blocks
    a posteriori) and diagnostics.
    """
    if direction not in ("minimize", "maximize"):
        raise ValueError(f"direction must be 'minimize' or 'maximize', got {direction!r}")
    if k < 2:
        raise ValueError(f"Plackett-Luce needs at least 2 optimizers, got {k}")
    sign = 1.0 if direction == "maximize" else -1.0
    num, mask, size = _stages([b for b in blocks if len(b) >= 2], k, sign)
    if num.shape[0] == 0:
        raise ValueError("Plackett-Luce needs at least one block ranking two or more optimizers with different scores")

    def full(p: np.ndarray) -> np.ndarray:  # [W, K-1] -> [W, K]
        return np.concatenate([p, -p.sum(axis=1, keepdims=True)], axis=1)

    def log_prob(p: np.ndarray) -> np.ndarray:
        th = full(p)  # [W, K]
        lp = -0.5 * np.sum((th / PL_PRIOR_SD) ** 2, axis=1)
        masked = np.where(mask[None, :, :], th[:, None, :], -np.inf)  # [W, S, K]
        ll = th @ num.T - size[None, :] * logsumexp(masked, axis=2)  # [W, S]
        return lp + ll.sum(axis=1)

    rng = np.random.default_rng(settings.seed)
    p0 = 0.1 * rng.standard_normal((settings.walkers, k - 1))
    chain, diag = run_emcee(log_prob, p0, settings)
    th = full(chain)  # [N, K]
    best = np.argmax(th, axis=1)
    ranks = (-th).argsort(axis=1).argsort(axis=1) + 1  # 1 = largest worth
    return {
        "p_best": [float(np.mean(best == i)) for i in range(k)],
        "worth_mean": [float(v) for v in th.mean(axis=0)],
        "expected_rank": [float(v) for v in ranks.mean(axis=0)],
        "p_greater": [[float(np.mean(th[:, i] > th[:, j])) for j in range(k)] for i in range(k)],
        "n_blocks": int(sum(1 for b in blocks if len(b) >= 2)),
        "diagnostics": diag,
    }
