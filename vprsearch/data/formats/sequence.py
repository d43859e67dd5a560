"""The ``sequence`` reader (Nordland style): one folder per condition, the same frames in each.

The route is cut into train / val / test blocks (:func:`sequence_sections`, split
modes ``contiguous`` and ``blocks``), with a gap between blocks of different sections
so that no evaluated frame is within tolerance of another section's; see
:mod:`vprsearch.data.formats.readers` for the layout and every option.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .base import (
    DEFAULT_SPLIT,
    DataError,
    EvalArrays,
    ReaderOutput,
    TrainArrays,
    list_images,
    read_images,
    split_bounds,
)

SPLIT_MODES = ("contiguous", "blocks")
DARK_THRESHOLD = 10.0  # mean intensity (0..255) below which a frame counts as dark (tunnel)
BLOCKS_PER_SECTION = 10  # default of split_mode "blocks": block_frames = ceil(frames / 10)
_SECTIONS = ("train", "val", "test")


def _split_mode(split, split_mode: str | None) -> tuple[tuple[float, float, float], str]:
    """(fractions, mode) from ``split`` (3 fractions, or a mode name) and ``split_mode``."""
    if isinstance(split, str):
        if split not in SPLIT_MODES:
            raise ValueError(
                f"sequence: split must be 3 fractions (train, val, test) or one of {list(SPLIT_MODES)}, got {split!r}"
            )
        if split_mode is not None and split_mode != split:
            raise ValueError(f"sequence: split={split!r} and split_mode={split_mode!r} disagree; give one of them")
        return DEFAULT_SPLIT, split
    mode = "contiguous" if split_mode is None else split_mode
    if mode not in SPLIT_MODES:
        raise ValueError(f"sequence: split_mode must be one of {list(SPLIT_MODES)}, got {split_mode!r}")
    return tuple(float(f) for f in split), mode


def _min_block_frames(fractions, gap: int, limit: int) -> int | None:
    """Smallest block_frames whose train, val and test blocks are all longer than ``gap``."""
    for b in range(1, limit + 1):
        if np.diff(split_bounds(b, fractions)).min() > gap:
            return b
    return None


def sequence_sections(
    n: int, fractions=DEFAULT_SPLIT, mode: str = "contiguous", block_frames: int | None = None, gap: int = 0
) -> dict:
    """Cut ``n`` route frames into train / val / test blocks (read_sequence's rule).

    ``contiguous``: three blocks, the route cut by ``fractions`` (train, val, test in route
    order). ``blocks``: the route cut into cycles of ``block_frames`` frames, each cycle
    cut by ``fractions`` into a train, a val and a test block (so each section gets
    about ``n / block_frames`` blocks spread along the route; default ``block_frames =
    max(ceil(n / 10), smallest valid)``: 10 blocks per section). In both modes the
    first ``gap`` frames of every block that follows a block of another section are a
    gap (used by no section), so frames of different sections are more than ``gap``
    positions apart.

    Returns ``section`` int [n] (0 train, 1 val, 2 test), ``block`` int [n], ``in_gap``
    bool [n], ``origin`` int [n] (first non-gap frame of the frame's block, where
    training places are counted from) and ``block_frames`` (None for contiguous).
    """
    gap = int(gap)
    if mode == "contiguous":
        if block_frames is not None:
            raise ValueError("sequence: block_frames is used only with split_mode 'blocks' (split: blocks)")
        b = split_bounds(n, fractions)
        blocks = [(int(b[s]), int(b[s + 1]), s) for s in range(3)]
    elif mode == "blocks":
        blocks, block_frames = _cycled_blocks(n, fractions, block_frames, gap)
    else:
        raise ValueError(f"sequence: split_mode must be one of {list(SPLIT_MODES)}, got {mode!r}")
    return {**_label_frames(n, blocks, gap), "block_frames": block_frames if mode == "blocks" else None}


def _cycled_blocks(n: int, fractions, block_frames: int | None, gap: int) -> tuple[list[tuple[int, int, int]], int]:
    """Split mode ``blocks``: (start, end, section) of every block, cycle after cycle, and the
    cycle length (``block_frames``, its default chosen here); ValueError when a block would
    not be longer than the gap."""
    smallest = _min_block_frames(fractions, gap, max(n, 1))
    if block_frames is None:
        if smallest is None:
            raise ValueError(
                f"sequence: {n} frames are too few for split_mode 'blocks' with gap {gap} and split {tuple(fractions)}"
            )
        block_frames = max(math.ceil(n / BLOCKS_PER_SECTION), smallest)
    if isinstance(block_frames, bool) or int(block_frames) != block_frames or int(block_frames) < 1:
        raise ValueError(f"sequence: block_frames must be an integer >= 1, got {block_frames!r}")
    block_frames = int(block_frames)
    cyc = split_bounds(block_frames, fractions)
    if np.diff(cyc).min() <= gap:
        hint = f"use block_frames >= {smallest}" if smallest else f"the route has only {n} frames"
        raise ValueError(
            f"sequence: block_frames={block_frames} cuts blocks of {np.diff(cyc).tolist()} frames "
            f"(train, val, test); each must be longer than the gap ({gap} frames): {hint}"
        )
    blocks = [(c + int(cyc[s]), min(c + int(cyc[s + 1]), n), s) for c in range(0, n, block_frames) for s in range(3)]
    return blocks, block_frames


def _label_frames(n: int, blocks: list[tuple[int, int, int]], gap: int) -> dict:
    """``section``, ``block``, ``origin`` and ``in_gap`` of every frame from the (start, end,
    section) blocks; the first ``gap`` frames of a block after another section's are a gap."""
    section, block = np.zeros(n, np.int64), np.zeros(n, np.int64)
    origin, in_gap = np.zeros(n, np.int64), np.zeros(n, bool)
    blocks = [blk for blk in blocks if blk[0] < blk[1]]
    for i, (a, e, s) in enumerate(blocks):
        g = gap if i > 0 and blocks[i - 1][2] != s else 0
        section[a:e], block[a:e], origin[a:e] = s, i, a + g
        in_gap[a : min(a + g, e)] = True
    return {"section": section, "block": block, "in_gap": in_gap, "origin": origin}


def read_sequence(
    path: str | os.PathLike,
    size: tuple[int, int],
    split=DEFAULT_SPLIT,
    database: str = "summer",
    queries: str | list[str] = "winter",
    tolerance: int = 2,
    drop_dark: float | None = None,
    place_frames: int | None = None,
    gap: int | None = None,
    split_mode: str | None = None,
    block_frames: int | None = None,
) -> ReaderOutput:
    """Read a ``sequence`` folder (module docstring).

    ``split``: 3 fractions, or ``"contiguous"`` / ``"blocks"`` (the mode with the
    default 60/20/20 fractions); ``split_mode`` gives the mode with the fractions in
    ``split``. ``contiguous`` (default, the cut of earlier versions) or ``blocks``
    (interleaved blocks of ``block_frames``, :func:`sequence_sections`).
    ``info["dark_fraction"]``: per section, the fraction of its frames (gaps left out,
    before ``drop_dark``) whose mean intensity is below ``info["dark_threshold"]``
    (``drop_dark`` if given, else 10 of 255) in any used condition.
    """
    root = Path(path)
    fractions, mode = _split_mode(split, split_mode)
    place_frames = 2 * int(tolerance) + 1 if place_frames is None else place_frames
    qconds = [queries] if isinstance(queries, str) else list(queries)
    gap = _checked_gap(root, database, qconds, tolerance, place_frames, gap)
    conds = [database, *qconds]
    listing = _condition_files(root, conds)
    names = [p.name for p in listing[database]]
    n = len(names)
    cut = sequence_sections(n, fractions, mode, block_frames, gap)  # checked before the images are read
    images = {c: read_images(listing[c], size) for c in conds}  # each [n, H, W, 3]
    dark_threshold = DARK_THRESHOLD if drop_dark is None else float(drop_dark)
    dark = np.zeros(n, bool)
    for c in conds:  # dark in any used condition -> dark (and dropped everywhere, if drop_dark is set)
        dark |= images[c].reshape(n, -1).mean(1) < dark_threshold
    keep = ~dark if drop_dark is not None else np.ones(n, bool)
    usable = keep & ~cut["in_gap"]
    frames = [np.arange(n)[usable & (cut["section"] == s)] for s in range(3)]
    val = _sequence_eval(images, names, database, qconds, frames[1], tolerance)
    test = _sequence_eval(images, names, database, qconds, frames[2], tolerance)
    train = _sequence_train(images, conds, frames[0], cut, n, int(place_frames))
    in_section = [(cut["section"] == s) & ~cut["in_gap"] for s in range(3)]
    info = {
        "format": "sequence",
        "conditions": conds,
        "database_condition": database,
        "query_conditions": qconds,
        "frames": n,
        "dropped_dark": int((~keep).sum()),
        "gap_frames": int((cut["in_gap"] & keep).sum()),
        "tolerance": int(tolerance),
        "split_mode": mode,
        "split": list(fractions),
        "block_frames": cut["block_frames"],
        "blocks": {k: len(np.unique(cut["block"][m])) for k, m in zip(_SECTIONS, in_section)},
        "section_frames": {k: int(m.sum()) for k, m in zip(_SECTIONS, in_section)},
        "dark_threshold": dark_threshold,
        "dark_fraction": {k: float(dark[m].mean()) if m.any() else 0.0 for k, m in zip(_SECTIONS, in_section)},
    }
    return ReaderOutput(train, val, test, [p for c in conds for p in listing[c]], info)


def _checked_gap(
    root: Path, database: str, qconds: list[str], tolerance: int, place_frames: int, gap: int | None
) -> int:
    """Refuse inconsistent conditions and counts (one line naming the folder or option); the gap to use."""
    if not qconds:
        raise DataError(f"sequence {root}: 'queries' lists no condition folder")
    if database in qconds:
        raise DataError(f"sequence {root}: condition {database!r} is both database and query")
    if int(tolerance) < 0 or int(place_frames) < 1:
        raise ValueError(f"sequence: tolerance must be >= 0 and place_frames >= 1, got {tolerance}, {place_frames}")
    gap = int(tolerance) if gap is None else int(gap)
    if gap < 0:
        raise ValueError(f"sequence: gap must be >= 0, got {gap}")
    return gap


def _condition_files(root: Path, conds: list[str]) -> dict[str, list[Path]]:
    """The image files of every condition folder (the database's first); DataError unless every
    query condition holds the database's file names."""
    listing = {c: list_images(root / c) for c in conds}
    database, names = conds[0], [p.name for p in listing[conds[0]]]
    for c in conds[1:]:
        other = [p.name for p in listing[c]]
        if other != names:
            missing = sorted(set(names) - set(other))[:3]
            extra = sorted(set(other) - set(names))[:3]
            raise DataError(
                f"sequence: {root / c} has {len(other)} images and {root / database} has {len(names)}; "
                f"the file names must match (missing in {c}: {missing}, not in {database}: {extra})"
            )
    return listing


def _sequence_eval(
    images: dict[str, np.ndarray], names: list[str], database: str, qconds: list[str], idx: np.ndarray, tolerance: int
) -> EvalArrays:
    """One evaluation section: the database condition's frames ``idx``, every query condition's
    same frames as queries, positives the database frames within ``tolerance`` positions."""
    qimg, qname, qcond, posl = [], [], [], []
    for c in qconds:
        qimg.append(images[c][idx])
        for p in idx:
            qname.append(f"{c}/{names[p]}")
            qcond.append(c)
            posl.append(np.flatnonzero(np.abs(idx - p) <= tolerance).astype(np.int64))
    return EvalArrays(
        images[database][idx], np.concatenate(qimg), posl, [f"{database}/{names[p]}" for p in idx], qname, qcond
    )


def _sequence_train(
    images: dict[str, np.ndarray], conds: list[str], tidx: np.ndarray, cut: dict, n: int, place_frames: int
) -> TrainArrays:
    """The train frames ``tidx`` of every condition, labelled by place."""
    # A training place: place_frames consecutive frames of one train block, counted from its first non-gap frame.
    chunk = (tidx - cut["origin"][tidx]) // place_frames
    _, place = np.unique(cut["block"][tidx] * (n + 1) + chunk, return_inverse=True)
    place = place.reshape(-1).astype(np.int64)
    return TrainArrays(
        np.concatenate([images[c][tidx] for c in conds]),
        np.tile(place, len(conds)),
        int(place.max()) + 1 if len(place) else 0,
        positions=np.tile(tidx.astype(np.int64), len(conds)),
        conditions=np.repeat(np.arange(len(conds), dtype=np.int64), len(tidx)),
    )
