"""Which optimizer wins on one space: the runs (``data``), the figures (``stats``), the Bayesian
tests (``bayes``), the written report (``report``) and the comparison (``runner``)."""

from __future__ import annotations

from .data import RunData, load_runs
from .runner import compare_main, compare_runs

__all__ = ["RunData", "load_runs", "compare_main", "compare_runs"]
