"""Data: the embedded synthetic forest places, readers of standard VPR layouts, tensors and batches."""

from __future__ import annotations

from .batches import TrainBatches
from .formats.base import DataError
from .loader import load_data
from .norm import normalize
from .safe_pickle import UnsafePickleError, load_npy
from .sets import EvalSet, TrainSet, VPRData

__all__ = [
    "DataError",
    "EvalSet",
    "TrainBatches",
    "TrainSet",
    "UnsafePickleError",
    "VPRData",
    "load_data",
    "load_npy",
    "normalize",
]
