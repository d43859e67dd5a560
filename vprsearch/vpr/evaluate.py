"""Retrieval evaluation: descriptors -> codes -> faiss search -> Recall@N, PR, AUC.

Search per code (vpr/codes.py):
- ``float``: ``faiss.IndexFlatIP`` on L2-normalised descriptors (cosine); score =
  similarity.
- ``uint8``: ``faiss.IndexFlat(D, METRIC_Lp)`` with ``metric_arg = p`` on the Eq. 6
  values: Minkowski distance of order p, ROADL Eq. 18,
  ``D(X, Y) = (sum_i |x_i - y_i|^p)^(1/p)``. faiss returns the sum without the
  root; the root is applied here so reported distances are Eq. 18's (ranking
  is the same). ``p = 2`` uses ``IndexFlatL2`` (the same sum, faster),
  ``p = inf`` uses ``METRIC_Linf``. Needs p >= 1 (a metric).
- ``bits``, ``sign``: ``faiss.IndexBinaryFlat`` (Hamming). On {0,1} codes every
  Minkowski order ranks like Hamming, so ``minkowski_p`` is not used.

Metrics (all fractions):
- Recall@N (cumulative): fraction of queries with at least one positive among
  the top N; N larger than the database is clamped to its size. Each carries a
  Wilson 95 % interval (``vprsearch.intervals``): a recall over n queries moves in
  steps of 1 / n and its noise is about sqrt(R (1 - R) / n).
- PR curve from the top-1 match score (VPR-Bench): each query's top-1 match has
  a confidence (similarity, or minus distance); sorting queries by it and
  accepting the top t, a query is a true positive when accepted with a correct
  top-1, a false positive when accepted with a wrong one, a false negative when
  its top-1 is correct but rejected. Precision = TP / (TP + FP), recall =
  TP / (#queries whose top-1 is correct), so recall reaches 1 at the lowest
  threshold, where precision = Recall@1. Tied confidences enter together.
- Ties: confidences within ``TIE_RTOL * max(1, max |confidence|)`` of their
  neighbour in sorted order are one tie (they enter together). Exact float
  equality is not used because the cosine of two identical float32 descriptors
  is 1 only up to rounding that depends on the BLAS / faiss kernel (FMA, summation
  order, SIMD width): on some CPUs it comes out a few ulps below 1, which would
  split a tie and change precision. ``TIE_RTOL = 1e-6`` is 8-16 float32 ulps at
  1.0, above that kernel noise and far below real differences between matches
  (Hamming distances differ by at least 1; uint8 Minkowski distances are scaled
  by their magnitude through ``max |confidence|``).
- AUC-PR: step-wise integration ``sum_k (R_k - R_{k-1}) P_k`` with R_0 = 0
  (average precision; no linear interpolation between points).
  ``auc_pr_trapezoid`` (trapezoid rule from (0, P_1), as VPR-Bench's sklearn
  ``auc`` does) is reported too.
- Precision at recall r in {0, 20, 40, 60, 80, 100} %: interpolated
  ``max{P_k : R_k >= r}`` (ROADL-VPRSI Tables 1-3).
- Extended precision (Ferrarini et al. 2020, RA-L, "Exploring performance bounds
  of visual place recognition using extended precision"):
  ``EP = (P_R0 + R_P100) / 2`` with P_R0 the precision at the minimum recall
  (the first, most confident point of the curve, not interpolated) and R_P100
  the largest recall reached at precision 1 (0 if none).

Queries with no positives: they count as misses in Recall@N (the denominator is
every query) and stay in the PR curve, where their top-1 is always wrong (a false
positive when accepted). If no query has a correct top-1, recall is undefined;
the curve is then all zeros and AUC, P@R and EP are 0.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import faiss
import numpy as np
import torch
from scipy.integrate import trapezoid  # np.trapezoid needs numpy >= 2

from vprsearch.intervals import wilson
from vprsearch.vpr.codes import BINARY_CODES, Calibration, bytes_per_descriptor, check_code, encode

RECALL_LEVELS: tuple[int, ...] = (0, 20, 40, 60, 80, 100)  # percent, ROADL's tables
# the N of every Recall@N a trial and ``vprsearch evaluate`` report
RECALL_NS: tuple[int, ...] = (1, 5, 10, 20)
# Relative tolerance under which two top-1 confidences are a tie (module docstring, "Ties").
TIE_RTOL = 1e-6


def _check_inputs(db: np.ndarray, queries: np.ndarray, positives: Sequence) -> list[np.ndarray]:
    if db.ndim != 2 or queries.ndim != 2:
        raise ValueError(f"db and queries must be 2-D [N, D], got {db.shape} and {queries.shape}")
    if db.shape[1] != queries.shape[1]:
        raise ValueError(f"db dim {db.shape[1]} != queries dim {queries.shape[1]}")
    if db.shape[0] == 0 or queries.shape[0] == 0:
        raise ValueError(f"empty db or queries: {db.shape[0]} db, {queries.shape[0]} queries")
    if len(positives) != queries.shape[0]:
        raise ValueError(f"positives has {len(positives)} entries, expected one per query ({queries.shape[0]})")
    out = []
    for q, pos in enumerate(positives):
        pos = np.asarray(pos, dtype=np.int64).reshape(-1)
        if pos.size and (pos.min() < 0 or pos.max() >= db.shape[0]):
            raise ValueError(f"positives[{q}] has indices outside [0, {db.shape[0]}): {pos.tolist()}")
        out.append(pos)
    return out


def search(
    db: np.ndarray,
    queries: np.ndarray,
    k: int,
    code: str = "float",
    minkowski_p: float = 2.0,
    calibration: Calibration | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Top-k search with the index for ``code`` (``calibration``: Eq. 6's min / max, or per descriptor).

    Returns (indices int64 [Nq, k], confidence float64 [Nq, k] — higher is more
    similar: similarity for float, minus the distance otherwise — and the search
    time in seconds). Encoding is not timed.
    """
    check_code(code)
    db_c, q_c = encode(db, code, calibration), encode(queries, code, calibration)
    dim = db.shape[1]
    if code in BINARY_CODES:
        index = faiss.IndexBinaryFlat(8 * db_c.shape[1])  # bits; padding shared by both sides
    elif code == "float":
        index = faiss.IndexFlatIP(dim)
    else:
        p = float(minkowski_p)
        if not (p >= 1.0):
            raise ValueError(f"minkowski_p must be >= 1 (or inf), got {minkowski_p!r}")
        if math.isinf(p):
            index = faiss.IndexFlat(dim, faiss.METRIC_Linf)
        elif p == 2.0:
            # same sum |x - y|^2 as METRIC_Lp with p = 2, on faiss's fast BLAS path
            index = faiss.IndexFlatL2(dim)
        else:
            index = faiss.IndexFlat(dim, faiss.METRIC_Lp)
            index.metric_arg = p
        db_c, q_c = db_c.astype(np.float32), q_c.astype(np.float32)
    index.add(db_c)
    t0 = time.perf_counter()
    dist, idx = index.search(q_c, k)  # [Nq, k] each
    seconds = time.perf_counter() - t0
    dist = dist.astype(np.float64)
    if code == "float":
        conf = dist  # inner product = cosine
    elif code == "uint8" and not math.isinf(float(minkowski_p)):
        conf = -np.power(np.maximum(dist, 0.0), 1.0 / float(minkowski_p))  # Eq. 18's root
    else:
        conf = -dist
    return idx.astype(np.int64), conf, seconds


