"""Search spaces: encode/decode, grid levels, fingerprints, and every bad file."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from vprsearch.space.core import Space
from vprsearch.space.file import SpaceError
from vprsearch.space.params import CategoricalParam, FloatParam, IntParam

GOOD = """
name: demo
objective: {model: forestsnet, score: bcr, direction: maximize}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 3}
reference: {keys: [depth], lr: 1.0e-3, batch_size: 32}
params:
  lr:             {type: float, low: 1.0e-5, high: 1.0e-2, log: true}
  batch_size:     {type: int, low: 8, high: 128, log: true}
  depth:          {type: categorical, choices: [18, 34, 50]}
  mixer_layers:   {type: int, low: 1, high: 8}
  width:          {type: int, low: 16, high: 64, step: 16}
  dropout:        {type: float, low: 0.0, high: 0.5}
  code:           {type: categorical, choices: [float, sign, true]}
grid: {points: 3}
"""


def write(tmp_path, text: str, name: str = "space.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_good_file_loads(tmp_path):
    s = Space.from_yaml(write(tmp_path, GOOD))
    assert s.name == "demo" and s.dim == 7
    assert s.names == ["lr", "batch_size", "depth", "mixer_layers", "width", "dropout", "code"]
    assert s.fixed == {"image_size": [64, 64], "epochs": 3}
    assert s.objective["direction"] == "maximize" and s.objective["tiebreak"] == "recall@1"
    assert s.reference["keys"] == ["depth"]
    assert s.config({"lr": 0.1})["epochs"] == 3


def test_float_linear_and_log_decode():
    p = FloatParam("a", 2.0, 6.0)
    assert p.decode(0.0) == 2.0 and p.decode(1.0) == 6.0 and p.decode(0.25) == 3.0
    q = FloatParam("lr", 1e-5, 1e-1, log=True)
    assert q.decode(0.5) == pytest.approx(1e-3, rel=1e-11)
    assert q.decode(0.25) == pytest.approx(1e-4, rel=1e-11)


def test_int_bins_have_equal_width():
    p = IntParam("n", 1, 4)
    # four values, each owns a quarter of [0, 1]
    us = np.linspace(0, 1, 4001)
    counts = np.bincount([p.decode(u) - 1 for u in us], minlength=4)
    assert counts.min() >= 999 and counts.max() <= 1001
    assert [p.decode(u) for u in (0.0, 0.2499, 0.25, 0.74, 0.75, 1.0)] == [1, 1, 2, 3, 4, 4]


def test_int_step_and_log_reach_every_value():
    step = IntParam("w", 16, 64, step=16)
    assert sorted({step.decode(u) for u in np.linspace(0, 1, 1000)}) == [16, 32, 48, 64]
    log = IntParam("b", 8, 128, log=True)
    assert {log.decode(u) for u in np.linspace(0, 1, 20001)} == set(range(8, 129))


def test_categorical_bins():
    c = CategoricalParam("d", (18, 34, 50))
    assert [c.decode(u) for u in (0.0, 0.333, 0.334, 0.666, 0.667, 1.0)] == [18, 18, 34, 34, 50, 50]
    assert c.encode(34) == pytest.approx(0.5)


def test_round_trip_exact_on_decoded_values(tmp_path):
    s = Space.from_yaml(write(tmp_path, GOOD))
    rng = np.random.default_rng(0)
    for _ in range(500):
        v = s.decode(rng.random(s.dim))
        assert s.decode(s.encode(v)) == v
        x = s.encode(v)
        assert np.all((0 <= x) & (x <= 1))


def test_categorical_keeps_bool_apart_from_int():
    c = CategoricalParam("c", (1, True, "1"))
    assert c.index(True) == 1 and c.index(1) == 0 and c.index("1") == 2


def test_grid_levels(tmp_path):
    s = Space.from_yaml(write(tmp_path, GOOD))
    levels = dict(zip(s.names, s.grid_levels()))
    assert levels["lr"] == pytest.approx([1e-5, 10**-3.5, 1e-2], rel=1e-11)
    assert levels["depth"] == [18, 34, 50]
    assert levels["mixer_layers"] == [1, 4, 8] or levels["mixer_layers"] == [1, 5, 8]
    assert levels["dropout"] == [0.0, 0.25, 0.5]
    assert levels["width"] == [16, 32, 64] or levels["width"] == [16, 48, 64]
    assert s.grid_size == 3**7
    # every level decodes back to itself through the cube
    for p, lv in zip(s.params, s.grid_levels()):
        for v in lv:
            assert p.decode(p.encode(v)) == v


def test_grid_thinning_is_even():
    p = IntParam("L", 1, 9)
    assert p.grid(5) == [1, 3, 5, 7, 9]
    c = CategoricalParam("d", (256, 512, 1024, 2048, 4096))
    assert c.grid(3) == [256, 1024, 4096]
    assert c.grid(10) == [256, 512, 1024, 2048, 4096]


def test_size_expands_vector_params():
    s = Space.from_dict(
        {
            "name": "f",
            "objective": {"model": "capsnet", "score": "recall@1"},
            "params": {"x": {"type": "float", "low": -1, "high": 1, "size": 3}},
        }
    )
    assert s.names == ["x0", "x1", "x2"]


def test_fingerprint_stable_and_sensitive(tmp_path):
    a = Space.from_yaml(write(tmp_path, GOOD, "a.yaml"))
    b = Space.from_yaml(write(tmp_path, GOOD.replace("name: demo", "name: demo\ndescription: hi"), "b.yaml"))
    c = Space.from_yaml(write(tmp_path, GOOD.replace("high: 8}", "high: 9}"), "c.yaml"))
    assert a.fingerprint() == b.fingerprint()  # description does not change trials
    assert a.fingerprint() != c.fingerprint()
    assert len(a.fingerprint()) == 16
    # re-loading the resolved space gives the same fingerprint
    d = Space.from_yaml(write(tmp_path, a.to_yaml(), "d.yaml"))
    assert d.fingerprint() == a.fingerprint()
    diff = a.differences(c)
    assert diff == ["params.mixer_layers.high: 8 -> 9"]


def test_encode_rejects_out_of_range(tmp_path):
    s = Space.from_yaml(write(tmp_path, GOOD))
    v = s.decode(np.full(s.dim, 0.5))
    v["depth"] = 19
    with pytest.raises(ValueError, match="depth=19"):
        s.encode(v)


BASE_OBJ = "objective: {model: forestsnet, score: bcr}\n"
BAD_FILES = [
    # (file text, expected key path in message, expected phrase)
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 2, scale: log}\n",
        "params.lr.scale",
        "unknown key; allowed keys are ['type', 'low', 'high', 'log', 'size']",
    ),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 2}\nbudget: 3\n",
        "budget",
        "unknown key; allowed keys are ['name'",
    ),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 2, high: 1}\n",
        "params.lr.low",
        "low must be < high, got low=2 high=1",
    ),
    (BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 1}\n", "params.lr.low", "low must be < high"),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 0, high: 1, log: true}\n",
        "params.lr.low",
        "log: true needs low > 0, got 0",
    ),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: abc, high: 1}\n",
        "params.lr.low",
        "must be a finite number, got 'abc'",
    ),
    (BASE_OBJ + "params:\n  n: {type: int, low: 1.5, high: 4}\n", "params.n.low", "must be an integer, got 1.5"),
    (
        BASE_OBJ + "params:\n  n: {type: int, low: 0, high: 10, step: 3}\n",
        "params.n.step",
        "step 3 does not divide the range high - low = 10",
    ),
    (BASE_OBJ + "params:\n  d: {type: categorical, choices: []}\n", "params.d.choices", "must be a non-empty list"),
    (
        BASE_OBJ + "params:\n  d: {type: categorical, choices: [18, 34, 18]}\n",
        "params.d.choices",
        "duplicate choice 18",
    ),
    (
        BASE_OBJ + "params:\n  d: {type: categorical, choices: [18, [1, 2]]}\n",
        "params.d.choices[1]",
        "must be a number, string or boolean",
    ),
    (
        BASE_OBJ + "params:\n  d: {type: choice, choices: [1]}\n",
        "params.d.type",
        "must be one of ['float', 'int', 'categorical'], got 'choice'",
    ),
    (BASE_OBJ + "fixed: {epochs: 3}\n", "params", "missing: a space needs a 'params' block"),
    (
        "objective: {model: vit, score: bcr}\nparams:\n  lr: {type: float, low: 1, high: 2}\n",
        "objective.model",
        "unknown model 'vit'; allowed: ['forestsnet', 'capsnet']",
    ),
    (
        "objective: {model: forestsnet, score: accuracy}\nparams:\n  lr: {type: float, low: 1, high: 2}\n",
        "objective.score",
        "unknown score 'accuracy'; allowed: ['bcr'",
    ),
    (
        "objective: {model: forestsnet, direction: up}\nparams:\n  lr: {type: float, low: 1, high: 2}\n",
        "objective.direction",
        "must be one of ['minimize', 'maximize'], got 'up'",
    ),
    ("params:\n  lr: {type: float, low: 1, high: 2}\n", "objective", "missing: give {model: forestsnet|capsnet"),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 2}\ngrid: {points: 0}\n",
        "grid.points",
        "must be an integer >= 1, got 0",
    ),
    (BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 2}\nfixed: {lr: 3}\n", "fixed.lr", "is also in params"),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 2}\nreference: {keys: [depth]}\n",
        "reference.keys",
        "'depth' is neither a param nor a fixed setting",
    ),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 2}\ndata: {path: /x, format: kitti}\n",
        "data.format",
        "must be one of ['sequence', 'vprbench', 'utm', 'places']",
    ),
    (
        BASE_OBJ + "params:\n  lr: {type: float, low: 1, high: 2, log: yes please}\n",
        "params.lr.log",
        "must be true or false",
    ),
    (
        BASE_OBJ + "params:\n  n: {type: int, low: 1, high: 64, log: true, step: 3}\n",
        "params.n.step",
        "log: true and step are exclusive",
    ),
    (BASE_OBJ + "params: [lr, batch_size]\n", "params", "must be a non-empty mapping"),
    (
        BASE_OBJ + "params:\n  lr: {type: float, high: 2}\n",
        "params.lr.low",
        "missing (a numeric parameter needs low and high)",
    ),
    # issue 12: the BCR floor and the twin's recipe
    (
        "objective: {model: forestsnet, score: bcr, bcr_floor: eps}\nparams:\n  lr: {type: float, low: 1, high: 2}\n",
        "objective.bcr_floor",
        "unknown floor 'eps'; allowed: ['noise', 'resolution', 'paper']",
    ),
    (
        "objective: {function: sphere, bcr_floor: noise}\nparams:\n  x: {type: float, low: -1, high: 1}\n",
        "objective.bcr_floor",
        "only for model objectives",
    ),
    (
        BASE_OBJ + "params:\n  depth: {type: categorical, choices: [18]}\nreference: {keys: [depth], mode: tuned}\n",
        "reference.mode",
        "unknown mode 'tuned'; allowed: ['sweep', 'same_as_trial', 'fixed']",
    ),
    (
        BASE_OBJ + "params:\n  depth: {type: categorical, choices: [18]}\nreference: {mode: [sweep]}\n",
        "reference.mode",
        "unknown mode ['sweep']",
    ),
    (
        BASE_OBJ + "params:\n  depth: {type: categorical, choices: [18]}\nreference: {lrs: 0.001}\n",
        "reference.lrs",
        "must be a non-empty list of learning rates > 0, got 0.001",
    ),
    (
        BASE_OBJ + "params:\n  depth: {type: categorical, choices: [18]}\nreference: {lrs: [1.0e-3, -1]}\n",
        "reference.lrs",
        "must be a non-empty list of learning rates > 0",
    ),
    (
        BASE_OBJ + "params:\n  depth: {type: categorical, choices: [18]}\nreference: {lrs: []}\n",
        "reference.lrs",
        "must be a non-empty list",
    ),
    (
        BASE_OBJ + "params:\n  depth: {type: categorical, choices: [18]}\nreference: {lrs: [1.0e-3, 1.0e-3]}\n",
        "reference.lrs",
        "lists a learning rate twice",
    ),
    (
        BASE_OBJ + "params:\n  depth: {type: categorical, choices: [18]}\nreference: {mode: fixed, lrs: [1.0e-3]}\n",
        "reference.lrs",
        "not of mode 'fixed'",
    ),
    ("- just\n- a list\n", "", "a space is a mapping"),
    ("objective: {model: forestsnet\nparams: {}\n", "", "not valid YAML at line"),
]


@pytest.mark.parametrize("text,key,phrase", BAD_FILES, ids=[b[1] or "top" for b in BAD_FILES])
def test_bad_file_message_names_file_key_and_allowed(tmp_path, text, key, phrase):
    path = write(tmp_path, text, "bad.yaml")
    with pytest.raises(SpaceError) as info:
        Space.from_yaml(path)
    msg = str(info.value)
    assert msg.startswith(str(path) + ": ")
    if key:
        assert f": {key}: " in msg
    assert phrase in msg
    assert info.value.key == key


def test_missing_file_is_a_space_error(tmp_path):
    with pytest.raises(SpaceError, match="no such file"):
        Space.from_yaml(tmp_path / "nope.yaml")


def test_yaml_is_loaded_safely(tmp_path):
    path = write(tmp_path, "!!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(SpaceError, match="not valid YAML"):
        Space.from_yaml(path)


def test_log_int_encode_centres_bins():
    p = IntParam("b", 8, 128, log=True)
    for v in (8, 9, 64, 127, 128):
        u = p.encode(v)
        assert 0 <= u <= 1 and p.decode(u) == v
    assert not math.isclose(p.encode(8), p.encode(9))


def test_bcr_floor_and_reference_mode_accepted_without_changing_old_fingerprints(tmp_path):
    """Valid values load as given; leaving them out writes no default (old fingerprints hold)."""
    old = Space.from_yaml(write(tmp_path, GOOD))
    assert "bcr_floor" not in old.objective and "mode" not in old.reference
    for floor in ("noise", "resolution", "paper"):
        s = Space.from_yaml(
            write(tmp_path, GOOD.replace("direction: maximize}", f"direction: maximize, bcr_floor: {floor}}}"))
        )
        assert s.objective["bcr_floor"] == floor and s.fingerprint() != old.fingerprint()
    for ref in (
        "{keys: [depth], mode: sweep, lrs: [1.0e-3, 3.0e-3, 1.0e-2]}",
        "{keys: [depth], mode: same_as_trial}",
        "{keys: [depth], mode: fixed, lr: 1.0e-3}",
        "{keys: [depth], lrs: [3.0e-3]}",
    ):
        s = Space.from_yaml(write(tmp_path, GOOD.replace("{keys: [depth], lr: 1.0e-3, batch_size: 32}", ref)))
        assert Space.from_dict(s.to_dict()).fingerprint() == s.fingerprint()  # round trip
