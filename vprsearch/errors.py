"""The root of every vprsearch error, and the errors shared between layers.

A leaf module: it imports nothing from vprsearch, so any module may import it.

:class:`VprsearchError` is the one class to catch for "a vprsearch error"; the CLI
turns it into one line, ``vprsearch: error: ...``, and exit code 2. Every exception
class in the package derives from it and keeps its older base as well, so callers
that catch ``ValueError`` or ``RuntimeError`` still work. Most errors live beside
the code that raises them:

============================  ==============================  ====================
class                         module                          other base
============================  ==============================  ====================
``SpaceError``                ``vprsearch.space.core``             ``ValueError``
``YAMLLoadError``             ``vprsearch.space.yaml_loader``       ``yaml.YAMLError``
``OptimizerError``            ``vprsearch.optimizers.base``   ``ValueError``
``ReplayError``               ``vprsearch.optimizers.bridge`` ``OptimizerError``
``BridgeError``               ``vprsearch.optimizers.bridge`` ``RuntimeError``
``StopBridge`` (a signal)     ``vprsearch.optimizers.bridge`` --
``StudyError``                ``vprsearch.study.trial``       ``RuntimeError``
``JournalError``              ``vprsearch.journal``           ``RuntimeError``
``LeaderboardError``          ``vprsearch.leaderboard.build``       ``ValueError``
``ExecutorError``             ``vprsearch.executors.base``    ``RuntimeError``
``ExecutorFull``              ``vprsearch.executors.base``    ``ExecutorError``
``ConfigError``               ``vprsearch.objectives.checks`` ``ValueError``
``DataError``                 ``vprsearch.data.formats.readers``      ``ValueError``
``UnsafePickleError``         ``vprsearch.data.safe_pickle``  ``UnpicklingError``
``TrainingDiverged``          ``vprsearch.vpr.train.loop``             ``RuntimeError``
``PackedFileError``           ``vprsearch.vpr.size``          ``ValueError``
``DeployError``               ``vprsearch.deploy``            ``ValueError``
``FidelityError``             ``vprsearch.fidelity.schedulers``          ``ValueError``
``UsageError``                ``vprsearch.cli``               --
``DeviceError``               ``vprsearch.device``            ``ValueError``
============================  ==============================  ====================

``tests/test_architecture.py`` checks that no exception class escapes the root.
"""

from __future__ import annotations

__all__ = ["TrialFailed", "VprsearchError"]


class VprsearchError(Exception):
    """Base class of every error vprsearch raises on purpose (the message says why)."""


class TrialFailed(VprsearchError):
    """Raised by an objective to end a trial as failed with a reason (no traceback kept).

    Shared by the objectives, which raise it, and the study, which records the
    trial as ``failed`` with ``str(error)`` as its reason; also importable from
    :mod:`vprsearch.study`.
    """
