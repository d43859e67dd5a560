"""Block decoding (Space.decode_block, params._round_sig_array) is bit for bit the one-point decode."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vprsearch.optimizers.base import BatchedOptimizer, OptimizerError, Result, make_optimizer
from vprsearch.space import Space
from vprsearch.space.params import _round_sig, _round_sig_array

MIXED = {
    "name": "mixed",
    "objective": {"function": "sphere"},
    "params": {
        "lr": {"type": "float", "low": 1.0e-5, "high": 1.0e-1, "log": True},
        "n": {"type": "int", "low": 1, "high": 64, "log": True},
        "c": {"type": "categorical", "choices": ["a", "b", 3]},
        "w": {"type": "int", "low": 0, "high": 10, "step": 2},
        "y": {"type": "float", "low": -3, "high": 5},
        "z": {"type": "float", "low": -100, "high": 100, "size": 3},
    },
}


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.int64)


def _same(a: dict, b: dict) -> bool:
    """Equal values, types and order (JSON and the de-duplication key tell them apart)."""
    return json.dumps(a) == json.dumps(b) and [type(v) for v in a.values()] == [type(v) for v in b.values()]


def test_round_sig_array_is_the_scalar_bit_for_bit():
    rng = np.random.default_rng(0)
    parts = [(rng.random(4000) * 2 - 1) * s for s in (1e-30, 1e-7, 1.0, 100.0, 1e9, 1e25)]
    ties = np.round((rng.random(4000) * 2 - 1) * 100, 6) + 5e-7  # last kept digit a 5: near a tie
    powers = 10.0 ** np.arange(-25, 26)
    specials = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1.7e308, 1e12 - 1, 1e12, 1e12 + 1, -100.0])
    whole = np.round((rng.random(4000) * 2 - 1) * 10.0 ** rng.integers(0, 16, 4000))  # integers, 1 to 16 digits
    v = np.concatenate([*parts, ties, powers, -powers, np.nextafter(powers, 0), specials, whole])
    want = np.array([_round_sig(float(x)) for x in v])
    assert (_bits(_round_sig_array(v)) == _bits(want)).all()
    # any memory order: a Fortran-ordered or strided block (a column pick) keeps every entry
    block = v[: 7 * (len(v) // 7)].reshape(-1, 7)
    for arr in (block, np.asfortranarray(block), block[:, ::2], block.T):
        with np.errstate(invalid="ignore"):  # np.vectorize flags the NaN it passes through
            want_block = np.vectorize(_round_sig)(arr)
        assert (_bits(_round_sig_array(arr)) == _bits(want_block)).all()
    # a hand-worked tie: -100 + 0.30866632990625 * 200 = -38.26673401875 rounds to ...188
    assert _round_sig_array(np.array([-38.26673401875]))[0] == -38.2667340188


def test_decode_block_is_decode_row_by_row():
    space = Space.from_dict(MIXED)
    rng = np.random.default_rng(1)
    u = rng.random((3000, space.dim)) * 1.2 - 0.1  # outside the cube too: clipped as decode clips
    u[0, 0], u[1, 4], u[2, 5] = -0.0, 1.0, 0.0
    got = space.decode_block(u)
    assert len(got) == len(u)
    assert all(_same(g, space.decode(r)) for g, r in zip(got, u))
    assert list(got[0]) == space.names  # the space's order: the de-duplication key depends on it
    with pytest.raises(ValueError, match="dimensions"):
        space.decode_block(u[:, :3])


def test_decode_inlined_matches_each_parameter_decode():
    space = Space.from_dict(MIXED)
    rng = np.random.default_rng(2)
    for r in rng.random((2000, space.dim)) * 1.4 - 0.2:
        assert _same(space.decode(r), {p.name: p.decode(v) for p, v in zip(space.params, r.tolist())})


def test_batched_optimizer_candidates_decode_as_one_point():
    space = Space.from_dict(MIXED)
    opt = make_optimizer("roa", space, seed=3, budget=400)
    n = 0
    while cands := opt.ask(7):
        for c in cands:
            assert _same(c.params, space.decode(c.x))
            assert c.id == n
            n += 1
        opt.tell([Result(c, "ok", float(np.sum(c.x**2))) for c in cands])
    assert n == 400


class _Fixed(BatchedOptimizer):
    """One batch of given points (the second one not finite)."""

    name = "fixed-test"

    def __init__(self, space: Space, points: list):
        super().__init__(space, seed=0)
        self._open_batch(np.array(points, dtype=float))

    def _batch_done(self, points, answers):
        pass


def test_a_non_finite_point_raises_at_its_own_slot():
    space = Space.from_dict(
        {
            "name": "two",
            "objective": {"function": "sphere"},
            "params": {"a": {"type": "float", "low": 0, "high": 1, "size": 2}},
        }
    )
    opt = _Fixed(space, [[0.25, 1.5], [np.nan, 0.1]])
    first = opt.ask(1)
    assert first[0].params == {"a0": 0.25, "a1": 1.0} and first[0].x.tolist() == [0.25, 1.0]
    with pytest.raises(OptimizerError, match="non-finite"):
        opt.ask(1)
