"""The hurdle surrogate: its collapse threshold, a known cliff, its arrays, and files of
the other kinds loading beside it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vprsearch.replay.surrogate import models as surrogate_models
from vprsearch.replay.surrogate.file import load_file, write_file
from vprsearch.replay.surrogate.hurdle import collapse_threshold

FIT = {"trees": 40, "restarts": 0}


def _cliff(n: int = 70, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A smooth peak (0.3-0.5) with a cliff: every point with x0 > 0.75 and x1 > 0.6 collapses to ~0.07."""
    rng = np.random.default_rng(seed)
    X = rng.random((n, 2))
    return X, _truth(X) + 0.01 * rng.standard_normal(n)


def _truth(X: np.ndarray) -> np.ndarray:
    smooth = 0.5 - 0.3 * ((X[:, 0] - 0.45) ** 2 + (X[:, 1] - 0.5) ** 2)
    return np.where((X[:, 0] > 0.75) & (X[:, 1] > 0.6), 0.07, smooth)


def test_the_threshold_is_the_midpoint_of_the_largest_gap_below_the_median():
    # sorted: 0.05 0.10 | 0.40 0.42 0.45 (median) 0.50 0.52; gaps up to the median:
    # 0.05, 0.30, 0.02, 0.03 -> the largest is 0.10..0.40, midpoint 0.25
    y = np.array([0.45, 0.05, 0.5, 0.1, 0.42, 0.52, 0.4])
    assert collapse_threshold(y) == pytest.approx(0.25)
    # a gap above the median (0.45 -> 0.95) is never the cliff
    assert collapse_threshold(np.array([0.40, 0.42, 0.45, 0.95, 0.96])) == pytest.approx(0.435)
    flat = np.array([0.3, 0.3, 0.3, 0.5])  # no gap below the median: nothing collapsed
    assert collapse_threshold(flat) == 0.3 and not np.any(flat < collapse_threshold(flat))


def test_the_hurdle_ranks_a_held_out_point_on_the_cliff_lowest():
    X, y = _cliff()
    Z = np.array([[0.9, 0.85], [0.45, 0.5], [0.2, 0.2], [0.6, 0.3], [0.7, 0.45], [0.1, 0.9], [0.5, 0.8]])
    assert _truth(Z)[0] == 0.07 and np.all(_truth(Z)[1:] > 0.3)  # one collapsed test point, six that train
    model = surrogate_models.fit_model("hurdle", X, y, 0, **FIT)
    assert 0.07 < model.threshold < 0.3 and model.collapsed_mean == pytest.approx(0.07, abs=0.01)
    pred = model.predict(Z)
    assert int(np.argmin(pred)) == 0, pred
    p = model.collapse_probability(Z)
    assert p[0] > 0.5 and np.all(p[1:] < p[0])


def test_the_hurdle_rebuilds_from_its_arrays_exactly():
    X, y = _cliff()
    model = surrogate_models.fit_model("hurdle", X, y, 0, **FIT)
    m = json.loads(json.dumps(surrogate_models.export_model("hurdle", model, y)))
    assert m["classifier"]["kind"] == "gp_classifier" and m["regressor"]["kind"] == "warped_gp"
    assert sum(m["classifier"]["labels"]) == int(np.sum(y < model.threshold))
    Z = np.random.default_rng(5).random((40, 2))
    assert np.max(np.abs(surrogate_models.load_predictor(m)(Z) - model.predict(Z))) <= 1e-9


def test_a_hurdle_with_nothing_collapsed_is_its_regressor():
    X = np.random.default_rng(2).random((12, 2))
    y = np.r_[np.full(6, 0.3), np.linspace(0.4, 0.5, 6)]  # no gap below the median
    model = surrogate_models.fit_model("hurdle", X, y, 0, **FIT)
    assert model.classifier is None
    reg = surrogate_models.fit_model("warped_gp", X, y, 0, **FIT)
    assert model.predict(X) == pytest.approx(reg.predict(X), abs=1e-12)
    m = json.loads(json.dumps(surrogate_models.export_model("hurdle", model, y)))
    assert m["classifier"] is None
    assert np.max(np.abs(surrogate_models.load_predictor(m)(X) - model.predict(X))) <= 1e-9


def test_a_file_of_another_kind_without_a_hurdle_loads(tmp_path):
    """A file written before the hurdle existed (CV of four kinds, an ensemble kept) loads."""
    X, y = _cliff(30)
    model = surrogate_models.fit_model("ensemble", X, y, 0, **FIT)
    space = "name: two\nobjective: {function: sphere}\nparams:\n  a: {type: float, low: 0, high: 1}\n  b: {type: float, low: 0, high: 1}\n"
    doc = {
        "space": space, "score": "recall@1", "direction": "maximize", "provenance": {},
        "cv": {k: {"spearman": 0.5} for k in ("gp", "warped_gp", "forest", "ensemble")},
        "model": surrogate_models.export_model("ensemble", model, y),
        "noise": {"pooled_sd": 0.02}, "optimum": {"value": 0.5},
        "checksum": {"X": X.tolist(), "predictions": model.predict(X).tolist()},
    }  # fmt: skip
    path = write_file(doc, tmp_path / "old.json")
    raw, _, predict = load_file(path)
    assert raw["model"]["kind"] == "ensemble" and "hurdle" not in raw["cv"]
    assert np.max(np.abs(predict(X) - model.predict(X))) <= 1e-9
