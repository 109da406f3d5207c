"""``2dgs`` configuration: 2DGS's objective, density control and schedule (hbb1/2d-gaussian-
splatting, arguments/__init__.py and train.py), EOGS's initialisation box and random points, and
the presets of every method (docs/surfels.md).

Schedule points are 2DGS's, in its 30,000-iteration units, and are scaled in proportion to a
preset's iterations (:func:`apply_preset`); the short-run presets (``cpu``, ``tiny``) also get
the rate treatment of every method (:func:`methods.eogs.config.short_run_schedule`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from methods.builtin import METHOD_PRESETS
from methods.eogs.config import (CPU_ITERATIONS, PAPER_ITERATIONS, TINY_ITERATIONS, InitConfig,
                                 OptimConfig, scale_schedule, short_run_schedule)
from methods.eogs.density import DensityConfig

TWODGS_ITERATIONS = 30_000  # 2DGS's own schedule (arguments/__init__.py)


@dataclass
class SurfelSchedule:
    """2DGS's schedule (1-based steps, a stage is on when ``step > start``); every non-negative
    integer but ``iterations`` is scaled by the presets, intervals included (at least 1).

    Two floors bind only in short runs (the method applies them, as they depend on the number
    of training views V): the densification interval is at least V (2DGS's 100 steps average the
    view-space gradient over about two passes over its 49-64 DTU views; a proportional 2-step
    interval would average two views), and the opacity-reset period at least three
    densification intervals (2DGS has 30), so that a reset is not followed at once by the
    opacity cull, which would then remove every surfel."""

    iterations: int = TWODGS_ITERATIONS
    distortion_start: int = 3000  # train.py: lambda_dist if iteration > 3000
    normal_start: int = 7000  # train.py: lambda_normal if iteration > 7000
    densify_from: int = 500
    densify_until: int = 15_000
    densify_interval: int = 100
    opacity_reset_interval: int = 3000


@dataclass
class SurfelLosses:
    """2DGS paper eq. 15, L = L_c + alpha L_d + beta L_n, with L_c = 0.8 L1 + 0.2 D-SSIM."""

    l1: float = 0.8
    dssim: float = 0.2  # lambda_dssim
    ssim_window: int = 11
    ssim_sigma: float = 1.5
    # alpha: 2DGS's paper gives 1000 (bounded) / 100 (unbounded); satellite tiles are large
    # outdoor scenes, so the unbounded value. The depth it acts on is the altitude normalised
    # over the scene's [min_alt, max_alt] (2DGS: NDC depth in [0, 1]), docs/surfels.md.
    distortion: float = 100.0
    normal: float = 0.05  # beta (lambda_normal)


@dataclass
class SurfelInit:
    """EOGS's random initialisation (box, density, k-NN scales, colour: methods/eogs/model.py)
    with 2DGS's initial opacity (0.1, above its 0.05 cull) and random rotations
    (``torch.rand(N, 4)``, as its create_from_pcd)."""

    eogs: InitConfig = field(default_factory=lambda: InitConfig(opacity=0.1))


@dataclass
class SurfelConfig:
    schedule: SurfelSchedule = field(default_factory=SurfelSchedule)
    init: SurfelInit = field(default_factory=SurfelInit)
    losses: SurfelLosses = field(default_factory=SurfelLosses)
    # 3DGS/2DGS rates (EOGS's defaults are the same numbers); 2DGS decays the position rate to
    # 1/100 of it (position_lr_final / position_lr_init)
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(xyz_decay_to=0.01))
    # 3DGS's density control (methods/eogs/density.py) with 2DGS's cull: opacity below 0.05
    densify: DensityConfig = field(default_factory=lambda: DensityConfig(min_opacity=0.05))
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)  # 2DGS: black unless white_background
    opacity_eps: float = 1e-6  # eps of the expected altitude sum w a / (sum w + eps)
    export_pixel_pitch: float | None = None  # nadir pitch in metres (None: the grid's GSD)
    export_margin_cells: int = 1
    export_splat_radius: int = 1
    device: str = "auto"
    backend: str = "auto"  # surfel rasterizer backend (methods/surfels/rasterizer.py)

    def validate(self) -> None:
        for name in ("distortion", "normal", "l1", "dssim"):
            if getattr(self.losses, name) < 0:
                raise ValueError(f"losses.{name} must be >= 0")


def apply_preset(config: SurfelConfig, preset: str) -> SurfelConfig:
    """``config`` with a preset's budget: ``spec`` = 2DGS's 30,000 iterations, ``paper`` =
    10,000 (the HLC-GS paper's budget for every method), ``cpu`` / ``tiny`` = 600 / 40 through
    :func:`methods.eogs.config.short_run_schedule` (rates x 8 after a warm-up, position rate
    decaying back). 2DGS's schedule points are scaled by iterations / 30,000, intervals at
    least one step."""
    if preset not in METHOD_PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(METHOD_PRESETS)}")
    iters = {"spec": TWODGS_ITERATIONS, "paper": PAPER_ITERATIONS, "cpu": CPU_ITERATIONS,
             "tiny": TINY_ITERATIONS}[preset]
    schedule = scale_schedule(config.schedule, iters, reference=TWODGS_ITERATIONS)
    schedule = dataclasses.replace(
        schedule, densify_interval=max(1, schedule.densify_interval),
        opacity_reset_interval=max(1, schedule.opacity_reset_interval))
    if preset in ("cpu", "tiny"):
        config = short_run_schedule(config, iters)
    return dataclasses.replace(config, schedule=schedule)
