"""Optimizers on the unit cube, and the registry that names them."""

from .base import (
    Candidate,
    Optimizer,
    OptimizerError,
    Result,
    available_optimizers,
    get_optimizer,
    make_optimizer,
    register_optimizer,
    seed_sequence,
)

__all__ = [
    "Candidate",
    "Optimizer",
    "OptimizerError",
    "Result",
    "available_optimizers",
    "get_optimizer",
    "make_optimizer",
    "register_optimizer",
    "seed_sequence",
]
