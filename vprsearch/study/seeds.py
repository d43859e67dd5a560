"""Trial seeds and the de-duplication key: pure functions of a run's numbers.

A trial's seed derives from (run seed, trial number) only, so it does not depend on
timing, on the executor or on a resume; :func:`config_key` is the canonical JSON of
a decoded configuration, by which the study answers a repeat from its first trial.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from ..optimizers.base import seed_sequence

__all__ = ["config_key", "trial_seed"]

_M32 = 0xFFFFFFFF
# numpy's SeedSequence (numpy/random/bit_generator.pyx): hashmix(value) xors value
# with a running multiplier h, steps h *= MULT_A, multiplies, folds the high half.
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715


def _hash_steps() -> tuple[list[tuple[int, int]], list[tuple[int, int, int, int]]]:
    """The data-independent part of mix_entropy on a pool of 4 words, precomputed.

    h follows the same sequence whatever the entropy, so each hashmix is (xor x,
    times m): 4 to fill the pool, then 12 to mix word src into word dst.
    """
    h, hm = _INIT_A, []
    for _ in range(16):
        x = h
        h = (h * _MULT_A) & _M32
        hm.append((x, h))
    mix = [(src, dst) for src in range(4) for dst in range(4) if src != dst]
    return hm[:4], [(src, dst, *hm[4 + i]) for i, (src, dst) in enumerate(mix)]


_FILL, _MIX = _hash_steps()
_GEN_MULT = (_INIT_B * _MULT_B) & _M32  # generate_state's multiplier for word 0


def trial_seed(run_seed: int, number: int) -> int:
    """The seed of trial ``number`` of a run: a 31-bit integer from (run seed, number).

    Defined as the first uint32 of ``SeedSequence([run_seed, 1, number])``, shifted
    right by one. For seeds and numbers below 2^32 (one entropy word each) that hash
    is computed here in plain integers: numpy's object costs ~10 us per call and the
    driver needs one per trial. Other values go through numpy itself.
    """
    run_seed, number = int(run_seed), int(number)
    if not (0 <= run_seed <= _M32 and 0 <= number <= _M32):
        return int(seed_sequence(run_seed, 1, number).generate_state(1, dtype=np.uint32)[0] >> 1)
    pool = [run_seed, 1, number, 0]  # the entropy, padded with 0 to the pool size
    for i, (x, m) in enumerate(_FILL):
        v = ((pool[i] ^ x) * m) & _M32
        pool[i] = v ^ (v >> 16)
    for src, dst, x, m in _MIX:  # mix(pool[dst], hashmix(pool[src]))
        v = ((pool[src] ^ x) * m) & _M32
        r = (_MIX_L * pool[dst] - _MIX_R * (v ^ (v >> 16))) & _M32
        pool[dst] = r ^ (r >> 16)
    v = ((pool[0] ^ _INIT_B) * _GEN_MULT) & _M32  # generate_state(1)
    return (v ^ (v >> 16)) >> 1


def config_key(params: dict[str, Any]) -> str:
    """Canonical JSON of a decoded configuration (the de-duplication key)."""
    return json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)
