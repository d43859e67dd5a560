"""A trial's per-epoch Recall@1 curve in the units of the table's score."""

from __future__ import annotations

import pytest

from vprsearch.replay.build import _from_trial, score_curve


def test_bcr_curve_ends_at_the_trials_bcr():
    # reduction 0.9, twin 0.6, floor 0.02: r = 0.5 -> 0.9 / 0.1 = 9; r = 0.59 -> floor -> 45
    m = {"bcr_reduction": 0.9, "R_F": 0.6, "bcr_floor": 0.02, "size_mib": 0.5}
    assert score_curve([0.3, 0.5, 0.59], m, "bcr") == pytest.approx([3.0, 9.0, 45.0])
    assert score_curve([0.3, 0.5], m, "recall@1") == [0.3, 0.5]
    assert score_curve([0.3, 0.5], m, "mae") == pytest.approx([60.0, 100.0])  # Eq. 12: r / MiB * 100
    assert score_curve([0.3], {"R_F": 0.6}, "bcr") is None  # no twin figures: no curve


def test_trial_entry_moves_the_recall_curve_and_keeps_it():
    t = {
        "number": 0,
        "seed": 4,
        "value": 9.0,
        "seconds": 10.0,
        "metrics": {
            "recall@1": 0.5,
            "bcr_reduction": 0.9,
            "R_F": 0.6,
            "bcr_floor": 0.02,
            "size_mib": 0.5,
            "val_curve": [0.3, 0.5],
            "test": {"recall@1": 0.4},
        },
    }
    e = _from_trial(t, "bcr")
    assert e.curve == pytest.approx([3.0, 9.0]) and e.curve[-1] == pytest.approx(e.value)
    assert e.metrics["val_recall_curve"] == [0.3, 0.5] and "val_curve" not in e.metrics
    assert e.test == {"recall@1": 0.4} and e.seed == 4
