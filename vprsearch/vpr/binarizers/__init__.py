"""Activation and weight binarizers (quantizers) with straight-through gradients.

Every binarizer is an ``nn.Module`` wrapping a ``torch.autograd.Function`` whose
docstring gives the forward and the backward formula and the source. Each module
has a ``precision`` attribute (bits per value at deployment) and a ``name``.

Sign maps 0 to +1 (``torch.sign(0)`` is 0, which is not a binary value), see
``sign_pm1``.

Activation binarizers also carry ``pad_value``: the value a binary conv pads its
binarized input with (+1, a legal level of every binarizer here, so the conv stays
XNOR/popcount-deployable; 0 for the full-precision ``none``).

Weight binarizers carry ``scale_kind`` ("none", "layer" or "channel": how many
32-bit scales the deployed layer stores) and ``encode``/``decode``: ``encode(w)``
gives the integer codes and 32-bit scales written to a packed file, and
``decode(codes, scales)`` rebuilds the binarized weight bit for bit (the forward
pass computes it with the same float32 operations).

Lookup by name: ``get_activation_binarizer(name, bits=1)``,
``get_weight_binarizer(name, bits=1)``.

The activation binarizers live in ``activation``, the weight binarizers in ``weight``,
their shared straight-through pieces in ``ste``; the lookups and base classes are named here.
"""

from __future__ import annotations

from .activation import ACTIVATION_BINARIZERS, ActivationBinarizer, get_activation_binarizer
from .weight import WEIGHT_BINARIZERS, WeightBinarizer, get_weight_binarizer

__all__ = [
    "ACTIVATION_BINARIZERS",
    "ActivationBinarizer",
    "get_activation_binarizer",
    "WEIGHT_BINARIZERS",
    "WeightBinarizer",
    "get_weight_binarizer",
]
