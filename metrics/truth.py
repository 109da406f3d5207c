"""Reading an AOI's ground truth (EOGS / DFC2019 / IARPA layout) and its evaluation masks.

Files, for an AOI ``NAME`` in ``truth_dir``:

* ``NAME_DSM.tif`` -- the lidar DSM (band 1), required; NaN / nodata cells are the reference's
  holes (lidar gaps, a stereo DSM's unmatched cells), left out of every evaluation;
* ``NAME_DSM.txt`` -- optional ``xoff yoff size res`` (left easting, bottom northing, side in
  pixels, metres per pixel); absent for IARPA, where the GeoTIFF bounds give the same 4-vector;
* ``NAME_CLS_v2.tif`` (wins) or ``NAME_CLS.tif`` -- class raster, ASPRS codes: 9 water, 5 high
  vegetation; optional (no water / forest mask without it);
* ``NAME_WATER.png`` -- optional, only used with ``NAME_CLS.tif`` (not ``_v2``), as EOGS: its
  first channel ``== 0`` is the water mask instead of ``CLS == 9``;
* in an optional masks folder: ``tree_masks/NAME.png`` (1 = keep, 0 = tree) and
  ``vis_masks/NAME.tif`` (1 = exclude).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from metrics import layout
from metrics.protocols import MIN_EVALUATED_CELLS
from metrics.raster_io import RasterError, read_raster

WATER_CLASS = 9
FOREST_CLASS = 5


class TruthError(ValueError):
    """Unusable ground truth; the message names the file and the problem."""


@dataclass
class Truth:
    """Ground truth of one AOI on its own grid. Masks are boolean, True = the named thing."""

    aoi: str
    dsm: np.ndarray  # (H, W) float32
    transform: object  # affine.Affine
    crs: object
    water: np.ndarray  # True = water (CLS 9)
    forest: np.ndarray  # True = tree (CLS 5, or tree-mask PNG == 0)
    visibility: np.ndarray | None  # True = exclude (vis mask == 1); None when absent
    cls: np.ndarray | None
    grid4: tuple[float, float, int, float]  # (xoff, yoff, size, res) as EOGS
    files: dict[str, str]
    forest_source: str  # "tree_mask", "cls" or "none"

    @property
    def shape(self) -> tuple[int, int]:
        return self.dsm.shape

    @property
    def reference_share(self) -> float:
        """The share of the grid's cells that have a reference height (1 = no holes)."""
        return float(np.isfinite(self.dsm).mean())


def reference_cells(dsm: np.ndarray, min_cells: int, where: str) -> np.ndarray:
    """The cells of a truth DSM that have a height (True); NaN / nodata cells are the
    reference's holes. Raises :class:`TruthError` naming ``where`` on infinite heights or fewer
    than ``min_cells`` cells with a height (no evaluation could use them)."""
    dsm = np.asarray(dsm)
    n_inf = int(np.count_nonzero(np.isinf(dsm)))
    if n_inf:
        raise TruthError(f"{where}: ground truth has {n_inf} infinite cells of {dsm.size}")
    reference = np.isfinite(dsm)
    n_ref = int(reference.sum())
    if n_ref < min_cells:
        raise TruthError(f"{where}: only {n_ref} truth cells have a height ({dsm.size} in the "
                         f"grid, NaN / nodata elsewhere); an evaluation needs at least "
                         f"{min_cells}")
    return reference


def _read_grid4(txt: Path) -> tuple[float, float, int, float]:
    try:
        vals = np.loadtxt(txt, dtype=np.float64).ravel()
    except ValueError as exc:
        raise TruthError(f"{txt}: not four numbers ({exc})") from None
    if vals.size != 4 or not np.all(np.isfinite(vals)):
        raise TruthError(f"{txt}: expected 4 numbers (xoff yoff size res), found {vals.size}")
    return (float(vals[0]), float(vals[1]), int(round(vals[2])), float(vals[3]))


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError) as exc:
        raise TruthError(f"{path}: not a readable PNG ({exc})") from None
    return arr[..., 0] if arr.ndim == 3 else arr


