"""HLC-GS hyper-parameters (paper section 3; the readings where the paper is silent are
docs/paper-readings.md), shared by every method on the layer library as its ``hlc`` config.

Every threshold, weight and schedule point is a field so that the paper's sensitivity sweeps
(tau_c, tau_g, tau_u, eta_max) and the ablations are runs with overrides:

* w/o RM  (variant b): ``use_risk_map=False`` -- R_HLC(u) is replaced by O(u) in eqs. 8, 11, 13.
* w/o DRC (variant c): ``lambda_dom=0``.
* w/o SLS (variant d): ``lambda_sec=0`` and ``lambda_far=0``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from methods.config_tree import HASH_NEUTRAL

LAYER_GROUPINGS = ("running_mean", "previous")
FOOTPRINTS = ("alpha", "none")
Q_FOOT_READINGS = ("mean", "sum")


@dataclass
class HLCConfig:
    # Candidate layers (sec. 3.2): tau_h = clip(gsd_factor * GSD, tau_h_min, tau_h_max) metres.
    tau_h_gsd_factor: float = 2.0
    tau_h_min: float = 0.5
    tau_h_max: float = 1.5
    # "running_mean": a contributor joins the current layer when |h_i - running omega-weighted
    # mean of the layer| <= tau_h (the default reading); "previous": compare with the previous
    # contributor's altitude instead (single-linkage chain).
    layer_grouping: str = "running_mean"
    # Footprint support of a contributor (Q_foot, eqs. 4, 6): "alpha" = its pixel opacity
    # alpha_i(u) (the default reading); "none" = 1 (S_k = W_k, footprint cue switched off).
    footprint: str = "alpha"
    # Q_foot,k of a layer (eqs. 4, 10) from its contributors' footprint supports: "mean" = their
    # omega-weighted mean, sum omega_i alpha_i / (W_k + eps) (the default reading); "sum" = the
    # unnormalised sum omega_i alpha_i. Added after records existed: at its default it stays out
    # of the config hash (methods.config_tree.HASH_NEUTRAL).
    q_foot: str = field(default="mean", metadata={HASH_NEUTRAL: True})

    # Dispersion responses (eq. 3): quantiles of sigma_h over valid pixels O(u) >= valid_opacity.
    valid_opacity: float = 0.5
    q_sigma_lo: float = 0.75
    q_sigma_hi: float = 0.95
    q_tail_lo: float = 0.90
    q_tail_hi: float = 0.99
    quantile_floor: float = 1e-4

    # Dominant reliability (eq. 6) and risk map (eq. 7).
    tau_c: float = 0.45
    tau_g: float = 0.15
    tau_u: float = 0.55
    tail_gain: float = 3.0  # the "3" in (1 + 3 rho_tail)
    use_risk_map: bool = True

    # Secondary layers (eq. 10): Q_rel,k = sqrt(sec_rel_scale * Q_foot,k).
    sec_rel_scale: float = 0.5

    # Objective (eq. 14) and schedule (eq. 15).
    lambda_dom: float = 0.75
    lambda_sec: float = 1.25
    lambda_far: float = 0.35
    eta_max: float = 1.5e-2
    t_start: int = 3000
    warmup: int = 1000

    # Contributors listed per pixel for the statistics (the rasterizer's K): the paper's sums run
    # over all contributors. Measured at T_start of the `cpu` preset (SYN_DOWNTOWN, tiny data),
    # the first K held 36 % (K = 32), 79 % (64) and 99.8 % (128) of the rendered opacity, and
    # O(u) >= 0.5 held on 3.5 %, 85 % and 99.8 % of the pixels; cost grows linearly with K.
    contributors: int = 64
    eps: float = 1e-8

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.layer_grouping not in LAYER_GROUPINGS:
            raise ValueError(f"HLCConfig.layer_grouping={self.layer_grouping!r}: expected one of {LAYER_GROUPINGS}")
        if self.footprint not in FOOTPRINTS:
            raise ValueError(f"HLCConfig.footprint={self.footprint!r}: expected one of {FOOTPRINTS}")
        if self.q_foot not in Q_FOOT_READINGS:
            raise ValueError(f"HLCConfig.q_foot={self.q_foot!r}: expected one of {Q_FOOT_READINGS}")
        if not (0.0 < self.tau_h_min <= self.tau_h_max):
            raise ValueError(f"HLCConfig: need 0 < tau_h_min <= tau_h_max, got {self.tau_h_min}, {self.tau_h_max}")
        if self.tau_h_gsd_factor <= 0:
            raise ValueError(f"HLCConfig.tau_h_gsd_factor must be > 0, got {self.tau_h_gsd_factor}")
        for name in ("tau_c", "tau_g"):
            v = getattr(self, name)
            if not (0.0 <= v < 1.0):
                raise ValueError(f"HLCConfig.{name} must be in [0, 1) (phi divides by 1 - tau), got {v}")
        for lo, hi in (("q_sigma_lo", "q_sigma_hi"), ("q_tail_lo", "q_tail_hi")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (0.0 <= a < b <= 1.0):
                raise ValueError(f"HLCConfig: need 0 <= {lo} < {hi} <= 1, got {a}, {b}")
        for name in ("lambda_dom", "lambda_sec", "lambda_far", "eta_max", "tail_gain", "sec_rel_scale",
                     "valid_opacity", "quantile_floor", "tau_u"):
            if getattr(self, name) < 0:
                raise ValueError(f"HLCConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.t_start < 1 or self.warmup < 0:
            raise ValueError(f"HLCConfig: need t_start >= 1 and warmup >= 0, got {self.t_start}, {self.warmup}")
        if self.contributors < 1:
            raise ValueError(f"HLCConfig.contributors must be >= 1, got {self.contributors}")
        if not (self.eps > 0):
            raise ValueError(f"HLCConfig.eps must be > 0, got {self.eps}")

    def tau_h(self, gsd: float) -> float:
        """The GSD-aware layer threshold tau_h = clip(2 GSD, 0.5 m, 1.5 m) (sec. 3.2)."""
        if not gsd > 0:
            raise ValueError(f"GSD must be > 0 metres, got {gsd}")
        return min(max(self.tau_h_gsd_factor * gsd, self.tau_h_min), self.tau_h_max)

    def scaled_schedule(self, iterations: int, reference_iterations: int = 10_000) -> "HLCConfig":
        """A copy whose t_start and warmup keep the paper's fractions (3000 and 1000 of 10,000)
        of a run of ``iterations`` steps (used by the `cpu` and `tiny` presets)."""
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        f = iterations / reference_iterations
        return dataclasses.replace(self, t_start=max(1, round(self.t_start * f)),
                                   warmup=max(1, round(self.warmup * f)) if self.warmup else 0)
