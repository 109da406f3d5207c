"""The data types between ``bench`` and the methods: the `Scene` (everything a method may know
about one AOI), its views and affine cameras, its normalisation frame and the target DSM grid.

A leaf module: it imports nothing of this project (neither ``bench`` nor another ``methods``
module), so the AOI readers in ``bench`` build these types and :class:`methods.base.Method`
states ``setup(scene)`` / ``export_dsm(grid)`` with them.

Conventions (EOGS; docs/conventions.md and docs/eogs.md section 2), stated once here:

* UTM metres (E, N, h); scene centre ``c = (E0, N0, 0)``, isotropic scale ``s`` (metres).
* World (normalised) coordinates ``x_w = ((E, N, h) - c) / s``.
* An affine camera maps world to view coordinates, ``(u, v, a) = A x_w + b``, with ``u, v`` in
  [-1, 1] across the image and ``a`` the altitude in metres (third row of ``A`` is ``(0, 0, s)``).
* Pixel convention: pixel column ``k`` has its centre at ``u = (2k + 1) / W - 1``; in continuous
  pixel coordinates ``x = (u + 1) W / 2`` the pixel ``k`` covers ``[k, k + 1)`` and its centre is
  ``k + 0.5``. Same for rows with ``v`` and ``H``. The RPC's integer (col, row) is that pixel's
  centre, i.e. continuous ``x = col + 0.5``.
* Front-to-back order in any view is by decreasing altitude ``a``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SceneFrame:
    """Normalisation of UTM coordinates: ``x_w = ((E, N, h) - center) / scale``."""

    center: np.ndarray  # (3,) float64, [E0, N0, 0]
    scale: float  # metres

    def to_world(self, enh: np.ndarray) -> np.ndarray:
        """UTM (..., 3) -> normalised world (..., 3)."""
        return (np.asarray(enh, dtype=np.float64) - self.center) / self.scale

    def to_utm(self, xw: np.ndarray) -> np.ndarray:
        """Normalised world (..., 3) -> UTM (..., 3)."""
        return np.asarray(xw, dtype=np.float64) * self.scale + self.center


@dataclass(frozen=True)
class AffineCamera:
    """World-to-view affine camera ``(u, v, a) = A x_w + b`` of an image of ``width x height``."""

    A: np.ndarray  # (3, 3) float64
    b: np.ndarray  # (3,) float64
    width: int
    height: int

    def project(self, xw: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> view coordinates (u, v, a) (..., 3)."""
        return np.asarray(xw, dtype=np.float64) @ self.A.T + self.b

    def to_pixels(self, uva: np.ndarray) -> np.ndarray:
        """View coordinates (..., 3) -> continuous pixel coordinates (x, y) (..., 2).

        Pixel ``k``'s centre is at ``k + 0.5``.
        """
        uva = np.asarray(uva, dtype=np.float64)
        return np.stack([(uva[..., 0] + 1.0) * self.width / 2.0,
                         (uva[..., 1] + 1.0) * self.height / 2.0], axis=-1)

    def from_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates (..., 2) -> normalised (u, v) (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([2.0 * xy[..., 0] / self.width - 1.0,
                         2.0 * xy[..., 1] / self.height - 1.0], axis=-1)


@dataclass(frozen=True)
class View:
    """One satellite image with its camera and acquisition metadata."""

    name: str
    image: np.ndarray  # (H, W, 3) float32 in [0, 1]
    camera: AffineCamera
    sun_elevation: float  # degrees
    sun_azimuth: float  # degrees, clockwise from north
    sun_dir: np.ndarray  # (3,) unit vector toward the sun in (E, N, Up) = world axes
    acquisition_date: str
    split: str  # "train" or "test"
    fit_residual_px: float = 0.0  # RMS residual of the RPC-to-affine fit, pixels
    # The image's RPC itself, as in its JSON (the rpcm dict form, docs/data.md), for a method
    # that works from the sensor model and not from the affine fit (the classical `cars`
    # anchor, docs/classical.md); None where the reader had none (hand-built scenes).
    rpc: dict | None = None


@dataclass(frozen=True)
class DSMGrid:
    """The target DSM raster grid (north-up)."""

    crs: str  # WKT or "EPSG:xxxx"
    transform: tuple  # (a, b, c, d, e, f) of affine.Affine: x = a*col + b*row + c, y = d*col + e*row + f
    height: int
    width: int

    @property
    def gsd(self) -> float:
        return float(abs(self.transform[0]))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(left, bottom, right, top) in UTM metres."""
        a, _, c, _, e, f = self.transform
        left, top = c, f
        right, bottom = c + a * self.width, f + e * self.height
        return (min(left, right), min(top, bottom), max(left, right), max(top, bottom))

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """Easting (W,) and northing (H,) of cell centres."""
        a, _, c, _, e, f = self.transform
        return (c + a * (np.arange(self.width) + 0.5), f + e * (np.arange(self.height) + 0.5))

    def cell_index(self, easting, northing) -> tuple[np.ndarray, np.ndarray]:
        """(row, col), int64, of the cell under each (E, N); not clipped: outside the grid they
        are < 0 or >= the grid's size."""
        a, _, c, _, e, f = self.transform
        col = np.floor((np.asarray(easting, np.float64) - c) / a).astype(np.int64)
        row = np.floor((np.asarray(northing, np.float64) - f) / e).astype(np.int64)
        return row, col


@dataclass(frozen=True)
class PriorDSM:
    """A DSM on the scene's grid that the harness hands a method for a stereo start
    (docs/stereo.md): a finished run's DSM (e.g. ``cars``) or a user's DSM GeoTIFF, reprojected
    to the grid. Never the truth."""

    elevation: np.ndarray  # (H, W) float32 on Scene.grid, metres; NaN = hole
    source: str  # what it was read from, in words (a run folder or a file)


@dataclass(frozen=True)
class Scene:
    """One AOI: views, normalisation, altitude bounds and target DSM grid.

    ``truth`` (a :class:`metrics.truth.Truth`) is only for evaluation; methods get
    :meth:`for_training`, which drops it. ``prior`` (a :class:`PriorDSM`) is for training: the
    harness sets it for a job that asks for a stereo start.
    """

    name: str
    views: tuple[View, ...]
    frame: SceneFrame
    min_alt: float
    max_alt: float
    grid: DSMGrid
    truth: Any = None
    source: str = ""  # where it was read from
    info: dict = field(default_factory=dict)
    # a stereo start's DSM on ``grid`` (PriorDSM), when the job's config asks for one
    prior: PriorDSM | None = None

    @property
    def train_views(self) -> tuple[View, ...]:
        return tuple(v for v in self.views if v.split == "train")

    @property
    def test_views(self) -> tuple[View, ...]:
        return tuple(v for v in self.views if v.split == "test")

    def for_training(self) -> "Scene":
        """The scene without anything derived from the ground truth."""
        return dataclasses.replace(self, truth=None)
