"""Readers of query/database sets without training places: ``vprbench`` and ``utm``.

Both cut their queries into sections and derive training places from query-database
links by one rule (:mod:`vprsearch.data.formats.readers`, "Split rule for query/database
sets"); they differ in where the positives come from: a ground-truth file, or UTM
coordinates in the file names.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..safe_pickle import UnsafePickleError, load_npy
from .base import (
    DEFAULT_SPLIT,
    DataError,
    EvalArrays,
    ReaderOutput,
    TrainArrays,
    _take,
    list_images,
    read_images,
    split_bounds,
)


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
    """A ground-truth entry as an index into ``folder``'s images; DataError naming the file otherwise."""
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
    """Read a ``vprbench`` folder (:mod:`vprsearch.data.formats.readers`): queries, references and the
    ground truth's positives; a train query is linked to the middle of its sorted positives."""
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
    """Read a ``utm`` folder (:mod:`vprsearch.data.formats.readers`): positives are the database images
    within ``radius`` metres; a train query is linked to the nearest one."""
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
