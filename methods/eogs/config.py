"""EOGS configuration: nested dataclasses with the spec's defaults, and presets.

Every default below is EOGS's (docs/eogs.md sections 2.3-2.4, 3-5) unless its comment says
otherwise. Two geometric adaptations are on by default because EOGS's choices only work for
altitudes near 0 (docs/design.md, "The named EOGS fixes"): virtual views are sheared about the
scene's mid altitude, and the 1.1x initialisation box grows about its centre. Both are fields, so the exact
EOGS behaviour stays reachable.

The named "fixes" (docs/design.md, same section) are options, all off here; none helped on
every built-in AOI once the backbone converged (docs/backbone.md), so no registered variant
turns them on (``--set fixes.bounded_ambient=true`` and the like still do). A preset (:func:`apply_preset`) changes only the schedule and sizes,
never the method.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from methods.builtin import METHOD_PRESETS
from methods.config_tree import HASH_NEUTRAL

PAPER_ITERATIONS = 10_000  # HLC-GS paper, section 4.2 ("optimized with Adam for 10,000 iterations")
CPU_ITERATIONS = 600
TINY_ITERATIONS = 40
# EOGS's rates were set on the 256 m DFC2019 / IARPA AOIs, whose frame (spec 2.1: the largest
# distance from the scene's ground centre to an image corner) is about this many metres: the
# `full` synthetic scenes' frames are 224-251 m, JAX_068's first image alone gives 204 m. The
# long presets quote the position rate in this frame, so it moves a Gaussian as many metres per
# step on any AOI as EOGS's does on those (docs/backbone.md, "One rule for every AOI size").
EOGS_FRAME_SCALE_M = 240.0
SHORT_RUN_LR_SCALE = 8.0  # short-run presets: every learning rate x 8 (about 5000 / 600 steps)
SHORT_RUN_WARMUP = 0.25  # ... reached after a linear warm-up over the first quarter of the steps
# ... but the position rate x 3 in EOGS's frame (EOGS_FRAME_SCALE_M): what x 8 in the frames of
# the built-in small AOIs it was tuned on (80-102 m) is there (x 2.7-3.4), in metres per step
# on every AOI size. It replaces the cap of 0.3 m per step, which it reproduces on 256 m tiles
# (0.29-0.31 m) where x 8 in their own frame collapsed them (docs/real-scale.md)
SHORT_RUN_XYZ_SCALE = 3.0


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
    # every this many steps (0: never, EOGS), after the pruning, every opacity becomes
    # min(opacity, init.opacity) with its Adam moments zeroed: 3DGS's opacity reset, which EOGS's
    # successor EOGS++ puts back for its long runs (every 3000 steps); docs/backbone.md
    opacity_reset_every: int = field(default=0, metadata={HASH_NEUTRAL: True})


@dataclass
class InitConfig:
    """Gaussian initialisation (spec 4.1)."""

    density: float = 0.13  # Gaussians per cubic metre
    # budget: at most this many initial Gaussians (0 = no cap, EOGS's rule); over a larger box
    # the density drops to max_count / volume. An option: no preset sets it (docs/real-scale.md).
    max_count: int = 0
    box_margin: float = 1.1  # keep points inside margin x the scene box
    box_about_centre: bool = True  # docs/design.md: grow the box about its centre (EOGS: about 0)
    colour: float = 1.1  # initial RGB on every channel
    opacity: float = 0.01
    knn: int = 3  # scale from the mean squared distance to the k nearest neighbours
    min_sq_dist: float = 1e-7  # normalised units squared (simple_knn's floor)
    # The stereo start (methods/eogs/stereo_init.py, docs/stereo.md), a suite option, not EOGS's:
    # "" (EOGS's fog in the box), or where the DSM to start from comes from: a registered
    # method's name (a finished run of it on the same AOI, e.g. "cars") or the path of a DSM
    # GeoTIFF (any CRS; holes allowed). The harness reads it onto the grid (bench/stereo_prior.py).
    # Added after records existed: every stereo_* field stays out of the hash at its default.
    stereo: str = field(default="", metadata={HASH_NEUTRAL: True})
    # probability of keeping a fog point over a cell with a surface Gaussian (a thin fog)
    stereo_fog: float = field(default=0.1, metadata={HASH_NEUTRAL: True})
    stereo_opacity: float = field(default=0.5, metadata={HASH_NEUTRAL: True})
    # horizontal standard deviation of a surface Gaussian, in cell spacings; vertical: x flatness
    stereo_scale_cells: float = field(default=0.5, metadata={HASH_NEUTRAL: True})
    stereo_flatness: float = field(default=0.1, metadata={HASH_NEUTRAL: True})
    stereo_stride: int = field(default=1, metadata={HASH_NEUTRAL: True})  # every Nth cell

    def validate(self) -> None:
        """The stereo start's fields (every backbone config holds one InitConfig)."""
        if not isinstance(self.stereo, str):
            raise ValueError(f"stereo must be a method name or a GeoTIFF path, got "
                             f"{self.stereo!r}")
        if not 0.0 <= self.stereo_fog <= 1.0:
            raise ValueError(f"stereo_fog must be in [0, 1], got {self.stereo_fog!r}")
        if not 0.0 < self.stereo_opacity < 1.0:
            raise ValueError(f"stereo_opacity must be in (0, 1), got {self.stereo_opacity!r}")
        for name in ("stereo_scale_cells", "stereo_flatness"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if isinstance(self.stereo_stride, bool) or not isinstance(self.stereo_stride, int) \
                or self.stereo_stride < 1:
            raise ValueError(f"stereo_stride must be an integer >= 1, got "
                             f"{self.stereo_stride!r}")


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
    """Adam settings (spec 4.3). Learning rates are constant unless a warm-up or a position
    decay is set (:mod:`methods.eogs.lr_schedule`; EOGS has neither)."""

    lr_xyz: float = 1.6e-4  # times the spatial scale R (spec 4.1)
    lr_f_dc: float = 2.5e-3
    lr_opacity: float = 0.05
    lr_scaling: float = 5e-3
    lr_rotation: float = 1e-3
    eps: float = 1e-15
    lr_camera: float = 1e-2  # colour correction W, beta and ambient gamma; default Adam eps
    prune_logit: float = -6.0  # prune every step below this opacity logit
    # every rate (Gaussians and cameras) ramps linearly from lr_warmup_from x its value at step 1
    # to its value at step lr_warmup_steps (0: no warm-up, as EOGS)
    lr_warmup_steps: int = 0
    lr_warmup_from: float = 1.0
    # the position rate decays exponentially to this factor of lr_xyz at the last step (3DGS's
    # position_lr_final, which EOGS switches off: 1 = constant)
    xyz_decay_to: float = 1.0
    # budget: the position rate lr_xyz * R (normalised units per step) is capped so that it moves
    # a Gaussian by at most this many metres per step (0 = no cap, EOGS's rule). lr_xyz * R is in
    # the scene's normalised frame, so the same rate moves Gaussians 2.4-3x more metres on a
    # 256 m tile than on a 72 m one (docs/real-scale.md); set by the short-run presets.
    max_xyz_step_m: float = 0.0
    # the frame scale (metres) in which the position rate holds: lr_xyz * R is in units of a
    # frame of this scale instead of the scene's own (EOGS normalises each scene by its own
    # frame scale, so the same rate moves Gaussians by more metres on a larger AOI). 0 = the
    # scene's own frame, EOGS's code; set, a Gaussian moves lr_xyz * R * frame_scale_m metres per
    # step on any AOI (docs/backbone.md, "One rule for every AOI size").
    frame_scale_m: float = field(default=0.0, metadata={HASH_NEUTRAL: True})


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
    backend: str = "auto"  # rasterizer and projection backend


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


def short_run_schedule(config: EOGSConfig, iterations: int) -> EOGSConfig:
    """``config`` sized for a short run of ``iterations`` steps (the ``cpu`` and ``tiny``
    presets): the paper's schedule points scaled in proportion, every learning rate times
    :data:`SHORT_RUN_LR_SCALE` after a linear warm-up from EOGS's own rates over the first
    :data:`SHORT_RUN_WARMUP` of the steps, and the position rate decaying back to EOGS's value
    by the last step.

    Why (measured in docs/backbone.md): EOGS's constant rates are set for its 5000 steps (spec
    4.3), and Adam with ``eps = 1e-15`` moves a parameter by at most about its rate per step.
    In 600 steps at those rates the initial fog of weak Gaussians never turns into surfaces
    (the opacity selection, and the pruning it drives, stay unfinished), the colours cannot
    separate, and each camera's colour model, updated only on the steps that render it, barely
    leaves its start: the relief stays compressed. Rates about 5000 / 600 times higher restore
    the travel; starting at EOGS's rates keeps the first steps, decided on a still
    undifferentiated fog, from pruning most Gaussians at once (which left holes for some
    seeds); the decaying position rate lets the surfaces settle. The position rate is quoted in
    EOGS's frame (:data:`EOGS_FRAME_SCALE_M`) at :data:`SHORT_RUN_XYZ_SCALE` times EOGS's, so
    it moves a Gaussian as many metres per step on any AOI (docs/backbone.md, "One rule for
    every AOI size").
    """
    optim = config.optim
    k = SHORT_RUN_LR_SCALE
    optim = dataclasses.replace(
        optim, lr_xyz=optim.lr_xyz * SHORT_RUN_XYZ_SCALE, lr_f_dc=optim.lr_f_dc * k,
        lr_opacity=optim.lr_opacity * k, lr_scaling=optim.lr_scaling * k,
        lr_rotation=optim.lr_rotation * k, lr_camera=optim.lr_camera * k,
        lr_warmup_steps=max(1, int(round(SHORT_RUN_WARMUP * iterations))),
        lr_warmup_from=1.0 / k, xyz_decay_to=1.0 / k, frame_scale_m=EOGS_FRAME_SCALE_M)
    return dataclasses.replace(config, schedule=scale_schedule(config.schedule, iterations),
                               optim=optim)


def apply_preset(config: EOGSConfig, preset: str) -> EOGSConfig:
    """``config`` (already holding the paper's schedule points) with a preset's budget.

    ``spec``: EOGS's own 5000 iterations, stages after 1000. ``paper``: 10,000 iterations (HLC-GS
    paper), stages after 1000. Both keep EOGS's constant rates, the position rate in EOGS's
    frame (:data:`EOGS_FRAME_SCALE_M`; ``--set optim.frame_scale_m=0`` gives EOGS's code's rule,
    the scene's own frame). ``cpu`` / ``tiny``: 600 / 40 steps through
    :func:`short_run_schedule`. A preset changes the budget (schedule, rates), never the
    method's model or losses.
    """
    if preset not in METHOD_PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of "
                         f"{', '.join(METHOD_PRESETS)}")
    if preset in ("spec", "paper"):
        iterations = 5000 if preset == "spec" else PAPER_ITERATIONS
        return dataclasses.replace(
            config, schedule=dataclasses.replace(config.schedule, iterations=iterations),
            optim=dataclasses.replace(config.optim, frame_scale_m=EOGS_FRAME_SCALE_M))
    return short_run_schedule(config, CPU_ITERATIONS if preset == "cpu" else TINY_ITERATIONS)