def _tie_ends(conf_sorted: np.ndarray, rtol: float = TIE_RTOL) -> np.ndarray:
    """Last index of each run of tied values in ``conf_sorted`` (sorted, most confident first).

    Neighbours closer than ``rtol * max(1, max |conf|)`` are tied; a run can chain
    (a, a - tol/2, a - tol) but never across a gap wider than the tolerance, so
    values that are equal up to kernel rounding never split (module docstring).
    """
    conf_sorted = np.asarray(conf_sorted, dtype=np.float64)
    if conf_sorted.size == 0:
        return np.zeros(0, dtype=np.int64)
    finite = conf_sorted[np.isfinite(conf_sorted)]
    scale = max(1.0, float(np.max(np.abs(finite)))) if finite.size else 1.0
    gaps = -np.diff(conf_sorted)  # >= 0 for sorted input; inf - inf is nan: a tie
    new_group = gaps > rtol * scale
    return np.r_[np.nonzero(new_group)[0], conf_sorted.size - 1].astype(np.int64)


def pr_curve(confidence: np.ndarray, correct: np.ndarray, rtol: float = TIE_RTOL) -> dict:
    """PR curve from top-1 confidences [Nq] and correctness [Nq] (module docstring).

    Returns ``{"precision", "recall", "thresholds"}`` as float arrays, one point per
    distinct confidence, from the most confident threshold down. Confidences within
    ``rtol * max(1, max |confidence|)`` of each other are one tie and enter together
    (see "Ties" in the module docstring: float32 kernels differ in the last bits,
    so exact equality would make the curve depend on the CPU). The threshold of a
    tie is its lowest confidence.
    """
    confidence = np.asarray(confidence, dtype=np.float64)
    correct = np.asarray(correct, dtype=bool)
    order = np.argsort(-confidence, kind="stable")  # most confident first
    conf_sorted, corr_sorted = confidence[order], correct[order]
    tp = np.cumsum(corr_sorted)  # [Nq]
    fp = np.cumsum(~corr_sorted)
    # keep the last index of each run of tied confidences: ties enter together
    last = _tie_ends(conf_sorted, rtol)
    tp, fp = tp[last].astype(np.float64), fp[last].astype(np.float64)
    n_correct = float(correct.sum())
    precision = tp / (tp + fp)
    recall = tp / n_correct if n_correct > 0 else np.zeros_like(tp)
    if n_correct == 0:
        precision = np.zeros_like(tp)
    return {"precision": precision, "recall": recall, "thresholds": conf_sorted[last]}


