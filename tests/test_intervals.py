"""Intervals against worked cases: Wilson (Newcombe 1998), paired bootstrap, MAE."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vprsearch.intervals import (
    mae_interval,
    monotone_interval,
    paired_bootstrap_diff,
    wilson,
    z_value,
)

Z = 1.959963984540054


def test_z_value():
    assert z_value(0.95) == pytest.approx(Z, abs=1e-12)
    with pytest.raises(ValueError, match="confidence"):
        z_value(1.0)


def test_wilson_zero_and_all_hits():
    # 0 / n: [0, z^2 / (n + z^2)]; n / n: [n / (n + z^2), 1]. n = 10: z^2 = 3.841459.
    assert wilson(0, 10) == (0.0, pytest.approx(Z**2 / (10 + Z**2)))
    assert wilson(0, 10)[1] == pytest.approx(0.27754, abs=1e-5)
    assert wilson(10, 10) == (pytest.approx(10 / (10 + Z**2)), 1.0)
    assert wilson(10, 10)[0] == pytest.approx(0.72246, abs=1e-5)
    lo, hi = wilson(0, 150)
    assert lo == 0.0 and 0.0 < hi < 0.03  # never a zero-width interval


@pytest.mark.parametrize(
    "k,n,lo,hi",
    [
        # Newcombe (1998), Stat. Med. 17, Table I, method 3 (score interval without continuity correction)
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
    ],
)
def test_wilson_newcombe_table(k, n, lo, hi):
    got = wilson(k, n)
    assert got[0] == pytest.approx(lo, abs=5e-5) and got[1] == pytest.approx(hi, abs=5e-5)


def test_wilson_is_symmetric_and_narrows_with_n():
    lo, hi = wilson(3, 10)
    lo2, hi2 = wilson(7, 10)
    assert lo == pytest.approx(1 - hi2) and hi == pytest.approx(1 - lo2)
    assert np.diff(wilson(35, 100)) > np.diff(wilson(350, 1000))
    assert np.diff(wilson(35, 100, confidence=0.99)) > np.diff(wilson(35, 100))


def test_wilson_bad_input():
    for k, n in [(1, 0), (-1, 5), (6, 5), (1.5, 4)]:
        with pytest.raises(ValueError, match="wilson"):
            wilson(k, n)


def test_paired_bootstrap_identical_inputs_zero_width():
    hits = np.random.default_rng(0).random(200) < 0.4
    r = paired_bootstrap_diff(hits, hits.copy())
    assert (r.diff, r.se, r.lo, r.hi) == (0.0, 0.0, 0.0, 0.0)
    assert r.n == 200 and r.n_boot == 2000


def test_paired_bootstrap_worked_cases():
    # a hits every query b hits plus 30 more of 300: every replicate is >= 0 and the
    # SE matches the analytic paired SE sqrt(var(d) / n) (d = 1 on 30 queries, else 0).
    b = np.zeros(300, bool)
    b[:90] = True
    a = b.copy()
    a[90:120] = True
    r = paired_bootstrap_diff(a, b, n_boot=4000, seed=1)
    assert r.diff == pytest.approx(0.1)
    assert r.se == pytest.approx(math.sqrt(0.1 * 0.9 / 300), rel=0.05)
    assert 0.0 <= r.lo < 0.1 < r.hi
    assert r.hi - r.lo == pytest.approx(2 * Z * math.sqrt(0.1 * 0.9 / 300), rel=0.15)
    # reversed order: the difference and interval flip sign
    s = paired_bootstrap_diff(b, a, n_boot=4000, seed=1)
    assert s.diff == pytest.approx(-0.1) and s.lo == pytest.approx(-r.hi) and s.hi == pytest.approx(-r.lo)


def test_paired_bootstrap_is_seeded_and_pairs_queries():
    rng = np.random.default_rng(2)
    shared = rng.random(400) < 0.5  # both models hit the easy queries
    a, b = shared.copy(), shared.copy()
    a[rng.choice(400, 10, replace=False)] ^= True
    one = paired_bootstrap_diff(a, b, seed=7)
    assert one == paired_bootstrap_diff(a, b, seed=7)
    assert one != paired_bootstrap_diff(a, b, seed=8)
    # pairing: far narrower than two independent binomial SEs (~0.035 combined)
    assert one.se < 0.01


def test_paired_bootstrap_bad_input():
    with pytest.raises(ValueError, match="same queries"):
        paired_bootstrap_diff(np.ones(5, bool), np.ones(6, bool))
    with pytest.raises(ValueError, match="hits_a"):
        paired_bootstrap_diff(np.array([0, 2, 1]), np.array([0, 1, 1]))
    with pytest.raises(ValueError, match="n_boot"):
        paired_bootstrap_diff(np.ones(5, bool), np.ones(5, bool), n_boot=1)


def test_mae_interval_is_wilson_over_size():
    lo, hi = wilson(53, 150)
    got = mae_interval(53, 150, 1.53)
    assert got == (pytest.approx(lo / 1.53 * 100), pytest.approx(hi / 1.53 * 100))
    assert got[0] < (53 / 150) / 1.53 * 100 < got[1]
    with pytest.raises(ValueError, match="size_mib"):
        mae_interval(1, 2, 0.0)


def test_monotone_interval():
    assert monotone_interval(lambda x: 1 / x, 0.1, 0.5) == (pytest.approx(2.0), pytest.approx(10.0))
    assert monotone_interval(lambda x: 2 * x, 0.1, 0.5, decreasing=False) == (0.2, 1.0)
