from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from vprsearch.intervals import paired_bootstrap_diff, wilson
from vprsearch.scores import BCRResult, bcr, bcr_sort_key, eta_m, mae, mae_resolution

# ForestsNet Table 7: method, average Recall@1 [%], model size [MiB], MAE as printed.
TABLE7 = [
    ("AVG-18", 48.31, 45.80, 1.05),
    ("GeM-18", 50.63, 44.40, 1.14),
    ("CosPlace-18", 57.61, 45.81, 1.26),
    ("ForestsNet-18", 59.50, 1.53, 38.89),
    ("AVG-34", 49.45, 86.04, 0.57),
    ("GeM-34", 51.81, 85.24, 0.61),
    ("CosPlace-34", 61.76, 86.24, 0.76),
    ("ForestsNet-34", 61.00, 2.73, 22.34),
    ("AVG-50", 51.68, 98.44, 0.53),
    ("GeM-50", 54.13, 94.28, 0.57),
    ("CosPlace-50", 63.19, 98.44, 0.64),
    ("ForestsNet-50", 62.41, 3.99, 15.64),
]
# Rows whose printed MAE does not follow from their own columns: CosPlace-34 gives
# 61.76 / 86.24 = 0.716 (printed 0.76 = 61.76 / 81.24, a misprinted size or MAE).
TABLE7_MISPRINTS = {"CosPlace-34"}

# ForestsNet Table 1 (baselines): average Recall@1 [%], size [MiB].
TABLE1 = {
    "AlexNet": (46.85, 223.18),
    "ResNet-18": (56.13, 42.76),
    "ResNet-34": (57.77, 81.35),
    "ResNet-50": (60.50, 94.28),
}
# ForestsNet Table 4: method, avg Recall@1 [%], size [MiB], baseline, reduction [%],
# accuracy loss [%], BCR as printed.
TABLE4 = [
    ("BiRealNet-34", 44.51, 2.55, "ResNet-34", 96.74, 16.20, 3.65),
    ("BinaryNet", 41.84, 8.55, "AlexNet", 96.17, 16.01, 3.60),
    ("FloppyNet", 52.20, 0.44, "AlexNet", 99.08, 8.65, 6.87),
    ("ShallowNet", 22.62, 6.67, "AlexNet", 97.01, 34.23, 1.69),
    ("DoReFaNet", 42.50, 8.60, "AlexNet", 96.15, 14.35, 4.02),
    ("XNOR-Net", 14.91, 7.87, "ResNet-34", 90.33, 46.30, 1.19),
    ("RealToBinNet-34", 12.41, 2.61, "ResNet-34", 96.79, 48.80, 1.21),
    ("ForestsNet-18", 59.90, 1.53, "ResNet-18", 96.42, 0.48, 120.48),
    ("ForestsNet-34", 61.00, 2.73, "ResNet-34", 96.64, 0.21, 281.68),
    ("ForestsNet-50", 62.41, 3.99, "ResNet-50", 95.77, 0.57, 105.82),
]
# Reduction misprints: BiRealNet-34 (2.55 MiB gives 96.87 %; 96.74 % needs 2.65 MiB)
# and FloppyNet (0.44 MiB gives 99.80 %; printed 99.08 %, swapped digits).
TABLE4_REDUCTION_MISPRINTS = {"BiRealNet-34", "FloppyNet"}


@pytest.mark.parametrize("name,recall_pct,size,printed", TABLE7)
def test_mae_reproduces_table7(name, recall_pct, size, printed):
    value = mae(recall_pct / 100.0, size)
    if name in TABLE7_MISPRINTS:
        assert abs(value - printed) > 0.04
        assert value == pytest.approx(0.7161, abs=1e-4)
    else:
        # printed to 2 decimals; AVG-50 is 0.52499 printed 0.53 (rounded from an
        # unrounded recall), hence the tolerance a hair above 0.005
        assert value == pytest.approx(printed, abs=0.0051)


def test_mae_unit_is_percent_per_mib():
    assert mae(0.595, 1.53) == pytest.approx(59.50 / 1.53)
    with pytest.raises(ValueError, match="fraction"):
        mae(59.5, 1.53)
    with pytest.raises(ValueError, match="size_mib"):
        mae(0.5, 0.0)


@pytest.mark.parametrize("row", TABLE4, ids=[r[0] for r in TABLE4])
def test_table4_reduction_follows_from_sizes(row):
    name, _, size_b, base, printed_red, _, _ = row
    _, size_f = TABLE1[base]
    reduction_pct = 100.0 * bcr(size_f, size_b, 0.5, 0.4, floor="paper").reduction
    if name in TABLE4_REDUCTION_MISPRINTS:
        assert abs(reduction_pct - printed_red) > 0.1
    else:
        assert reduction_pct == pytest.approx(printed_red, abs=0.006)


