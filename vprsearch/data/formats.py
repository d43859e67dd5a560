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
"""

from __future__ import annotations

import math
import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import VprsearchError
from .safe_pickle import UnsafePickleError, load_npy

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
    train: TrainArrays
    val: EvalArrays
    test: EvalArrays
    files: list[Path] = field(default_factory=list)  # every file read (for the fingerprint)
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- files
def _natural_key(name: str) -> list:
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
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return np.stack(list(pool.map(lambda p: _read_one(p, (H, W)), paths)))


def split_bounds(n: int, fractions: tuple[float, float, float]) -> np.ndarray:
    """Section boundaries [0, b1, b2, n] of ``n`` ordered items for (train, val, test) fractions."""
    cum = np.cumsum([0.0, *fractions])
    return np.round(cum / cum[-1] * n).astype(int)


def _take(arr: np.ndarray, idx) -> np.ndarray:
    return arr[np.asarray(idx, dtype=np.int64)]


def _labels_from_links(n_query: int, links: dict[int, int]) -> tuple[list[int], list[int], np.ndarray]:
    """Connected components of query->database links: (query ids, db ids, labels over q then db)."""
    qs = sorted(links)
    dbs = sorted(set(links.values()))
    dpos = {d: i for i, d in enumerate(dbs)}
    rows = np.arange(len(qs))
    cols = len(qs) + np.array([dpos[links[q]] for q in qs], dtype=np.int64)
    n = len(qs) + len(dbs)
    graph = coo_matrix((np.ones(len(qs)), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    # Renumber in order of first appearance so labels are stable and contiguous.
    _, labels = np.unique(labels, return_inverse=True)
    return qs, dbs, labels.astype(np.int64)


# --------------------------------------------------------------------------- sequence
SPLIT_MODES = ("contiguous", "blocks")
DARK_THRESHOLD = 10.0  # mean intensity (0..255) below which a frame counts as dark (tunnel)
BLOCKS_PER_SECTION = 10  # default of split_mode "blocks": block_frames = ceil(frames / 10)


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
        smallest = _min_block_frames(fractions, gap, max(n, 1))
        if block_frames is None:
            if smallest is None:
                raise ValueError(
                    f"sequence: {n} frames are too few for split_mode 'blocks' with gap {gap} "
                    f"and split {tuple(fractions)}"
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
        blocks = [
            (c + int(cyc[s]), min(c + int(cyc[s + 1]), n), s) for c in range(0, n, block_frames) for s in range(3)
        ]
    else:
        raise ValueError(f"sequence: split_mode must be one of {list(SPLIT_MODES)}, got {mode!r}")
    section, block = np.zeros(n, np.int64), np.zeros(n, np.int64)
    origin, in_gap = np.zeros(n, np.int64), np.zeros(n, bool)
    blocks = [blk for blk in blocks if blk[0] < blk[1]]
    for i, (a, e, s) in enumerate(blocks):
        g = gap if i > 0 and blocks[i - 1][2] != s else 0
        section[a:e], block[a:e], origin[a:e] = s, i, a + g
        in_gap[a : min(a + g, e)] = True
    return {
        "section": section,
        "block": block,
        "in_gap": in_gap,
        "origin": origin,
        "block_frames": block_frames if mode == "blocks" else None,
    }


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
    if not qconds:
        raise DataError(f"sequence {root}: 'queries' lists no condition folder")
    if database in qconds:
        raise DataError(f"sequence {root}: condition {database!r} is both database and query")
    if int(tolerance) < 0 or int(place_frames) < 1:
        raise ValueError(f"sequence: tolerance must be >= 0 and place_frames >= 1, got {tolerance}, {place_frames}")
    gap = int(tolerance) if gap is None else int(gap)
    if gap < 0:
        raise ValueError(f"sequence: gap must be >= 0, got {gap}")
    conds = [database, *qconds]
    listing = {c: list_images(root / c) for c in conds}
    names = [p.name for p in listing[database]]
    for c in qconds:
        other = [p.name for p in listing[c]]
        if other != names:
            missing = sorted(set(names) - set(other))[:3]
            extra = sorted(set(other) - set(names))[:3]
            raise DataError(
                f"sequence: {root / c} has {len(other)} images and {root / database} has {len(names)}; "
                f"the file names must match (missing in {c}: {missing}, not in {database}: {extra})"
            )
    n = len(names)
    cut = sequence_sections(n, fractions, mode, block_frames, gap)  # checked before the images are read
    images = {c: read_images(listing[c], size) for c in conds}  # each [n, H, W, 3]
    dark_threshold = DARK_THRESHOLD if drop_dark is None else float(drop_dark)
    dark = np.zeros(n, bool)
    for c in conds:  # dark in any used condition -> dark (and dropped everywhere, if drop_dark is set)
        dark |= images[c].reshape(n, -1).mean(1) < dark_threshold
    keep = ~dark if drop_dark is not None else np.ones(n, bool)
    pos = np.arange(n)
    section, in_gap = cut["section"], cut["in_gap"]
    usable = keep & ~in_gap

    def eval_set(s: int) -> EvalArrays:
        idx = pos[usable & (section == s)]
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

    tidx = pos[usable & (section == 0)]
    # A training place: place_frames consecutive frames of one train block, counted from its first non-gap frame.
    chunk = (tidx - cut["origin"][tidx]) // int(place_frames)
    _, place = np.unique(cut["block"][tidx] * (n + 1) + chunk, return_inverse=True)
    place = place.reshape(-1).astype(np.int64)
    train = TrainArrays(
        np.concatenate([images[c][tidx] for c in conds]),
        np.tile(place, len(conds)),
        int(place.max()) + 1 if len(place) else 0,
        positions=np.tile(tidx.astype(np.int64), len(conds)),
        conditions=np.repeat(np.arange(len(conds), dtype=np.int64), len(tidx)),
    )
    names_s = ("train", "val", "test")
    in_section = [(section == s) & ~in_gap for s in range(3)]
    info = {
        "format": "sequence",
        "conditions": conds,
        "database_condition": database,
        "query_conditions": qconds,
        "frames": n,
        "dropped_dark": int((~keep).sum()),
        "gap_frames": int((in_gap & keep).sum()),
        "tolerance": int(tolerance),
        "split_mode": mode,
        "split": list(fractions),
        "block_frames": cut["block_frames"],
        "blocks": {k: len(np.unique(cut["block"][m])) for k, m in zip(names_s, in_section)},
        "section_frames": {k: int(m.sum()) for k, m in zip(names_s, in_section)},
        "dark_threshold": dark_threshold,
        "dark_fraction": {k: float(dark[m].mean()) if m.any() else 0.0 for k, m in zip(names_s, in_section)},
    }
    return ReaderOutput(train, eval_set(1), eval_set(2), [p for c in conds for p in listing[c]], info)


# --------------------------------------------------------------------------- q/db sets
def _split_query_database(positives: list[np.ndarray], n_db: int, split) -> tuple[np.ndarray, np.ndarray]:
    """Sections (0 train, 1 val, 2 test) of queries and database images (rule in the module docstring)."""
    nq = len(positives)
    bq = split_bounds(nq, split)
    qsec = np.searchsorted(bq[1:], np.arange(nq), side="right")
    dsec = np.full(n_db, -1)
    for q in range(nq):  # in query order: the first query naming an image decides its section
        for d in positives[q]:
            if dsec[d] < 0:
                dsec[d] = qsec[q]
    free = np.flatnonzero(dsec < 0)
    if len(free):
        bd = split_bounds(len(free), split)
        dsec[free] = np.searchsorted(bd[1:], np.arange(len(free)), side="right")
    return qsec, dsec


def _qdb_output(
    qimgs: np.ndarray,
    dimgs: np.ndarray,
    qnames: list[str],
    dnames: list[str],
    positives: list[np.ndarray],
    link,
    split,
    info: dict,
    files: list[Path],
) -> ReaderOutput:
    """Cut a query/database set into sections and derive training places (module docstring)."""
    qsec, dsec = _split_query_database(positives, len(dnames), split)
    dropped = 0
    sets = {}
    for s in (0, 1, 2):
        didx = np.flatnonzero(dsec == s)
        local = -np.ones(len(dnames), np.int64)
        local[didx] = np.arange(len(didx))
        qidx, posl = [], []
        for q in np.flatnonzero(qsec == s):
            p = positives[q][dsec[positives[q]] == s]
            if len(p) == 0:
                dropped += 1
                continue
            qidx.append(q)
            posl.append(np.sort(local[p]))
        sets[s] = (didx, qidx, posl)
    # Training places from the train section's links.
    didx, qidx, _ = sets[0]
    links = {}
    for q in qidx:
        p = positives[q][dsec[positives[q]] == 0]
        links[int(q)] = int(link(q, p))
    qs, dbs, labels = _labels_from_links(len(qnames), links) if links else ([], [], np.zeros(0, np.int64))
    train = TrainArrays(
        np.concatenate([_take(qimgs, qs), _take(dimgs, dbs)]), labels, int(labels.max()) + 1 if len(labels) else 0
    )

    def eval_set(s: int) -> EvalArrays:
        didx, qidx, posl = sets[s]
        return EvalArrays(
            _take(dimgs, didx), _take(qimgs, qidx), posl, [dnames[i] for i in didx], [qnames[i] for i in qidx], None
        )

    info = {**info, "dropped_queries": dropped}
    return ReaderOutput(train, eval_set(1), eval_set(2), files, info)


def _gt_index(value, limit: int, what: str, gt_path: Path, folder: Path) -> int:
    try:
        i = int(value)
    except (TypeError, ValueError):
        raise DataError(f"{gt_path}: {what} index {value!r} is not an integer") from None
    if not 0 <= i < limit:
        raise DataError(f"{gt_path}: ground truth names {what} {i}, which does not exist ({folder} has {limit} images)")
    return i


def read_vprbench(
    path: str | os.PathLike,
    size: tuple[int, int],
    split=DEFAULT_SPLIT,
    query_dir: str = "query",
    ref_dir: str = "ref",
    ground_truth: str = "ground_truth_new.npy",
) -> ReaderOutput:
    root = Path(path)
    qdir, ddir, gt_path = root / query_dir, root / ref_dir, root / ground_truth
    qfiles, dfiles = list_images(qdir), list_images(ddir)
    if not gt_path.is_file():
        raise DataError(f"ground truth file not found: {gt_path}")
    try:
        gt = load_npy(gt_path)
    except UnsafePickleError as e:
        raise DataError(str(e)) from e
    except ValueError as e:
        raise DataError(f"{gt_path}: {e}") from e
    if gt.ndim != 2 or gt.shape[1] != 2:
        raise DataError(f"{gt_path}: expected rows [query_index, [ref indices]] (shape (N, 2)), got shape {gt.shape}")
    positives = [np.zeros(0, np.int64) for _ in qfiles]
    for qi, refs in gt:
        q = _gt_index(qi, len(qfiles), "query", gt_path, qdir)
        refs = np.atleast_1d(np.asarray(refs, dtype=object)).ravel()
        positives[q] = np.unique([_gt_index(r, len(dfiles), "reference", gt_path, ddir) for r in refs]).astype(np.int64)
    qimgs, dimgs = read_images(qfiles, size), read_images(dfiles, size)
    middle = lambda q, p: p[(len(p) - 1) // 2]  # p is sorted: the middle positive
    info = {"format": "vprbench", "queries_total": len(qfiles), "database_total": len(dfiles)}
    return _qdb_output(
        qimgs,
        dimgs,
        [f"{query_dir}/{p.name}" for p in qfiles],
        [f"{ref_dir}/{p.name}" for p in dfiles],
        positives,
        middle,
        split,
        info,
        [*qfiles, *dfiles, gt_path],
    )


def parse_utm(path: Path) -> tuple[float, float]:
    """(east, north) from a ``@east@north@...`` file name (gmberton's convention)."""
    fields = path.name.split("@")
    try:
        return float(fields[1]), float(fields[2])
    except (IndexError, ValueError):
        raise DataError(f"{path}: file name is not '@UTM_east@UTM_north@...' (utm format)") from None


def read_utm(
    path: str | os.PathLike,
    size: tuple[int, int],
    split=DEFAULT_SPLIT,
    radius: float = 25.0,
    database_dir: str = "database",
    queries_dir: str = "queries",
) -> ReaderOutput:
    root = Path(path)
    dfiles, qfiles = list_images(root / database_dir), list_images(root / queries_dir)
    dutm = np.array([parse_utm(p) for p in dfiles])  # [Nd, 2]
    qutm = np.array([parse_utm(p) for p in qfiles])  # [Nq, 2]
    tree = cKDTree(dutm)
    positives = [np.sort(np.asarray(p, dtype=np.int64)) for p in tree.query_ball_point(qutm, r=float(radius))]
    qimgs, dimgs = read_images(qfiles, size), read_images(dfiles, size)
    nearest = lambda q, p: p[np.argmin(np.linalg.norm(dutm[p] - qutm[q], axis=1))]
    info = {"format": "utm", "radius_m": float(radius), "queries_total": len(qfiles), "database_total": len(dfiles)}
    return _qdb_output(
        qimgs,
        dimgs,
        [f"{queries_dir}/{p.name}" for p in qfiles],
        [f"{database_dir}/{p.name}" for p in dfiles],
        positives,
        nearest,
        split,
        info,
        [*qfiles, *dfiles],
    )


# --------------------------------------------------------------------------- places
def read_places(
    path: str | os.PathLike, size: tuple[int, int], split=DEFAULT_SPLIT, database: str | None = None, seed: int = 0
) -> ReaderOutput:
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
