"""95 % intervals for recalls and the scores built on them (numpy and the standard library only).

A recall over ``n`` validation queries is a binomial proportion ``k / n``: its
resolution is one query (``1 / n``) and its noise is about ``sqrt(p (1 - p) / n)``
(0.04 for p = 0.35 over 150 queries). Every recall, MAE and BCR should be read with
its interval.

- :func:`wilson`: Wilson score interval for one proportion (Wilson 1927, "Probable
  inference, the law of succession, and statistical inference", JASA 22; Newcombe
  1998, "Two-sided confidence intervals for the single proportion", Stat. Med. 17,
  method 3). With ``p = k / n`` and ``z`` the normal quantile of ``(1 + confidence) / 2``::

      centre = (p + z^2 / (2n)) / (1 + z^2 / n)
      half   = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))

  It stays inside [0, 1] and has a non-zero width at k = 0 and k = n (where the
  normal "Wald" interval collapses to a point): 0 / n gives ``[0, z^2 / (n + z^2)]``,
  n / n gives ``[n / (n + z^2), 1]``.
- :func:`paired_bootstrap_diff`: the difference of two recalls measured on the *same*
  queries (a binary model and its full-precision twin), by the paired nonparametric
  bootstrap over queries (Efron & Tibshirani 1993, "An Introduction to the
  Bootstrap", ch. 6 and 13): resample query indices with replacement, the same
  indices for both models, and recompute ``mean(a) - mean(b)``. Standard error = the
  standard deviation of the replicates; interval = their 2.5 and 97.5 percentiles.
  Pairing removes the between-query variance the two models share, so the interval
  is much narrower than two independent Wilson intervals would suggest.
- :func:`mae_interval`: MAE = Recall@1 / size[MiB] * 100 (ForestsNet Eq. 12). The
  size is exact (counted bits), so the interval is the Wilson interval of Recall@1
  times ``100 / size``; MAE's resolution is ``100 / (n * size)``.
- :func:`monotone_interval`: the interval of ``f(x)`` for a non-increasing ``f``
  from the interval of ``x``. Percentile bootstrap intervals are equivariant under
  monotone maps, so mapping the endpoints equals taking percentiles of the mapped
  replicates; BCR = reduction / max(loss, floor) is non-increasing in the loss.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from statistics import NormalDist

import numpy as np

__all__ = ["PairedDiff", "mae_interval", "monotone_interval", "paired_bootstrap_diff", "wilson", "z_value"]


def z_value(confidence: float = 0.95) -> float:
    """Two-sided standard normal quantile: 1.959964 for 0.95."""
    confidence = float(confidence)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` of the proportion ``k / n`` (formula in the module docstring)."""
    k_i, n_i = int(k), int(n)
    if k_i != k or n_i != n:
        raise ValueError(f"wilson: k and n must be whole numbers (counts of queries), got k={k!r}, n={n!r}")
    if n_i < 1 or not 0 <= k_i <= n_i:
        raise ValueError(f"wilson: need n >= 1 and 0 <= k <= n, got k={k_i}, n={n_i}")
    z = z_value(confidence)
    p, z2 = k_i / n_i, z * z
    denom = 1.0 + z2 / n_i
    centre = (p + z2 / (2 * n_i)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n_i + z2 / (4 * n_i * n_i))
    lo, hi = centre - half, centre + half
    # exact endpoints at the edges (the formula gives them up to rounding)
    return (0.0 if k_i == 0 else max(0.0, lo)), (1.0 if k_i == n_i else min(1.0, hi))


def _hits(name: str, x) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D vector of per-query hits, got shape {arr.shape}")
    if arr.dtype != bool:
        if not np.isin(arr, (0, 1)).all():
            raise ValueError(f"{name} must hold per-query hits (bool or 0/1), got values outside {{0, 1}}")
        arr = arr.astype(bool)
    return arr


@dataclass(frozen=True)
class PairedDiff:
    """``mean(a) - mean(b)`` over the same queries, with its paired-bootstrap SE and interval."""

    diff: float  # observed mean(a) - mean(b)
    se: float  # standard deviation of the bootstrap replicates
    lo: float  # lower percentile ((1 - confidence) / 2)
    hi: float  # upper percentile
    n: int  # queries
    n_boot: int
    confidence: float

    def to_dict(self) -> dict:
        return asdict(self)


def paired_bootstrap_diff(hits_a, hits_b, n_boot: int = 2000, seed: int = 0, confidence: float = 0.95) -> PairedDiff:
    """Paired bootstrap over queries of ``recall_a - recall_b`` (module docstring).

    ``hits_a``, ``hits_b``: bool (or 0/1) [n], query i's hit for model a and b, the same
    queries in the same order. Deterministic for a given ``seed``
    (``numpy.random.default_rng(seed)``). Identical inputs give diff = se = 0 and a
    zero-width interval.
    """
    a, b = _hits("hits_a", hits_a), _hits("hits_b", hits_b)
    if a.shape != b.shape:
        raise ValueError(f"paired bootstrap needs hits over the same queries: {a.size} and {b.size} entries")
    n_boot = int(n_boot)
    if n_boot < 2:
        raise ValueError(f"n_boot must be >= 2, got {n_boot}")
    z_value(confidence)  # validates confidence
    d = a.astype(np.int8) - b.astype(np.int8)  # per-query difference in {-1, 0, 1}
    n = d.size
    rng = np.random.default_rng(seed)
    reps = np.empty(n_boot)
    chunk = max(1, 4_000_000 // n)  # bound memory: chunk x n indices at a time
    for start in range(0, n_boot, chunk):
        m = min(chunk, n_boot - start)
        idx = rng.integers(0, n, size=(m, n))
        reps[start : start + m] = d[idx].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(reps, [alpha, 1.0 - alpha])
    return PairedDiff(
        diff=float(d.mean()),
        se=float(reps.std(ddof=1)),
        lo=float(lo),
        hi=float(hi),
        n=int(n),
        n_boot=n_boot,
        confidence=float(confidence),
    )


def mae_interval(k: int, n: int, size_mib: float, confidence: float = 0.95) -> tuple[float, float]:
    """Interval of MAE = (k / n) / size_mib * 100 (ForestsNet Eq. 12): Wilson on Recall@1 times 100 / size."""
    size = float(size_mib)
    if not (size > 0.0 and math.isfinite(size)):
        raise ValueError(f"size_mib must be a positive finite size in MiB, got {size_mib!r}")
    lo, hi = wilson(k, n, confidence)
    return lo / size * 100.0, hi / size * 100.0


def monotone_interval(
    f: Callable[[float], float], lo: float, hi: float, decreasing: bool = True
) -> tuple[float, float]:
    """Interval of ``f(x)`` from the interval ``[lo, hi]`` of ``x`` for a monotone ``f`` (module docstring)."""
    a, b = f(lo), f(hi)
    return (b, a) if decreasing else (a, b)
