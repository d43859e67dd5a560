"""vprsearch.compare.bayes: BEST and Plackett-Luce on synthetic data with a known truth."""

from __future__ import annotations

import numpy as np
import pytest

from vprsearch.compare.bayes import SamplerSettings, _stages, best_pair, hdi, plackett_luce

FAST = SamplerSettings(walkers=32, steps=2000, burn=500, seed=0)


def test_best_clearly_better_and_direction_flips():
    rng = np.random.default_rng(0)
    a, b = rng.normal(1.0, 0.1, 10), rng.normal(0.0, 0.1, 10)
    up = best_pair(a, b, direction="maximize", rope=0.01, settings=FAST)
    assert up["p_a_better"] > 0.95
    assert up["p_a_better"] + up["p_equal"] + up["p_b_better"] == pytest.approx(1.0)
    # posterior mean of mu_A - mu_B close to the sample difference (~1)
    assert up["diff_mean"] == pytest.approx(a.mean() - b.mean(), abs=0.1)
    lo, hi = up["diff_hdi95"]
    assert lo < a.mean() - b.mean() < hi
    down = best_pair(a, b, direction="minimize", rope=0.01, settings=FAST)
    assert down["p_b_better"] > 0.95
    assert down["diff_mean"] == pytest.approx(-up["diff_mean"], abs=0.05)
    d = up["diagnostics"]
    assert 0.1 < d["acceptance"] < 0.9
    assert all(t is not None and t > 1 for t in d["autocorr_time"])
    assert d["warning"] is None  # 1500 kept steps > 50 tau (tau ~ 20 with DE moves)


def test_best_same_distribution_is_practically_equal():
    # ROPE = 0.1 = one sd of the common N(0, 0.1): differences below it are practically nil
    rng = np.random.default_rng(1)
    a, b = rng.normal(0.0, 0.1, 10), rng.normal(0.0, 0.1, 10)
    r = best_pair(a, b, direction="maximize", rope=0.1, settings=FAST)
    assert r["p_equal"] > 0.5
    assert r["p_equal"] > max(r["p_a_better"], r["p_b_better"])


def test_best_identical_scores_and_reproducible_and_bad_input():
    r = best_pair([2.0, 2.0], [2.0, 2.0, 2.0], direction="minimize", rope=0.0)
    assert r["p_equal"] == 1.0 and r["diagnostics"] is None
    rng = np.random.default_rng(2)
    a, b = rng.normal(0, 1, 5), rng.normal(0.5, 1, 5)
    small = SamplerSettings(steps=300, burn=100, seed=7)
    r1 = best_pair(a, b, direction="maximize", rope=0.1, settings=small)
    r2 = best_pair(a, b, direction="maximize", rope=0.1, settings=small)
    assert r1["p_a_better"] == r2["p_a_better"] and r1["diff_mean"] == r2["diff_mean"]
    # 200 kept steps are far fewer than 50 autocorrelation times: warned
    assert "shorter than 50 autocorrelation times" in r1["diagnostics"]["warning"]
    with pytest.raises(ValueError, match="direction"):
        best_pair(a, b, direction="up", rope=0.1)
    with pytest.raises(ValueError, match="rope"):
        best_pair(a, b, direction="maximize", rope=-1)
    with pytest.raises(ValueError, match="at least one finite"):
        best_pair([], b, direction="maximize", rope=0.1)


def test_plackett_luce_known_order_and_direction():
    rng = np.random.default_rng(3)
    blocks = [{0: rng.normal(0.0, 0.5), 1: rng.normal(2.0, 0.5), 2: rng.normal(1.0, 0.5)} for _ in range(10)]
    up = plackett_luce(blocks, 3, direction="maximize", settings=FAST)
    assert int(np.argmax(up["p_best"])) == 1
    assert sum(up["p_best"]) == pytest.approx(1.0)
    assert np.argsort(up["worth_mean"]).tolist() == [0, 2, 1]
    assert up["expected_rank"][1] < up["expected_rank"][2] < up["expected_rank"][0]
    down = plackett_luce(blocks, 3, direction="minimize", settings=FAST)
    assert int(np.argmax(down["p_best"])) == 0
    d = up["diagnostics"]
    assert 0.1 < d["acceptance"] < 0.9 and d["warning"] is None


def test_plackett_luce_likelihood_stages_with_ties():
    # one block: item 2 best, items 0 and 1 tied below it (maximize)
    num, mask, size = _stages([{0: 1.0, 1: 1.0, 2: 5.0}], 3, 1.0)
    # stage 1: {2} out of {0,1,2}; the tied last group {0,1} adds nothing
    assert num.tolist() == [[0, 0, 1]] and mask.tolist() == [[True, True, True]]
    assert size.tolist() == [1.0]
    # ties in the middle: 4 items, scores 3, 2, 2, 1 -> groups {0}, {1,2}, {3}
    num, mask, size = _stages([{0: 3.0, 1: 2.0, 2: 2.0, 3: 1.0}], 4, 1.0)
    assert num.tolist() == [[1, 0, 0, 0], [0, 1, 1, 0]]
    assert mask.tolist() == [[True] * 4, [False, True, True, True]]
    assert size.tolist() == [1.0, 2.0]
    # Breslow log-likelihood at theta = (0.5, 0, -0.2, -0.3) by hand
    th = np.array([0.5, 0.0, -0.2, -0.3])
    want = (0.5 - np.log(np.exp(th).sum())) + (0.0 - 0.2 - 2 * np.log(np.exp(th[1:]).sum()))
    got = float((num @ th - size * np.array([np.log(np.exp(th[m]).sum()) for m in mask])).sum())
    assert got == pytest.approx(want)


def test_plackett_luce_bad_input():
    with pytest.raises(ValueError, match="at least 2"):
        plackett_luce([{0: 1.0}], 1, direction="maximize")
    with pytest.raises(ValueError, match="at least one block"):
        plackett_luce([{0: 1.0}, {1: 2.0}], 2, direction="maximize")


def test_hdi():
    x = np.arange(100.0)
    assert hdi(x, 0.5) == [0.0, 50.0]  # every window of 51 points has width 50
    skewed = np.concatenate([np.zeros(90), np.arange(1.0, 11.0)])
    assert hdi(skewed, 0.9) == [0.0, 1.0]  # 91 points: the 90 zeros and the 1
