"""vprsearch: hyperparameter search for visual place recognition models.

The public API::

    import vprsearch
    space = vprsearch.Space.from_yaml("search_spaces/forestsnet.yaml")
    study = vprsearch.Study(space, optimizer="roa", budget=40, seed=0, workers=2,
                            executor="process", run_dir="runs/my-run")
    best = study.run()

    @vprsearch.register_optimizer("my-de")
    class MyDE(vprsearch.Optimizer): ...

Heavy parts (torch models, data) are imported only when used.
"""
from __future__ import annotations

from typing import Any

from .optimizers.base import (Candidate, Optimizer, OptimizerError, Result, available_optimizers,
                              get_optimizer, make_optimizer, register_optimizer)
from .space import Space, SpaceError
from .study import Study, StudyError, Trial, TrialFailed

__version__ = "0.1.0"

__all__ = ["Space", "SpaceError", "Study", "StudyError", "Trial", "TrialFailed", "Optimizer",
           "OptimizerError", "Candidate", "Result", "register_optimizer", "get_optimizer",
           "make_optimizer", "available_optimizers", "load_model", "__version__"]


def load_model(path: str) -> Any:
    """Load a deployed model file written by ``vprsearch export`` (see ``vprsearch.deploy``)."""
    from .deploy import load_model as _load

    return _load(path)
