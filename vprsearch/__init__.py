"""vprsearch: hyperparameter search for visual place recognition models.

The public API::

    import vprsearch
    space = vprsearch.Space.from_yaml("search_spaces/forestsnet.yaml")
    study = vprsearch.Study(space, optimizer="roa", budget=40, seed=0, workers=2,
                            executor="process", run_dir="runs/my-run")
    best = study.run()

    @vprsearch.register_optimizer("my-de")
    class MyDE(vprsearch.Optimizer): ...

    vprsearch.register_model("tinynet", "my_package.tinynet:TinyNet",
                             config_keys={"width": 32, "descriptor_dim": 256})

Heavy parts (torch models, data) are imported only when used.
"""

from __future__ import annotations

import os
from typing import Any

# Trials share small machines with other work (and with each other): OpenMP's default
# busy-waiting makes a 2-thread torch step ~6x slower as soon as another process
# competes for a core (measured here: 35 s vs 6 s for the same training). Passive
# waiting costs nothing on an idle machine. Only applies if torch is not loaded yet,
# and never overrides a user's own setting; spawned workers inherit it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from ._version import __version__
from .deploy.records import load_run
from .errors import TrialFailed, VprsearchError
from .optimizers.base import (
    BatchedOptimizer,
    Candidate,
    Optimizer,
    OptimizerError,
    Result,
    available_optimizers,
    get_optimizer,
    make_optimizer,
    register_optimizer,
)
from .optimizers.options import Option
from .registry.models import register_model
from .registry.objectives import register_objective_kind
from .space.core import Space
from .space.file import SpaceError
from .study.core import Study
from .study.hooks import register_finish_hook
from .study.trial import StudyError, Trial

__all__ = [
    "Space",
    "SpaceError",
    "Study",
    "StudyError",
    "Trial",
    "TrialFailed",
    "Optimizer",
    "OptimizerError",
    "Candidate",
    "Result",
    "register_optimizer",
    "get_optimizer",
    "make_optimizer",
    "available_optimizers",
    "load_model",
    "load_run",
    "VprsearchError",
    "BatchedOptimizer",
    "Option",
    "register_model",
    "register_objective_kind",
    "register_finish_hook",
    "__version__",
]


def _report_run(board: dict, run_dir: Any) -> None:
    """The ``"report"`` finish hook: the run's self-contained ``report.html``."""
    from .report import write_report

    write_report(run_dir, board)


def _plot_run(board: dict, run_dir: Any) -> None:
    """The ``"plot"`` finish hook: the run's figures (matplotlib is imported only here)."""
    from .report.plots import plot_run

    plot_run(board, run_dir)


def _mlflow_run(board: dict, run_dir: Any) -> None:
    """The ``"mlflow"`` finish hook (``--track mlflow``): the run, its trials and best model
    in MLflow (``vprsearch.integrations.mlflow``; mlflow is imported only here)."""
    from .integrations.mlflow import log_run

    log_run(board, run_dir)


# The study draws nothing itself: the analysis side's plots and page are attached here, on top.
register_finish_hook("plot", _plot_run)
register_finish_hook("report", _report_run)
register_finish_hook("mlflow", _mlflow_run)


def load_model(path: str) -> Any:
    """Load a deployed model file written by ``vprsearch export`` (see ``vprsearch.deploy``)."""
    from .deploy.model import load_model as _load

    return _load(path)
