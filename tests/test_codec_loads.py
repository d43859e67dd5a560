"""The journal codec's ``loads`` (orjson where it reads alike) gives json.loads' values, types
and key order for every text the journal and the leaderboard hold, and the texts orjson
would read otherwise (integers beyond 64 bits, NaN, lone surrogates) go to json."""

from __future__ import annotations

import json
import math
import random
import struct
from typing import Any

from vprsearch.journal.codec import loads


def _value(rng: random.Random, depth: int = 0) -> Any:
    r = rng.random()
    if r < 0.3:
        return struct.unpack("d", struct.pack("Q", rng.getrandbits(63)))[0] * rng.choice([1, -1])
    if r < 0.45:
        return 10 ** rng.uniform(-30, 30)
    if r < 0.55:
        return rng.randint(-(2**80), 2**80) if rng.random() < 0.3 else rng.randint(-(10**6), 10**6)
    if r < 0.6:
        return rng.choice([True, False, None, -0.0, 0.0])
    if r < 0.7:
        return "".join(chr(rng.randint(1, 0x2FFF)) for _ in range(rng.randint(0, 8)))
    if depth < 3 and r < 0.85:
        return {f"k{i}{chr(rng.randint(65, 90))}": _value(rng, depth + 1) for i in range(rng.randint(0, 5))}
    if depth < 3:
        return [_value(rng, depth + 1) for _ in range(rng.randint(0, 5))]
    return 1.5


def _same(a: Any, b: Any) -> bool:
    """Equal values of equal types, dict keys in the same order, -0.0 told from 0.0."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))
    return a == b


def test_loads_reads_as_json_does():
    rng = random.Random(3)
    for _ in range(5000):
        v = [x for x in (_value(rng) for _ in range(3)) if not (isinstance(x, float) and not math.isfinite(x))]
        text = json.dumps(v, sort_keys=rng.random() < 0.5, ensure_ascii=rng.random() < 0.5)
        assert _same(loads(text), json.loads(text)), text


def test_loads_leaves_what_orjson_reads_otherwise_to_json():
    for text in ("[123456789012345678901234567890]", "[-9223372036854775809]", "[NaN, Infinity]", '["\\ud800"]'):
        assert _same(loads(text), json.loads(text)), text
    assert type(loads("[123456789012345678901234567890]")[0]) is int  # orjson alone: a float
