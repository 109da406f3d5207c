"""Rasters of run folders for the analyses and figures, read once per report.

``error.tif`` is on the truth grid in the registered frame: cell ``(j, i)`` holds the error of
the prediction's cell ``(j + dy, i + dx)`` (:mod:`metrics.registration`). A diagnostic raster
(``C_dom``, ``R_HLC_pre``...) is on the prediction's grid, so :meth:`RasterCache.aligned` moves
it by the run's own shift to pair it with the error cells.
"""
from __future__ import annotations

import numpy as np

from bench.report.runs import Run
from methods.names import DSM_FILE, ERROR_FILE, H_DOM, diagnostic_error_file, diagnostic_file


class RasterCache:
    def __init__(self):
        self._data: dict[str, np.ndarray] = {}
        self._transforms: dict[str, object] = {}
        self._memo: dict = {}

    def read(self, run: Run, name: str) -> np.ndarray | None:
        path = run.file(name)
        key = str(path)
        if key not in self._data:
            if not run.has(name):
                return None
            from metrics.raster_io import read_raster

            r = read_raster(path)
            self._data[key] = r.data.astype(np.float64)
            self._transforms[key] = r.transform
        return self._data[key]

    def transform(self, run: Run, name: str):
        """The geotransform of a raster :meth:`read` has read (None before)."""
        return self._transforms.get(str(run.file(name)))

    def memo(self, key, make):
        """``make()`` once per key for this report (e.g. an AOI's truth and view)."""
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    def dsm(self, run: Run):
        return self.read(run, DSM_FILE)

    def error(self, run: Run):
        return self.read(run, ERROR_FILE)

    def dominant_error(self, run: Run):
        return self.read(run, diagnostic_error_file(H_DOM))

    def diagnostic(self, run: Run, name: str):
        return self.read(run, diagnostic_file(name))

    def aligned(self, run: Run, name: str):
        """Diagnostic ``name`` moved into the frame of the run's registered error."""
        arr = self.diagnostic(run, name)
        if arr is None:
            return None
        from metrics.registration import Registration

        shift = ((run.rec.get("evaluation") or {}).get("shift")) or {}
        dx, dy = float(shift.get("dx") or 0.0), float(shift.get("dy") or 0.0)
        if dx == 0.0 and dy == 0.0:
            return arr
        return Registration(dx=dx, dy=dy, dz=0.0, ncc=None).apply(arr)


def common_valid(*arrays) -> np.ndarray:
    """Cells finite in every array (the strict common mask of several error maps)."""
    out = np.ones(arrays[0].shape, dtype=bool)
    for a in arrays:
        if a.shape != out.shape:
            raise ValueError(f"raster shapes differ: {a.shape} vs {out.shape}")
        out &= np.isfinite(a)
    return out
