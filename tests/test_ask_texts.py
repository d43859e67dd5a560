"""The driver makes an ask's journal JSON and its config key from one encoding: both are
what encoding them apart gives, for every kind of configuration."""

from __future__ import annotations

import random

import numpy as np

from vprsearch.journal.codec import dumps
from vprsearch.study.seeds import ask_texts, config_key


def test_ask_texts_are_dumps_and_config_key():
    rng = random.Random(0)
    configs = [
        {},
        {"x0": 1.5, "x1": -0.0, "x2": 1e-300, "x3": 12345678901.5},
        {"b": True, "a": None, "c": 3, "d": 2.5e22},
        {"name": "a, b: c", "k": 1},  # a string with the separators inside
        {"u": '\u00e9"q\\', "v": 0.1},
        {"n": np.int64(3), "f": np.float64(0.25)},  # numpy values: json_default / str
        {"list": [1, 2.5], "x": 1.0},
        {"not an identifier": 1.0},
    ]
    for _ in range(2000):
        configs.append({f"p{i}": rng.choice([rng.uniform(-1e6, 1e6), rng.randint(-9, 9), rng.random() < 0.5, None,
                                             10 ** rng.uniform(-20, 20)]) for i in range(rng.randint(1, 12))})  # fmt: skip
    for params in configs:
        assert ask_texts(params) == (dumps(params), config_key(params)), params


def _edge_floats(rng: random.Random) -> list[float]:
    """Floats around where json's and orjson's spellings part (1e-4, 1e16), and any bits."""
    import struct

    out = [0.0, -0.0, 1e-4, -1e-4, 9.999999999999999e-05, 1e16, 9999999999999998.0, 5e-324, 1.7976931348623157e308]
    for _ in range(3000):
        out.append(10 ** rng.uniform(-6, 18) * rng.choice([1, -1]))
        out.append(struct.unpack("d", struct.pack("Q", rng.getrandbits(63)))[0])
    return [v for v in out if v == v and abs(v) != float("inf")]


def test_number_texts_are_what_json_writes():
    """The orjson paths give json's text byte for byte, and fall back where it would differ."""
    from vprsearch.journal.codec import number_dict_texts, number_list_text

    rng = random.Random(1)
    floats = _edge_floats(rng)
    for i in range(0, len(floats), 7):
        xs = floats[i : i + 7]
        assert number_list_text(xs) == dumps(xs)
        d = {f"k{j}": v for j, v in enumerate(xs)}
        texts = number_dict_texts(d)
        assert texts is None or texts == (dumps(d), config_key(d))
    assert number_list_text([2**70, 1.5, True, None]) == dumps([2**70, 1.5, True, None])
    assert number_dict_texts({"a": 2**70}) is None  # beyond 64 bits: json's way
    assert number_dict_texts({"é": 1.0}) is None and number_dict_texts({"a b": 1.0}) is None
    assert number_dict_texts({"b": 0.5, "a": 3}) == ('{"a": 3, "b": 0.5}', '{"a":3,"b":0.5}')
    for bad in (float("nan"), float("inf")):  # refused as json refuses them, never written as null
        assert number_dict_texts({"a": bad}) is None
        try:
            number_list_text([bad])
        except ValueError:
            pass
        else:
            raise AssertionError("a non-finite value was written")
