"""Built-in synthetic AOIs with exact ground truth, written in the EOGS / EO-NeRF layout.

Deterministic per (AOI, preset, seed). Generated on demand into the project's cache
(``synthetic/`` of ``$HLCBENCH_CACHE``, else of the user cache folder, :mod:`methods.machine`)
and read back through the same
reader as real data (:func:`bench.dataset.read_aoi`).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rasterio.crs import CRS

from bench.rpc import rpc_from_dict
from bench.synthetic.camera import camera_to_rpc, make_camera
from bench.synthetic.layout import STYLES, build_world
from bench.synthetic.render import Radiometry, Surface, render_view, tree_tint
from metrics.layout import (AOI_FOLDERS, AOIPaths, split_file, truth_class_files,
                            truth_grid_file)
from metrics.raster_io import atomic_write_text, write_raster, write_rgb

BUILTIN_AOIS = tuple(STYLES)
# Bump when the generated files change (a cached AOI of another version is generated again).
# 2: images carry their RPC as TIFF tags; GeoTIFFs compressed, tiled, with band descriptions.
GENERATOR_VERSION = 2
CRS_UTM17N = CRS.from_epsg(32617)
AOI_CENTERS = {"SYN_SUBURB": (431000.0, 3358000.0), "SYN_DOWNTOWN": (436000.0, 3357000.0),
               "SYN_HILLSIDE": (434000.0, 3352000.0), "SYN_LAYERED": (438000.0, 3354000.0)}


@dataclass(frozen=True)
class Preset:
    tile: float  # DSM side, metres
    cell: float  # DSM GSD, metres
    world_margin: float  # modelled surroundings beyond the tile, metres
    image_margin: float  # image footprint beyond the tile at mid altitude, metres
    image_gsd: float  # metres per image pixel
    n_views: int


DATA_PRESETS = {
    "tiny": Preset(tile=32.0, cell=0.5, world_margin=14.0, image_margin=4.0, image_gsd=0.5, n_views=8),
    "small": Preset(tile=72.0, cell=0.5, world_margin=22.0, image_margin=10.0, image_gsd=0.5, n_views=12),
    "full": Preset(tile=256.0, cell=0.5, world_margin=30.0, image_margin=20.0, image_gsd=0.35, n_views=15),
}


def cache_root() -> Path:
    """``synthetic/`` in the project's cache (:func:`methods.machine.cache_dir`)."""
    from methods.machine import cache_dir

    return cache_dir() / "synthetic"


def _view_params(rng, i):
    return dict(off_nadir=rng.uniform(5.0, 30.0), view_az=rng.uniform(0.0, 360.0),
                rotation=rng.uniform(-20.0, 20.0), sun_el=rng.uniform(35.0, 70.0),
                sun_az=rng.uniform(100.0, 230.0), month=int(rng.integers(1, 13)),
                day=int(rng.integers(1, 29)), year=int(2014 + rng.integers(0, 3)),
                gain=rng.uniform(0.85, 1.15, 3), offset=rng.uniform(-0.03, 0.03, 3),
                haze=rng.uniform(0.0, 0.12), anis=rng.uniform(-0.03, 0.03))


def generate_aoi(root, name: str, preset: str = "small", seed: int = 0, bend: float = 0.0) -> dict:
    """Write one synthetic AOI under ``root`` (images/, rpcs/, truth/); returns a summary.

    ``bend`` > 0 adds a mild non-linear term to every camera (see :class:`SynthCamera`), which the
    RPCs represent exactly and the affine fit cannot."""
    if name not in STYLES:
        raise KeyError(f"unknown synthetic AOI {name!r}; built-in: {', '.join(BUILTIN_AOIS)}")
    if preset not in DATA_PRESETS:
        raise KeyError(f"unknown synthetic preset {preset!r}; choose from "
                       f"{', '.join(DATA_PRESETS)}")
    pr = DATA_PRESETS[preset]
    style = STYLES[name]
    rng = np.random.default_rng([seed, BUILTIN_AOIS.index(name)])
    center = AOI_CENTERS[name]
    world = build_world(style, pr.tile + 2 * pr.world_margin, pr.cell, center, rng)
    m = int(round(pr.world_margin / pr.cell))
    n = int(round(pr.tile / pr.cell))
    dsm = world.height[m:m + n, m:m + n].astype(np.float32)
    cls = world.cls[m:m + n, m:m + n]
    # camera metadata of the generator: the altitude span of everything it modelled
    min_alt = float(np.floor(world.height.min() - 2.0))
    max_alt = float(np.ceil(world.height.max() + 2.0))
    h_mid = 0.5 * (float(np.median(world.terrain)) + float(np.median(world.height)))

    root = Path(root)
    paths = AOIPaths(root, name)
    idir, rdir, tdir = paths.images, paths.rpcs, paths.truth
    for d in (idir, rdir, tdir):
        d.mkdir(parents=True, exist_ok=True)
    left, top = center[0] - pr.tile / 2, center[1] + pr.tile / 2
    transform = (pr.cell, 0.0, left, 0.0, -pr.cell, top)
    write_raster(paths.truth_dsm, dsm, transform, CRS_UTM17N,
                 description="elevation (synthetic truth)", units="metre")
    write_raster(tdir / truth_class_files(name)[1], cls, transform, CRS_UTM17N, nodata=0,
                 description="class (ASPRS: 2 ground, 5 high vegetation, 6 building, 9 water)")
    atomic_write_text(tdir / truth_grid_file(name), f"{left} {center[1] - pr.tile / 2} {n} {pr.cell}\n")

    surf = Surface(world)
    side = pr.tile + 2 * pr.image_margin
    names, fit_err = [], 0.0
    for i in range(pr.n_views):
        p = _view_params(rng, i)
        w = h = int(np.ceil(side / pr.image_gsd))
        cam = make_camera(center, h_mid, p["off_nadir"], p["view_az"], p["rotation"],
                          pr.image_gsd, w, h, anisotropy=p["anis"], bend=bend)
        el, az = np.radians([p["sun_el"], p["sun_az"]])
        sun = np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])
        radio = Radiometry(gain=p["gain"], offset=p["offset"], haze=p["haze"], noise=0.01,
                           tree_tint=tree_tint(p["month"]))
        img = render_view(world, cam, sun, radio, rng, (min_alt, max_alt), surf)
        stem = f"{name}_{i + 1:03d}_RGB"
        rpc, err = camera_to_rpc(cam, CRS_UTM17N, (min_alt, max_alt))
        write_rgb(idir / f"{stem}.tif", img, rpcs=rpc_from_dict(rpc))  # RPC in the JSON too
        fit_err = max(fit_err, err)
        meta = {"img": f"{stem}.tif", "width": w, "height": h,
                "sun_elevation": f"{p['sun_el']:+.4f}", "sun_azimuth": f"{p['sun_az']:.4f}",
                "acquisition_date": f"{p['year']}{p['month']:02d}{p['day']:02d}160000",
                "min_alt": min_alt, "max_alt": max_alt, "rpc": rpc,
                "synthetic": {"off_nadir_deg": p["off_nadir"], "view_azimuth_deg": p["view_az"],
                              "P": cam.P.tolist(), "t": cam.t.tolist(), "bend": bend,
                              "crs": "EPSG:32617"}}
        atomic_write_text(rdir / f"{stem}.json", json.dumps(meta, indent=1))
        names.append(stem)
    n_test = max(2, int(round(0.15 * len(names))))
    test = sorted(rng.choice(names, n_test, replace=False).tolist())
    train = [s for s in names if s not in test]
    atomic_write_text(rdir / "train.txt", "".join(f"{s}.json\n" for s in train))
    atomic_write_text(rdir / "test.txt", "".join(f"{s}.json\n" for s in test))
    return {"aoi": name, "views": len(names), "image_px": w, "dsm_px": n, "rpc_fit_px": fit_err}


