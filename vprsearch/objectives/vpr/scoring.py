"""A VPR trial's scores beside its retrieval figures: MAE, eta_m, BCR and the raw-pixel floor.

:func:`score_trial` adds to a trained trial's figures the scores that need more than
the trial itself: MAE (ForestsNet Eq. 12) with its interval, eta_m (Eq. 11), and BCR
(Eq. 13) against the full-precision twin's record, noise-aware when both have their
per-query hits; :func:`raw_pixel_recall` is the raw-pixel baseline recorded beside.
"""

from __future__ import annotations

import numpy as np

from ...data.sets import VPRData
from ...intervals import mae_interval
from ...scores import bcr, eta_m, mae, mae_resolution
from ...vpr.evaluate import evaluate_retrieval

_BASELINE_MEMO: dict[str, float] = {}


def raw_pixel_recall(data: VPRData) -> float:
    """Recall@1 of the raw-pixel baseline on the validation split (memoised per data set).

    Grey, 32x16, z-normalised, cosine (``baselines.raw_pixel_descriptors``): the floor
    every trial is recorded beside, on the same split.
    """
    if data.fingerprint not in _BASELINE_MEMO:
        from ...vpr.baselines import raw_pixel_descriptors

        db = raw_pixel_descriptors(data.val.database.numpy())
        q = raw_pixel_descriptors(data.val.queries.numpy())
        _BASELINE_MEMO[data.fingerprint] = float(
            evaluate_retrieval(db, q, data.val.positives, code="float", ns=(1,))["recall@1"]
        )
    return _BASELINE_MEMO[data.fingerprint]


def score_trial(out: dict, ref: dict, *, bcr_eps: float, bcr_floor: str, seed: int) -> None:
    """Add MAE, eta_m and BCR against the twin's record ``ref`` to a trial's figures ``out``
    (in place), and drop its per-query hits (used here for the noise-aware BCR, not stored).

    ``bcr_floor`` "noise" falls back to "resolution" when either side lacks its hits.
    """
    r1 = out["recall@1"]
    hits = out.pop("hits@1", None)
    n_q = int(out["val_queries"])
    out["mae"] = mae(r1, out["size_mib"])
    out["mae_ci"] = list(mae_interval(int(round(r1 * n_q)), n_q, out["size_mib"])) if out["size_mib"] > 0 else None
    out["mae_resolution"] = mae_resolution(n_q, out["size_mib"]) if out["size_mib"] > 0 else None
    out["eta_m"] = eta_m(out["size_mib"], out["precision_at_recall"]["100"])
    rm = ref["metrics"]
    ref_hits = rm.get("hits@1")
    noisy = bcr_floor == "noise" and hits is not None and ref_hits is not None and len(ref_hits) == len(hits)
    mode = bcr_floor if bcr_floor != "noise" or noisy else "resolution"
    b = bcr(
        out["fp32_equivalent_mib"],
        out["size_mib"],
        rm["recall@1"],
        r1,
        eps=bcr_eps if mode == "paper" else None,
        floor=mode,
        hits_fp=np.asarray(ref_hits, bool) if noisy else None,
        hits_bin=hits if noisy else None,
        n_queries=n_q,
        seed=seed,
    )
    out.update(
        bcr=b.value,
        bcr_raw_loss=b.raw_loss,
        bcr_reduction=b.reduction,
        bcr_not_worse_than_twin=b.not_worse_than_twin,
        bcr_saturated=b.saturated,
        bcr_floor=b.floor,
        bcr_floor_mode=b.floor_mode,
        bcr_loss_se=b.loss_se,
        bcr_ci=None if b.ci is None else list(b.ci),
        S_F=out["fp32_equivalent_mib"],
        S_B=out["size_mib"],
        R_F=rm["recall@1"],
        R_F_ci=rm.get("recall@1_ci"),
        R_B=r1,
        reference=ref["key"],
    )