def test_table4_bcr_column_is_about_0_6_times_eq13():
    # Eq. 13 on the table's own reduction and loss columns, against its BCR column.
    # Measured: median 0.605, mean 0.607, range 0.596 (ShallowNet) - 0.630 (ForestsNet-50).
    factors = [printed / (red / loss) for *_, red, loss, printed in TABLE4]
    assert statistics.median(factors) == pytest.approx(0.605, abs=0.001)
    assert min(factors) == pytest.approx(0.596, abs=0.001)
    assert max(factors) == pytest.approx(0.630, abs=0.001)


def test_bcr_regular_case():
    r = bcr(100.0, 4.0, 0.60, 0.55, floor="paper")
    assert isinstance(r, BCRResult)
    assert r.reduction == pytest.approx(0.96)
    assert r.raw_loss == pytest.approx(0.05)
    assert r.value == pytest.approx(0.96 / 0.05)
    assert not r.not_worse_than_twin
    assert (r.S_F, r.S_B, r.R_F, r.R_B, r.eps, r.floor_mode) == (100.0, 4.0, 0.60, 0.55, 1e-3, "paper")
    assert r.ci is None and r.loss_se is None and not r.saturated


def test_bcr_equal_recall_is_capped_and_flagged():
    r = bcr(100.0, 4.0, 0.60, 0.60, eps=1e-3)  # the old signature: eps given -> floor "paper"
    assert r.value == pytest.approx(0.96 / 1e-3) and r.floor_mode == "paper"
    assert r.not_worse_than_twin and r.raw_loss == 0.0 and r.saturated


def test_bcr_better_recall_is_capped_not_negative():
    r = bcr(100.0, 4.0, 0.50, 0.70, eps=0.01)
    assert r.value == pytest.approx(96.0)
    assert r.raw_loss == pytest.approx(-0.2) and r.not_worse_than_twin
    assert math.isfinite(r.value) and r.value > 0


def test_bcr_zero_recall():
    r = bcr(10.0, 1.0, 0.5, 0.0, floor="paper")  # binary model recognises nothing
    assert r.value == pytest.approx(0.9 / 0.5)
    both = bcr(10.0, 1.0, 0.0, 0.0, floor="paper")  # twin fails too: a tie, capped
    assert both.value == pytest.approx(0.9 / 1e-3) and both.not_worse_than_twin


def test_bcr_zero_and_negative_size_reduction_give_zero():
    assert bcr(10.0, 10.0, 0.6, 0.5, floor="paper").value == 0.0
    bigger = bcr(10.0, 12.0, 0.6, 0.5, floor="paper")
    assert bigger.value == 0.0 and bigger.reduction == pytest.approx(-0.2)


def test_bcr_bad_input():
    with pytest.raises(ValueError, match="recall_bin"):
        bcr(10.0, 1.0, 0.5, 55.0, floor="paper")
    with pytest.raises(ValueError, match="eps"):
        bcr(10.0, 1.0, 0.5, 0.4, eps=0.0)
    with pytest.raises(ValueError, match="size_fp"):
        bcr(-1.0, 1.0, 0.5, 0.4, floor="paper")
    with pytest.raises(ValueError, match=r"floor must be one of \['noise', 'resolution', 'paper'\], got 'tiny'"):
        bcr(10.0, 1.0, 0.5, 0.4, floor="tiny")
    with pytest.raises(ValueError, match="floor='noise' needs hits_fp and hits_bin"):
        bcr(10.0, 1.0, 0.5, 0.4)  # the default needs the per-query hits
    with pytest.raises(ValueError, match="needs n_queries"):
        bcr(10.0, 1.0, 0.5, 0.4, floor="resolution")
    with pytest.raises(ValueError, match="eps is the floor of floor='paper' only"):
        bcr(10.0, 1.0, 0.5, 0.4, eps=0.01, floor="noise")
    a, b = _hits(10, range(5)), _hits(10, range(4))
    with pytest.raises(ValueError, match="both hits_fp and hits_bin"):
        bcr(10.0, 1.0, 0.5, 0.4, hits_fp=a)
    with pytest.raises(ValueError, match="recall_bin=0.3 is not the mean"):
        bcr(10.0, 1.0, 0.5, 0.3, hits_fp=a, hits_bin=b)
    with pytest.raises(ValueError, match="same queries"):
        bcr(10.0, 1.0, 0.5, 0.4, hits_fp=a, hits_bin=_hits(20, range(8)))


# --------------------------------------------------------------------------- noise-aware BCR
def _hits(n: int, idx) -> np.ndarray:
    h = np.zeros(n, bool)
    h[list(idx)] = True
    return h


