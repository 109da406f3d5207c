"""Ranges of the EOGS config (:class:`methods.eogs.config.EOGSConfig`), checked before any job
runs (:mod:`methods.validation`): one ValueError naming the first bad field by its dotted path.

Fields are checked by type and by section, so that a field added later gets a rule without a
change here: in every section a float is finite and an int is an int; learning rates
(``optim.lr_*``) and every loss weight or constant (``losses.*``) are >= 0; schedule points are
integers >= -1 (negative: always on) and ``iterations`` >= 1. The named fields below add their
own bounds.
"""
from __future__ import annotations

import dataclasses
import math
import re

DEVICE = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")


def _fail(path: str, rule: str, value) -> None:
    raise ValueError(f"{path} must be {rule}, got {value!r}")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def _at_least(path, v, lo, strict=False) -> None:
    if not _is_real(v) or (v <= lo if strict else v < lo):
        _fail(path, f"{'>' if strict else '>='} {lo:g}", v)


def _int_at_least(path, v, lo) -> None:
    if not _is_int(v) or v < lo:
        _fail(path, f"an integer >= {lo}", v)


def _by_type(section: str, node) -> None:
    """The rules every field of a section follows by its type (see the module docstring)."""
    for f in dataclasses.fields(node):
        v, path = getattr(node, f.name), f"{section}.{f.name}"
        if isinstance(v, bool) or v is None or isinstance(v, (str, tuple)):
            continue
        if dataclasses.is_dataclass(v):
            continue
        if isinstance(v, float) and not math.isfinite(v):
            _fail(path, "finite", v)
        if section == "schedule":
            _int_at_least(path, v, 1 if f.name == "iterations" else -1)
        elif section == "losses" or (section == "optim" and f.name.startswith("lr_")):
            _at_least(path, v, 0.0)


def validate(config) -> None:
    """Raise ValueError naming the first field of ``config`` out of its range."""
    for f in dataclasses.fields(config):
        node = getattr(config, f.name)
        if dataclasses.is_dataclass(node):
            _by_type(f.name, node)
    ic, vc, lc, oc = config.init, config.views, config.losses, config.optim
    _at_least("init.density", ic.density, 0.0, strict=True)
    _at_least("init.box_margin", ic.box_margin, 0.0, strict=True)
    _int_at_least("init.max_count", ic.max_count, 0)
    _int_at_least("schedule.opacity_reset_every", config.schedule.opacity_reset_every, 0)
    _at_least("optim.max_xyz_step_m", oc.max_xyz_step_m, 0.0)
    _at_least("optim.frame_scale_m", oc.frame_scale_m, 0.0)
    if not _is_real(ic.opacity) or not 0.0 < ic.opacity < 1.0:
        _fail("init.opacity", "in (0, 1)", ic.opacity)
    _int_at_least("init.knn", ic.knn, 1)
    _at_least("init.min_sq_dist", ic.min_sq_dist, 0.0, strict=True)
    _int_at_least("views.sun_view_factor", vc.sun_view_factor, 1)
    _at_least("views.random_shear", vc.random_shear, 0.0)
    _at_least("views.shadow_sharpness", vc.shadow_sharpness, 0.0)
    if not _is_int(lc.ssim_window) or lc.ssim_window < 1 or lc.ssim_window % 2 == 0:
        _fail("losses.ssim_window", "an odd integer >= 1", lc.ssim_window)
    _at_least("losses.ssim_sigma", lc.ssim_sigma, 0.0, strict=True)
    if not lc.binarisation_clip < 0.5:
        _fail("losses.binarisation_clip", "in [0, 0.5)", lc.binarisation_clip)
    _at_least("optim.eps", oc.eps, 0.0, strict=True)
    _at_least("radiometry.ambient_init", config.radiometry.ambient_init, 0.0)
    lo, hi = config.fixes.ambient_bounds
    if not (_is_real(lo) and _is_real(hi) and 0.0 <= lo < hi):
        _fail("fixes.ambient_bounds", "(lo, hi) with 0 <= lo < hi", config.fixes.ambient_bounds)
    _at_least("fixes.altitude_variance_weight", config.fixes.altitude_variance_weight, 0.0)
    ec = config.export
    if ec.pixel_pitch is not None:
        _at_least("export.pixel_pitch", ec.pixel_pitch, 0.0, strict=True)
    _int_at_least("export.margin_cells", ec.margin_cells, 0)
    _int_at_least("export.splat_radius", ec.splat_radius, 0)
    _at_least("opacity_eps", config.opacity_eps, 0.0, strict=True)
    if not isinstance(config.device, str) or not DEVICE.match(config.device):
        _fail("device", "auto, cpu, cuda or cuda:N", config.device)
    from methods.eogs.rasterizer import BACKENDS

    if config.backend not in BACKENDS:
        _fail("backend", f"one of {', '.join(BACKENDS)}", config.backend)
