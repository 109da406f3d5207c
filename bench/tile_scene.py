"""One tile of an AOI as a :class:`~methods.scene.Scene` of its own (docs/tiles.md, "A tile's
scene"): the tile's sub-grid, and each view cropped to where the tile's 3-D box (its ground
footprint grown by :data:`BOX_MARGIN_M`, over the AOI's altitude range) projects, grown by
:data:`CROP_PAD_PX` pixels and clipped to the image.

The crop's cameras are the view's, shifted exactly, not refitted: the RPC's
``col_offset`` / ``row_offset`` less the crop's corner (:func:`bench.data_import.crop.
shifted_rpc_dict`), and the affine camera rescaled to the crop's ``[-1, 1]`` and expressed in
the tile's own frame (the EOGS rule, :func:`bench.rpc.frame_enclosing`, over the crops'
corners), so that a ground point lands on the full view's pixel minus the crop's corner. The sun
geometry, dates and splits are the view's. A view whose image holds less than
:data:`MIN_VIEW_SHARE` of the tile's projected box is left out of that tile.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import rpc as rpcmod
from bench.data_import.crop import pixel_window, shifted_rpc_dict
from bench.tiling import Tile
from methods.scene import AffineCamera, DSMGrid, Scene, SceneFrame, View

BOX_MARGIN_M = 2.0  # the tile's ground footprint grown by this before projecting it
CROP_PAD_PX = 2  # pixels around the projected box
MIN_VIEW_SHARE = 0.5  # of the tile's projected box a view must hold to be kept


class TileError(ValueError):
    """A tile that cannot be trained (no training view sees it); one line."""


@dataclass(frozen=True)
class Crop:
    """Where one view sees a tile: the share of the tile's projected box inside the image and
    the crop window ``(x0, y0, width, height)`` (None: the view is left out)."""

    view: str
    share: float
    window: tuple[int, int, int, int] | None


def box_corners(grid: DSMGrid, min_alt: float, max_alt: float,
                margin_m: float = BOX_MARGIN_M) -> np.ndarray:
    """UTM (E, N, h) of the 8 corners of a grid's 3-D box: its footprint grown by
    ``margin_m`` over ``[min_alt, max_alt]``."""
    left, bottom, right, top = grid.bounds
    e = np.array([left - margin_m, right + margin_m])
    n = np.array([bottom - margin_m, top + margin_m])
    E, N, H = np.meshgrid(e, n, np.array([min_alt, max_alt], dtype=np.float64), indexing="ij")
    return np.stack([E.ravel(), N.ravel(), H.ravel()], axis=1)


def view_crops(scene: Scene, grid: DSMGrid) -> list[Crop]:
    """Each view's crop of the 3-D box over ``grid`` (kept when its share reaches
    :data:`MIN_VIEW_SHARE`)."""
    corners = scene.frame.to_world(box_corners(grid, scene.min_alt, scene.max_alt))
    out = []
    for v in scene.views:
        cam = v.camera
        xy = cam.to_pixels(cam.project(corners))
        fp = pixel_window(xy[:, 0], xy[:, 1], cam.width, cam.height, CROP_PAD_PX)
        keep = fp.window is not None and fp.coverage >= MIN_VIEW_SHARE
        out.append(Crop(v.name, fp.coverage, fp.window if keep else None))
    return out


def cropped_camera(camera: AffineCamera, window: tuple[int, int, int, int],
                   frame: SceneFrame, tile_frame: SceneFrame) -> AffineCamera:
    """``camera`` (in ``frame``) as the camera of its crop ``window``, in ``tile_frame``.

    Pixels: ``x' = x - x0`` over a width ``w``, so ``u' = (W / w) u + (W - 2 x0 - w) / w``.
    Frames: ``x_w = (s' / s) x_w' + (c' - c) / s``. The third row stays ``(0, 0, s')``."""
    x0, y0, w, h = window
    D = np.diag([camera.width / w, camera.height / h, 1.0])
    t = np.array([(camera.width - 2.0 * x0 - w) / w, (camera.height - 2.0 * y0 - h) / h, 0.0])
    s, s2 = frame.scale, tile_frame.scale
    A = D @ camera.A * (s2 / s)
    b = D @ (camera.A @ ((tile_frame.center - frame.center) / s) + camera.b) + t
    return AffineCamera(A=A, b=b, width=int(w), height=int(h))


def crop_frame(scene: Scene, crops: list[Crop]) -> SceneFrame:
    """The EOGS frame (:func:`bench.rpc.frame_enclosing`) of the kept crops: their corner
    pixels' centres localised through the affine cameras at altitude 0 and at the AOI's
    minimum and maximum altitude."""
    by_name = {v.name: v for v in scene.views}
    ground, verts = [], []
    for c in crops:
        if c.window is None:
            continue
        cam = by_name[c.view].camera
        x0, y0, w, h = c.window
        xy = np.array([[x0 + dx, y0 + dy] for dx in (0.5, w - 0.5) for dy in (0.5, h - 0.5)])
        ground.append(rpcmod.affine_localize(cam, scene.frame, xy, 0.0))
        for alt in (scene.min_alt, scene.max_alt):
            verts.append(rpcmod.affine_localize(cam, scene.frame, xy, alt))
    return rpcmod.frame_enclosing(np.concatenate(ground), np.concatenate(verts))


def view_window(scene: Scene, view: View, window: tuple[int, int, int, int]) -> np.ndarray:
    """The pixels of ``view`` in ``window``: a slice of its image when the scene holds the
    pixels, else read from its file (``scene.info["image_files"]``, only that window)."""
    x0, y0, w, h = window
    if view.image.size:
        return np.ascontiguousarray(view.image[y0:y0 + h, x0:x0 + w])
    from bench.dataset import read_image

    return read_image(Path(scene.info["image_files"][view.name]), window)


def check_tile(scene: Scene, tile: Tile, crops: list[Crop]) -> None:
    """:class:`TileError` when no training view sees at least :data:`MIN_VIEW_SHARE` of the
    tile."""
    split = {v.name: v.split for v in scene.views}
    if not any(c.window is not None and split[c.view] == "train" for c in crops):
        best = max((c.share for c in crops if split[c.view] == "train"), default=0.0)
        left, bottom, right, top = tile.grid(scene.grid).bounds
        raise TileError(f"tile {tile.name} of AOI {scene.name} (E {left:.1f}-{right:.1f}, "
                        f"N {bottom:.1f}-{top:.1f}) is seen by no training view: the best sees "
                        f"{100 * best:.0f} % of it, a view must see {100 * MIN_VIEW_SHARE:.0f} %")


def tile_scene(scene: Scene, tile: Tile) -> Scene:
    """The Scene of ``tile`` of the AOI ``scene`` (module docstring); the truth is left out
    (a tiled run is scored once, on its mosaic)."""
    grid = tile.grid(scene.grid)
    crops = view_crops(scene, grid)
    check_tile(scene, tile, crops)
    frame = crop_frame(scene, crops)
    by_name = {v.name: v for v in scene.views}
    views = []
    for c in crops:
        if c.window is None:
            continue
        v = by_name[c.view]
        x0, y0 = c.window[:2]
        views.append(dataclasses.replace(
            v, image=view_window(scene, v, c.window),
            camera=cropped_camera(v.camera, c.window, scene.frame, frame),
            rpc=None if v.rpc is None else shifted_rpc_dict(v.rpc, x0, y0)))
    info = {k: v for k, v in scene.info.items() if k != "image_files"}
    info.update(grid_extent=f"tile {tile.name}", tile=tile.name,
                crops={c.view: None if c.window is None else list(c.window) for c in crops},
                fit_max_px=max(v.fit_residual_px for v in views))
    return dataclasses.replace(scene, name=f"{scene.name}.{tile.name}", views=tuple(views),
                               frame=frame, grid=grid, truth=None, info=info)


def tile_summary(scene: Scene, tile: Tile, job_seed: int) -> dict:
    """A tile record's ``tile``: name, window on the AOI grid, seed, kept views and crops."""
    return {"name": tile.name, "index": [tile.row, tile.col], "window": list(tile.window),
            "seed": tile.seed(job_seed), "views": [v.name for v in scene.views],
            "crops": scene.info.get("crops", {})}
