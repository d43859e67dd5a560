"""Training one descriptor model: the loop (``loop``), its recipe (optimizer, schedule,
losses: ``recipe``) and what it leaves behind (``state``)."""

from __future__ import annotations

from .loop import TrainingDiverged, train_model
from .state import TrainStats

__all__ = ["TrainingDiverged", "train_model", "TrainStats"]
