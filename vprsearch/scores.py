"""Scores that weigh recall against model size: MAE, BCR, eta_m.

Units: every recall here is a *fraction* in [0, 1] (a value above 1 is refused,
it is probably a percentage); sizes are MiB (bits / 8 / 2^20, DESIGN.md).

- MAE, ForestsNet Eq. 12: ``eta_m_new = Recall@1 / M_size * 100``. Table 7 of the
  paper divides Recall@1 *in percent* by the size in MiB (ForestsNet-18:
  59.50 / 1.53 = 38.89), which is the same number as the fraction x 100 / MiB;
  this module follows Table 7 exactly.
- BCR, ForestsNet Eq. 13: ``((S_F - S_B) / S_F) / (R_F - R_B)``. Both the
  reduction and the loss are ratios, so fractions or percentages give the same
  value; with fractions the default ``eps = 1e-3`` is 0.1 percentage points.
  Read literally the score is infinite at R_F == R_B and negative when the
  binary model is better; DESIGN.md caps it: ``reduction / max(R_F - R_B, eps)``.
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


@dataclass(frozen=True)
class BCRResult:
    """BCR with everything it was computed from (ForestsNet Eq. 13, capped)."""

    value: float  # reduction / max(raw_loss, eps), >= 0, finite
    raw_loss: float  # R_F - R_B (fraction); negative when the binary model is better
    reduction: float  # (S_F - S_B) / S_F
    S_F: float  # full-precision twin size, MiB
    S_B: float  # binary model size, MiB
    R_F: float  # twin Recall@1, fraction
    R_B: float  # binary Recall@1, fraction
    eps: float
    not_worse_than_twin: bool  # R_B >= R_F: value is the cap reduction / eps

    def to_dict(self) -> dict:
        return asdict(self)


def bcr(
    size_fp: float, size_bin: float, recall_fp: float, recall_bin: float, eps: float = 1e-3
) -> BCRResult:
    """Balance of Compression and Recall, ForestsNet Eq. 13, as DESIGN.md reads it.

    ``value = max(reduction, 0) / max(R_F - R_B, eps)`` with
    ``reduction = (S_F - S_B) / S_F``; recalls are fractions.

    Rules (never negative, never infinite):
    - R_B >= R_F (equal or better recall): the loss is floored at eps, so the value
      is the cap ``reduction / eps`` and ``not_worse_than_twin`` is True. This
      includes both recalls being 0; the tie-break score (recall@1) ranks that case.
    - zero size reduction (S_B == S_F) gives 0; a binary model *larger* than its
      twin (negative reduction) also gives 0, the score's floor.
    """
    S_F = _check_size("size_fp", size_fp)
    S_B = _check_size("size_bin", size_bin)
    R_F = _check_recall("recall_fp", recall_fp)
    R_B = _check_recall("recall_bin", recall_bin)
    eps = float(eps)
    if not (eps > 0.0 and math.isfinite(eps)):
        raise ValueError(f"eps must be a positive finite number, got {eps!r}")
    reduction = (S_F - S_B) / S_F
    raw_loss = R_F - R_B
    value = max(reduction, 0.0) / max(raw_loss, eps)
    return BCRResult(
        value=value,
        raw_loss=raw_loss,
        reduction=reduction,
        S_F=S_F,
        S_B=S_B,
        R_F=R_F,
        R_B=R_B,
        eps=eps,
        not_worse_than_twin=R_B >= R_F,
    )


def eta_m(size_mib: float, s_p100: float) -> float:
    """Memory per S-point, Ferrarini et al. 2022 (ForestsNet Eq. 11): M_size / S_p100.

    ``s_p100`` is the precision at 100 % recall as a fraction. Rule: S_p100 == 0
    (no correct match) gives ``math.inf`` — unbounded memory per correct place,
    the worst value for this lower-is-better score.
    """
    size = _check_size("size_mib", size_mib)
    s = _check_recall("s_p100", s_p100)
    return math.inf if s == 0.0 else size / s
