"""Build a descriptor model by name from a config dict.

``build_model("forestsnet", config, num_places)`` — config keys and defaults
(``vprsearch.vpr.forestsnet.FORESTSNET_DEFAULTS``):

    depth 18 | 34 | 50            width 64 (first-stage channels)
    stem "imagenet" | "small"     out_stage 4 (3 or 4)
    block "bireal" | "paper" | "reactnet"   (binary block layout, see resnet.py:
                                  paper = BN -> A -> binary conv, ForestsNet §3.1;
                                  bireal = A -> binary conv -> BN + real shortcut per
                                  conv; reactnet = bireal + RSign + RPReLU)
    stage1_stride 1 | 2           (stride of layer1; 2 with stem "small" and out_stage 3
                                  gives stride 8: 4x8 maps from 32x64, 8x8 from 64x64)
    branch_gamma 0.1              (bireal / reactnet: initial scale of each binary branch's
                                  closing BatchNorm; small values start from the FP skeleton)
    activation_binarizer "leaky_sign"  (ste_sign, approx_sign, dorefa, leaky_tanh,
                                        leaky_sign, leaky_sign_eq3, none)
    weight_binarizer "dorefa"     (ste_sign, magnitude_aware_sign, dorefa, none)
    weight_bits 1, activation_bits 1   (used by the dorefa binarizers only)
    aggregator "mixer_forests"    (avg, gem, cosplace, mixer_forests)
    mixer_layers 4, descriptor_dim 1024, out_rows 4, mixer_layernorm True
    image_size [224, 224]         (training size; mixer_forests' weights depend on it)

``build_model("capsnet", config, num_places)``: the keys are the parameters of
``vprsearch.vpr.capsnet.CapsNetDescriptor`` (other than ``num_places``), with its
defaults (``block`` included); imported lazily.

Both models have ``aggregated_shape_at((H, W)) -> (C, h, w)``: the feature map
their aggregator sees for (H, W) input (ForestsNet: the map into Mixer Forests /
GeM / ...; CapsNet: the primary-conv map before its pooling to the capsule grid).
ForestsNet also has the attribute ``aggregated_shape`` at its ``image_size``.

Unknown keys raise ValueError listing the allowed ones (``config_keys(name)``).

Every model, the two built-in ones included, is built through the model registry
(``register_model(name, builder, config_keys=...)``, :mod:`vprsearch.registry.models`):
``builder(num_places=..., **config)`` returns the module, with the same ``forward`` and
``aggregated_shape_at``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from torch import nn

from ..registry.models import model_entry, resolve

__all__ = ["build_model", "config_keys", "full_precision_twin_config"]


def config_keys(name: str) -> dict[str, Any]:
    """Allowed config keys of model ``name`` with their defaults (None: required)."""
    keys = model_entry(name).config_keys  # ValueError listing the known models if unknown
    if isinstance(keys, str):
        keys = resolve(keys)
    if callable(keys):
        keys = keys()
    return dict(keys or {})


def _plain(value: Any) -> Any:
    """numpy scalars (as a search space may decode them) -> Python scalars; lists kept."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _check_keys(name: str, config: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(config, dict):
        raise ValueError(f"config for model {name!r} must be a dict, got {type(config).__name__}")
    allowed = config_keys(name)
    unknown = sorted(set(config) - set(allowed))
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown} for model {name!r}; allowed: {sorted(allowed)}")
    return allowed


def build_model(name: str, config: dict[str, Any], num_places: int | None = None) -> nn.Module:
    """A descriptor model: ``forward(x [B,3,H,W] float) -> [B, D]`` (L2), ``.classifier``."""
    _check_keys(name, config)
    config = {k: _plain(v) for k, v in config.items()}
    builder = model_entry(name).builder
    if builder is None:
        raise ValueError(f"model {name!r} is registered without a builder")
    model: nn.Module = resolve(builder)(num_places=num_places, **config)
    # what ``size.save_packed`` records so ``load_packed`` can rebuild the model
    model.vprsearch_spec = {"model": name, "config": dict(config)}
    return model


def full_precision_twin_config(name: str, config: dict[str, Any]) -> dict[str, Any]:
    """``config`` with both binarizers set to "none" (ReLU activations, float weights)."""
    allowed = _check_keys(name, config)
    twin = dict(config)
    for key in ("activation_binarizer", "weight_binarizer"):
        if key in allowed:
            twin[key] = "none"
    if "binary" in allowed:
        twin["binary"] = False
    return twin