def pr_summary(precision: np.ndarray, recall: np.ndarray) -> dict:
    """AUC-PR (step-wise and trapezoid), interpolated P at recall levels, extended precision."""
    precision, recall = np.asarray(precision, float), np.asarray(recall, float)
    auc_step = float(np.sum(np.diff(np.r_[0.0, recall]) * precision))
    auc_trap = float(trapezoid(np.r_[precision[0], precision], np.r_[0.0, recall]))
    p_at_r = {}
    for level in RECALL_LEVELS:
        mask = recall >= level / 100.0 - 1e-12
        p_at_r[level] = float(precision[mask].max()) if mask.any() else 0.0
    p_r0 = float(precision[0])
    at_p100 = recall[precision >= 1.0 - 1e-12]
    r_p100 = float(at_p100.max()) if at_p100.size else 0.0
    return {
        "auc_pr": auc_step,
        "auc_pr_trapezoid": auc_trap,
        "precision_at_recall": p_at_r,
        "p_r0": p_r0,
        "r_p100": r_p100,
        "extended_precision": 0.5 * (p_r0 + r_p100),
    }


def evaluate_retrieval(
    db: np.ndarray,
    queries: np.ndarray,
    positives: list[np.ndarray],
    code: str = "float",
    minkowski_p: float = 2.0,
    ns: Sequence[int] = RECALL_NS,
    calibration: Calibration | None = None,
) -> dict:
    """Evaluate retrieval of ``queries`` [Nq, D] against ``db`` [Nd, D] (float32).

    ``positives[q]`` holds the database indices that are correct for query q.
    Returns a dict with ``recall@N`` for each N in ``ns``, its Wilson 95 % interval
    ``recall@N_ci`` ([lo, hi], ``vprsearch.intervals.wilson``), the per-query hits
    ``hits@N`` (bool [Nq]: a positive among the top N; for paired comparisons such as
    BCR's R_F - R_B), ``pr_curve``
    (precision/recall/thresholds arrays), ``auc_pr``, ``auc_pr_trapezoid``,
    ``precision_at_recall`` ({0: .., 20: .., .., 100: ..}), ``p_r0``, ``r_p100``,
    ``extended_precision``, ``matching_ms_per_query``, ``bytes_per_descriptor``,
    ``topk_indices`` [Nq, k], ``topk_scores`` [Nq, k] (confidence, higher = closer),
    ``top1_correct`` [Nq], and counts. Definitions in the module docstring. The numpy
    arrays (``hits@N``, ``topk_*``, ``top1_correct``, the curve) are the only values
    that are not JSON-able; everything else is plain floats, ints and lists.
    """
    db, queries = np.asarray(db, dtype=np.float32), np.asarray(queries, dtype=np.float32)
    pos = _check_inputs(db, queries, positives)
    ns = [int(n) for n in ns]
    if not ns or min(ns) < 1:
        raise ValueError(f"ns must be positive integers, got {ns}")
    n_db, n_q = db.shape[0], queries.shape[0]
    k = min(max(ns), n_db)
    idx, conf, seconds = search(db, queries, k, code, minkowski_p, calibration)
    # hits[q, j]: the j-th retrieved image is a positive of query q
    hits = np.stack([np.isin(idx[q], pos[q]) for q in range(n_q)])  # [Nq, k] bool
    result: dict = {}
    hit_vectors = {}
    for n in ns:
        hit_n = hits[:, : min(n, n_db)].any(axis=1)  # [Nq] bool
        hit_vectors[f"hits@{n}"] = hit_n
        result[f"recall@{n}"] = float(hit_n.mean())
        result[f"recall@{n}_ci"] = list(wilson(int(hit_n.sum()), n_q))
    top1_correct = hits[:, 0]
    curve = pr_curve(conf[:, 0], top1_correct)
    result["pr_curve"] = curve
    result.update(pr_summary(curve["precision"], curve["recall"]))
    result.update(
        code=code,
        minkowski_p=float(minkowski_p) if code == "uint8" else None,
        matching_ms_per_query=1000.0 * seconds / n_q,
        bytes_per_descriptor=bytes_per_descriptor(db.shape[1], code),
        topk_indices=idx,
        topk_scores=conf,
        top1_correct=top1_correct,
        **hit_vectors,
        num_queries=n_q,
        num_db=n_db,
        num_queries_without_positives=int(sum(p.size == 0 for p in pos)),
    )
    return result


