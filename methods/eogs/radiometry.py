"""Per-image radiometric model (docs/eogs.md 3.6) and end-of-training colour normalisation (4.5).

For training camera ``i``: colour correction ``CC_i(x) = W_i x + beta_i`` (3x3 + bias, identity
and 0 at start) and an ambient (in-shadow) factor ``gamma_i`` in R^3 (0.05 at start). Shading
uses the corrected image: ``I = s I_cc + (1 - s) gamma_i * I_cc`` with the shadow factor ``s``.

With ``bounded`` the ambient factor is ``lo + (hi - lo) sigmoid(theta_i)``, starting at the
middle of the bounds (a named fix, docs/design.md); otherwise ``gamma_i`` is a free parameter.

Each camera owns its own parameters (as EOGS's per-camera modules do), so an optimiser that skips
parameters without a gradient (``zero_grad(set_to_none=True)``) leaves the cameras not rendered in
a step where they are: with one stacked tensor, every camera's row would keep moving on Adam's
momentum.
"""
from __future__ import annotations

import torch


class Radiometry(torch.nn.Module):
    """Colour corrections and ambient factors of ``n`` training cameras."""

    def __init__(self, n: int, ambient_init: float = 0.05, bounded: bool = False,
                 bounds: tuple[float, float] = (0.2, 0.6)):
        super().__init__()
        if n < 1:
            raise ValueError(f"need at least one training camera, got {n}")
        lo, hi = float(bounds[0]), float(bounds[1])
        if bounded and not hi > lo:
            raise ValueError(f"ambient bounds must satisfy lo < hi, got {bounds}")
        self.bounded = bounded
        self.bounds = (lo, hi)
        theta0 = 0.0 if bounded else float(ambient_init)

        def per_camera(make):
            return torch.nn.ParameterList(torch.nn.Parameter(make()) for _ in range(n))

        self.W = per_camera(lambda: torch.eye(3))
        self.beta = per_camera(lambda: torch.zeros(3))
        # theta is gamma itself (free) or its logit within the bounds (starts at the midpoint)
        self.theta = per_camera(lambda: torch.full((3,), theta0))

    def __len__(self) -> int:
        return len(self.W)

    def camera_parameters(self, i: int) -> list[torch.nn.Parameter]:
        """Camera ``i``'s parameters: W_i, beta_i, gamma_i (or its logit)."""
        return [self.W[i], self.beta[i], self.theta[i]]

    def correct(self, i: int, rgb: torch.Tensor) -> torch.Tensor:
        """``W_i rgb + beta_i`` for an image [H, W, 3].

        Written elementwise (not as a matmul, whose multi-threaded CPU backward is not
        bit-reproducible) so that seeded runs repeat exactly.
        """
        return (rgb[..., None, :] * self.W[i]).sum(-1) + self.beta[i]

    def ambient(self, i: int) -> torch.Tensor:
        """The ambient factor ``gamma_i`` (3,)."""
        if self.bounded:
            lo, hi = self.bounds
            return lo + (hi - lo) * torch.sigmoid(self.theta[i])
        return self.theta[i]

    def shade(self, i: int, corrected: torch.Tensor, shadow: torch.Tensor) -> torch.Tensor:
        """``s I_cc + (1 - s) gamma_i I_cc`` with the shadow factor ``shadow`` [H, W]."""
        s = shadow[..., None]
        return s * corrected + (1.0 - s) * self.ambient(i) * corrected

    @torch.no_grad()
    def normalise_to_reference(self, colours: torch.Tensor, ref: int = 0) -> torch.Tensor:
        """Spec 4.5: fold the reference camera's correction into the Gaussian colours.

        Returns ``W_ref c + beta_ref`` for colours [N, 3] and updates every camera to
        ``W_i W_ref^-1`` and ``beta_i - W_i W_ref^-1 beta_ref``, so every training render is
        unchanged and the reference camera becomes the identity. ``gamma`` is untouched.
        """
        w_ref, b_ref = self.W[ref].clone(), self.beta[ref].clone()
        new_colours = colours @ w_ref.T + b_ref
        w_ref_inv = torch.linalg.inv(w_ref)
        for w, beta in zip(self.W, self.beta):
            w_new = w @ w_ref_inv
            beta.sub_(w_new @ b_ref)
            w.copy_(w_new)
        return new_colours
