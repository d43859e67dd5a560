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

The activation binarizers live in :mod:`vprsearch.vpr.activation_binarizers`, the weight
binarizers in :mod:`vprsearch.vpr.weight_binarizers`, their shared straight-through
pieces in :mod:`vprsearch.vpr.ste`; every name is re-exported here.
"""

from __future__ import annotations

from .activation_binarizers import (  # noqa: F401 - every class re-exported, for older callers
    ACTIVATION_BINARIZERS,
    ActivationBinarizer,
    ApproxSign,
    ApproxSignFn,
    DorefaActFn,
    DorefaActivation,
    LeakySign,
    LeakySignEq3,
    LeakySignEq3Fn,
    LeakySignFn,
    LeakyTanh,
    LeakyTanhFn,
    PReluActivation,
    ReluActivation,
    RSign,
    SteSign,
    get_activation_binarizer,
)
from .ste import SteSignFn, sign_pm1  # noqa: F401 - SteSignFn re-exported, for older callers
from .weight_binarizers import (  # noqa: F401 - every class re-exported, for older callers
    WEIGHT_BINARIZERS,
    DorefaWeight,
    IdentityWeight,
    MagnitudeAwareSign,
    RoundSteFn,
    ScaledSignFn,
    SteSignWeight,
    WeightBinarizer,
    get_weight_binarizer,
)

__all__ = [
    "sign_pm1",
    "ActivationBinarizer",
    "PReluActivation",
    "RSign",
    "WeightBinarizer",
    "ACTIVATION_BINARIZERS",
    "WEIGHT_BINARIZERS",
    "get_activation_binarizer",
    "get_weight_binarizer",
]