def generate(out, names=BUILTIN_AOIS, preset: str = "small", seed: int = 0,
             bend: float = 0.0) -> list[dict]:
    """Generate AOIs into ``out``. Each AOI is written into a temporary folder and moved into
    place whole, so an interrupted run leaves no half-written AOI."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summaries = []
    for name in names:
        tmp = Path(tempfile.mkdtemp(prefix=f".synth-{name}-", dir=out))
        try:
            summaries.append(generate_aoi(tmp, name, preset, seed, bend))
            for kind in AOI_FOLDERS:
                dst = AOIPaths(out, name).folder(kind)
                if dst.exists():
                    shutil.rmtree(dst)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(AOIPaths(tmp, name).folder(kind), dst)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return summaries


def ensure_cached(preset: str = "small", seed: int = 0, names=BUILTIN_AOIS) -> Path:
    """The cache folder holding the built-in AOIs for (preset, seed), generated if missing or
    made by another version of the generator (:data:`GENERATOR_VERSION`, in ``.generator``)."""
    root = cache_root() / f"{preset}-seed{seed}"
    stamp = root / ".generator"
    current = stamp.is_file() and stamp.read_text().strip() == str(GENERATOR_VERSION)
    missing = [n for n in names if not current
               or not (AOIPaths(root, n).rpcs / split_file("test")).exists()
               or not (AOIPaths(root, n).truth / truth_grid_file(n)).exists()]
    if missing:
        generate(root, missing, preset, seed)
        if not current:
            others = [n for n in BUILTIN_AOIS if n not in missing and AOIPaths(root, n).rpcs.is_dir()]
            if others:  # nothing of the older generator stays
                generate(root, others, preset, seed)
        atomic_write_text(stamp, f"{GENERATOR_VERSION}\n")
    return root


def ensure_scene(name: str, preset: str = "small") -> tuple[Path, str]:
    """(data root, AOI folder) of the built-in synthetic scene ``name``: a style, data seed 0,
    or ``STYLE@N``, the style drawn with data seed N (:mod:`bench.scenes`), generated into the
    cache on first use by :func:`ensure_cached` exactly as ``STYLE`` with seed N; a one-line
    ValueError for another name or an unknown preset."""
    from bench.scenes import split_scene

    style, data_seed = split_scene(name)
    if preset not in DATA_PRESETS:
        raise ValueError(f"unknown synthetic preset {preset!r}; choose from "
                         f"{', '.join(DATA_PRESETS)}")
    return ensure_cached(preset, data_seed, [style]), style


def synthetic_scene(name: str, preset: str = "small", seed: int | None = None):
    """A built-in synthetic scene as a :class:`methods.scene.Scene` (with truth), named by its
    canonical scene name: ``name`` is a style or ``STYLE@N`` (data seed N); ``seed``, when
    given, is the data seed of a plain style name (or must agree with the name's)."""
    from bench.dataset import read_aoi
    from bench.scenes import SEED_MARK, scene_name, split_scene

    style, data_seed = split_scene(name)
    if seed is not None:
        if SEED_MARK in name and seed != data_seed:
            raise ValueError(f"synthetic_scene({name!r}, seed={seed}): the name's data seed is "
                             f"{data_seed}")
        data_seed = seed
    canonical = scene_name(style, data_seed)
    root, folder = ensure_scene(canonical, preset)
    return read_aoi(root, folder, name=canonical)
