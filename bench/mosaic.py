"""Merging a tiled run's tile rasters into one raster on the AOI's grid (docs/tiles.md, "One
mosaic"), and the seam metric: the error near the tiles' interior edges against elsewhere.

A tile's weight is the product of one ramp per axis: 1 in the tile, falling linearly to 0 at
each edge it shares with a neighbour, across the overlap (a cell ``j`` cells from that edge has
``(j + 0.5) / O``); an edge on the AOI's border keeps weight 1. Where two tiles overlap by
exactly ``O`` cells their ramps sum to 1, and the mosaic is ``sum_t w_t x_t / sum_t w_t`` over
the tiles whose value is finite (a NaN of a tile gets no weight; a cell that every tile has NaN
stays NaN). Tiles whose values agree give that value in the overlap, to the last bit of float32:
the sums run in float64.
"""
from __future__ import annotations

import numpy as np

from bench.tiling import Tile, TileLayout

SEAM_BAND_CELLS = 3  # the seam metric's band: cells within this of an interior tile edge


def _ramp(length: int, overlap: int, before: bool, after: bool) -> np.ndarray:
    """One axis of a tile's weight: ``before`` / ``after`` whether a neighbour shares that
    edge."""
    w = np.ones(length, np.float64)
    if overlap > 0:
        j = np.arange(length, dtype=np.float64)
        if before:
            w = np.minimum(w, (j + 0.5) / overlap)
        if after:
            w = np.minimum(w, (length - j - 0.5) / overlap)
    return w


def tile_weights(layout: TileLayout, tile: Tile) -> np.ndarray:
    """The blending weight of every cell of ``tile`` (its rows x cols), in (0, 1]."""
    n_rows, n_cols = layout.grid_shape
    wy = _ramp(tile.rows, layout.overlap_cells, tile.row > 0, tile.row < n_rows - 1)
    wx = _ramp(tile.cols, layout.overlap_cells, tile.col > 0, tile.col < n_cols - 1)
    return wy[:, None] * wx[None, :]


class Blend:
    """Accumulates tile rasters of one layer; :meth:`result` is the mosaic."""

    def __init__(self, layout: TileLayout):
        self.layout = layout
        self.num = np.zeros(layout.shape, np.float64)
        self.den = np.zeros(layout.shape, np.float64)

    def add(self, tile: Tile, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (tile.rows, tile.cols):
            raise ValueError(f"tile {tile.name}: raster of shape {values.shape}, the tile is "
                             f"{tile.rows} x {tile.cols} cells")
        w = np.where(np.isfinite(values), tile_weights(self.layout, tile), 0.0)
        rows = slice(tile.row0, tile.row0 + tile.rows)
        cols = slice(tile.col0, tile.col0 + tile.cols)
        self.num[rows, cols] += w * np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
        self.den[rows, cols] += w

    def result(self) -> np.ndarray:
        """The mosaic as float32, NaN where no tile has a finite value."""
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(self.den > 0, self.num / self.den, np.nan)
        return out.astype(np.float32)


def interior_edges(row_spans, col_spans) -> tuple[list[int], list[int]]:
    """The grid lines (cell boundaries) where a tile ends inside the AOI, from a layout's
    ``(start, length)`` spans: rows, columns."""
    def lines(spans):
        if len(spans) < 2:
            return []
        edges = {s for s, _ in spans[1:]} | {s + n for s, n in spans[:-1]}
        return sorted(edges)

    return lines(row_spans), lines(col_spans)


def seam_band(shape: tuple[int, int], row_spans, col_spans, cells: int) -> np.ndarray:
    """Bool ``shape``: the cells whose centre is within ``cells`` cells of an interior tile
    edge (:func:`interior_edges`) of the layout with these spans (a record's ``tiling`` has
    them)."""
    rows, cols = interior_edges(row_spans, col_spans)
    h, w = shape

    def near(n, lines):
        centres = np.arange(n) + 0.5
        out = np.zeros(n, bool)
        for e in lines:
            out |= np.abs(centres - e) <= cells
        return out

    return near(h, rows)[:, None] | near(w, cols)[None, :]


def seam_metric(error, shift: dict, row_spans, col_spans) -> dict:
    """The seam metric (:func:`metrics.analyses.seam_scores`) of an error map over the band of
    :data:`SEAM_BAND_CELLS` cells around the interior edges of a layout's tiles, the band moved
    with the run's registration ``shift`` (the error map's cell ``(j, i)`` is the DSM's
    ``(j + dy, i + dx)``): a tiled run's ``seam``, and the report's score of a whole-AOI run on
    the same band."""
    from metrics.analyses import seam_scores
    from metrics.registration import Registration

    band = seam_band(np.shape(error), row_spans, col_spans, SEAM_BAND_CELLS)
    moved = Registration(dx=float(shift.get("dx") or 0.0), dy=float(shift.get("dy") or 0.0),
                         dz=0.0, ncc=None).apply(band.astype(np.float64))
    with np.errstate(invalid="ignore"):
        in_band = moved >= 0.5
    return {"band_cells": SEAM_BAND_CELLS, **seam_scores(error, in_band)}
