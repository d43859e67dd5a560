"""Data: the embedded synthetic forest places, readers of standard VPR layouts, tensors and batches."""

from __future__ import annotations

from .formats import DataError
from .loader import EvalSet, TrainBatches, TrainSet, VPRData, load_data, normalise, normalize
from .safe_pickle import UnsafePickleError, load_npy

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
    "normalise",
]
