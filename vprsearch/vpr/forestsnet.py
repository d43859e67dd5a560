"""ForestsNet = binary ResNet backbone + aggregator (Mixer Forests by default).

ForestsNet §3 (Fig. 2): descriptor = L2(aggregator(BNN(I))); a cosine classifier
over the training places (``classifier``: descriptor -> logits, see heads.py) trains it
and is not part of the deployed model (not counted in its size).
"""

from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from .aggregators import build_aggregator
from .heads import CosineClassifier
from .resnet import BinaryResNet

__all__ = ["FORESTSNET_DEFAULTS", "ForestsNet", "build_forestsnet"]

# the config keys ``build_model("forestsnet", config)`` takes, with their defaults
FORESTSNET_DEFAULTS: dict[str, Any] = {
    "depth": 18,
    "width": 64,
    "stem": "imagenet",
    "out_stage": 4,
    "block": "bireal",  # trains best on Nordland and the synthetic places (README, benchmarks)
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


class ForestsNet(nn.Module):
    """Binary ResNet-18/34/50 + aggregator; ``forward(x [B,3,H,W]) -> [B, D]`` (unit norm).

    ``binary=False`` (or both binarizers "none") is the full-precision twin: ReLU
    activations, float weights, zero padding. ``image_size`` (H, W) is the training
    image size; ``mixer_forests`` needs it because its weights are (h w) x (h w).
    ``classifier`` is a scaled cosine head (``heads.CosineClassifier``), or None.
    ``block`` ("paper" | "bireal" | "reactnet"), ``stage1_stride`` (1 | 2) and
    ``branch_gamma`` (initial scale of each binary branch's BatchNorm): see ``resnet``. ``aggregated_shape`` (C, h, w): the feature map the aggregator sees
    at ``image_size`` (``aggregated_shape_at(hw)`` for another size).
    """

    def __init__(
        self,
        depth: int = 18,
        width: int = 64,
        stem: str = "imagenet",
        activation_binarizer: str = "leaky_sign",
        weight_binarizer: str = "dorefa",
        aggregator: str = "mixer_forests",
        mixer_layers: int = 4,
        descriptor_dim: int = 1024,
        num_places: int | None = None,
        out_stage: int = 4,
        activation_bits: int = 1,
        weight_bits: int = 1,
        out_rows: int = 4,
        mixer_layernorm: bool = True,
        image_size: tuple[int, int] | list[int] = (224, 224),
        binary: bool = True,
        block: str = "paper",
        stage1_stride: int = 1,
        branch_gamma: float = 1.0,
    ) -> None:
        super().__init__()
        if not binary:
            activation_binarizer, weight_binarizer = "none", "none"
        image_size = _check_image_size(image_size)
        self.image_size = image_size
        self.backbone = BinaryResNet(
            depth,
            width,
            stem,
            out_stage,
            activation_binarizer,
            weight_binarizer,
            activation_bits=activation_bits,
            weight_bits=weight_bits,
            block=block,
            stage1_stride=stage1_stride,
            branch_gamma=branch_gamma,
        )
        c, h, w = self.backbone.feature_shape(image_size)
        self.aggregated_shape: tuple[int, int, int] = (c, h, w)
        if h < 1 or w < 1:
            raise ValueError(f"image_size {image_size} is too small for stem {stem!r}, out_stage {out_stage}")
        self.aggregator = build_aggregator(
            aggregator, c, (h, w), descriptor_dim, out_rows, mixer_layers, layernorm=mixer_layernorm
        )
        self.descriptor_dim: int = self.aggregator.out_dim
        if num_places is not None and (not isinstance(num_places, int) or num_places < 1):
            raise ValueError(f"num_places must be a positive int or None, got {num_places!r}")
        self.classifier: nn.Module | None = (
            None if num_places is None else CosineClassifier(self.descriptor_dim, num_places)
        )

    def aggregated_shape_at(self, image_size: tuple[int, int]) -> tuple[int, int, int]:
        """(C, h, w) of the map reaching the aggregator for (H, W) input."""
        return self.backbone.feature_shape(_check_image_size(image_size))

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f"ForestsNet expects images [B, 3, H, W], got shape {tuple(x.shape)}")
        return self.aggregator(self.backbone(x))  # [B, D], unit norm


def _check_image_size(image_size: tuple[int, int] | list[int]) -> tuple[int, int]:
    if isinstance(image_size, int):
        image_size = (image_size, image_size)
    try:
        h, w = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be [H, W] (two ints), got {image_size!r}") from None
    if h < 1 or w < 1:
        raise ValueError(f"image_size must be positive, got {image_size!r}")
    return h, w


def build_forestsnet(num_places: int | None = None, **config: Any) -> ForestsNet:
    """ForestsNet from a config of :data:`FORESTSNET_DEFAULTS` keys, the defaults filled in
    (the model registry's builder, :mod:`vprsearch.registry.models`)."""
    return ForestsNet(num_places=num_places, **{**FORESTSNET_DEFAULTS, **config})
