"""ROA reference figures and engine speed.

1. Reference distributions (docs/architecture.md, "ROA"): the original mode
   (``clamp=original, update=sequential, best=original``) at dim 30, N 30, T 500 on
   Sphere [-100, 100], Rastrigin [-5.12, 5.12] and Ackley [-32, 32], optimum at the
   origin and shifted by o ~ U(-0.8 ub, 0.8 ub) per dimension. Reference (10 seeds):
   Sphere 0 / 1.4e4 +- 7.1e3, Rastrigin 0 / 214 +- 31, Ackley 4.4e-16 / 19.05 +- 0.42.

   Statistical test, shifted: Welch's two-sample t-test from summary statistics
   (``scipy.stats.ttest_ind_from_stats``; the reference is itself a 10-seed sample:
   mean +- sd, n = 10) — agreement when p >= 0.01. Unshifted: every seed must reach
   the reference value (Sphere <= 1e-250, Rastrigin == 0, Ackley <= 4.5e-16, i.e. the
   float value of Ackley at 0).

2. Speed: engine overhead per evaluation (total time minus the time spent in f) of
   the synchronous engine (d 30, N 30, T 500) against a faithful per-agent Python
   loop port of the MATLAB code (:func:`loop_port`, which also pins the sequential
   original mode: same seed, same draws, same result).

Run: ``python benchmarks/roa_reference.py [--seeds 10] [--speed-only]``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np
from scipy import stats

from vprsearch.optimizers.roa_engine import roa_minimize

ORIGINAL = {"update": "sequential", "clamp": "original", "best": "original"}


# ----------------------------------------------------- benchmark functions
def sphere(X: np.ndarray) -> np.ndarray:
    """sum x_j^2 over the last axis; X [..., d]."""
    return np.einsum("...j,...j->...", X, X)


def rastrigin(X: np.ndarray) -> np.ndarray:
    """sum (x_j^2 - 10 cos(2 pi x_j) + 10)."""
    return np.sum(X * X - 10.0 * np.cos(2.0 * np.pi * X) + 10.0, axis=-1)


def ackley(X: np.ndarray) -> np.ndarray:
    """-20 exp(-0.2 sqrt(mean x^2)) - exp(mean cos(2 pi x)) + 20 + e (4.44e-16 at 0)."""
    d = X.shape[-1]
    return (
        -20.0 * np.exp(-0.2 * np.sqrt(np.sum(X * X, axis=-1) / d))
        - np.exp(np.sum(np.cos(2.0 * np.pi * X), axis=-1) / d)
        + 20.0
        + math.e
    )


# name -> (function, ub, reference unshifted bound, reference shifted (mean, sd))
REFERENCE = {
    "sphere": (sphere, 100.0, 1e-250, (1.4e4, 7.1e3)),
    "rastrigin": (rastrigin, 5.12, 0.0, (214.0, 31.0)),
    "ackley": (ackley, 32.0, 4.5e-16, (19.05, 0.42)),
}


def shift_of(seed: int, dim: int, ub: float) -> np.ndarray:
    """o ~ U(-0.8 ub, 0.8 ub)^d from its own stream (seed, 1)."""
    return np.random.default_rng([seed, 1]).uniform(-0.8 * ub, 0.8 * ub, dim)


def run_one(name: str, shifted: bool, seed: int, dim: int = 30, n_agents: int = 30, iterations: int = 500) -> float:
    """Best loss of the original mode on one function and seed."""
    fn, ub = REFERENCE[name][0], REFERENCE[name][1]
    o = shift_of(seed, dim, ub) if shifted else np.zeros(dim)
    res = roa_minimize(
        lambda P: fn(P - o),
        -ub,
        ub,
        n_agents,
        iterations,
        np.random.default_rng([seed, 0]),
        dim=dim,
        vectorized=True,
        **ORIGINAL,
    )
    assert res.n_evals == 3 * n_agents * iterations
    return res.fun


def compare(name: str, shifted: bool, values: list[float]) -> dict:
    """Our values against the reference: Welch's t (shifted) or the exact bound."""
    bound, (mu, sd) = REFERENCE[name][2], REFERENCE[name][3]
    v = np.asarray(values, float)
    if shifted:
        p = float(stats.ttest_ind_from_stats(v.mean(), v.std(ddof=1), len(v), mu, sd, 10, equal_var=False).pvalue)
        return {"ref": f"{mu:.4g} ± {sd:.2g}", "p": p, "ok": p >= 0.01}
    return {"ref": f"<= {bound:.2g}", "p": float("nan"), "ok": bool(np.all(v <= bound))}


