"""Procedurally generated forest places: the embedded default data set (no download).

Each image is rendered from (seed, place, condition, view) by
:mod:`vprsearch.data.synthetic_scene` (layouts, seasons, lighting, viewpoint; its names
are re-exported here). ``render_bank`` renders a set of (place, condition, view) triples
and caches it as an ``.npz`` (atomic write) under ``cache_dir``, the env
``VPRSEARCH_CACHE`` or ``~/.cache/vprsearch``, keyed by every setting and
``GENERATOR_VERSION``; ``build_synthetic`` cuts the places into train / val / test.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from ..fileio import atomic_path
from .synthetic_scene import GENERATOR_VERSION, KNOWN_CONDITIONS, SUPERSAMPLE, render_image

__all__ = ["SYNTHETIC_DEFAULTS", "cache_root", "bank_key", "render_bank", "build_synthetic"]


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """Cache folder: the argument, else env ``VPRSEARCH_CACHE``, else ``~/.cache/vprsearch``."""
    if cache_dir is not None:
        return Path(cache_dir)
    env = os.environ.get("VPRSEARCH_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "vprsearch"


# --------------------------------------------------------------------------- banks
def bank_key(seed: int, triples: list[tuple[int, str, int]], size: tuple[int, int]) -> str:
    """Hash of everything that decides a bank's pixels."""
    payload = json.dumps(
        {
            "v": GENERATOR_VERSION,
            "ss": SUPERSAMPLE,
            "seed": int(seed),
            "size": [int(size[0]), int(size[1])],
            "triples": [list(t) for t in triples],
        }
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def render_bank(
    seed: int,
    triples: list[tuple[int, str, int]],
    size: tuple[int, int],
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
) -> np.ndarray:
    """Render (place, condition, view) triples: uint8 [N, H, W, 3] RGB, in the given order.

    With ``use_cache`` the bank is read from / written to ``<cache_root>/synthetic-<key>.npz``
    (written to a temporary file in the same folder and renamed, so readers never see a
    partial file).
    """
    path = cache_root(cache_dir) / f"synthetic-{bank_key(seed, triples, size)}.npz"
    if use_cache and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return z["images"]
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache file is re-rendered and replaced
    images = (
        np.stack([render_image(seed, p, c, v, size) for p, c, v in triples])
        if triples
        else np.zeros((0, int(size[0]), int(size[1]), 3), np.uint8)
    )
    if use_cache:
        with atomic_path(path, fsync=False) as tmp, open(tmp, "wb") as f:
            np.savez(f, images=images)
    return images


# --------------------------------------------------------------------------- data set
# Defaults: 100 training places, the same 400 training images as before (a trial's cost is
# dominated by training on them, so it is unchanged), and 200 validation and 200 test places,
# so each evaluation split has 200 database images and 600 queries (3 query conditions).
# The earlier default, 200 places cut 50/25/25, gave 150 validation queries: a Recall@1
# resolution of 0.0067 and a standard error near 0.04, too coarse for BCR's R_F - R_B.
# Cost, measured with 1 thread (ForestsNet width 16, 64x64, 20 epochs, depth 18 / 50):
# encoding the validation split was 0.9 % / 1.5 % of training with 200 images and is
# 3.2 % / 3.2 % with 800, i.e. about 2 % extra per trial; the paired bootstrap of BCR adds
# 0.03 s. Rendering the 2000-image bank takes about 12 s once, then it is cached. The
# bank's cache key hashes every (place, condition, view), so it changed with the defaults.
SYNTHETIC_DEFAULTS = {
    "places": 500,
    "conditions": list(KNOWN_CONDITIONS),
    "database": "summer",
    "queries": None,
    "views": 1,
    "split": (0.2, 0.4, 0.4),
}


def build_synthetic(
    size: tuple[int, int],
    seed: int = 0,
    places: int = 500,
    conditions: list[str] | None = None,
    database: str = "summer",
    queries: list[str] | None = None,
    views: int = 1,
    split=(0.2, 0.4, 0.4),
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
):
    """The synthetic train / val / test splits (``formats.ReaderOutput``).

    Defaults (``SYNTHETIC_DEFAULTS``): 500 places cut 20/40/40, i.e. 100 training places
    (400 images) and 200 places for each of val and test (200 database images and 600
    queries each).

    Places ``0 .. places-1`` are cut into contiguous blocks by ``split`` (layouts are
    independent draws, so contiguous blocks are random place sets). Train: every place of
    the train block under every condition (database and queries), ``views`` views each,
    labelled by place. Val / test: database = view 0 of ``database``; queries = view 0 of
    each query condition (default: every other condition), listed condition by condition.
    A database and a query image of one place still differ in viewpoint, because the view
    is drawn from (seed, place, condition, view).
    """
    from .formats.base import ReaderOutput, TrainArrays

    queries = _check_conditions(conditions, database, queries)
    if int(places) < 3 or int(views) < 1:
        raise ValueError(f"synthetic: places must be >= 3 and views >= 1, got places={places}, views={views}")
    blocks = _place_blocks(int(places), split)
    used = [database, *queries]
    train_t = [(p, c, v) for p in blocks[0] for c in used for v in range(int(views))]
    eval_t = [(p, c, 0) for s in (1, 2) for c in used for p in blocks[s]]
    bank = render_bank(seed, train_t + eval_t, size, cache_dir=cache_dir, use_cache=use_cache)
    first = blocks[0][0]
    train = TrainArrays(bank[: len(train_t)], np.array([p - first for p, _, _ in train_t], np.int64), len(blocks[0]))
    val_end = len(train_t) + len(blocks[1]) * len(used)
    val = _eval_arrays(bank[len(train_t) : val_end], blocks[1], database, queries)
    test = _eval_arrays(bank[val_end:], blocks[2], database, queries)
    info = {
        "format": "synthetic",
        "generator_version": GENERATOR_VERSION,
        "places": int(places),
        "conditions": used,
        "database_condition": database,
        "query_conditions": queries,
        "views": int(views),
        "cache_key": bank_key(seed, train_t + eval_t, size),
    }
    return ReaderOutput(train, val, test, [], info)


def _check_conditions(conditions: list[str] | None, database: str, queries: list[str] | None) -> list[str]:
    """The query conditions (default: every condition but the database's); ValueError
    (one line) for an unknown condition or a database / query choice outside them."""
    conditions = list(KNOWN_CONDITIONS) if conditions is None else list(conditions)
    for c in conditions:
        if c not in KNOWN_CONDITIONS:
            raise ValueError(f"synthetic: unknown condition {c!r}; allowed: {list(KNOWN_CONDITIONS)}")
    if database not in conditions:
        raise ValueError(f"synthetic: database condition {database!r} is not among conditions {conditions}")
    queries = [c for c in conditions if c != database] if queries is None else list(queries)
    bad = [c for c in queries if c not in conditions or c == database]
    if bad or not queries:
        raise ValueError(
            f"synthetic: query conditions {queries} must be a non-empty subset of {conditions} "
            f"without the database condition {database!r}"
        )
    return queries


def _place_blocks(places: int, split) -> list[list[int]]:
    """The train / val / test place numbers: contiguous blocks of ``0 .. places-1`` cut by ``split``."""
    from .formats.base import split_bounds

    bounds = split_bounds(places, split)
    blocks = [list(range(bounds[s], bounds[s + 1])) for s in range(3)]
    if min(len(b) for b in blocks) == 0:
        raise ValueError(f"synthetic: split {tuple(split)} of {places} places leaves an empty section")
    return blocks


def _eval_arrays(images: np.ndarray, block: list[int], database: str, queries: list[str]):
    """One evaluation split from its rendered ``images``: the block's database images, then
    its queries condition by condition (``formats.EvalArrays``; place p's positive is p)."""
    from .formats.base import EvalArrays

    n = len(block)
    name = lambda p, c: f"place{p:05d}/{c}"
    return EvalArrays(
        images[:n],
        images[n : n * (1 + len(queries))],
        [np.array([i], np.int64) for _ in queries for i in range(n)],
        [name(p, database) for p in block],
        [name(p, c) for c in queries for p in block],
        [c for c in queries for _ in block],
    )
