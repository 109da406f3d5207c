"""The stereo start (docs/stereo.md): initial Gaussians from a DSM instead of EOGS's uniform fog
in the box (spec 4.1), for every method on the EOGS backbone's initialisation (``eogs``, the
layer methods, ``3dgs``, ``2dgs``).

The DSM reaches the method on the scene (:attr:`methods.scene.Scene.prior`, on the scene's DSM
grid, NaN holes); the harness finds and reads it (bench/stereo_prior.py), the method reads no
file. What the start is made of:

* **surface Gaussians**: one per grid cell with a height (every ``stereo_stride``-th cell in
  each direction), at the cell's centre and height; flat: horizontal standard deviation
  ``stereo_scale_cells`` x the spacing, vertical ``stereo_flatness`` x that, identity rotation;
  opacity ``stereo_opacity``; colour the median of the training views' pixels where the point
  projects (bilinear; views whose image does not hold the point left out; ``init.colour`` when
  none does);
* **fog**: EOGS's uniform random points at ``init.density`` over the initialisation box, of
  which those over a cell with a surface Gaussian are kept with probability ``stereo_fog`` (a
  thin fog, so the model can still put matter where the DSM is wrong), and all those over a
  hole or outside the grid (where the DSM says nothing, the start is EOGS's own); EOGS's colour,
  opacity and k-NN scales (the neighbours among the fog). ``init.max_count`` caps the fog.

The surface Gaussians come first in the parameter rows. Every random draw takes the run's
generator.
"""
from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import torch

from methods.eogs.model import gaussian_rows, knn_log_scale, uniform_points


def prior_source(config) -> str:
    """The stereo start's DSM source a backbone config asks for (its one ``InitConfig``'s
    ``stereo`` field: "" none, a registered method's name or a DSM GeoTIFF's path)."""
    found = init_configs(config)
    return found[0][1].stereo if len(found) == 1 else ""


def init_configs(config) -> list[tuple[str, object]]:
    """``(dotted path, InitConfig)`` of each InitConfig in a config tree."""
    from methods.config_tree import nodes
    from methods.eogs.config import InitConfig

    return [(p, n) for p, n in nodes(config) if isinstance(n, InitConfig)]


def with_prior_source(config, source: str):
    """``config`` with its InitConfig's ``stereo`` set to ``source`` (the registered stereo
    variants' default)."""
    found = init_configs(config)
    if len(found) != 1:
        raise TypeError(f"{type(config).__name__}: expected one InitConfig, found {len(found)}")
    path = [p for p in found[0][0].split(".") if p]

    def replaced(node, parts):
        if not parts:
            return dataclasses.replace(node, stereo=source)
        head, *rest = parts
        return dataclasses.replace(node, **{head: replaced(getattr(node, head), rest)})

    return replaced(config, path)


