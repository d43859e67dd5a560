"""Readers of standard VPR folder layouts, returning numpy splits (train / val / test).

Formats (``spec["format"]``):

- ``sequence`` (Nordland style): ``<path>/<condition>/<frame files>``; every condition
  folder holds the same file names, same name = same place. A query's positives are the
  database frames within ``tolerance`` positions (in the sorted name list) of its own.
  ``drop_dark`` (mean intensity 0..255 below it) drops a frame from the database *and*
  every query condition. The route is cut into contiguous sections (``split``, default
  60/20/20, in route order train, val, test); the first ``gap`` (default ``tolerance``)
  frames of the val and test sections are left out so no evaluated frame is within
  tolerance of a frame of another section. Training places: ``place_frames`` consecutive
  frames of the train section (all used conditions) form one place; the default,
  ``2 * tolerance + 1``, groups frames that evaluation would count as the same place
  (with one frame per place, Nordland gives 2 images per class and nothing is learnt).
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

from .safe_pickle import UnsafePickleError, load_npy

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
DEFAULT_SPLIT = (0.6, 0.2, 0.2)


class DataError(ValueError):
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
def read_sequence(path: str | os.PathLike, size: tuple[int, int], split=DEFAULT_SPLIT, database: str = "summer",
                  queries: str | list[str] = "winter", tolerance: int = 2, drop_dark: float | None = None,
                  place_frames: int | None = None, gap: int | None = None) -> ReaderOutput:
    root = Path(path)
    place_frames = 2 * int(tolerance) + 1 if place_frames is None else place_frames
    qconds = [queries] if isinstance(queries, str) else list(queries)
    if not qconds:
        raise DataError(f"sequence {root}: 'queries' lists no condition folder")
    if database in qconds:
        raise DataError(f"sequence {root}: condition {database!r} is both database and query")
    if int(tolerance) < 0 or int(place_frames) < 1:
        raise ValueError(f"sequence: tolerance must be >= 0 and place_frames >= 1, got {tolerance}, {place_frames}")
    gap = int(tolerance) if gap is None else int(gap)
    conds = [database, *qconds]
    listing = {c: list_images(root / c) for c in conds}
    names = [p.name for p in listing[database]]
    for c in qconds:
        other = [p.name for p in listing[c]]
        if other != names:
            missing = sorted(set(names) - set(other))[:3]
            extra = sorted(set(other) - set(names))[:3]
            raise DataError(f"sequence: {root / c} has {len(other)} images and {root / database} has {len(names)}; "
                            f"the file names must match (missing in {c}: {missing}, not in {database}: {extra})")
    images = {c: read_images(listing[c], size) for c in conds}  # each [n, H, W, 3]
    n = len(names)
    keep = np.ones(n, bool)
    if drop_dark is not None:
        for c in conds:  # dark in any used condition -> dropped everywhere (consistent)
            keep &= images[c].reshape(n, -1).mean(1) >= float(drop_dark)
    bounds = split_bounds(n, split)
    pos = np.arange(n)
    section = np.searchsorted(bounds[1:], pos, side="right")  # 0 train, 1 val, 2 test
    in_gap = np.zeros(n, bool)
    for b in bounds[1:3]:
        in_gap |= (pos >= b) & (pos < b + gap)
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
        return EvalArrays(images[database][idx], np.concatenate(qimg), posl,
                          [f"{database}/{names[p]}" for p in idx], qname, qcond)

    tidx = pos[keep & (section == 0)]
    _, place = np.unique((tidx - bounds[0]) // int(place_frames), return_inverse=True)
    train = TrainArrays(np.concatenate([images[c][tidx] for c in conds]), np.tile(place.astype(np.int64), len(conds)),
                        int(place.max()) + 1 if len(place) else 0,
                        positions=np.tile(tidx.astype(np.int64), len(conds)),
                        conditions=np.repeat(np.arange(len(conds), dtype=np.int64), len(tidx)))
    info = {"format": "sequence", "conditions": conds, "database_condition": database, "query_conditions": qconds,
            "frames": n, "dropped_dark": int((~keep).sum()), "gap_frames": int((in_gap & keep).sum()),
            "tolerance": int(tolerance)}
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


def _qdb_output(qimgs: np.ndarray, dimgs: np.ndarray, qnames: list[str], dnames: list[str],
                positives: list[np.ndarray], link, split, info: dict, files: list[Path]) -> ReaderOutput:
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
    train = TrainArrays(np.concatenate([_take(qimgs, qs), _take(dimgs, dbs)]), labels,
                        int(labels.max()) + 1 if len(labels) else 0)

    def eval_set(s: int) -> EvalArrays:
        didx, qidx, posl = sets[s]
        return EvalArrays(_take(dimgs, didx), _take(qimgs, qidx), posl, [dnames[i] for i in didx],
                          [qnames[i] for i in qidx], None)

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


def read_vprbench(path: str | os.PathLike, size: tuple[int, int], split=DEFAULT_SPLIT, query_dir: str = "query",
                  ref_dir: str = "ref", ground_truth: str = "ground_truth_new.npy") -> ReaderOutput:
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
    return _qdb_output(qimgs, dimgs, [f"{query_dir}/{p.name}" for p in qfiles], [f"{ref_dir}/{p.name}" for p in dfiles],
                       positives, middle, split, info, [*qfiles, *dfiles, gt_path])


def parse_utm(path: Path) -> tuple[float, float]:
    """(east, north) from a ``@east@north@...`` file name (gmberton's convention)."""
    fields = path.name.split("@")
    try:
        return float(fields[1]), float(fields[2])
    except (IndexError, ValueError):
        raise DataError(f"{path}: file name is not '@UTM_east@UTM_north@...' (utm format)") from None


def read_utm(path: str | os.PathLike, size: tuple[int, int], split=DEFAULT_SPLIT, radius: float = 25.0,
             database_dir: str = "database", queries_dir: str = "queries") -> ReaderOutput:
    root = Path(path)
    dfiles, qfiles = list_images(root / database_dir), list_images(root / queries_dir)
    dutm = np.array([parse_utm(p) for p in dfiles])  # [Nd, 2]
    qutm = np.array([parse_utm(p) for p in qfiles])  # [Nq, 2]
    tree = cKDTree(dutm)
    positives = [np.sort(np.asarray(p, dtype=np.int64)) for p in tree.query_ball_point(qutm, r=float(radius))]
    qimgs, dimgs = read_images(qfiles, size), read_images(dfiles, size)
    nearest = lambda q, p: p[np.argmin(np.linalg.norm(dutm[p] - qutm[q], axis=1))]
    info = {"format": "utm", "radius_m": float(radius), "queries_total": len(qfiles), "database_total": len(dfiles)}
    return _qdb_output(qimgs, dimgs, [f"{queries_dir}/{p.name}" for p in qfiles],
                       [f"{database_dir}/{p.name}" for p in dfiles], positives, nearest, split, info, [*qfiles, *dfiles])


# --------------------------------------------------------------------------- places
def read_places(path: str | os.PathLike, size: tuple[int, int], split=DEFAULT_SPLIT, database: str | None = None,
                seed: int = 0) -> ReaderOutput:
    root = Path(path)
    if not root.is_dir():
        raise DataError(f"folder not found: {root}")
    folders = sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: _natural_key(p.name))
    if not folders:
        raise DataError(f"no place folders in {root} (places format: one sub-folder per place)")
    listing = [list_images(f) for f in folders]
    order = np.random.default_rng(seed).permutation(len(folders))  # places are unordered: shuffle, then cut
    bounds = split_bounds(len(folders), split)
    sections = [order[bounds[s]:bounds[s + 1]] for s in range(3)]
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
        return EvalArrays(read_images(dfiles, size), read_images([qfiles[i] for i in keepq], size),
                          [posl[i] for i in keepq], [rel(p) for p in dfiles], [rel(qfiles[i]) for i in keepq], None)

    info = {"format": "places", "places": len(folders)}
    return ReaderOutput(train, eval_set(1), eval_set(2), files, info)


READERS = {"sequence": read_sequence, "vprbench": read_vprbench, "utm": read_utm, "places": read_places}
