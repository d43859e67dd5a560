"""Training losses for place descriptors: pair masks, multi-similarity with its miner.

VPR's own recipe (GSV-Cities, Ali-bey et al. 2022; MixVPR, 2023) trains descriptors with
a metric-learning loss over batches of P places x K images, not a classifier. This
module gives the pieces:

* :func:`pair_masks` — which pairs of a batch are positives and which are negatives.
  With route positions (sequence data) a pair is positive when the two frames are at
  most ``positive_radius`` frames apart, and negative only when they are more than
  ``tolerance`` frames apart: frames that evaluation would count as the same place are
  never pushed apart. Without positions, same label = positive, other label = negative.
* :func:`multi_similarity_loss` — Wang et al. 2019 (CVPR), "Multi-Similarity Loss with
  General Pair Weighting", Eqs. 9-11 (mining) and 12 (loss), on cosine similarities
  S = D D^T of unit-norm descriptors:

      mining (eps = epsilon):   keep negative k of anchor i if  S_ik + eps > min_{j in P_i} S_ij
                                keep positive j of anchor i if  S_ij - eps < max_{k in N_i} S_ik
      loss = 1/m sum_i [ 1/alpha log(1 + sum_{j in P_i'} exp(-alpha (S_ij - base)))
                        + 1/beta  log(1 + sum_{k in N_i'} exp( beta (S_ik - base))) ]

  over the m anchors that keep at least one positive and one negative. Defaults alpha 2,
  beta 50, base (lambda) 0.5, epsilon 0.1: the paper's values for its retrieval
  benchmarks and the defaults of pytorch-metric-learning's MultiSimilarityLoss /
  MultiSimilarityMiner, which GSV-Cities and MixVPR use.
* :func:`similarity_distillation_loss` — matching the student's batch similarity matrix
  to a (frozen) teacher's: mean((S_student - S_teacher)^2) over off-diagonal pairs.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["LOSSES", "pair_masks", "multi_similarity_loss", "similarity_distillation_loss"]

LOSSES = ("multi_similarity", "cross_entropy")


def pair_masks(
    labels: Tensor, positions: Tensor | None = None, *, tolerance: int = 0, positive_radius: int = 0
) -> tuple[Tensor, Tensor]:
    """(positive, negative) bool masks [B, B] of a batch; the diagonal is in neither.

    ``labels`` int64 [B]: place labels. ``positions`` int64 [B] or None: route position of
    each image (sequence data). With positions: positive iff |p_i - p_j| <= positive_radius,
    negative iff |p_i - p_j| > max(tolerance, positive_radius). Without: by label.
    """
    b = labels.shape[0]
    eye = torch.eye(b, dtype=torch.bool, device=labels.device)
    if positions is None:
        same = labels[:, None] == labels[None, :]  # [B, B]
        return same & ~eye, ~same
    gap = (positions[:, None] - positions[None, :]).abs()  # [B, B] frames apart
    pos = (gap <= int(positive_radius)) & ~eye
    neg = gap > max(int(tolerance), int(positive_radius))
    return pos, neg


def multi_similarity_loss(
    desc: Tensor,
    pos_mask: Tensor,
    neg_mask: Tensor,
    *,
    alpha: float = 2.0,
    beta: float = 50.0,
    base: float = 0.5,
    epsilon: float = 0.1,
) -> tuple[Tensor, int]:
    """Multi-similarity loss with its online miner (module docstring); returns (loss, anchors used).

    ``desc`` [B, D] unit-norm descriptors; masks [B, B] from :func:`pair_masks`. When no
    anchor keeps a mined positive and negative the loss is 0 (with a graph, so backward works).
    """
    sim = desc @ desc.t()  # [B, B] cosine similarities
    big = torch.finfo(sim.dtype).max
    with torch.no_grad():  # the miner selects pairs; it is not differentiated
        min_pos = torch.where(pos_mask, sim, torch.full_like(sim, big)).min(1, keepdim=True).values  # [B, 1]
        max_neg = torch.where(neg_mask, sim, torch.full_like(sim, -big)).max(1, keepdim=True).values  # [B, 1]
        hard_neg = neg_mask & (sim + epsilon > min_pos)  # [B, B]
        hard_pos = pos_mask & (sim - epsilon < max_neg)  # [B, B]
        anchors = hard_pos.any(1) & hard_neg.any(1)  # [B]
    m = int(anchors.sum())
    if m == 0:
        return desc.sum() * 0.0, 0
    # log(1 + sum exp(z)) over the mined pairs only: masked-out entries get -inf (exp -> 0)
    neg_inf = torch.full_like(sim, float("-inf"))
    zp = torch.where(hard_pos, -alpha * (sim - base), neg_inf)[anchors]  # [m, B]
    zn = torch.where(hard_neg, beta * (sim - base), neg_inf)[anchors]  # [m, B]
    zeros = torch.zeros(m, 1, dtype=sim.dtype, device=sim.device)  # the "1 +" inside the log
    pos_term = torch.logsumexp(torch.cat([zeros, zp], 1), 1) / alpha  # [m]
    neg_term = torch.logsumexp(torch.cat([zeros, zn], 1), 1) / beta  # [m]
    return (pos_term + neg_term).mean(), m


def similarity_distillation_loss(student: Tensor, teacher: Tensor) -> Tensor:
    """mean over i != j of (s_i . s_j - t_i . t_j)^2 for unit-norm [B, D] descriptors.

    Matches the geometry of the teacher's descriptor space, not its coordinates, so the
    student may have another dimension than the teacher.
    """
    s = student @ student.t()  # [B, B]
    t = teacher @ teacher.t()  # [B, B]
    off = ~torch.eye(s.shape[0], dtype=torch.bool, device=s.device)
    return ((s - t)[off] ** 2).mean()
