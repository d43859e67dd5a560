"""Search spaces, the foundation: parameters and their unit-cube maps (``params``), the space file's
schema and strict YAML loader (``file``, ``yaml_loader``), the :class:`Space` (``core``) and the
shipped spaces found by name (``shipped``). Knows no model: objectives are checked through
their registry."""

from __future__ import annotations

from .core import Space
from .file import SpaceError, parse_space, read_space_file
from .params import CategoricalParam, FloatParam, IntParam, Param

__all__ = [
    "Space",
    "SpaceError",
    "parse_space",
    "read_space_file",
    "CategoricalParam",
    "FloatParam",
    "IntParam",
    "Param",
]
