"""Cutting an AOI's DSM grid into overlapping tiles (docs/tiles.md): what a user asks for
(:class:`Tiling`, metres), the tiles it gives on a grid (:func:`cut`, cells), each tile's name,
sub-grid and seed, and the presets' default tiling (:data:`PRESET_TILING`).

Along each axis of ``n`` cells, a tile of ``T`` cells and an overlap of ``O`` cells give
``k = ceil((n - O) / (T - O))`` tiles (at least 1), of ``T`` cells or fewer, that overlap their
neighbours by exactly ``O`` cells and cover the axis end to end; their lengths differ by at most
one cell. An axis not longer than a tile is one tile over the whole axis. Tiles are named
``r<row>c<col>`` (row 0 in the north, column 0 in the west).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from methods.scene import DSMGrid

# The tiling `bench run` uses for a method preset when given neither --tile-size nor
# --whole-aoi: preset name -> Tiling. A preset not listed trains whole AOIs. An AOI that fits
# in one tile of its preset's default runs whole (an explicit --tile-size refuses it instead).
# Empty until the sizes at which the short-run presets converge are measured (docs/tiles.md,
# "Default tile sizes"); e.g. {"cpu": Tiling(72.0, 8.0)} would tile every `cpu` run.
PRESET_TILING: dict[str, "Tiling"] = {}

# The overlap when --tile-overlap is not given: this share of the tile size.
DEFAULT_OVERLAP_SHARE = 0.125


class TilingError(ValueError):
    """A tiling that cannot be used; one line naming the option and the value."""


@dataclass(frozen=True)
class Tiling:
    """Tiles of ``size_m`` metres overlapping by ``overlap_m`` metres."""

    size_m: float
    overlap_m: float

    def __post_init__(self):
        if not (math.isfinite(self.size_m) and self.size_m > 0):
            raise TilingError(f"--tile-size {self.size_m:g}: must be > 0 metres")
        if not (math.isfinite(self.overlap_m) and self.overlap_m >= 0):
            raise TilingError(f"--tile-overlap {self.overlap_m:g}: must be >= 0 metres")
        if not self.size_m > 2 * self.overlap_m:
            raise TilingError(f"--tile-size {self.size_m:g}: must be more than twice "
                              f"--tile-overlap {self.overlap_m:g} (a tile overlaps a neighbour "
                              "on each side)")

    def identity(self) -> list[float]:
        """What enters a tiled run's hash."""
        return [float(self.size_m), float(self.overlap_m)]

    def text(self) -> str:
        return f"{self.size_m:g} m / {self.overlap_m:g} m"


def requested_tiling(size_m: float | None, overlap_m: float | None, whole: bool,
                     preset: str) -> tuple[Tiling | None, bool]:
    """The tiling of a run and whether the user asked for it (``--tile-size``) rather than
    taking the preset's default (:data:`PRESET_TILING`); ``(None, False)`` for whole AOIs."""
    if whole and (size_m is not None or overlap_m is not None):
        raise TilingError("--whole-aoi trains whole AOIs: drop --tile-size / --tile-overlap")
    if size_m is None:
        if overlap_m is not None:
            raise TilingError("--tile-overlap needs --tile-size")
        return (None, False) if whole else (PRESET_TILING.get(preset), False)
    overlap = DEFAULT_OVERLAP_SHARE * size_m if overlap_m is None else overlap_m
    return Tiling(float(size_m), float(overlap)), True


