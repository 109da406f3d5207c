"""HLC-GS (paper section 3, Algorithm 1) and its ablation variants (b)-(d) as registered methods.

Training is EOGS's step plus, for t >= T_start, eta(t) L_HLC (eqs. 14, 15) computed on the
training view rendered at that step, from its first ``hlc.contributors`` contributors per pixel.
The loss is reported as three terms whose sum is eta(t) L_HLC: ``hlc_dom`` = eta lambda_dom
L_dom, ``hlc_sec`` = eta lambda_sec L_sec, ``hlc_far`` = eta lambda_far L_far.

Pre-HLC risk (paper, "Pre-HLC Risk Localization Analysis"): at the start of step T_start, before that step's update, the
model is exported once over the scene's DSM grid and its R_HLC raster kept; it is exported as the
diagnostic ``R_HLC_pre`` and saved in the checkpoint.

``info()`` adds running means over the HLC steps (``hlc_stats``): the share of valid pixels
(Omega), the mean R_HLC over Omega, the unweighted L_dom / L_sec / L_far, and the share of the
rendered opacity that the listed contributors hold (1 when K covers every contributor); and
``hlc_gradients``: at T_start, the middle of the HLC span and the last step, the share of Omega
where DRC can act and the gradient norms of each HLC term and of EOGS's loss
(:mod:`.gradient_diagnostics`).

Note the activation convention: Algorithm 1 applies HLC for t >= T_start, while EOGS's stages
start at ``step > start``; HLC follows the paper.
"""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
import torch

from methods.scene import DSMGrid
from methods.eogs.eq1_readout import Eq1Readout
from methods.eogs.hooks import MainRender, NadirRender
from methods.eogs.stereo_start import StereoStart
from methods.eogs.model import PARAM_NAMES
from methods.layers.backbone import LayerBackbone
from methods.layers.diagnostics import contributor_statistics
from methods.layers.layer_stats import LayerStats
from methods.layers.replacement import DominantReplacement
from methods.layers.schedule import eta, hlc_active
from methods.names import R_HLC, R_HLC_PRE

from .gradient_diagnostics import diagnostic_steps, drc_active_share, eogs_part, gradient_norms
from .objective import HLCLosses, hlc_losses, weighted_terms


