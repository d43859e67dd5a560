"""Readers of standard VPR folder layouts: what they share (``base``), ``sequence`` (Nordland
style), ``qdb`` (query/database sets) and the table of readers (``readers.READERS``)."""

from __future__ import annotations

from .base import DataError, EvalArrays, TrainArrays
from .readers import READERS

__all__ = ["DataError", "EvalArrays", "TrainArrays", "READERS"]
