"""``3dgs`` configuration: 3D Gaussian Splatting's own objective, learning rates and adaptive
density control (Kerbl et al. 2023, its public code's ``arguments/__init__.py`` defaults), on the
suite's affine camera, initialisation box and DSM export (docs/gs3d.md).

Shared with EOGS (so that the two differ only in the method): the initialisation
(:class:`methods.eogs.config.InitConfig`: random Gaussians in the scene box, k-NN scales; 3DGS's
own random initialisation, with its initial opacity 0.1 and grey colour), the DSM export
(:class:`methods.eogs.config.ExportConfig`) and the presets' budget recipe
(:func:`methods.eogs.config.short_run_schedule`'s rate scale, warm-up and position-step cap).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from methods.builtin import METHOD_PRESETS
from methods.config_tree import HASH_NEUTRAL
from methods.eogs.density import DensityConfig
from methods.eogs.config import (CPU_ITERATIONS, PAPER_ITERATIONS, SHORT_RUN_LR_SCALE,
                                 EOGS_FRAME_SCALE_M, SHORT_RUN_WARMUP, SHORT_RUN_XYZ_SCALE,
                                 TINY_ITERATIONS,
                                 ExportConfig, InitConfig, scale_schedule)

GS3D_ITERATIONS = 30_000  # 3DGS's OptimizationParams.iterations: the reference of every schedule


@dataclass
class GS3DSchedule:
    """3DGS's schedule (1-based steps). Every field but ``iterations`` is a schedule point or an
    interval, scaled by the presets in proportion to ``iterations / 30000``; intervals stay >= 1."""

    iterations: int = GS3D_ITERATIONS
    densify_from: int = 500  # densify_from_iter: densify at step t > densify_from ...
    densify_until: int = 15_000  # ... and t < densify_until (stats and opacity resets too)
    densify_interval: int = 100  # densification_interval
    opacity_reset_interval: int = 3000  # opacity_reset_interval
    sh_degree_interval: int = 1000  # one more SH band every this many steps (oneupSHdegree)

    INTERVALS = ("densify_interval", "opacity_reset_interval", "sh_degree_interval")


@dataclass
class GS3DLosses:
    """``(1 - lambda) L1 + lambda (1 - SSIM)`` with lambda_dssim = 0.2 (3DGS eq. 7)."""

    l1: float = 0.8
    dssim: float = 0.2
    ssim_window: int = 11
    ssim_sigma: float = 1.5


@dataclass
class GS3DOptim:
    """Adam on every Gaussian parameter, eps 1e-15; 3DGS's rates. The position rate is
    ``lr_xyz`` times the scene extent and decays exponentially to ``xyz_decay_to`` of it at the
    last step (position_lr_init 1.6e-4 -> position_lr_final 1.6e-6)."""

    lr_xyz: float = 1.6e-4
    lr_f_dc: float = 2.5e-3  # feature_lr
    lr_f_rest: float = 2.5e-3 / 20.0  # feature_lr / 20 for the higher SH bands
    lr_opacity: float = 0.05  # opacity_lr
    lr_scaling: float = 5e-3
    lr_rotation: float = 1e-3
    eps: float = 1e-15
    xyz_decay_to: float = 0.01
    lr_warmup_steps: int = 0  # presets only (see methods/eogs/lr_schedule.py)
    lr_warmup_from: float = 1.0
    max_xyz_step_m: float = 0.0  # budget cap in metres per step (methods/eogs/config.py)
    # the frame the position rate holds in (methods/eogs/config.py, OptimConfig.frame_scale_m)
    frame_scale_m: float = field(default=0.0, metadata={HASH_NEUTRAL: True})


@dataclass
class GS3DConfig:
    schedule: GS3DSchedule = field(default_factory=GS3DSchedule)
    init: InitConfig = field(default_factory=lambda: InitConfig(colour=0.5, opacity=0.1))
    losses: GS3DLosses = field(default_factory=GS3DLosses)
    optim: GS3DOptim = field(default_factory=GS3DOptim)
    density: DensityConfig = field(default_factory=DensityConfig)
    sh_degree: int = 3  # max SH degree (ModelParams.sh_degree)
    random_background: bool = False  # 3DGS: a fixed black background
    export: ExportConfig = field(default_factory=ExportConfig)
    opacity_eps: float = 1e-6  # of the altitude readout's divisions (methods/eogs/altitude.py)
    device: str = "auto"
    backend: str = "auto"

    def validate(self) -> None:
        if not 0 <= self.sh_degree <= 3:
            raise ValueError(f"sh_degree must be 0..3, got {self.sh_degree}")
        s = self.schedule
        for name in GS3DSchedule.INTERVALS:
            if getattr(s, name) < 1:
                raise ValueError(f"schedule.{name} must be >= 1, got {getattr(s, name)}")


def schedule_for(schedule: GS3DSchedule, iterations: int) -> GS3DSchedule:
    """``schedule`` for a run of ``iterations`` steps: every point and interval scaled by
    ``iterations / 30000``, intervals at least 1."""
    scaled = scale_schedule(schedule, iterations, reference=GS3D_ITERATIONS)
    return dataclasses.replace(scaled, **{k: max(1, getattr(scaled, k))
                                          for k in GS3DSchedule.INTERVALS})


def apply_preset(config: GS3DConfig, preset: str) -> GS3DConfig:
    """``config`` with a preset's budget: ``spec`` 3DGS's 30,000 steps and rates; ``paper`` the
    HLC-GS paper's 10,000 steps; ``cpu`` / ``tiny`` 600 / 40 steps with the short-run recipe every
    method's presets use (rates x 8 after a warm-up from the method's own rates, the position
    rate x 3 in EOGS's frame; :func:`methods.eogs.config.short_run_schedule`), the position rate
    decaying as 3DGS's does, to a hundredth. The schedule points scale with the step count."""
    if preset not in METHOD_PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of "
                         f"{', '.join(METHOD_PRESETS)}")
    iterations = {"spec": GS3D_ITERATIONS, "paper": PAPER_ITERATIONS, "cpu": CPU_ITERATIONS,
                  "tiny": TINY_ITERATIONS}[preset]
    config = dataclasses.replace(config, schedule=schedule_for(config.schedule, iterations))
    if preset in ("spec", "paper"):
        return config
    k, o = SHORT_RUN_LR_SCALE, config.optim
    optim = dataclasses.replace(
        o, lr_xyz=o.lr_xyz * SHORT_RUN_XYZ_SCALE, lr_f_dc=o.lr_f_dc * k,
        lr_f_rest=o.lr_f_rest * k,
        lr_opacity=o.lr_opacity * k, lr_scaling=o.lr_scaling * k, lr_rotation=o.lr_rotation * k,
        lr_warmup_steps=max(1, int(round(SHORT_RUN_WARMUP * iterations))),
        lr_warmup_from=1.0 / k, xyz_decay_to=o.xyz_decay_to / k,
        frame_scale_m=EOGS_FRAME_SCALE_M)
    return dataclasses.replace(config, optim=optim)