def reference_table(
    seeds: int = 10,
    dim: int = 30,
    n_agents: int = 30,
    iterations: int = 500,
    names: tuple[str, ...] = tuple(REFERENCE),
    origin_seeds: int | None = None,
    shifted: tuple[bool, ...] = (False, True),
) -> list[dict]:
    """Rows (function, shifted, mean, sd, values, ref, p, ok); ``origin_seeds`` (default
    ``seeds``) runs fewer seeds at the origin, where every seed reaches the same value."""
    rows = []
    for name in names:
        for sh in shifted:
            k = seeds if sh or origin_seeds is None else origin_seeds
            vals = [run_one(name, sh, s, dim, n_agents, iterations) for s in range(k)]
            rows.append(
                {
                    "function": name,
                    "shifted": sh,
                    "mean": float(np.mean(vals)),
                    "sd": float(np.std(vals, ddof=1)) if k > 1 else 0.0,
                    "values": vals,
                    **compare(name, sh, vals),
                }
            )
    return rows


# ------------------------------------------------------------ the loop port
def loop_port(
    f: Callable[[np.ndarray], float], lb: float, ub: float, dim: int, N: int, T: int, rng: np.random.Generator
) -> tuple[float, np.ndarray, int]:
    """A faithful per-agent port of the authors' MATLAB ROA (optimizers/roa.py), same draw order.

    Returns (best loss, best point, evaluations = 3 N T).
    """
    X = lb + rng.random((N, dim)) * (ub - lb)
    X_prev = lb + rng.random((N, dim)) * (ub - lb)
    H = (rng.random(N) >= 0.5).astype(int)
    best_f, best_x, n = math.inf, np.zeros(dim), 0
    for t in range(1, T + 1):
        for i in range(N):
            X[i] = np.minimum(np.maximum(X[i], lb), ub)
            fi = f(X[i])
            n += 1
            if fi < best_f:
                best_f, best_x = fi, X[i].copy()
        for i in range(N):
            a1 = 2 - 2 * t / T
            r1 = rng.random()
            if H[i] == 0:
                b = -(1 + t / T)
                a = (b - 1) * rng.random() + 1
                V = np.abs(best_x - X[i]) * (math.exp(a) * math.cos(2 * math.pi * a)) + best_x
            else:
                k = rng.integers(N)
                V = best_x - (rng.random(dim) * (best_x + X[k]) / 2 - X[k])
            Vp = V + (V - X_prev[i]) * rng.standard_normal()
            n += 2
            if f(Vp) < f(V):
                X[i] = Vp
                H[i] = int(rng.random() >= 0.5)
            else:
                A = 2 * a1 * r1 - a1
                X[i] = V - A * (V - 0.1 * best_x)
        X_prev = X.copy()
    return best_f, best_x, n


# ------------------------------------------------------------------ speed
def _timed(f: Callable) -> tuple[Callable, list[float]]:
    spent = [0.0]

    def g(x):
        t0 = time.perf_counter()
        y = f(x)
        spent[0] += time.perf_counter() - t0
        return y

    return g, spent


def speed(dim: int = 30, n_agents: int = 30, iterations: int = 500, repeats: int = 3) -> dict:
    """Engine overhead [µs/eval] (total minus time in f): synchronous engine vs loop port."""
    best_sync, best_port = math.inf, math.inf
    for r in range(repeats):
        g, spent = _timed(sphere)
        t0 = time.perf_counter()
        res = roa_minimize(g, -100.0, 100.0, n_agents, iterations, r, dim=dim, vectorized=True)
        total = time.perf_counter() - t0
        best_sync = min(best_sync, (total - spent[0]) / res.n_evals * 1e6)
        g, spent = _timed(lambda x: float(x @ x))
        t0 = time.perf_counter()
        _, _, n = loop_port(g, -100.0, 100.0, dim, n_agents, iterations, np.random.default_rng(r))
        total = time.perf_counter() - t0
        best_port = min(best_port, (total - spent[0]) / n * 1e6)
    return {"sync_us_per_eval": best_sync, "port_us_per_eval": best_port, "ratio": best_port / best_sync}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--speed-only", action="store_true")
    args = ap.parse_args()
    s = speed()
    print(
        f"engine overhead, d 30 N 30 T 500 (best of 3): synchronous "
        f"{s['sync_us_per_eval']:.2f} µs/eval, per-agent loop port "
        f"{s['port_us_per_eval']:.2f} µs/eval, ratio {s['ratio']:.1f}x"
    )
    if args.speed_only:
        return
    t0 = time.perf_counter()
    rows = reference_table(args.seeds)
    print(
        f"\nROA original mode, dim 30, N 30, T 500, {args.seeds} seeds "
        f"({time.perf_counter() - t0:.0f} s); shifted: Welch t-test, ok when p >= 0.01"
    )
    print(f"{'function':10s} {'variant':9s} {'mean':>11s} {'sd':>10s} {'reference':>16s} {'p':>7s}  ok")
    for r in rows:
        print(
            f"{r['function']:10s} {'shifted' if r['shifted'] else 'origin':9s} "
            f"{r['mean']:11.4g} {r['sd']:10.3g} {r['ref']:>16s} {r['p']:7.3f}  "
            f"{'yes' if r['ok'] else 'NO'}"
        )


if __name__ == "__main__":
    main()
