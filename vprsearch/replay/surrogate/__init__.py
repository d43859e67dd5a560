"""A continuous benchmark fitted to real trials: the rows (``data``), the two models
(``models``), the fit (``fit``), the file (``file``) and optimizers run on it (``replay``)."""

from __future__ import annotations

from .fit import Surrogate, build_surrogate, load_surrogate
from .replay import simulate_surrogate, surrogate_objective

__all__ = ["Surrogate", "build_surrogate", "load_surrogate", "simulate_surrogate", "surrogate_objective"]
