"""A deployed descriptor model: load a packed file, check its metadata, encode images.

``load_model(path)`` returns a :class:`DeployedModel`: ``encode(images)`` gives float32
descriptors (images resized to the model's ``image_size`` with ``cv2.INTER_AREA`` when
needed, normalised as recorded: "imagenet" = ``(x / 255 - MEAN) / STD``), ``codes(images)``
the database codes (``vprsearch.vpr.codes.encode``: float, uint8 = ROADL Eq. 6, bits,
sign). A model file is untrusted input: truncated, foreign, edited or crafted headers are
refused by ``vprsearch.vpr.size``, and the evaluation settings in its metadata are checked
here before they are used.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from ..data.norm import INPUT_NORMS, InputNorm
from ..errors import VprsearchError
from ..vpr.codes import CODES, Calibration, encode as encode_codes
from ..vpr.evaluate import encode_images
from ..vpr.packed import PackedFileError, load_packed


class DeployError(ValueError, VprsearchError):
    """Bad input to export / load / evaluate (the CLI turns it into exit code 2)."""


@dataclass
class DeployedModel:
    """A descriptor model rebuilt from a packed file, ready for inference.

    ``model`` is in eval mode; ``metadata`` is the file's JSON metadata.
    """

    model: torch.nn.Module
    metadata: dict[str, Any]
    path: Path | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) the model was trained at."""
        return _image_size(self.metadata, self.path)

    @property
    def code(self) -> str:
        """The descriptor code the trial was scored with (float, uint8, bits, sign)."""
        return str(self.metadata.get("eval", {}).get("code", "float"))

    @property
    def minkowski_p(self) -> float:
        return float(self.metadata.get("eval", {}).get("minkowski_p", 2.0))

    @property
    def eval_batch_size(self) -> int:
        return int(self.metadata.get("eval", {}).get("eval_batch_size", 64))

    @property
    def normalization(self) -> str:
        """The input normalisation's name (the file's ``normalisation`` metadata key)."""
        return str(self.metadata.get("normalisation", "imagenet"))

    @property
    def input_norm(self) -> InputNorm:
        """The training input normalisation (``input_norm`` metadata; ImageNet constants before it existed)."""
        rec = self.metadata.get("input_norm")
        try:
            return InputNorm.from_dict(rec if rec is not None else self.normalization)
        except ValueError as e:
            raise DeployError(f"{self.path}: metadata input_norm: {e}") from None

    @property
    def calibration(self) -> Calibration | None:
        """Eq. 6's calibrated min / max (``code_range: calibrated``), or None (per descriptor)."""
        rec = self.metadata.get("calibration")
        if rec is None:
            return None
        try:
            return Calibration.from_dict(rec)
        except (KeyError, TypeError, ValueError) as e:
            raise DeployError(f"{self.path}: metadata calibration is invalid: {e}") from None

    def prepare(self, images: Any) -> torch.Tensor:
        """Images -> uint8 [N, 3, H, W] at ``image_size``.

        Accepts a uint8 tensor / array [N, 3, h, w], a list of h x w x 3 RGB uint8 arrays
        (sizes may differ) or one h x w x 3 array. Other sizes are resized with
        ``cv2.INTER_AREA``, as the data readers do.
        """
        H, W = self.image_size
        if isinstance(images, (torch.Tensor, np.ndarray)) and images.ndim == 4:
            arr = images.detach().cpu().numpy() if isinstance(images, torch.Tensor) else images
            if arr.dtype != np.uint8 or arr.shape[1] != 3:
                raise DeployError(
                    f"images must be uint8 [N, 3, H, W] or a list of HxWx3 uint8 RGB arrays, "
                    f"got {arr.dtype} {tuple(arr.shape)}"
                )
            if arr.shape[2:] == (H, W):
                return torch.from_numpy(np.ascontiguousarray(arr))
            hwc = list(arr.transpose(0, 2, 3, 1))  # N x [h, w, 3]
        else:
            if isinstance(images, (torch.Tensor, np.ndarray)) and images.ndim == 3:
                images = [images]
            hwc = [im.detach().cpu().numpy() if isinstance(im, torch.Tensor) else np.asarray(im) for im in images]
        out = np.empty((len(hwc), H, W, 3), np.uint8)
        for i, im in enumerate(hwc):
            if im.dtype != np.uint8 or im.ndim != 3 or im.shape[2] != 3:
                raise DeployError(f"image {i} must be an HxWx3 uint8 RGB array, got {im.dtype} {tuple(im.shape)}")
            out[i] = (
                im
                if im.shape[:2] == (H, W)
                else cv2.resize(np.ascontiguousarray(im), (W, H), interpolation=cv2.INTER_AREA)
            )
        return torch.from_numpy(np.ascontiguousarray(out.transpose(0, 3, 1, 2)))  # [N, 3, H, W]

    def encode_timed(
        self, images: Any, batch_size: int | None = None, device: torch.device | str | None = None
    ) -> tuple[np.ndarray, float]:
        """(float32 descriptors [N, D], encoding ms per image) of ``images`` (see ``prepare``).

        ``device``: encode there (the model moves to it); the descriptors come back to the host.
        """
        x = self.prepare(images)
        if len(x) == 0:
            raise DeployError("no images to encode")
        return encode_images(self.model, x, batch_size or self.eval_batch_size, self._normalise_fn(), device=device)

    def encode(
        self, images: Any, batch_size: int | None = None, device: torch.device | str | None = None
    ) -> np.ndarray:
        """float32 descriptors [N, D] of ``images`` (see ``prepare``)."""
        return self.encode_timed(images, batch_size, device)[0]

    def codes(self, images: Any, code: str | None = None) -> np.ndarray:
        """Database codes of ``images`` with ``code`` (default: the trial's): float32 [N, D],
        uint8 [N, D] (uint8, bits) or uint8 [N, ceil(D/8)] (sign)."""
        return encode_codes(self.encode(images), _check_code(code or self.code), self.calibration)

    def _normalise_fn(self) -> InputNorm:
        return self.input_norm


