"""Descriptor losses (thesis ch. 3 and "Improving HardNet"): hardest-in-batch triplet margin
with anchor swap and the near-duplicate mask, and the generalised loss for n positives per
class. Each returns the loss and the per-pair (per-class) edge e = d_pos - d_neg, which the
trainer averages per patch set for dataset reduction and loss heatmaps."""

from __future__ import annotations

import torch

NEAR_DUPLICATE = 0.008  # negatives this close to the anchor are the same patch, not negatives


def pairwise(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """L2 distances (n, m) between rows of a (n, d) and b (m, d), stable near zero."""
    d2 = (a * a).sum(1, keepdim=True) + (b * b).sum(1)[None] - 2 * a @ b.T
    return torch.sqrt(d2.clamp_min(0) + 1e-8)


def hardest_triplet(
    anchors: torch.Tensor, positives: torch.Tensor, margin: float = 1.0, anchor_swap: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean of max(0, margin + d_pos - d_neg), edge per pair (n,)).

    anchors[i] and positives[i] are the same point; the hardest negative of pair i is the
    closest non-matching positive to anchor i (and, with anchor swap, the closest
    non-matching anchor to positive i), ignoring near duplicates.
    """
    if anchors.shape != positives.shape or anchors.ndim != 2 or len(anchors) < 2:
        raise ValueError(
            f"need two (n >= 2, d) batches of equal shape, got "
            f"{tuple(anchors.shape)} and {tuple(positives.shape)}"
        )
    D = pairwise(anchors, positives)
    pos = D.diagonal()
    blocked = torch.eye(len(D), dtype=torch.bool, device=D.device) | (D <= NEAR_DUPLICATE)
    Dn = D.masked_fill(blocked, float("inf"))
    neg = Dn.min(dim=1).values
    if anchor_swap:
        neg = torch.minimum(neg, Dn.min(dim=0).values)
    edge = pos - neg
    return (margin + edge).clamp_min(0).mean(), edge.detach()


def generalised(desc: torch.Tensor, margin: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Loss for n positives per class: desc (classes, n, d). Per class the largest
    intra-class distance and the smallest distance to any other class; returns
    (mean of max(0, margin + d_pos - d_neg), edge per class)."""
    if desc.ndim != 3 or desc.shape[0] < 2 or desc.shape[1] < 2:
        raise ValueError(f"need (classes >= 2, n >= 2, d), got {tuple(desc.shape)}")
    c, n, d = desc.shape
    flat = desc.reshape(c * n, d)
    D = pairwise(flat, flat)
    label = torch.arange(c, device=desc.device).repeat_interleave(n)
    same = label[:, None] == label[None]
    d_pos = D.masked_fill(~same, float("-inf")).reshape(c, n, c * n).amax(dim=(1, 2))
    d_neg = (
        D.masked_fill(same | (D <= NEAR_DUPLICATE), float("inf"))
        .reshape(c, n, c * n)
        .amin(dim=(1, 2))
    )
    edge = d_pos - d_neg
    return (margin + edge).clamp_min(0).mean(), edge.detach()
