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
