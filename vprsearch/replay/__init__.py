"""Optimizers replayed against a lookup table instead of training: the table (``table_model``,
``table``, ``build``), the replay (``runner``), its report (``report``), a scheduler's replay
(``fidelity``, ``fidelity_report``) and the continuous surrogate benchmark (``surrogate/``)."""

from __future__ import annotations

from .build import build_table, load_table
from .fidelity import compare_fidelity
from .fidelity_report import fidelity_report
from .report import replay_report
from .runner import run_replay
from .table_model import Table

__all__ = ["Table", "build_table", "load_table", "run_replay", "replay_report", "compare_fidelity", "fidelity_report"]
