"""VPR models: binary ResNets, aggregators, ForestsNet, CapsNet descriptor, size accounting.

Light on purpose: ``build_model`` and ``model_size`` are re-exported; the modules
are imported when first used.
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_model", "model_size"]


def build_model(name: str, config: dict[str, Any], num_places: int | None = None):  # noqa: ANN201
    """See ``vprsearch.vpr.build.build_model``."""
    from .build import build_model as _build

    return _build(name, config, num_places)


def model_size(model):  # noqa: ANN001, ANN201
    """See ``vprsearch.vpr.size.model_size``."""
    from .size import model_size as _size

    return _size(model)
