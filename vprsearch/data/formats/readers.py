"""Readers of standard VPR folder layouts, returning numpy splits (train / val / test).

Formats (``spec["format"]``):

- ``sequence`` (Nordland style): ``<path>/<condition>/<frame files>``; every condition
  folder holds the same file names, same name = same place. A query's positives are the
  database frames within ``tolerance`` positions (in the sorted name list) of its own.
  ``drop_dark`` (mean intensity 0..255 below it) drops a frame from the database *and*
  every query condition (off by default; ``info["dropped_dark"]`` counts them, and
  ``info["dark_fraction"]`` gives each section's fraction of dark frames, mean
  intensity below ``drop_dark`` or 10, so a tunnel imbalance is visible). Split
  (``split_mode``, or ``split: contiguous | blocks``):
  ``contiguous`` (the default, unchanged from earlier versions so old runs keep their
  data): the route cut into three sections by the ``split`` fractions (default
  60/20/20, in route order train, val, test). ``blocks``: the route cut into cycles of
  ``block_frames`` frames (default ``ceil(frames / 10)``: about 10 blocks per section),
  each cycle cut by the fractions into a train, a val and a test block, so every
  section samples the whole route (on Nordland one contiguous cut puts 9 % tunnel
  frames in test and 3.6 % in val). In both modes the first ``gap`` (default
  ``tolerance``) frames of every block that follows a block of another section are left
  out, so no evaluated frame is within tolerance of a frame of another section.
  Training places: ``place_frames`` consecutive frames of one train block (all used
  conditions) form one place; the default, ``2 * tolerance + 1``, groups frames that
  evaluation would count as the same place (with one frame per place, Nordland gives 2
  images per class and nothing is learnt). ``TrainArrays.positions`` and
  ``.conditions`` give each training image's frame index and condition.
- ``vprbench``: ``query/``, ``ref/`` and ``ground_truth_new.npy`` (rows
  ``[query_index, [ref indices]]``, read with ``safe_pickle.load_npy``).
- ``utm``: ``database/`` and ``queries/`` with names ``@UTM_east@UTM_north@...@.jpg``
  (gmberton's convention: fields 1 and 2 after splitting on ``@``); positives are the
  database images within ``radius`` metres (default 25), found with scipy's cKDTree.
- ``places``: ``<path>/<place>/<images>``; per place the database image is the first
  file in name order (or the files whose name contains ``database``), the rest are
  queries. Places are shuffled with ``seed`` and cut into sections.

Split rule for query/database sets without training places (``vprbench``, ``utm``):
queries in file order are cut into contiguous sections by the ``split`` fractions; a
database image belongs to the section of the first query (lowest index) that has it as a
positive, and database images no query names are cut by their own file order; a query's
positives are restricted to its section's database, and a query left with none is
dropped (``info["dropped_queries"]``). Training labels: each train query is linked to
one database image (``vprbench``: the middle entry of its sorted positives; ``utm``: the
nearest one) and the connected components of these links are the training places; the
train images are those queries and their linked database images.

Images are read once with opencv (BGR -> RGB) and resized to ``(H, W)`` with
``cv2.INTER_AREA``. Every problem with the files is a ``DataError`` naming the path.

The readers live beside this module: :mod:`vprsearch.data.formats.sequence`
(``sequence``), :mod:`vprsearch.data.formats.qdb` (``vprbench``, ``utm``) and
:mod:`vprsearch.data.formats.base` (the arrays, image files and split bounds they
share); ``places`` is read here, and every name is importable from here as before.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .base import (
    DEFAULT_SPLIT,
    DataError,
    EvalArrays,
    ReaderOutput,
    TrainArrays,
    _natural_key,
    list_images,
    read_images,
    split_bounds,
)
from .qdb import read_utm, read_vprbench
from .sequence import read_sequence

__all__ = ["READERS", "read_places"]


# --------------------------------------------------------------------------- places
def read_places(
    path: str | os.PathLike, size: tuple[int, int], split=DEFAULT_SPLIT, database: str | None = None, seed: int = 0
) -> ReaderOutput:
    """Read a ``places`` folder (module docstring): one sub-folder per place, its first image
    (or those named ``database``) the database, the rest queries; places shuffled with ``seed``."""
    root = Path(path)
    if not root.is_dir():
        raise DataError(f"folder not found: {root}")
    folders = sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: _natural_key(p.name))
    if not folders:
        raise DataError(f"no place folders in {root} (places format: one sub-folder per place)")
    listing = [list_images(f) for f in folders]
    order = np.random.default_rng(seed).permutation(len(folders))  # places are unordered: shuffle, then cut
    bounds = split_bounds(len(folders), split)
    sections = [order[bounds[s] : bounds[s + 1]] for s in range(3)]
    files = [p for files in listing for p in files]

    def is_db(files: list[Path]) -> np.ndarray:
        if database is None:
            return np.arange(len(files)) == 0
        return np.array([database in p.name for p in files])

    tfiles, tlabels = [], []
    for label, k in enumerate(sections[0]):
        tfiles += listing[k]
        tlabels += [label] * len(listing[k])
    train = TrainArrays(read_images(tfiles, size), np.array(tlabels, np.int64), len(sections[0]))

    def eval_set(s: int) -> EvalArrays:
        dfiles, qfiles, qplace, dplace = [], [], [], []
        for k in sections[s]:
            mask = is_db(listing[k])
            dfiles += [p for p, m in zip(listing[k], mask) if m]
            dplace += [k] * int(mask.sum())
            qfiles += [p for p, m in zip(listing[k], mask) if not m]
            qplace += [k] * int((~mask).sum())
        dplace = np.array(dplace)
        posl = [np.flatnonzero(dplace == k).astype(np.int64) for k in qplace]
        keepq = [i for i, p in enumerate(posl) if len(p)]
        rel = lambda p: f"{p.parent.name}/{p.name}"
        return EvalArrays(
            read_images(dfiles, size),
            read_images([qfiles[i] for i in keepq], size),
            [posl[i] for i in keepq],
            [rel(p) for p in dfiles],
            [rel(qfiles[i]) for i in keepq],
            None,
        )

    info = {"format": "places", "places": len(folders)}
    return ReaderOutput(train, eval_set(1), eval_set(2), files, info)


READERS = {"sequence": read_sequence, "vprbench": read_vprbench, "utm": read_utm, "places": read_places}