def _check_code(code: str) -> str:
    if code not in CODES:
        raise DeployError(f"unknown descriptor code {code!r}; allowed: {', '.join(CODES)}")
    return code


def _image_size(meta: dict, path: Path | None) -> tuple[int, int]:
    size = meta.get("image_size", (meta.get("config") or {}).get("image_size"))
    try:
        H, W = (int(s) for s in size)
    except (TypeError, ValueError):
        raise DeployError(
            f"{path}: metadata has no valid image_size [H, W] (got {size!r}); "
            "not a model written by a vprsearch trial or export"
        ) from None
    return H, W


def load_model(path: str | os.PathLike) -> DeployedModel:
    """Load a packed model file (a trial's ``model.vprs`` or an exported file).

    A missing, truncated, corrupt (header / payload mismatch), foreign or newer-format
    file raises :class:`DeployError` naming the path.
    """
    path = Path(path)
    if path.is_dir():
        raise DeployError(f"{path} is a folder; give a model file (.vprs), or a run folder with a trial")
    if not path.is_file():
        raise DeployError(f"model file not found: {path}")
    try:
        model, meta = load_packed(path)
    except PackedFileError as e:
        raise DeployError(str(e)) from None
    _check_eval_metadata(meta, path)
    dm = DeployedModel(model.eval(), meta, path)
    dm.image_size  # noqa: B018 - validate now, not at the first encode
    dm._normalise_fn()
    return dm


def _check_eval_metadata(meta: dict, path: Path) -> None:
    """The metadata the :class:`DeployedModel` properties read, checked at load time so a
    bad file fails with one line naming it, not with a traceback at the first encode."""
    ev = meta.get("eval", {})
    if not isinstance(ev, dict):
        raise DeployError(f"{path}: metadata 'eval' must be an object, got {type(ev).__name__}")
    code = ev.get("code", "float")
    if code not in CODES:
        raise DeployError(f"{path}: metadata eval.code {code!r} is not one of {', '.join(CODES)}")
    p = ev.get("minkowski_p", 2.0)
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not p >= 1.0:
        raise DeployError(f"{path}: metadata eval.minkowski_p must be a number >= 1 (or inf), got {p!r}")
    bs = ev.get("eval_batch_size", 64)
    if isinstance(bs, bool) or not isinstance(bs, int) or not 1 <= bs <= 65536:
        raise DeployError(f"{path}: metadata eval.eval_batch_size must be an integer in [1, 65536], got {bs!r}")
    norm = meta.get("normalisation", "imagenet")
    if not isinstance(norm, str) or norm not in INPUT_NORMS:
        raise DeployError(f"{path}: metadata normalisation must be one of {list(INPUT_NORMS)}, got {norm!r}")


def check_device(device: str | None) -> torch.device | None:
    """``--device`` of export / evaluate, checked on this machine (a one-line DeployError)."""
    if device is None:
        return None
    from ..device import DeviceError, resolve_device

    try:
        return resolve_device(device)
    except DeviceError as e:
        raise DeployError(str(e)) from None
