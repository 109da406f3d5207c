"""The contributor lists the layer statistics read: per pixel, the first K contributors front to
back as tensors [..., K] (alpha, omega, h), and which entries are valid, given as a count [...]
(the first ``count`` entries) or as the equivalent bool prefix mask [..., K]. Padding entries
are multiplied by 0 (they must be finite)."""
from __future__ import annotations

import torch
from torch import Tensor


def check_contributors(alpha: Tensor, omega: Tensor, h: Tensor) -> None:
    """One shape [..., K] with at least one pixel dimension, or a ValueError."""
    if not (alpha.shape == omega.shape == h.shape):
        raise ValueError(f"alpha, omega, h shapes differ: {tuple(alpha.shape)}, {tuple(omega.shape)}, {tuple(h.shape)}")
    if alpha.dim() < 2:
        raise ValueError(f"contributor tensors need shape [..., K] with pixel dimensions, got {tuple(alpha.shape)}")


def contributor_count(valid: Tensor, K: int) -> Tensor:
    """Valid entries per pixel (int64 [...]) from a count [...] or a bool prefix mask [..., K]."""
    if valid.dtype == torch.bool:
        if valid.shape[-1] != K:
            raise ValueError(f"entry mask has {valid.shape[-1]} entries per pixel, contributors have {K}")
        count = valid.sum(-1)
        if not torch.equal(valid, entry_mask(count, K)):
            raise ValueError("valid-entry mask must be a prefix of each pixel's front-to-back list")
        return count
    if valid.is_floating_point() or valid.is_complex():
        raise ValueError(f"contributor count must be an integer tensor, got {valid.dtype}")
    if valid.numel() and (int(valid.min()) < 0 or int(valid.max()) > K):
        raise ValueError(f"contributor count must lie in [0, {K}], got [{int(valid.min())}, {int(valid.max())}]")
    return valid.to(torch.int64)


def entry_mask(count: Tensor, K: int) -> Tensor:
    """Bool [..., K] mask of the first ``count`` entries of each pixel."""
    return torch.arange(K, device=count.device) < count.unsqueeze(-1)


def entry_rows(x: Tensor, k_end: int) -> Tensor:
    """[..., K] -> contiguous [k_end, P] (entry-major: each loop step reads one contiguous row)."""
    return x.reshape(-1, x.shape[-1])[:, :k_end].t().contiguous()
