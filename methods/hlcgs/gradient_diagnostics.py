"""How much each HLC term pushes the Gaussians, measured at a few steps of a run: the record's
``method_info["hlc_gradients"]`` (docs/paper-readings.md, "Gradient diagnostics").

At T_start, the middle of the HLC-active span and the last step (:func:`diagnostic_steps`), from
the graph of that step's total loss (``torch.autograd.grad`` with ``retain_graph``, before the
step's own backward, which it leaves unchanged):

* ``drc_active_share`` -- the share of Omega where U_dom rho_sigma > 0 (eqs. 3, 6): the pixels
  where L_dom (eq. 8) has a non-zero summand, so where DRC can act at all;
* ``grad_norm`` -- the L2 norm over every Gaussian parameter the optimiser updates
  (:data:`methods.eogs.model.PARAM_NAMES`: means, SH colour f_dc, opacity logit, log-scales,
  quaternions; not the per-image radiometry) of the gradient of: ``L_dom``, ``L_sec``,
  ``L_far`` (eqs. 8, 11, 13, unweighted); ``hlc_dom``, ``hlc_sec``, ``hlc_far`` (the terms of
  eta(t) L_HLC, eq. 15: |eta lambda| times the unweighted norm); ``eogs`` (every other term of
  the step's total) and ``total``.
"""
from __future__ import annotations

import torch
from torch import Tensor

from methods.layers.config import HLCConfig
from methods.layers.layer_stats import LayerStats

from .objective import TERM_NAMES, HLCLosses, term_weights

# ``grad_norm`` keys of the unweighted losses, in TERM_NAMES order.
LOSS_NAMES = ("L_dom", "L_sec", "L_far")


def diagnostic_steps(cfg: HLCConfig, iterations: int) -> tuple[int, ...]:
    """T_start, the middle of the active span [T_start, iterations] and the last step (1-based,
    without repeats); none when HLC never starts."""
    if cfg.t_start > iterations:
        return ()
    return tuple(sorted({cfg.t_start, (cfg.t_start + iterations) // 2, iterations}))


@torch.no_grad()
def drc_active_share(stats: LayerStats) -> float | None:
    """Share of Omega where U_dom(u) rho_sigma(u) > 0; None when Omega is empty."""
    n = float(stats.valid.sum())
    if n == 0:
        return None
    active = (stats.U_dom * stats.rho_sigma.detach() > 0).to(stats.valid.dtype)
    return float((active * stats.valid).sum()) / n


def _gradient(loss: Tensor, params: list[Tensor]) -> Tensor:
    """d loss / d params, flattened into one vector (zeros where a parameter is unused)."""
    flat = torch.zeros(sum(p.numel() for p in params), dtype=torch.float64, device=params[0].device)
    if not loss.requires_grad:
        return flat
    grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    at = 0
    for p, g in zip(params, grads):
        if g is not None:
            flat[at:at + p.numel()] = g.reshape(-1).double()
        at += p.numel()
    return flat


def gradient_norms(losses: HLCLosses, eogs_loss: Tensor, params: list[Tensor], cfg: HLCConfig,
                   eta: float) -> dict[str, float]:
    """The ``grad_norm`` entry (module docstring) from the step's graph, left retained."""
    weights = term_weights(cfg, eta)
    g_loss = [_gradient(x, params) for x in (losses.dom, losses.sec, losses.far)]
    g_eogs = _gradient(eogs_loss, params)
    total = g_eogs.clone()
    out = {}
    for name, term, g in zip(LOSS_NAMES, TERM_NAMES, g_loss):
        out[name] = float(torch.linalg.vector_norm(g))
        out[term] = abs(weights[term]) * out[name]
        total.add_(g, alpha=weights[term])
    out["eogs"] = float(torch.linalg.vector_norm(g_eogs))
    out["total"] = float(torch.linalg.vector_norm(total))
    return out


def eogs_part(terms: dict[str, Tensor], weights: dict[str, float]) -> Tensor:
    """The step's total without the HLC terms: sum of weights[k] terms[k] over EOGS's terms."""
    rest = [weights[k] * terms[k] for k in terms if k not in TERM_NAMES]
    return sum(rest[1:], rest[0]) if rest else torch.zeros(())
