"""PCA compression of descriptors (thesis: "Compression"): fit on the model's outputs over
training patches, stored as buffers like kornia's HardNet8 (`mean`, `components`)."""

from __future__ import annotations

import torch

from trainer.models import HardNetFamily, HardNetPCA


def fit_pca(features: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean (D,), components (D, dim)) of (N, D) features: the top `dim` principal
    directions, each signed so its largest entry is positive (deterministic)."""
    n, d = features.shape
    if not 0 < dim <= d:
        raise ValueError(f"PCA dimension must be in 1..{d}, got {dim}")
    if n < dim:
        raise ValueError(f"PCA to {dim} dimensions needs at least {dim} samples, got {n}")
    x = features.double()
    mean = x.mean(0)
    cov = (x - mean).T @ (x - mean) / max(n - 1, 1)
    vals, vecs = torch.linalg.eigh(cov)
    comps = vecs[:, torch.argsort(vals, descending=True)[:dim]]
    sign = torch.sign(comps.gather(0, comps.abs().argmax(0, keepdim=True)))
    return mean.float(), (comps * sign).float()


def with_pca(model: HardNetFamily, features: torch.Tensor, dim: int) -> HardNetPCA:
    """A HardNetPCA with `model`'s weights and a PCA fitted on `features` (the model's
    L2-normalised outputs over training data)."""
    dropout = next(m.p for m in model.features if isinstance(m, torch.nn.Dropout))
    out = HardNetPCA(model.name, dim, dropout)
    out.load_state_dict(model.state_dict(), strict=False)
    out.mean, out.components = fit_pca(features.cpu(), dim)
    return out.to(next(model.parameters()).device)