def test_bcr_floor_at_resolution_hand_built_pair():
    # Twin and binary model hit the same 60 of 100 queries: loss 0, bootstrap se 0, so
    # the noise floor is the resolution 1 / 100; the paper's eps would give 10x more.
    twin, binary = _hits(100, range(60)), _hits(100, range(60))
    noise = bcr(100.0, 4.0, 0.6, 0.6, hits_fp=twin, hits_bin=binary)
    assert noise.floor_mode == "noise" and noise.floor == pytest.approx(0.01)
    assert noise.value == pytest.approx(0.96 / 0.01) and noise.saturated
    assert noise.loss_se == 0.0 and noise.loss_ci == (0.0, 0.0) and noise.ci == (pytest.approx(96.0),) * 2
    res = bcr(100.0, 4.0, 0.6, 0.6, floor="resolution", n_queries=100)
    assert res.value == pytest.approx(96.0) and res.saturated and res.ci is None
    paper = bcr(100.0, 4.0, 0.6, 0.6, floor="paper", hits_fp=twin, hits_bin=binary)
    assert paper.value == pytest.approx(960.0) and paper.saturated and paper.n_queries == 100
    # One query lost of 100: the loss equals the resolution, so not saturated there.
    one = bcr(100.0, 4.0, 0.6, 0.59, floor="resolution", n_queries=100)
    assert one.value == pytest.approx(96.0) and not one.saturated


def test_bcr_binary_ahead_by_three_queries_is_saturated_not_capped():
    # The README main-job case: binary 54 / 150 vs twin 51 / 150 (0.36 vs 0.34) on
    # partly different queries. Paper floor: 960; noise floor: reduction / se.
    twin = _hits(150, list(range(40)) + list(range(100, 111)))  # 51 hits
    binary = _hits(150, list(range(54)))  # 54 hits, 40 shared
    r = bcr(100.0, 4.0, 51 / 150, 54 / 150, hits_fp=twin, hits_bin=binary)
    se = paired_bootstrap_diff(twin, binary).se
    assert r.loss_se == pytest.approx(se) and se > 1 / 150
    assert r.floor == pytest.approx(se) and r.value == pytest.approx(0.96 / se)
    assert r.saturated and r.not_worse_than_twin and r.value < 40
    assert bcr(100.0, 4.0, 51 / 150, 54 / 150, floor="paper").value == pytest.approx(960.0)
    lo, hi = r.ci
    assert lo <= r.value <= hi


def test_bcr_clear_loss_is_eq13_with_interval():
    # binary hits a subset: 30 of the twin's 60 hits on 100 queries, loss 0.3 >> 1.96 se.
    twin, binary = _hits(100, range(60)), _hits(100, range(30))
    r = bcr(100.0, 4.0, 0.6, 0.3, hits_fp=twin, hits_bin=binary, seed=3)
    assert r.value == pytest.approx(0.96 / 0.3) and not r.saturated
    d = paired_bootstrap_diff(twin, binary, seed=3)
    assert r.loss_ci == (d.lo, d.hi) and r.loss_se == pytest.approx(np.sqrt(0.3 * 0.7 / 100), rel=0.06)
    assert r.ci == (pytest.approx(0.96 / d.hi), pytest.approx(0.96 / d.lo))
    assert r.ci[0] < r.value < r.ci[1]
    assert r.to_dict()["ci"] == [pytest.approx(0.96 / d.hi), pytest.approx(0.96 / d.lo)]
    # the same hits give the same result (seeded)
    assert bcr(100.0, 4.0, 0.6, 0.3, hits_fp=twin, hits_bin=binary, seed=3) == r


def test_bcr_sort_key_ranks_saturated_by_tiebreak():
    trials = [("a", 23.0, True, 0.36), ("b", 4.7, False, 0.30), ("c", 21.0, True, 0.40), ("d", 8.0, False, 0.2)]
    ranked = sorted(trials, key=lambda t: bcr_sort_key(t[1], t[2], t[3]), reverse=True)
    assert [t[0] for t in ranked] == ["c", "a", "d", "b"]


def test_mae_resolution_and_interval():
    assert mae_resolution(150, 1.5) == pytest.approx(100 / 225)
    assert mae(54 / 150, 1.5) - mae(53 / 150, 1.5) == pytest.approx(mae_resolution(150, 1.5))
    lo, hi = wilson(54, 150)
    from vprsearch.intervals import mae_interval

    assert mae_interval(54, 150, 1.5) == (pytest.approx(lo / 1.5 * 100), pytest.approx(hi / 1.5 * 100))
    with pytest.raises(ValueError, match="n_queries"):
        mae_resolution(0, 1.5)


def test_eta_m():
    assert eta_m(2.0, 0.5) == pytest.approx(4.0)
    assert eta_m(2.0, 0.0) == math.inf
    with pytest.raises(ValueError, match="s_p100"):
        eta_m(2.0, 1.5)
