"""ForestsNet and build_model: descriptors, classifier, twin, config errors."""

from __future__ import annotations

import importlib.util

import pytest
import torch

from vprsearch.vpr import build_model
from vprsearch.vpr.binarizers.activation import ReluActivation
from vprsearch.vpr.binarizers.weight import IdentityWeight
from vprsearch.vpr.build import config_keys, full_precision_twin_config
from vprsearch.vpr.forestsnet import FORESTSNET_DEFAULTS, ForestsNet
from vprsearch.vpr.layers import BinaryConv2d

TINY = {"depth": 18, "width": 4, "stem": "small", "image_size": [16, 16], "descriptor_dim": 32, "mixer_layers": 1}


def test_descriptor_and_classifier() -> None:
    torch.manual_seed(0)
    m = build_model("forestsnet", TINY, num_places=7)
    d = m(torch.randn(3, 3, 16, 16))
    assert d.shape == (3, 32)
    torch.testing.assert_close(d.norm(dim=1), torch.ones(3))
    assert m.classifier(d).shape == (3, 7)
    assert build_model("forestsnet", TINY, num_places=None).classifier is None


def test_defaults_are_the_documented_ones() -> None:
    assert FORESTSNET_DEFAULTS == {
        "depth": 18,
        "width": 64,
        "stem": "imagenet",
        "out_stage": 4,
        "block": "bireal",
        "stage1_stride": 1,
        "branch_gamma": 0.1,
        "activation_binarizer": "leaky_sign",
        "weight_binarizer": "dorefa",
        "weight_bits": 1,
        "activation_bits": 1,
        "aggregator": "mixer_forests",
        "mixer_layers": 4,
        "descriptor_dim": 1024,
        "out_rows": 4,
        "mixer_layernorm": True,
        "image_size": [224, 224],
    }
    m = build_model("forestsnet", {}, None)
    assert m.descriptor_dim == 1024 and len(m.aggregator.mix) == 4
    conv = m.backbone.layer1[0].conv1
    assert conv.act.name == "leaky_sign" and conv.wbin.name == "dorefa" and conv.weight_precision == 1


def _is_twin(m: torch.nn.Module) -> bool:
    convs = [c for c in m.modules() if isinstance(c, BinaryConv2d)]
    return all(isinstance(c.act, ReluActivation) and isinstance(c.wbin, IdentityWeight) for c in convs)


def test_full_precision_twin() -> None:
    twin_cfg = full_precision_twin_config("forestsnet", TINY)
    assert twin_cfg["activation_binarizer"] == "none" and twin_cfg["weight_binarizer"] == "none"
    assert TINY.get("activation_binarizer") is None  # input not modified
    assert _is_twin(build_model("forestsnet", twin_cfg, None))
    assert _is_twin(ForestsNet(18, 4, "small", image_size=(16, 16), binary=False))
    assert not _is_twin(build_model("forestsnet", TINY, None))


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ValueError, match=r"\['lr'\].*allowed.*descriptor_dim"):
        build_model("forestsnet", {**TINY, "lr": 1e-3}, None)
    with pytest.raises(ValueError, match="allowed"):
        build_model("resnet", {}, None)
    with pytest.raises(ValueError, match="multiple of out_rows"):
        build_model("forestsnet", {**TINY, "descriptor_dim": 30}, None)
    with pytest.raises(ValueError, match="image_size"):
        build_model("forestsnet", {**TINY, "image_size": [16]}, None)
    with pytest.raises(ValueError, match="expects images"):
        build_model("forestsnet", TINY, None)(torch.randn(2, 1, 16, 16))


def test_trains_one_step_and_changes_descriptor() -> None:
    torch.manual_seed(0)
    m = build_model("forestsnet", TINY, num_places=4)
    x, y = torch.randn(8, 3, 16, 16), torch.arange(8) % 4
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    losses = []
    for _ in range(5):
        loss = torch.nn.functional.cross_entropy(m.classifier(m(x)) * 10, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]


@pytest.mark.skipif(importlib.util.find_spec("vprsearch.vpr.capsnet") is None, reason="capsnet not written yet")
def test_capsnet_builds_lazily() -> None:
    keys = config_keys("capsnet")
    assert "descriptor_dim" in keys and "num_places" not in keys
    with pytest.raises(ValueError, match="allowed"):
        build_model("capsnet", {"not_a_key": 1}, None)


def test_numpy_config_values_are_accepted() -> None:
    import numpy as np

    cfg = {**TINY, "depth": np.int64(18), "width": np.int64(4), "mixer_layers": np.int32(1)}
    m = build_model("forestsnet", cfg, None)
    assert m.vprsearch_spec["config"]["depth"] == 18 and type(m.vprsearch_spec["config"]["depth"]) is int
    assert m(torch.randn(1, 3, 16, 16)).shape == (1, 32)