def surface_points(grid, elevation: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """UTM (E, N, h) (n, 3) of every ``stride``-th cell (in rows and columns) of ``elevation``
    (on ``grid``) that has a height, and their (row, col) (n, 2)."""
    elevation = np.asarray(elevation, dtype=np.float64)
    if elevation.shape != grid.shape:
        raise ValueError(f"stereo start: the prior DSM is {elevation.shape}, the grid "
                         f"{grid.shape}")
    rows, cols = np.meshgrid(np.arange(0, grid.height, stride), np.arange(0, grid.width, stride),
                             indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    h = elevation[rows, cols]
    ok = np.isfinite(h)
    rows, cols, h = rows[ok], cols[ok], h[ok]
    e_c, n_c = grid.cell_centers()
    return np.stack([e_c[cols], n_c[rows], h], axis=1), np.stack([rows, cols], axis=1)


def view_colours(points_world: np.ndarray, views, fallback: float) -> np.ndarray:
    """The median over ``views`` of each world point's colour (bilinear between pixel
    centres), over the views whose image holds the point; ``fallback`` where none does."""
    samples = []
    for v in views:
        img = np.asarray(v.image, dtype=np.float64)
        h, w = img.shape[:2]
        xy = v.camera.to_pixels(v.camera.project(points_world)) - 0.5  # pixel-centre units
        x, y = xy[:, 0], xy[:, 1]
        inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
        x0 = np.clip(np.floor(x).astype(int), 0, max(w - 2, 0))
        y0 = np.clip(np.floor(y).astype(int), 0, max(h - 2, 0))
        x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
        fx, fy = np.clip(x - x0, 0, 1)[:, None], np.clip(y - y0, 0, 1)[:, None]
        rgb = (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x1] * fx * (1 - fy)
               + img[y1, x0] * (1 - fx) * fy + img[y1, x1] * fx * fy)
        rgb[~inside] = np.nan
        samples.append(rgb)
    if not samples:
        return np.full((len(points_world), 3), fallback)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a point no view holds: all NaN
        med = np.nanmedian(np.stack(samples), axis=0)
    return np.where(np.isfinite(med), med, fallback)


def cells_of(grid, easting: np.ndarray, northing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of the grid cell under each (E, N), -1 where outside the grid."""
    row, col = grid.cell_index(easting, northing)
    out = (row < 0) | (row >= grid.height) | (col < 0) | (col >= grid.width)
    return np.where(out, -1, row), np.where(out, -1, col)


def stereo_gaussians(scene, prior: np.ndarray, lo: np.ndarray, hi: np.ndarray, ic,
                     scale_factor: float, rng: np.random.Generator
                     ) -> tuple[dict[str, torch.Tensor], dict]:
    """The stereo start's parameters (surface rows first, module docstring) and its summary
    (``surface``, ``fog``, ``hole_share`` of the grid cells, ``stride``)."""
    grid, frame = scene.grid, scene.frame
    stride = int(ic.stereo_stride)
    enh, cells = surface_points(grid, prior, stride)
    surf_w = frame.to_world(enh)
    sigma_xy = ic.stereo_scale_cells * stride * grid.gsd / frame.scale
    log_s = np.log(np.array([sigma_xy, sigma_xy, ic.stereo_flatness * sigma_xy]))
    log_s = log_s + math.log(scale_factor)
    colours = view_colours(surf_w, scene.train_views, ic.colour)
    surface = gaussian_rows(surf_w, colours, ic.stereo_opacity,
                            np.broadcast_to(log_s, (len(surf_w), 3)))

    # the fog: EOGS's draw, thinned over cells with a surface Gaussian
    volume_m3 = float(np.prod(hi - lo)) * frame.scale ** 3
    pts = uniform_points(lo, hi, int(ic.density * volume_m3), rng)
    utm = frame.to_utm(pts)
    rows, cols = cells_of(grid, utm[:, 0], utm[:, 1])
    covered = np.zeros(grid.shape, dtype=bool)
    covered[cells[:, 0], cells[:, 1]] = True
    if stride > 1:  # a surface Gaussian stands for its stride x stride block
        has = np.isfinite(np.asarray(prior))
        covered = has & _blocks_with(covered, stride)
    over = np.zeros(len(pts), dtype=bool)
    inside = rows >= 0
    over[inside] = covered[rows[inside], cols[inside]]
    keep = ~over | (rng.random(len(pts)) < ic.stereo_fog)
    fog_pts = pts[keep]
    if ic.max_count > 0 and len(fog_pts) > ic.max_count:
        fog_pts = fog_pts[:int(ic.max_count)]
    fog_log = knn_log_scale(fog_pts, ic.knn, ic.min_sq_dist) + math.log(scale_factor)
    fog = gaussian_rows(fog_pts, np.full((len(fog_pts), 3), ic.colour), ic.opacity,
                        np.repeat(fog_log[:, None], 3, axis=1))
    if len(surf_w) + len(fog_pts) < 1:
        raise ValueError("stereo start: no Gaussian (an empty DSM and an empty fog)")
    params = {k: torch.cat([surface[k], fog[k]]) for k in surface}
    summary = {"surface": int(len(surf_w)), "fog": int(len(fog_pts)), "stride": stride,
               "hole_share": round(float(1.0 - np.isfinite(np.asarray(prior)).mean()), 4)}
    return params, summary


def _blocks_with(marked: np.ndarray, stride: int) -> np.ndarray:
    """Each cell True when the top-left cell of its ``stride`` x ``stride`` block is."""
    rows = (np.arange(marked.shape[0]) // stride) * stride
    cols = (np.arange(marked.shape[1]) // stride) * stride
    return marked[rows[:, None], cols[None, :]]