class HLCGSMethod(LayerBackbone):
    """HLC-GS: RM + DRC + SLS on the EOGS backbone (variant (e) of the ablation)."""

    name = "hlcgs"
    trains_with_layers = True
    hlc_overrides: ClassVar[dict[str, Any]] = {}  # the ablation variants' HLCConfig changes
    # Record ``hlc_gradients`` (3 steps of a run); False only to check that they change nothing.
    gradient_diagnostics: bool = True

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        cfg = super().default_config(preset)
        if cls.hlc_overrides:
            cfg = dataclasses.replace(cfg, hlc=dataclasses.replace(cfg.hlc, **cls.hlc_overrides))
        return cfg

    def setup(self, scene, config, seed: int) -> None:
        super().setup(scene, config, seed)
        self._pre_risk: np.ndarray | None = None
        self._pre_risk_grid: DSMGrid | None = None
        self._stat_sums: dict[str, torch.Tensor] = {}
        self._stat_steps = 0
        self._gradients: list[dict] = []
        self._pending: tuple[int, float | None, float, HLCLosses] | None = None

    def extra_losses(self, step: int, main: MainRender) -> dict[str, torch.Tensor]:
        if not hlc_active(step, self.config.hlc):
            return {}
        hc = self.config.hlc
        stats = contributor_statistics(main.result, main.projection, main.opacities,
                                       main.gsd, hc, image_order=False)
        losses = hlc_losses(stats, hc)
        self._accumulate(stats, losses, main.opacity)
        if self.gradient_diagnostics and step in diagnostic_steps(hc, self.num_steps):
            omega_share = float(stats.valid.sum()) / stats.valid.numel()
            self._pending = (step, drc_active_share(stats), omega_share, losses)
        return weighted_terms(losses.dom, losses.sec, losses.far, hc, eta(step, hc))

    def inspect_loss(self, step: int, terms: dict[str, torch.Tensor],
                     weights: dict[str, float]) -> None:
        """At the diagnostic steps, the ``hlc_gradients`` entry of this step (from its graph,
        which stays retained for the step's own backward)."""
        if self._pending is None or self._pending[0] != step:
            return
        _, share, omega_share, losses = self._pending
        self._pending = None
        with self._timed("gradient_diagnostics"):
            params = [self.model.params[k] for k in PARAM_NAMES]
            norms = gradient_norms(losses, eogs_part(terms, weights), params, self.config.hlc,
                                   eta(step, self.config.hlc))
        self._gradients.append({"step": step, "eta": eta(step, self.config.hlc),
                                "omega_share": omega_share, "drc_active_share": share,
                                "grad_norm": norms})

    @torch.no_grad()
    def _accumulate(self, stats: LayerStats, losses: HLCLosses, rendered_opacity: torch.Tensor) -> None:
        hc = self.config.hlc
        n_valid = stats.valid.sum()
        values = {"valid_share": n_valid / rendered_opacity.numel(),  # (not over padding lanes)
                  "mean_risk": (stats.R_hlc * stats.valid).sum() / n_valid.clamp_min(1.0),
                  "L_dom": losses.dom, "L_sec": losses.sec, "L_far": losses.far,
                  "listed_opacity_share": stats.opacity.sum() / rendered_opacity.sum().clamp_min(hc.eps)}
        for k, v in values.items():
            self._stat_sums[k] = self._stat_sums.get(k, 0.0) + v.detach().float()
        self._stat_steps += 1

    def info(self) -> dict:
        out = super().info()
        if self._stat_steps:
            out["hlc_stats"] = {k: float(v) / self._stat_steps for k, v in self._stat_sums.items()}
            out["hlc_stats"]["steps"] = self._stat_steps
        if self._gradients:
            out["hlc_gradients"] = {"parameters": list(PARAM_NAMES),
                                    "steps": [dict(e) for e in self._gradients]}
        return out

    def train_step(self, step: int) -> dict[str, float]:
        if step == self.config.hlc.t_start and self._pre_risk is None and step == self.step + 1:
            self.capture_pre_risk()
        return super().train_step(step)

    def capture_pre_risk(self) -> None:
        """Keep the R_HLC raster of the current (not yet HLC-regularised) model on the DSM grid."""
        grid = self.scene.grid
        self._pre_risk = self.export_dsm(grid).diagnostics[R_HLC]
        self._pre_risk_grid = grid

    def layer_diagnostics(self, nadir: NadirRender, stats: LayerStats) -> dict[str, np.ndarray]:
        out = super().layer_diagnostics(nadir, stats)
        if self._pre_risk is not None and nadir.view.grid == self._pre_risk_grid:
            out[R_HLC_PRE] = self._pre_risk
        return out

    def state_dict(self) -> dict:
        state = super().state_dict()
        state[R_HLC_PRE] = None if self._pre_risk is None else {
            "raster": self._pre_risk.copy(), "grid": dataclasses.asdict(self._pre_risk_grid)}
        # the running statistics of info(), so that a resumed job reports the whole run's
        state["hlc_running"] = {"sums": {k: v.detach().cpu().clone()
                                         for k, v in self._stat_sums.items()},
                                "steps": self._stat_steps,
                                "gradients": [dict(e) for e in self._gradients]}
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        running = state.get("hlc_running")  # absent in checkpoints of earlier versions
        if running is not None:
            self._stat_sums = {k: v.to(self.device) for k, v in running["sums"].items()}
            self._stat_steps = int(running["steps"])
            self._gradients = [dict(e) for e in running["gradients"]]
        pre = state.get(R_HLC_PRE)
        if pre is None:
            self._pre_risk, self._pre_risk_grid = None, None
        else:
            grid = dict(pre["grid"])
            grid["transform"] = tuple(grid["transform"])
            self._pre_risk, self._pre_risk_grid = np.asarray(pre["raster"], np.float32), DSMGrid(**grid)


class HLCGSNoRM(HLCGSMethod):
    """Variant (b), w/o RM: R_HLC replaced by O(u) in eqs. 8, 11 and 13."""

    name = "hlcgs-no-rm"
    hlc_overrides = {"use_risk_map": False}


class HLCGSNoDRC(HLCGSMethod):
    """Variant (c), w/o DRC: lambda_dom = 0."""

    name = "hlcgs-no-drc"
    hlc_overrides = {"lambda_dom": 0.0}


class HLCGSNoSLS(HLCGSMethod):
    """Variant (d), w/o SLS: lambda_sec = lambda_far = 0."""

    name = "hlcgs-no-sls"
    hlc_overrides = {"lambda_sec": 0.0, "lambda_far": 0.0}


class HLCGSEq1(Eq1Readout, HLCGSMethod):
    """HLC-GS trained as ``hlcgs``, its DSM exported with the paper's eq. 1 readout (altitude
    divided by the accumulated opacity) instead of EOGS's background blend, which ``hlcgs``
    keeps. Reuses a finished ``hlcgs`` run's checkpoint (else trains as ``hlcgs``)."""

    name = "hlcgs-eq1"
    checkpoint_source = "hlcgs"


class HLCGSReplacement(DominantReplacement, HLCGSMethod):
    """A control: HLC-GS trained as ``hlcgs``, its DSM exported with the post-hoc dominant-height
    replacement of ``eogs-replacement`` (H_dom where C_dom >= tau_c and G_dom >= tau_g), no extra
    training. Reuses a finished ``hlcgs`` run's checkpoint (else trains as ``hlcgs``); it tells
    whether the readout still moves the DSM once training has applied HLC."""

    name = "hlcgs-replacement"
    checkpoint_source = "hlcgs"


class HLCGSStereo(StereoStart, HLCGSMethod):
    """HLC-GS started from a finished ``cars`` run's DSM (the stereo start, docs/stereo.md)."""

    name = "hlcgs-stereo"
