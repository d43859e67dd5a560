from __future__ import annotations

import math
import statistics

import pytest

from vprsearch.scores import BCRResult, bcr, eta_m, mae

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
    reduction_pct = 100.0 * bcr(size_f, size_b, 0.5, 0.4).reduction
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
    r = bcr(100.0, 4.0, 0.60, 0.55)
    assert isinstance(r, BCRResult)
    assert r.reduction == pytest.approx(0.96)
    assert r.raw_loss == pytest.approx(0.05)
    assert r.value == pytest.approx(0.96 / 0.05)
    assert not r.not_worse_than_twin
    assert (r.S_F, r.S_B, r.R_F, r.R_B, r.eps) == (100.0, 4.0, 0.60, 0.55, 1e-3)


def test_bcr_equal_recall_is_capped_and_flagged():
    r = bcr(100.0, 4.0, 0.60, 0.60)
    assert r.value == pytest.approx(0.96 / 1e-3)
    assert r.not_worse_than_twin and r.raw_loss == 0.0


def test_bcr_better_recall_is_capped_not_negative():
    r = bcr(100.0, 4.0, 0.50, 0.70, eps=0.01)
    assert r.value == pytest.approx(96.0)
    assert r.raw_loss == pytest.approx(-0.2) and r.not_worse_than_twin
    assert math.isfinite(r.value) and r.value > 0


def test_bcr_zero_recall():
    r = bcr(10.0, 1.0, 0.5, 0.0)  # binary model recognises nothing
    assert r.value == pytest.approx(0.9 / 0.5)
    both = bcr(10.0, 1.0, 0.0, 0.0)  # twin fails too: a tie, capped
    assert both.value == pytest.approx(0.9 / 1e-3) and both.not_worse_than_twin


def test_bcr_zero_and_negative_size_reduction_give_zero():
    assert bcr(10.0, 10.0, 0.6, 0.5).value == 0.0
    bigger = bcr(10.0, 12.0, 0.6, 0.5)
    assert bigger.value == 0.0 and bigger.reduction == pytest.approx(-0.2)


def test_bcr_bad_input():
    with pytest.raises(ValueError, match="recall_bin"):
        bcr(10.0, 1.0, 0.5, 55.0)
    with pytest.raises(ValueError, match="eps"):
        bcr(10.0, 1.0, 0.5, 0.4, eps=0.0)
    with pytest.raises(ValueError, match="size_fp"):
        bcr(-1.0, 1.0, 0.5, 0.4)


def test_eta_m():
    assert eta_m(2.0, 0.5) == pytest.approx(4.0)
    assert eta_m(2.0, 0.0) == math.inf
    with pytest.raises(ValueError, match="s_p100"):
        eta_m(2.0, 1.5)
