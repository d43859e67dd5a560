"""Multi-fidelity schedulers with epochs as the fidelity: the ``fidelity:`` block (``spec``), what
every scheduler shares (``base``), SHA/Hyperband (``sync``), ASHA (``asha``) and the factory
(``schedulers``)."""

from __future__ import annotations

from .asha import ASHA
from .base import Scheduler
from .schedulers import make_scheduler
from .spec import SCHEDULERS, FidelityError, FidelitySpec, parse_fidelity
from .sync import Hyperband, SuccessiveHalving

__all__ = [
    "SCHEDULERS",
    "make_scheduler",
    "FidelityError",
    "FidelitySpec",
    "parse_fidelity",
    "Scheduler",
    "Hyperband",
    "SuccessiveHalving",
    "ASHA",
]