def _default_normalise(x: torch.Tensor) -> torch.Tensor:
    return x.float() / 255.0  # [B, 3, H, W] in [0, 1]


def encode_images(
    model: torch.nn.Module,
    images_uint8: torch.Tensor | np.ndarray,
    batch_size: int = 32,
    normalise_fn: Callable[[torch.Tensor], torch.Tensor] | None = None,
    device: torch.device | str | None = None,
) -> tuple[np.ndarray, float]:
    """Descriptors of uint8 images [N, 3, H, W] with ``model`` in eval mode.

    Runs under ``torch.inference_mode()`` in batches of ``batch_size``;
    ``normalise_fn`` maps a uint8 batch to the model's float input (default
    x / 255). The model's train/eval mode is restored afterwards. ``device``
    (default: where the model's parameters are) encodes there; the descriptors come
    back to the host, where faiss searches them. Returns (float32 descriptors [N, D],
    encoding milliseconds per image).
    """
    images = torch.as_tensor(images_uint8)
    if images.dtype != torch.uint8 or images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be uint8 [N, 3, H, W], got {images.dtype} {tuple(images.shape)}")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")
    normalise_fn = normalise_fn or _default_normalise
    first = next(iter(model.parameters()), None)
    dev = torch.device(device) if device is not None else (first.device if first is not None else torch.device("cpu"))
    model.to(dev)
    was_training = model.training
    model.eval()
    outs = []
    t0 = time.perf_counter()
    try:
        with torch.inference_mode():
            for start in range(0, images.shape[0], int(batch_size)):
                batch = normalise_fn(images[start : start + int(batch_size)].to(dev))  # [b, 3, H, W]
                outs.append(model(batch).float().cpu())  # [b, D]
    finally:
        model.train(was_training)
    seconds = time.perf_counter() - t0
    n = images.shape[0]
    desc = torch.cat(outs).numpy().astype(np.float32) if outs else np.zeros((0, 0), np.float32)
    return desc, (1000.0 * seconds / n if n else 0.0)