def read_truth(truth_dir, aoi: str, masks_dir=None) -> Truth:
    """Read and check the ground truth of ``aoi`` in ``truth_dir`` (see the module docstring)."""
    truth_dir = Path(truth_dir)
    files: dict[str, str] = {}
    p_dsm = truth_dir / layout.truth_dsm_file(aoi)
    if not p_dsm.exists():
        raise TruthError(f"{p_dsm}: ground-truth DSM not found")
    try:
        r = read_raster(p_dsm)
    except RasterError as exc:
        raise TruthError(str(exc)) from None
    files["dsm"] = str(p_dsm)
    dsm = r.data
    reference_cells(dsm, MIN_EVALUATED_CELLS, str(p_dsm))
    if r.crs is None:
        raise TruthError(f"{p_dsm}: ground-truth DSM has no CRS")
    h, w = dsm.shape
    t = r.transform
    bounds_grid4 = (float(t.c), float(t.f + t.e * h), min(h, w), float(t.a))
    p_txt = truth_dir / layout.truth_grid_file(aoi)
    if p_txt.exists():
        grid4 = _read_grid4(p_txt)
        files["dsm_txt"] = str(p_txt)
        tol = 1e-6 * max(1.0, abs(grid4[3]))
        if (abs(grid4[0] - bounds_grid4[0]) > 1e-3 or abs(grid4[1] - bounds_grid4[1]) > 1e-3
                or grid4[2] != bounds_grid4[2] or abs(grid4[3] - bounds_grid4[3]) > tol):
            raise TruthError(f"{p_txt}: {grid4} disagrees with {p_dsm.name} "
                             f"(left, bottom, size, res = {bounds_grid4})")
    else:
        grid4 = bounds_grid4

    cls = None
    for name in layout.truth_class_files(aoi):
        p_cls = truth_dir / name
        if p_cls.exists():
            try:
                cls = read_raster(p_cls, dtype=np.float64).data
            except RasterError as exc:
                raise TruthError(str(exc)) from None
            if cls.shape != dsm.shape:
                raise TruthError(f"{p_cls}: shape {cls.shape} differs from the DSM's {dsm.shape}")
            files["cls"] = str(p_cls)
            break
    water = (cls == WATER_CLASS) if cls is not None else np.zeros(dsm.shape, bool)
    p_water = truth_dir / layout.truth_water_file(aoi)
    if files.get("cls", "").endswith(layout.truth_class_files(aoi)[1]) and p_water.exists():
        # EOGS eval_dsm.py: a WATER.png next to CLS.tif (not CLS_v2) replaces its water mask
        wpng = _read_png(p_water)
        if wpng.shape != dsm.shape:
            raise TruthError(f"{p_water}: shape {wpng.shape} differs from the DSM's {dsm.shape}")
        water = wpng == 0
        files["water_png"] = str(p_water)
    forest = (cls == FOREST_CLASS) if cls is not None else np.zeros(dsm.shape, bool)
    forest_source = "cls" if cls is not None else "none"

    visibility = None
    if masks_dir is not None:
        masks_dir = Path(masks_dir)
        p_tree = layout.tree_mask_file(masks_dir, aoi)
        if p_tree.exists():
            keep = _read_png(p_tree)
            if keep.shape != dsm.shape:
                raise TruthError(f"{p_tree}: shape {keep.shape} differs from the DSM's {dsm.shape}")
            forest = keep <= 0.5
            forest_source = "tree_mask"
            files["tree_mask"] = str(p_tree)
        p_vis = layout.vis_mask_file(masks_dir, aoi)
        if p_vis.exists():
            try:
                vis = read_raster(p_vis, dtype=np.float64).data
            except RasterError as exc:
                raise TruthError(str(exc)) from None
            if vis.shape != dsm.shape:
                raise TruthError(f"{p_vis}: shape {vis.shape} differs from the DSM's {dsm.shape}")
            visibility = vis > 0.5  # NaN compares False: kept, as EOGS
            files["vis_mask"] = str(p_vis)
    return Truth(aoi=aoi, dsm=dsm.astype(np.float32), transform=t, crs=r.crs, water=water,
                 forest=forest, visibility=visibility, cls=cls, grid4=grid4, files=files,
                 forest_source=forest_source)


def truth_from_arrays(dsm, transform, crs, cls=None, tree_keep=None, visibility=None,
                      aoi: str = "synthetic") -> Truth:
    """A :class:`Truth` built in memory (tests, synthetic AOIs), with the masks as in
    :func:`read_truth`: water = ``cls == 9``; forest = ``tree_keep <= 0.5`` when given, else
    ``cls == 5``; ``visibility`` True = exclude. No file is read; nothing is checked here
    (:func:`metrics.evaluate.evaluate` checks shapes and NaN)."""
    from rasterio.transform import Affine

    dsm = np.asarray(dsm, dtype=np.float32)
    t = transform if isinstance(transform, Affine) else Affine(*transform[:6])
    cls_a = None if cls is None else np.asarray(cls, dtype=np.float64)
    water = (cls_a == WATER_CLASS) if cls_a is not None else np.zeros(dsm.shape, bool)
    if tree_keep is not None:
        forest, source = np.asarray(tree_keep) <= 0.5, "tree_mask"
    elif cls_a is not None:
        forest, source = cls_a == FOREST_CLASS, "cls"
    else:
        forest, source = np.zeros(dsm.shape, bool), "none"
    vis = None if visibility is None else np.asarray(visibility, dtype=bool)
    h, w = dsm.shape
    grid4 = (float(t.c), float(t.f + t.e * h), min(h, w), float(t.a))
    return Truth(aoi=aoi, dsm=dsm, transform=t, crs=crs, water=water, forest=forest,
                 visibility=vis, cls=cls_a, grid4=grid4, files={}, forest_source=source)


def file_digest(path, chunk: int = 1 << 20) -> str:
    """sha256 of a file (for run records)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            block = fh.read(chunk)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


__all__ = ["Truth", "TruthError", "read_truth", "reference_cells", "truth_from_arrays",
           "file_digest", "WATER_CLASS", "FOREST_CLASS"]
