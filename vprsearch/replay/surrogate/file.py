"""The surrogate file: versioned JSON, numbers only (no pickle), checked when loaded.

Format ``vprsearch-surrogate`` version 1, one JSON object:

* ``space`` (the space's YAML text), ``fingerprint``, ``score``, ``direction``;
* ``provenance``: ``runs``, ``git_commit``, ``command``, ``created``, ``versions``
  (scikit-learn, numpy, scipy);
* ``encoding``: how parameters map to the model's inputs (:mod:`vprsearch.replay.surrogate.data`);
* ``model``: the kept model's arrays (:func:`vprsearch.replay.surrogate.models.export_model`),
  ``cv`` the cross-validation of both kinds, ``kept`` and why;
* ``noise``: the pooled seed SD, the configurations and seeds behind it, per configuration;
* ``validation``: the held-out configurations and how well they were predicted;
* ``optimum``: the surrogate's best point (``u``, ``params``, ``value``) and ``range``;
* ``checksum``: ``X`` (the training inputs) and the saved model's predictions there.

:func:`load_file` rebuilds the predictor and refuses a file whose predictions at the
checksum points differ from the saved ones by more than :data:`CHECKSUM_TOL` (a damaged
or edited file, or a scikit-learn that computes otherwise). Every problem is one
:class:`~vprsearch.replay.surrogate.data.SurrogateError` naming the file and the key.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ...fileio import atomic_write_text
from ...space.core import Space
from ...space.file import SpaceError
from .data import SurrogateError
from .models import Predictor, load_predictor

__all__ = ["CHECKSUM_TOL", "FORMAT", "VERSION", "load_file", "write_file"]

FORMAT = "vprsearch-surrogate"
VERSION = 1
CHECKSUM_TOL = 1e-9
REQUIRED = ("space", "score", "direction", "provenance", "model", "noise", "optimum", "checksum")


def write_file(doc: dict[str, Any], path: str | Path) -> Path:
    """Write ``doc`` (format and version added) as strict JSON; the folder is created."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"format": FORMAT, "version": VERSION, **doc}, indent=1, allow_nan=False)
    return atomic_write_text(out, text + "\n")  # atomic, and only ever to a regular file


def _read(path: Path) -> dict[str, Any]:
    try:
        raw = json.loads(path.read_text())
    except OSError as e:
        raise SurrogateError(f"{path}: cannot read the surrogate file ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SurrogateError(f"{path}: not a surrogate file, not valid JSON ({e})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise SurrogateError(f"{path}: not a surrogate file (format must be {FORMAT!r})")
    if raw.get("version") != VERSION:
        raise SurrogateError(f"{path}: surrogate version {raw.get('version')!r} is not supported (expected {VERSION})")
    missing = [k for k in REQUIRED if k not in raw]
    if missing:
        raise SurrogateError(f"{path}: surrogate file lacks {missing}")
    return raw


def load_file(path: str | Path) -> tuple[dict[str, Any], Space, Predictor]:
    """The file's document, its space and its predictor (checked against the checksum)."""
    p = Path(path)
    raw = _read(p)
    try:
        space = Space.from_dict(_yaml(raw["space"]), source=f"{p}: space")
    except SpaceError as e:
        raise SurrogateError(f"{p}: space: {e}") from None
    if raw["direction"] not in ("minimize", "maximize"):
        raise SurrogateError(f"{p}: direction must be 'minimize' or 'maximize', got {raw['direction']!r}")
    try:
        predict = load_predictor(raw["model"])
        X = np.asarray(raw["checksum"]["X"], dtype=float)
        saved = np.asarray(raw["checksum"]["predictions"], dtype=float)
        if X.ndim != 2 or X.shape[1] != space.dim or saved.shape != (X.shape[0],):
            raise ValueError(f"checksum X {X.shape} and predictions {saved.shape} do not fit a {space.dim}-d space")
        got = predict(X)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise SurrogateError(f"{p}: model: damaged ({type(e).__name__}: {e})") from None
    diff = float(np.max(np.abs(got - saved))) if saved.size else 0.0
    if not math.isfinite(diff) or diff > CHECKSUM_TOL:
        raise SurrogateError(
            f"{p}: checksum: the rebuilt model predicts up to {diff:.3g} away from the saved predictions "
            f"(tolerance {CHECKSUM_TOL:g}): the file is damaged or this scikit-learn computes otherwise"
        )
    _check_noise(p, raw["noise"])
    return raw, space, predict


def _yaml(text: Any) -> Any:
    import yaml

    if not isinstance(text, str):
        raise SurrogateError("space: must be the space's YAML text")
    return yaml.safe_load(text)


def _check_noise(p: Path, noise: Any) -> None:
    sd = noise.get("pooled_sd") if isinstance(noise, dict) else "missing"
    if sd is not None and (isinstance(sd, bool) or not isinstance(sd, (int, float)) or not sd >= 0):
        raise SurrogateError(f"{p}: noise.pooled_sd must be a number >= 0 or null, got {sd!r}")
