"""Scores that weigh recall against model size: MAE, BCR, eta_m.

Units: every recall here is a *fraction* in [0, 1] (a value above 1 is refused,
it is probably a percentage); sizes are MiB (bits / 8 / 2^20, Larq's rule:
vprsearch/vpr/size.py).

- MAE, ForestsNet Eq. 12: ``eta_m_new = Recall@1 / M_size * 100``. Table 7 of the
  paper divides Recall@1 *in percent* by the size in MiB (ForestsNet-18:
  59.50 / 1.53 = 38.89), which is the same number as the fraction x 100 / MiB;
  this module follows Table 7 exactly. Resolution: one validation query moves it
  by ``100 / (n_queries * size_mib)`` (:func:`mae_resolution`; 150 queries and
  1.5 MiB: 0.44); its 95 % interval is Wilson on Recall@1 times 100 / size, the
  size being exact (:func:`vprsearch.intervals.mae_interval`).
- BCR, ForestsNet Eq. 13: ``((S_F - S_B) / S_F) / (R_F - R_B)``. Both the
  reduction and the loss are ratios, so fractions or percentages give the same
  value. Read literally the score is infinite at R_F == R_B and negative when the
  binary model is better, so the loss is floored: ``reduction / max(R_F - R_B,
  floor)`` (:func:`bcr`). The floor is by default the noise of the loss (its
  paired-bootstrap standard error over the validation queries, never below one
  query, 1 / n_queries); ``floor="resolution"`` is 1 / n_queries and
  ``floor="paper"`` the literal eps = 0.001 (0.1 percentage points, below the
  resolution of any validation split under 1000 queries: with it a binary model
  that happens to beat its twin by a few queries gets reduction / 0.001, about
  920, and the top of a leaderboard is decided by sampling noise). A trial within
  noise of its twin is flagged ``saturated`` and ranked by the tie-break
  (:func:`bcr_sort_key`).
- eta_m, Ferrarini et al. 2022 (ForestsNet Eq. 11): ``M_size / S_p100`` with
  S_p100 the precision at 100 % recall (a fraction; = Recall@1 when every query
  is answered). Lower is better.

Note on ForestsNet Table 4 (measured in tests/test_scores.py): its "Model
Reduction" column follows from the sizes in Tables 1 and 4 (two misprints), but
its "Accuracy Loss" column does not follow from the average recalls (it is
positive even where the binary model beats its baseline), and its BCR column is
about 0.6 x Eq. 13 applied to its own reduction and loss columns (measured
factor: median 0.605, mean 0.607, range 0.596-0.630 over the 10 rows). We implement Eq. 13,
not the table.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


def _check_recall(name: str, value: float) -> float:
    value = float(value)
    if not (0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be a fraction in [0, 1], got {value!r} (a percentage?)")
    return value


def _check_size(name: str, value: float) -> float:
    value = float(value)
    if not (value > 0.0 and math.isfinite(value)):
        raise ValueError(f"{name} must be a positive finite size in MiB, got {value!r}")
    return value


def mae(recall_at_1: float, size_mib: float) -> float:
    """Memory Allocation Efficiency, ForestsNet Eq. 12: Recall@1 / M_size[MiB] * 100.

    ``recall_at_1`` is a fraction; the result equals ForestsNet Table 7 (which uses
    Recall@1 in percent / MiB). Higher is better.
    """
    return _check_recall("recall_at_1", recall_at_1) / _check_size("size_mib", size_mib) * 100.0


def mae_resolution(n_queries: int, size_mib: float) -> float:
    """The smallest MAE step: one validation query, ``1 / (n_queries * size_mib) * 100``.

    Two MAEs of one model size closer than this are the same measurement. The noise is
    larger: see :func:`vprsearch.intervals.mae_interval` (Wilson on Recall@1 x 100 / size).
    """
    n = int(n_queries)
    if n < 1:
        raise ValueError(f"n_queries must be >= 1, got {n_queries!r}")
    return 100.0 / (n * _check_size("size_mib", size_mib))


FLOOR_MODES = ("noise", "resolution", "paper")
PAPER_EPS = 1e-3


@dataclass(frozen=True)
class BCRResult:
    """BCR with everything it was computed from (ForestsNet Eq. 13 with a floored loss)."""

    value: float  # max(reduction, 0) / max(raw_loss, floor), >= 0, finite
    raw_loss: float  # R_F - R_B (fraction); negative when the binary model is better
    reduction: float  # (S_F - S_B) / S_F
    S_F: float  # full-precision twin size, MiB
    S_B: float  # binary model size, MiB
    R_F: float  # twin Recall@1, fraction
    R_B: float  # binary Recall@1, fraction
    floor: float  # the floor of the loss that was used
    floor_mode: str  # "noise" | "resolution" | "paper"
    not_worse_than_twin: bool  # R_B >= R_F
    saturated: bool  # R_F - R_B within noise (< z * se) or below one query (< 1 / n_queries)
    n_queries: int | None = None  # validation queries (None: unknown, "paper" without hits)
    loss_se: float | None = None  # paired-bootstrap standard error of R_F - R_B
    loss_ci: tuple[float, float] | None = None  # its percentile interval
    ci: tuple[float, float] | None = None  # interval of value (propagated from loss_ci)

    @property
    def eps(self) -> float:
        """The floor (name of the paper-literal reading, kept for older callers)."""
        return self.floor

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("loss_ci", "ci"):
            d[k] = None if d[k] is None else [float(v) for v in d[k]]
        return d


def bcr(
    size_fp: float,
    size_bin: float,
    recall_fp: float,
    recall_bin: float,
    eps: float | None = None,
    *,
    floor: str | None = None,
    hits_fp=None,
    hits_bin=None,
    n_queries: int | None = None,
    n_boot: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> BCRResult:
    """Balance of Compression and Recall, ForestsNet Eq. 13 with a noise-aware floor.

    ``value = max(reduction, 0) / max(R_F - R_B, floor)``, ``reduction = (S_F - S_B) / S_F``,
    recalls as fractions over the same ``n`` validation queries.

    Floor (``floor=``):

    - ``"noise"`` (default): ``max(1 / n, se)`` with ``se`` the paired-bootstrap standard
      error of R_F - R_B over the validation queries
      (:func:`vprsearch.intervals.paired_bootstrap_diff`). Needs ``hits_fp`` and
      ``hits_bin``, the per-query Recall@1 hits of the twin and the binary model.
      Why: the loss is a difference of two noisy recalls; a loss below its own
      standard error says nothing about which model is better, and dividing by it
      turns sampling noise into the score (a loss of one query in 150 gave 0.96 /
      0.0067 = 144, the paper's eps gave 960, against 24 at a typical se of 0.04).
    - ``"resolution"``: ``1 / n`` (one query), the measurement's resolution.
    - ``"paper"``: ``eps`` (default ``PAPER_EPS = 0.001``), the literal reading; ``eps``
      given without ``floor`` selects this mode (the old signature).

    ``saturated`` flags a binary model within noise of (or better than) its twin:
    ``R_F - R_B < z * se`` (z = 1.96 at 95 %) when the hits are given, else
    ``R_F - R_B < 1 / n`` when ``n`` is known, else ``R_F - R_B <= 0``. Its value only
    says "no measurable loss": the leaderboard ranks saturated trials by the
    tie-break (default recall@1), not by the value (:func:`bcr_sort_key`).

    Interval (``ci``, with the hits): the paired-bootstrap percentile interval of the
    loss mapped through ``loss -> reduction / max(loss, floor)`` (non-increasing, so
    the endpoints map to the endpoints; the floor is held fixed).

    Other rules (never negative, never infinite): zero size reduction gives 0, a binary
    model larger than its twin (negative reduction) also gives 0.
    """
    S_F = _check_size("size_fp", size_fp)
    S_B = _check_size("size_bin", size_bin)
    R_F = _check_recall("recall_fp", recall_fp)
    R_B = _check_recall("recall_bin", recall_bin)
    floor, eps = _floor_mode(floor, eps)
    diff = _paired_loss(hits_fp, hits_bin, R_F, R_B, n_queries, n_boot=n_boot, seed=seed, confidence=confidence)
    if diff is not None:
        n_queries = diff.n
    _check_floor_inputs(floor, diff is not None, n_queries)
    return _bcr_result(S_F, S_B, R_F, R_B, floor, eps, diff, n_queries, confidence)


def _bcr_result(
    S_F: float,
    S_B: float,
    R_F: float,
    R_B: float,
    floor: str,
    eps: float,
    diff,
    n_queries: int | None,
    confidence: float,
) -> BCRResult:
    """:func:`bcr` of checked inputs (``diff``: the paired bootstrap of the loss, or None)."""
    from .intervals import monotone_interval, z_value

    resolution = None if n_queries is None else 1.0 / int(n_queries)
    fl = {"noise": lambda: max(resolution, diff.se), "resolution": lambda: resolution, "paper": lambda: eps}[floor]()
    reduction = (S_F - S_B) / S_F
    raw_loss = R_F - R_B
    score = lambda loss: max(reduction, 0.0) / max(loss, fl)
    if diff is not None:
        saturated = raw_loss < z_value(confidence) * diff.se or raw_loss < resolution - 1e-12
    elif resolution is not None:
        saturated = raw_loss < resolution - 1e-12
    else:
        saturated = raw_loss <= 0.0
    return BCRResult(
        value=score(raw_loss),
        raw_loss=raw_loss,
        reduction=reduction,
        S_F=S_F,
        S_B=S_B,
        R_F=R_F,
        R_B=R_B,
        floor=fl,
        floor_mode=floor,
        not_worse_than_twin=R_B >= R_F,
        saturated=bool(saturated),
        n_queries=None if n_queries is None else int(n_queries),
        loss_se=None if diff is None else diff.se,
        loss_ci=None if diff is None else (diff.lo, diff.hi),
        ci=None if diff is None else monotone_interval(score, diff.lo, diff.hi),
    )


def _floor_mode(floor: str | None, eps: float | None) -> tuple[str, float]:
    """(floor mode, paper eps) of :func:`bcr`'s ``floor`` / ``eps`` arguments, checked:
    ``eps`` alone selects the paper's reading (the old signature)."""
    if floor is None:
        floor = "paper" if eps is not None else "noise"
    if floor not in FLOOR_MODES:
        raise ValueError(f"bcr: floor must be one of {list(FLOOR_MODES)}, got {floor!r}")
    if eps is not None and floor != "paper":
        raise ValueError(f"bcr: eps is the floor of floor='paper' only, got eps={eps!r} with floor={floor!r}")
    eps = PAPER_EPS if eps is None else float(eps)
    if not (eps > 0.0 and math.isfinite(eps)):
        raise ValueError(f"eps must be a positive finite number, got {eps!r}")
    return floor, eps


def _paired_loss(
    hits_fp, hits_bin, R_F: float, R_B: float, n_queries: int | None, *, n_boot: int, seed: int, confidence: float
):
    """The paired bootstrap of R_F - R_B over the per-query hits (None without hits),
    checked against the recalls and ``n_queries`` they must agree with."""
    from .intervals import paired_bootstrap_diff

    if (hits_fp is None) != (hits_bin is None):
        raise ValueError("bcr: give both hits_fp and hits_bin (per-query hits over the same validation queries)")
    if hits_fp is None:
        return None
    diff = paired_bootstrap_diff(hits_fp, hits_bin, n_boot=n_boot, seed=seed, confidence=confidence)
    if n_queries is not None and int(n_queries) != diff.n:
        raise ValueError(f"bcr: n_queries={n_queries} but the hit vectors have {diff.n} entries")
    for name, r, h in (("recall_fp", R_F, hits_fp), ("recall_bin", R_B, hits_bin)):
        if abs(float(np.mean(np.asarray(h, dtype=float))) - r) > 1e-9:
            raise ValueError(f"bcr: {name}={r} is not the mean of its hit vector ({np.mean(h):.6g})")
    return diff


def _check_floor_inputs(floor: str, has_hits: bool, n_queries: int | None) -> None:
    """What the floor mode needs: the hits for "noise", a query count for "resolution"."""
    if n_queries is not None and int(n_queries) < 1:
        raise ValueError(f"bcr: n_queries must be >= 1, got {n_queries!r}")
    if floor == "noise" and not has_hits:
        raise ValueError(
            "bcr: floor='noise' needs hits_fp and hits_bin (per-query Recall@1 hits over the same "
            "validation queries); use floor='resolution' with n_queries, or floor='paper'"
        )
    if floor == "resolution" and n_queries is None:
        raise ValueError("bcr: floor='resolution' needs n_queries (or the hit vectors)")


def bcr_sort_key(value: float, saturated: bool, tiebreak: float) -> tuple[int, float]:
    """Leaderboard key for BCR (larger is better; sort with ``reverse=True``).

    Saturated trials (no measurable loss against the twin) come first, ranked among
    themselves by the tie-break score (default recall@1), since their BCR values differ
    only by noise; the other trials follow, ranked by BCR.
    """
    return (1, float(tiebreak)) if saturated else (0, float(value))


def eta_m(size_mib: float, s_p100: float) -> float:
    """Memory per S-point, Ferrarini et al. 2022 (ForestsNet Eq. 11): M_size / S_p100.

    ``s_p100`` is the precision at 100 % recall as a fraction. Rule: S_p100 == 0
    (no correct match) gives ``math.inf`` — unbounded memory per correct place,
    the worst value for this lower-is-better score.
    """
    size = _check_size("size_mib", size_mib)
    s = _check_recall("s_p100", s_p100)
    return math.inf if s == 0.0 else size / s
