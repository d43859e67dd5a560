"""The splits a trial's data comes in: a retrieval problem, a training set and the three together.

Plain dataclasses of uint8 image tensors [N, 3, H, W], below the loader that fills them and the
batches and normalisation that read them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

__all__ = ["EvalSet", "TrainSet", "VPRData"]


@dataclass
class EvalSet:
    """One retrieval problem: database / query images uint8 [N, 3, H, W], positives per query.

    ``query_conditions`` (extra, may be None) names each query's condition so recall can
    be reported per condition.
    """

    database: torch.Tensor
    queries: torch.Tensor
    positives: list[np.ndarray]
    database_names: list[str]
    query_names: list[str]
    query_conditions: list[str] | None = None


@dataclass
class TrainSet:
    """Training images uint8 [N, 3, H, W] and place labels int64 [N] in 0..num_places-1.

    ``positions`` (int64 [N] or None): route position of each image (sequence data), so
    that metric-learning batches can take neighbouring frames as positives and never use
    frames within ``tolerance`` of each other as negatives (``vpr.losses.pair_masks``).
    """

    images: torch.Tensor
    labels: torch.Tensor
    num_places: int
    positions: torch.Tensor | None = None
    tolerance: int = 0


@dataclass
class VPRData:
    train: TrainSet
    val: EvalSet
    test: EvalSet
    fingerprint: str
    info: dict = field(default_factory=dict)
