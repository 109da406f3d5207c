"""EOGS loss terms (docs/eogs.md 4.2), one small function each. Images are [H, W, C].

Weights and start iterations live in :mod:`methods.eogs.config`; these functions are unweighted.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference over every pixel and channel."""
    return (pred - target).abs().mean()


def gaussian_taps(size: int, sigma: float, dtype=torch.float64) -> torch.Tensor:
    """Normalised 1-D Gaussian taps [size] centred on tap ``size // 2``."""
    x = torch.arange(size, dtype=torch.float64) - size // 2
    g = torch.exp(-x * x / (2.0 * sigma * sigma))
    return (g / g.sum()).to(dtype)


def gaussian_blur(img: torch.Tensor, size: int, sigma: float) -> torch.Tensor:
    """``img`` [H, W, C] convolved with the ``size`` x ``size`` Gaussian window (the outer
    product of :func:`gaussian_taps`), zero padding, same size.

    Separable, as sums of shifted slices: the same convolution as 3DGS's ``conv2d``, but
    bit-reproducible run to run (multi-threaded ``conv2d`` on CPU is not), which seeded runs need.
    """
    taps = gaussian_taps(size, sigma).tolist()
    pad = size // 2
    h, w = img.shape[:2]
    rows = F.pad(img, (0, 0, 0, 0, pad, pad))
    x = sum(t * rows[k:k + h] for k, t in enumerate(taps))
    cols = F.pad(x, (0, 0, pad, pad))
    return sum(t * cols[:, k:k + w] for k, t in enumerate(taps))


def ssim(pred: torch.Tensor, target: torch.Tensor, window: int = 11,
         sigma: float = 1.5) -> torch.Tensor:
    """Mean SSIM with a ``window`` x ``window`` Gaussian window (std ``sigma``), zero padding,
    C1 = 0.01^2, C2 = 0.03^2 (spec 4.2, as 3DGS's ``ssim``)."""
    if pred.shape != target.shape or pred.dim() != 3:
        raise ValueError(f"ssim wants two [H, W, C] images of one shape, got "
                         f"{tuple(pred.shape)} and {tuple(target.shape)}")

    def blur(img):
        return gaussian_blur(img, window, sigma)

    x, y = pred, target
    mu_x, mu_y = blur(x), blur(y)
    sxx = blur(x * x) - mu_x * mu_x
    syy = blur(y * y) - mu_y * mu_y
    sxy = blur(x * y) - mu_x * mu_y
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    num = (2.0 * mu_x * mu_y + c1) * (2.0 * sxy + c2)
    den = (mu_x * mu_x + mu_y * mu_y + c1) * (sxx + syy + c2)
    return (num / den).mean()


def photometric(pred: torch.Tensor, target: torch.Tensor, w_l1: float = 0.8,
                w_dssim: float = 0.2, window: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """``0.8 L1 + 0.2 (1 - SSIM)`` (spec 4.2)."""
    return w_l1 * l1(pred, target) + w_dssim * (1.0 - ssim(pred, target, window, sigma))


def sparsity(opacities: torch.Tensor, n_initial: int) -> torch.Tensor:
    """``sum_k sigmoid(o_k) / N0`` with ``N0`` the initial Gaussian count (spec 4.2)."""
    return opacities.sum() / float(n_initial)


@torch.no_grad()
def consistency_mask(altitude: torch.Tensor, altitude_virtual: torch.Tensor,
                     inside: torch.Tensor, threshold: float = 0.30) -> torch.Tensor:
    """``(|Alt - Alt_r| < threshold) and inside`` (spec 4.2), detached, as float [H, W]."""
    return (((altitude - altitude_virtual).abs() < threshold) & inside).to(altitude.dtype)


def _masked_mean(per_pixel: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    total = mask.sum()
    if float(total) == 0.0:
        return per_pixel.sum() * 0.0  # keeps the graph, contributes nothing
    return (mask * per_pixel).sum() / total


def consistency_altitude(altitude: torch.Tensor, altitude_virtual: torch.Tensor,
                         mask: torch.Tensor) -> torch.Tensor:
    """``sum_p m_p |Alt_p - Alt_r,p| / sum_p m_p`` (spec 4.2); 0 when the mask is empty."""
    return _masked_mean((altitude - altitude_virtual).abs(), mask)


def consistency_rgb(rgb: torch.Tensor, rgb_virtual: torch.Tensor,
                    mask: torch.Tensor) -> torch.Tensor:
    """``sum_p m_p sum_c |RGB_p - RGB_r,p| / sum_p m_p`` on raw renders (spec 4.2)."""
    return _masked_mean((rgb - rgb_virtual).abs().sum(dim=-1), mask)


def shadow_binarisation(shadow: torch.Tensor, clip: float = 0.05) -> torch.Tensor:
    """``mean_p -[s log2 s~ + (1 - s) log2(1 - s~)]`` with ``s~ = clip(s, clip, 1 - clip)``
    (spec 4.2, "translucent shadows")."""
    sc = shadow.clamp(clip, 1.0 - clip)
    return -(shadow * torch.log(sc) + (1.0 - shadow) * torch.log(1.0 - sc)).mean() / math.log(2.0)


def altitude_variance_penalty(variance: torch.Tensor) -> torch.Tensor:
    """Mean per-pixel weighted altitude variance (m^2): a named fix (docs/design.md)."""
    return variance.mean()
