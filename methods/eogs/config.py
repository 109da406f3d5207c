"""EOGS configuration: nested dataclasses with the spec's defaults, and presets.

Every default below is EOGS's (docs/eogs.md sections 2.3-2.4, 3-5) unless its comment says
otherwise. Two geometric adaptations are on by default because EOGS's choices only work for
altitudes near 0 (docs/design.md, "The named EOGS fixes"): virtual views are sheared about the
scene's mid altitude, and the 1.1x initialisation box grows about its centre. Both are fields, so the exact
EOGS behaviour stays reachable.

The named "fixes" (docs/design.md, same section) are all off here; the registered variant
``eogs-fixed`` turns them on. A preset (:func:`apply_preset`) changes only the schedule and sizes,
never the method.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

PAPER_ITERATIONS = 10_000  # HLC-GS paper, section 4.2 ("optimized with Adam for 10,000 iterations")
CPU_ITERATIONS = 600
TINY_ITERATIONS = 40
PRESETS = ("spec", "paper", "cpu", "tiny")
SHORT_RUN_LR_SCALE = 8.0  # cpu / tiny presets: every learning rate x 8, about 5000 / 600 steps


@dataclass
class ScheduleConfig:
    """Iteration schedule (1-based steps; a stage is active when ``step > start``, as in EOGS).

    Every non-negative integer field except ``iterations`` is a schedule point and is scaled in
    proportion by the presets, so a subclass that adds its own ``*_start`` fields gets them
    scaled too.
    """

    iterations: int = 5000  # spec 4.4 (train.sh)
    shadow_start: int = 1000  # sun shadows + shadow binarisation, spec 4.2 / 4.4
    consistency_start: int = 1000  # random-view consistency, spec 4.2
    sparsity_start: int = -1  # spec 4.2: always on
    altitude_variance_start: int = 1000  # fix option only (stage of the variance penalty)


@dataclass
class InitConfig:
    """Gaussian initialisation (spec 4.1)."""

    density: float = 0.13  # Gaussians per cubic metre
    box_margin: float = 1.1  # keep points inside margin x the scene box
    box_about_centre: bool = True  # docs/design.md: grow the box about its centre (EOGS: about 0)
    colour: float = 1.1  # initial RGB on every channel
    opacity: float = 0.01
    knn: int = 3  # scale from the mean squared distance to the k nearest neighbours
    min_sq_dist: float = 1e-7  # normalised units squared (simple_knn's floor)


@dataclass
class ViewConfig:
    """Virtual views and shadow model (spec 2.3, 2.4, 3.4, 3.5)."""

    sun_view_factor: int = 2  # sun view is f W x f H covering f times the footprint
    random_shear: float = 0.01  # epsilon of the random-view shear
    shear_about_mid_altitude: bool = True  # docs/design.md: pivot at mid altitude (EOGS: 0 m)
    shadow_sharpness: float = 0.4  # varsigma = exp(k min(Delta, 0)), k per metre
    out_of_view_altitude: float = -100.0  # resampled altitude outside a virtual view
    random_background: bool = True  # RGB background ~ U(0,1)^3 each step (spec 3.3)
    # Pixel centres of the main view when resampling and exporting. False: the rasterizer's own
    # convention (pixel k at u = (2k+1)/W - 1). True: EOGS's linspace(-1, 1, W) grid with
    # align_corners=True sampling (a half-pixel stretch, spec 3.4).
    eogs_linspace_grid: bool = False


@dataclass
class LossConfig:
    """Loss weights and constants (spec 4.2)."""

    l1: float = 0.8
    dssim: float = 0.2
    ssim_window: int = 11
    ssim_sigma: float = 1.5
    sparsity: float = 0.10
    consistency_altitude: float = 0.01
    consistency_rgb: float = 0.10
    consistency_threshold_m: float = 0.30
    shadow_binarisation: float = 0.01
    binarisation_clip: float = 0.05


@dataclass
class OptimConfig:
    """Adam settings (spec 4.3). Learning rates are constant."""

    lr_xyz: float = 1.6e-4  # times the spatial scale R (spec 4.1)
    lr_f_dc: float = 2.5e-3
    lr_opacity: float = 0.05
    lr_scaling: float = 5e-3
    lr_rotation: float = 1e-3
    eps: float = 1e-15
    lr_camera: float = 1e-2  # colour correction W, beta and ambient gamma; default Adam eps
    prune_logit: float = -6.0  # prune every step below this opacity logit
    # every learning rate (Gaussians and cameras) decays exponentially from its value above at
    # the first step to this factor of it at the last step; 1 = constant, as EOGS
    lr_decay_to: float = 1.0
    # the position rate alone decays the same way to this factor (3DGS's position_lr_final,
    # which EOGS leaves off: 1 = constant)
    xyz_decay_to: float = 1.0
    # warm-up: every rate starts at lr_warmup_from times its value and ramps linearly to it
    # over the first lr_warmup_steps steps (0 = none, as EOGS)
    lr_warmup_steps: int = 0
    lr_warmup_from: float = 1.0


@dataclass
class RadiometryConfig:
    """Per-image radiometric model (spec 3.6)."""

    ambient_init: float = 0.05


@dataclass
class FixesConfig:
    """Named fixes (docs/design.md, "The named EOGS fixes"); all off in the faithful ``eogs``."""

    normalised_altitude: bool = False  # altitude / accumulated opacity in shadows and consistency
    bounded_ambient: bool = False  # gamma = lo + (hi - lo) sigmoid(theta), init at the midpoint
    ambient_bounds: tuple[float, float] = (0.2, 0.6)
    altitude_variance: bool = False  # penalise the weighted altitude variance of the main view
    altitude_variance_weight: float = 0.01  # per m^2
    half_initial_scale: bool = False  # initial scales x 0.5


@dataclass
class ExportConfig:
    """DSM export (spec 5)."""

    pixel_pitch: float | None = None  # nadir pixel pitch in metres; None = the grid's GSD
    margin_cells: int = 1  # nadir view extends this many grid cells beyond the grid
    splat_radius: int = 1  # plyflatten radius: each point feeds its (2r+1)^2 cell block
    normalise_altitude: bool = False  # EOGS composites the min_alt background, no division


@dataclass
class EOGSConfig:
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    init: InitConfig = field(default_factory=InitConfig)
    views: ViewConfig = field(default_factory=ViewConfig)
    losses: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    radiometry: RadiometryConfig = field(default_factory=RadiometryConfig)
    fixes: FixesConfig = field(default_factory=FixesConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    opacity_eps: float = 1e-6  # epsilon of every division by accumulated opacity (altitude.py)
    device: str = "auto"  # "auto" = cuda when available, else cpu
    backend: str = "auto"  # rasterizer backend


def scale_schedule(schedule: ScheduleConfig, iterations: int,
                   reference: int = PAPER_ITERATIONS) -> ScheduleConfig:
    """A copy of ``schedule`` with ``iterations`` steps and every schedule point scaled by
    ``iterations / reference`` (negative points, meaning "always", stay)."""
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    ratio = iterations / reference
    changes = {"iterations": iterations}
    for f in dataclasses.fields(schedule):
        val = getattr(schedule, f.name)
        if f.name != "iterations" and isinstance(val, int) and val >= 0:
            changes[f.name] = int(round(val * ratio))
    return dataclasses.replace(schedule, **changes)


def short_run_learning_rates(optim: OptimConfig, factor: float) -> OptimConfig:
    """``optim`` with every learning rate (the Gaussians' and the cameras') times ``factor``.

    EOGS's constant rates are set for its 5000 steps (docs/eogs.md 4.3). Adam with
    ``eps = 1e-15`` moves each parameter by at most about its rate per step, so a run of 600
    steps cannot travel where EOGS's does: the opacity selection that turns the initial fog of
    weak Gaussians into surfaces (and lets the sparsity term prune the rest) stays unfinished, the
    colours cannot separate, and each camera's colour model, updated only on the steps that
    render it (one in ten with ten views), barely leaves its start. Scaling every rate by about
    5000 / 600 restores the travel; measured per rate and together in docs/backbone.md.
    """
    return dataclasses.replace(
        optim, lr_xyz=optim.lr_xyz * factor, lr_f_dc=optim.lr_f_dc * factor,
        lr_opacity=optim.lr_opacity * factor, lr_scaling=optim.lr_scaling * factor,
        lr_rotation=optim.lr_rotation * factor, lr_camera=optim.lr_camera * factor)


def apply_preset(config: EOGSConfig, preset: str) -> EOGSConfig:
    """``config`` (already holding the paper's schedule points) with a preset's budget.

    ``spec``: EOGS's own 5000 iterations, stages after 1000. ``paper``: 10,000 iterations (HLC-GS
    paper), stages after 1000. ``cpu`` / ``tiny``: the paper schedule scaled to 600 / 40 steps,
    and every learning rate times :data:`SHORT_RUN_LR_SCALE` (:func:`short_run_learning_rates`).
    A preset changes the budget (schedule, rates), never the method's losses or model.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    sched, optim = config.schedule, config.optim
    if preset == "spec":
        sched = dataclasses.replace(sched, iterations=5000)
    elif preset == "paper":
        sched = dataclasses.replace(sched, iterations=PAPER_ITERATIONS)
    else:
        n = CPU_ITERATIONS if preset == "cpu" else TINY_ITERATIONS
        sched = scale_schedule(sched, n)
        optim = short_run_learning_rates(optim, SHORT_RUN_LR_SCALE)
    return dataclasses.replace(config, schedule=sched, optim=optim)


def enable_fixes(config: EOGSConfig) -> EOGSConfig:
    """``config`` with every named fix on (the ``eogs-fixed`` variant)."""
    fixes = dataclasses.replace(config.fixes, normalised_altitude=True, bounded_ambient=True,
                                altitude_variance=True, half_initial_scale=True)
    return dataclasses.replace(config, fixes=fixes)
