"""What every reader of :mod:`vprsearch.data.formats.readers` shares: its error, its arrays, image files and split bounds."""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ...errors import VprsearchError
from ...limits import gib, memory_limit

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
DEFAULT_SPLIT = (0.6, 0.2, 0.2)


class DataError(ValueError, VprsearchError):
    """A data folder or file is missing, empty, unreadable or inconsistent."""


@dataclass
class EvalArrays:
    """One retrieval problem in numpy form (images uint8 [N, H, W, 3] RGB)."""

    database: np.ndarray
    queries: np.ndarray
    positives: list[np.ndarray]
    database_names: list[str]
    query_names: list[str]
    query_conditions: list[str] | None = None


@dataclass
class TrainArrays:
    """Training images uint8 [N, H, W, 3] and place labels int64 [N] in 0..num_places-1.

    ``positions`` (int64 [N], ``sequence`` only, else None): route position of each image,
    the frame index in the sorted name list. ``conditions`` (int64 [N], ``sequence`` only):
    condition index of each image, 0 = the database condition, 1.. the query conditions in
    the order given.
    """

    images: np.ndarray
    labels: np.ndarray
    num_places: int
    positions: np.ndarray | None = None
    conditions: np.ndarray | None = None


@dataclass
class ReaderOutput:
    """A reader's splits, the files it read and what it found out (``info``)."""

    train: TrainArrays
    val: EvalArrays
    test: EvalArrays
    files: list[Path] = field(default_factory=list)  # every file read (for the fingerprint)
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- files
def _natural_key(name: str) -> list:
    """Sort key of a file name with its digit runs compared as numbers (frame2 before frame10)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def list_images(folder: str | os.PathLike) -> list[Path]:
    """Image files of ``folder`` in natural name order; DataError if missing or empty."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"folder not found: {folder}")
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS]
    if not files:
        raise DataError(f"no images ({', '.join(IMAGE_EXTENSIONS)}) in folder {folder}")
    return sorted(files, key=lambda p: _natural_key(p.name))


def _read_one(path: Path, size: tuple[int, int]) -> np.ndarray:
    """One image as uint8 [H, W, 3] RGB, resized with ``INTER_AREA``; DataError naming the file."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)  # BGR uint8 [h, w, 3] or None
    if img is None:
        raise DataError(f"cannot read image {path} (missing, empty or not an image opencv can decode)")
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    H, W = size
    if img.shape[:2] != (H, W):
        img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
    return img


def read_images(paths: list[Path], size: tuple[int, int], workers: int = 4) -> np.ndarray:
    """Decode and resize images: uint8 [N, H, W, 3] RGB (opencv releases the GIL: threads help)."""
    H, W = int(size[0]), int(size[1])
    if not paths:
        return np.zeros((0, H, W, 3), np.uint8)
    need, limit = 2 * len(paths) * H * W * 3, memory_limit()  # the decoded list and its stack
    if limit is not None and need > limit:
        raise DataError(
            f"{paths[0].parent}: {len(paths)} images at {H}x{W} need {gib(need)} to decode, above the "
            f"limit of {gib(limit)} (half this machine's memory); use a smaller image size"
        )
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return np.stack(list(pool.map(lambda p: _read_one(p, (H, W)), paths)))


def split_bounds(n: int, fractions: tuple[float, float, float]) -> np.ndarray:
    """Section boundaries [0, b1, b2, n] of ``n`` ordered items for (train, val, test) fractions."""
    cum = np.cumsum([0.0, *fractions])
    return np.round(cum / cum[-1] * n).astype(int)


def _take(arr: np.ndarray, idx) -> np.ndarray:
    """``arr[idx]`` for any index list, an empty one included (int64, not float, indices)."""
    return arr[np.asarray(idx, dtype=np.int64)]