@dataclass(frozen=True)
class Tile:
    """One tile: its name, its index in the layout and its cells on the AOI grid."""

    name: str
    row: int
    col: int
    row0: int
    col0: int
    rows: int
    cols: int

    @property
    def window(self) -> tuple[int, int, int, int]:
        """(row0, col0, rows, cols) on the AOI grid."""
        return (self.row0, self.col0, self.rows, self.cols)

    def grid(self, aoi_grid: DSMGrid) -> DSMGrid:
        """The tile's sub-grid of the (north-up) AOI grid."""
        a, b, c, d, e, f = aoi_grid.transform
        return DSMGrid(crs=aoi_grid.crs, height=self.rows, width=self.cols,
                       transform=(a, b, c + a * self.col0 + b * self.row0, d, e,
                                  f + d * self.col0 + e * self.row0))

    def seed(self, job_seed: int) -> int:
        """The tile's training seed, derived from the job's (and the tile's index)."""
        import numpy as np

        state = np.random.SeedSequence([int(job_seed), self.row, self.col]).generate_state(1)
        return int(state[0]) >> 1  # < 2**31, a seed every generator takes


@dataclass(frozen=True)
class TileLayout:
    """The tiles of one AOI grid for one :class:`Tiling`."""

    tiling: Tiling
    shape: tuple[int, int]  # the AOI grid's (rows, cols)
    size_cells: int
    overlap_cells: int
    row_spans: tuple[tuple[int, int], ...]  # (start, length) of each tile row
    col_spans: tuple[tuple[int, int], ...]
    tiles: tuple[Tile, ...]

    @property
    def grid_shape(self) -> tuple[int, int]:
        """Tile rows x tile columns."""
        return (len(self.row_spans), len(self.col_spans))

    def tile(self, name: str) -> Tile:
        for t in self.tiles:
            if t.name == name:
                return t
        raise KeyError(f"no tile {name!r} in this layout")

    def to_dict(self) -> dict:
        """The record's ``tiling`` (without the per-tile entries, which the mosaic adds)."""
        return {"size_m": self.tiling.size_m, "overlap_m": self.tiling.overlap_m,
                "size_cells": self.size_cells, "overlap_cells": self.overlap_cells,
                "rows": len(self.row_spans), "cols": len(self.col_spans),
                "row_spans": [list(s) for s in self.row_spans],
                "col_spans": [list(s) for s in self.col_spans]}


def spans(n: int, size: int, overlap: int) -> tuple[tuple[int, int], ...]:
    """(start, length) of the tiles along an axis of ``n`` cells (module docstring)."""
    if n <= size:
        return ((0, n),)
    k = math.ceil((n - overlap) / (size - overlap))
    total = n + (k - 1) * overlap  # the tiles' lengths sum to this
    base, extra = divmod(total, k)
    out, start = [], 0
    for i in range(k):
        length = base + (1 if i < extra else 0)
        out.append((start, length))
        start += length - overlap
    return tuple(out)


def cells(metres: float, gsd: float) -> int:
    """A length in metres as a whole number of cells."""
    return int(round(metres / gsd))


def fits_one_tile(grid: DSMGrid, tiling: Tiling) -> bool:
    """Whether the AOI is no larger than one tile in both directions."""
    size = cells(tiling.size_m, grid.gsd)
    return grid.height <= size and grid.width <= size


def cut(grid: DSMGrid, tiling: Tiling) -> TileLayout:
    """The tiles of ``grid`` (north-up)."""
    size, overlap = cells(tiling.size_m, grid.gsd), cells(tiling.overlap_m, grid.gsd)
    if size < 1 or not size > 2 * overlap:
        raise TilingError(f"--tile-size {tiling.size_m:g} / --tile-overlap {tiling.overlap_m:g} "
                          f"on a grid of {grid.gsd:g} m cells: {size} / {overlap} cells (the "
                          "tile must be more than twice the overlap, in whole cells)")
    rows, cols = spans(grid.height, size, overlap), spans(grid.width, size, overlap)
    width = max(2, len(str(max(len(rows), len(cols)) - 1)))
    tiles = tuple(Tile(name=f"r{i:0{width}d}c{j:0{width}d}", row=i, col=j, row0=r0, col0=c0,
                       rows=nr, cols=nc)
                  for i, (r0, nr) in enumerate(rows) for j, (c0, nc) in enumerate(cols))
    return TileLayout(tiling=tiling, shape=grid.shape, size_cells=size, overlap_cells=overlap,
                      row_spans=rows, col_spans=cols, tiles=tiles)
