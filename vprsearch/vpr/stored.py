"""The tensors a deployed descriptor model stores, each with its precision.

Shared by the size (:mod:`vprsearch.vpr.size`, Larq's rule) and the packed file
(:mod:`vprsearch.vpr.packed`), so that what is counted is what is written: a binarized
weight as its k-bit codes (and its scales), BatchNorm folded into 2 numbers per channel
(a = gamma/sqrt(var+eps), b = beta - mean a), every other parameter and persistent float
buffer at 32 bits; the training-only ``classifier`` left out.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .binarizers.activation import ActivationBinarizer
from .layers import BinaryConv2d, FoldedBatchNorm2d

__all__ = ["GROUPS"]

GROUPS = ("stem", "binary convs", "full-precision downsampling", "batchnorm", "aggregator", "other")
_BN_TYPES = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)


@dataclass
class _Entry:
    """One stored tensor of the deployed model."""

    name: str  # key in the file, e.g. "backbone.layer1.0.conv1.weight"
    group: str
    kind: str  # "f32" | "codes"
    bits: int  # bits per value
    value: Tensor  # f32 values, or uint8 codes


def _group(name: str, module: nn.Module | None = None) -> str:
    """Size-table group of module ``name``: learnable activation numbers of a binary
    conv (RSign thresholds, the reactnet twin's PReLU slopes) count with the binary
    convs; RPReLU (3 numbers per channel) is "other"."""
    if isinstance(module, ActivationBinarizer):
        return "binary convs"
    if "downsample" in name:
        return "full-precision downsampling"
    if name.split(".")[0] == "aggregator":
        return "aggregator"
    if name in ("conv1", "backbone.conv1"):
        return "stem"
    return "other"


def _is_classifier(name: str) -> bool:
    return name.split(".")[0] == "classifier"


def _entries(model: nn.Module) -> Iterator[_Entry]:
    """Every tensor the deployed model stores, with its precision (shared by size and file)."""
    for mname, m in model.named_modules():
        if _is_classifier(mname):
            continue
        pre = f"{mname}." if mname else ""
        if isinstance(m, BinaryConv2d):
            if m.is_binary:
                codes, scales = m.packed_codes()
                yield _Entry(pre + "weight", "binary convs", "codes", m.weight_precision, codes)
                if scales is not None:
                    yield _Entry(pre + "weight_scale", "binary convs", "f32", 32, scales)
            else:
                yield _Entry(pre + "weight", "binary convs", "f32", 32, m.weight.detach())
            continue
        if isinstance(m, _BN_TYPES):
            a, b = _fold(m)
            yield _Entry(pre + "folded_a", "batchnorm", "f32", 32, a)
            yield _Entry(pre + "folded_b", "batchnorm", "f32", 32, b)
            continue
        # every other parameter at 32 bits: stem, FP downsample convs, RSign thresholds,
        # (R)PReLU slopes and shifts, the aggregator, ...
        for pname, p in m.named_parameters(recurse=False):
            yield _Entry(pre + pname, _group(mname, m), "f32", 32, p.detach())
        for bname, buf in m.named_buffers(recurse=False):
            if buf.is_floating_point() and bname in m.state_dict():  # persistent float buffers
                yield _Entry(pre + bname, _group(mname, m), "f32", 32, buf.detach())


def _fold(bn: nn.Module) -> tuple[Tensor, Tensor]:
    if isinstance(bn, FoldedBatchNorm2d):
        a, b = bn.folded()
        return a.detach(), b.detach()
    with torch.no_grad():
        a = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
        return a, bn.bias - bn.running_mean * a
