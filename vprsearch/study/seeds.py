"""Trial seeds and the de-duplication key: pure functions of a run's numbers.

A trial's seed derives from (run seed, trial number) only, so it does not depend on
timing, on the executor or on a resume; :func:`config_key` is the canonical JSON of
a decoded configuration, by which the study answers a repeat from its first trial.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from ..journal.codec import dumps, number_dict_texts
from ..optimizers.base import seed_sequence

__all__ = ["TrialSeeds", "ask_texts", "config_key", "dedup_key", "trial_seed"]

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


class TrialSeeds:
    """:func:`trial_seed` of one run, computed for blocks of trial numbers at a time.

    The driver needs a seed per trial, and numbers come mostly in order: a block of
    ``block`` consecutive numbers is hashed at once in numpy ``uint64`` arrays (the
    same 32-bit words as :func:`trial_seed`; a product of two words < 2^64 keeps its
    low 32 bits exact), about 0.25 us a seed instead of 6 us. The last ``keep``
    blocks are kept. Numbers or seeds outside [0, 2^32) go to :func:`trial_seed`.
    """

    def __init__(self, run_seed: int, block: int = 1024, keep: int = 4):
        self.run_seed, self.block, self.keep = int(run_seed), int(block), int(keep)
        self._blocks: dict[int, list[int]] = {}

    def __call__(self, number: int) -> int:
        b, i = divmod(int(number), self.block)
        seeds = self._blocks.get(b)
        if seeds is None:
            start = b * self.block
            if not (0 <= self.run_seed <= _M32 and 0 <= start and start + self.block - 1 <= _M32):
                return trial_seed(self.run_seed, number)
            if len(self._blocks) >= self.keep:
                del self._blocks[next(iter(self._blocks))]  # the oldest block
            seeds = self._blocks[b] = _seed_block(self.run_seed, start, self.block)
        return seeds[i]


def _seed_block(run_seed: int, start: int, count: int) -> list[int]:
    """[trial_seed(run_seed, n) for n in range(start, start + count)], vectorised."""
    u = np.uint64
    m32, s16 = u(_M32), u(16)
    pool = [
        np.full(count, run_seed, u),
        np.ones(count, u),
        np.arange(start, start + count, dtype=u),
        np.zeros(count, u),
    ]
    for i, (x, m) in enumerate(_FILL):
        v = ((pool[i] ^ u(x)) * u(m)) & m32
        pool[i] = v ^ (v >> s16)
    for src, dst, x, m in _MIX:
        v = ((pool[src] ^ u(x)) * u(m)) & m32
        r = (u(_MIX_L) * pool[dst] - u(_MIX_R) * (v ^ (v >> s16))) & m32  # wraps mod 2^64: low bits exact
        pool[dst] = r ^ (r >> s16)
    v = ((pool[0] ^ u(_INIT_B)) * u(_GEN_MULT)) & m32
    return ((v ^ (v >> s16)) >> u(1)).tolist()


def dedup_key(params: dict[str, Any]) -> tuple | str:
    """The in-memory de-duplication key: the values' types and the values, in the dict's order.

    Equal exactly when :func:`config_key` is equal for dicts with the same keys in
    the same order (one space's decoded points): the types are part of it, as JSON
    tells 1, 1.0 and true apart, and -0.0 is told from 0.0 by the positions of the
    negative zeros (the only floats that compare equal with different JSON); numpy
    scalars count as the Python values JSON writes for them. About 1.5 us for ten
    floats, against 8 for a per-value key and more for the JSON, which stays what the
    journal stores. A value of any other type (a list) makes the key
    :func:`config_key` itself.
    """
    vals = tuple(params.values())
    types = tuple(map(type, vals))
    if not _PLAIN.issuperset(types):
        vals = tuple(v.item() if isinstance(v, np.generic) else v for v in vals)  # what json writes for it
        types = tuple(map(type, vals))
        if not _PLAIN.issuperset(types):
            return config_key(params)
    if 0.0 in vals:  # a zero (or False) among them: say where the negative zeros are
        neg = tuple(i for i, v in enumerate(vals) if type(v) is float and v == 0.0 and math.copysign(1.0, v) < 0)
        return types, vals, neg
    return types, vals


_PLAIN = frozenset((float, int, str, bool, type(None)))


def ask_texts(params: dict[str, Any]) -> tuple[str, str]:
    """A decoded configuration's JSON as the journal stores it (sorted keys, json's
    separators: :func:`vprsearch.journal.codec.dumps`) and its :func:`config_key`,
    from one encoding when that can be: the driver journals both for every ask, and
    their floats are most of the cost.

    With identifier names and plain-number values (int, float, bool, None: a decoded
    point of a space without categorical strings) there is no string in the text but
    the names, so the key is the text without the space after each ``,`` and ``:``.
    Any other configuration is encoded twice, as before. Plain numbers with ASCII
    names (:func:`~vprsearch.journal.codec.number_dict_texts`) go through orjson:
    the same two texts, several times faster.
    """
    texts = number_dict_texts(params)
    if texts is not None:
        return texts
    text = dumps(params)
    if all(type(v) in _NUMBERS for v in params.values()) and all(type(k) is str and k.isidentifier() for k in params):
        return text, text.replace(", ", ",").replace(": ", ":")
    return text, config_key(params)


_NUMBERS = (float, int, bool, type(None))


def config_key(params: dict[str, Any]) -> str:
    """Canonical JSON of a decoded configuration (the de-duplication key):
    ``json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)``."""
    return _KEY_ENCODER.encode(params)


# built once: json.dumps with keywords would build this encoder on every call
_KEY_ENCODER = json.JSONEncoder(sort_keys=True, separators=(",", ":"), default=str)
