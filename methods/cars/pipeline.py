"""The file side of the ``cars`` method (docs/classical.md): finding the ``cars`` command, the
stereo pairs, the CARS configuration of a scene, the subprocess, and CARS's DSM resampled to the
scene's DSM grid. Plain functions of plain inputs, so each is tested alone (tests/test_cars.py).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from methods.grid_warp import warp_to_grid
from methods.view_geometry import convergence_angles

ENV_VAR = "HLCBENCH_CARS"
CARS_VERSION = "1.3.0"  # the version the method was written and measured with
INSTALL = (f"python3.11 -m venv ~/cars-env && ~/cars-env/bin/pip install cars=={CARS_VERSION}, "
           f"then set {ENV_VAR}=~/cars-env/bin/cars; docs/classical.md")
LOG_FILE = "cars.log"
CONFIG_FILE = "cars.json"
# CARS's filling.tif codes (output.auxiliary.filling of CARS 1.3): 0 no data, 1 matched
# ("no_edition"), >= 2 filled by one of its filling methods (interpolation, DEMs, geoid)
FILL_NODATA, FILL_MATCHED = 0, 1
# Threads of every library inside one CARS worker: the workers are the parallelism, so that the
# job uses what --threads grants (docs/classical.md, "Budget").
_ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                 "NUMBA_NUM_THREADS", "GDAL_NUM_THREADS")}


class CARSNotInstalled(RuntimeError):
    """No usable ``cars`` command; the message is one line saying how to get one."""


class CARSFailed(RuntimeError):
    """CARS ran and gave no DSM; the message names its log file."""


def find_cars() -> str:
    """The ``cars`` command: ``$HLCBENCH_CARS`` when set, else ``cars`` on ``PATH``."""
    env = os.environ.get(ENV_VAR, "").strip()
    if env:
        path = Path(env).expanduser()
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
        raise CARSNotInstalled(f"cars: ${ENV_VAR}={env} is not an executable file (install: "
                               f"{INSTALL})")
    found = shutil.which("cars")
    if found:
        return found
    raise CARSNotInstalled(f"cars: CARS is not installed (no ${ENV_VAR} and no `cars` on PATH; "
                           f"install it in an environment of its own: {INSTALL})")


# ---------------------------------------------------------------------------------- pairs
def choose_pairs(views, config) -> list[tuple[str, str, float]]:
    """Up to ``max_pairs`` pairs (left, right, angle) of the views whose convergence angle is in
    [min_angle_deg, max_angle_deg], nearest ``target_angle_deg`` first (ties by name)."""
    angles = convergence_angles(views)
    ok = [(abs(ang - config.target_angle_deg), a, b, ang) for (a, b), ang in angles.items()
          if config.min_angle_deg <= ang <= config.max_angle_deg]
    if not ok:
        widest = max(angles.values(), default=0.0)
        raise ValueError(f"cars: no pair of the {len(views)} training views converges by "
                         f"{config.min_angle_deg:g}-{config.max_angle_deg:g} degrees (widest "
                         f"{widest:.1f}); no stereo pair to match")
    ok.sort()
    return [(a, b, ang) for _, a, b, ang in ok[:config.max_pairs]]


# ---------------------------------------------------------------------------------- inputs
def rasterio_rpc(d: dict):
    """An rpcm-style RPC dict (a View's ``rpc``, docs/data.md) as a rasterio RPC."""
    from rasterio.rpc import RPC

    return RPC(height_off=d["alt_offset"], height_scale=d["alt_scale"],
               lat_off=d["lat_offset"], lat_scale=d["lat_scale"],
               long_off=d["lon_offset"], long_scale=d["lon_scale"],
               line_off=d["row_offset"], line_scale=d["row_scale"],
               samp_off=d["col_offset"], samp_scale=d["col_scale"],
               line_num_coeff=list(d["row_num"]), line_den_coeff=list(d["row_den"]),
               samp_num_coeff=list(d["col_num"]), samp_den_coeff=list(d["col_den"]))


def write_sensor_image(view, path: Path) -> Path:
    """The view as CARS reads a sensor image: one band (the mean of the view's RGB), uint16,
    1..65535 (CARS takes 0 as no data), with the view's RPC in the TIFF's RPC tags."""
    import rasterio

    gray = np.asarray(view.image, dtype=np.float64).mean(axis=-1)
    arr = (1 + np.round(np.clip(gray, 0.0, 1.0) * 65534)).astype(np.uint16)
    profile = dict(driver="GTiff", width=arr.shape[1], height=arr.shape[0], count=1,
                   dtype="uint16", rpcs=rasterio_rpc(view.rpc))
    with rasterio.Env(), rasterio.open(path, "w", **profile) as ds:
        ds.write(arr, 1)
    return path


def grid_epsg(grid) -> int | None:
    from rasterio.crs import CRS

    return CRS.from_user_input(grid.crs).to_epsg()


def roi_geojson(grid, margin_m: float, points_per_edge: int = 8) -> dict:
    """The DSM grid's bounds plus ``margin_m`` as a GeoJSON polygon in longitude / latitude
    (CARS's default ROI CRS), its edges densified."""
    from rasterio.warp import transform

    left, bottom, right, top = grid.bounds
    left, bottom, right, top = left - margin_m, bottom - margin_m, right + margin_m, top + margin_m
    t = np.linspace(0.0, 1.0, points_per_edge, endpoint=False)
    xs = np.concatenate([left + (right - left) * t, np.full_like(t, right),
                         right - (right - left) * t, np.full_like(t, left)])
    ys = np.concatenate([np.full_like(t, bottom), bottom + (top - bottom) * t,
                         np.full_like(t, top), top - (top - bottom) * t])
    lon, lat = transform(grid.crs, "EPSG:4326", xs.tolist(), ys.tolist())
    ring = [[float(x), float(y)] for x, y in zip(lon, lat)]
    ring.append(ring[0])
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",
                                                           "coordinates": [ring]}}]}


def build_config(scene, config, images: dict[str, str], pairs, workers: int,
                 out_dir: str) -> dict:
    """The CARS configuration of one scene: the training views' images (each its own RPC
    geomodel), the pairs, the grid's ROI, the search range from the altitude bounds,
    ``workers`` multiprocessing workers, ellipsoidal heights (``output.geoid`` false) in the
    grid's EPSG where it has one."""
    span = float(scene.max_alt - scene.min_alt)
    delta = int(np.ceil(span + config.elevation_margin_m))
    margin = int(np.ceil(config.elevation_margin_m))
    sensors = {name: {"image": path, "geomodel": {"path": path, "model_type": "RPC"}}
               for name, path in images.items()}
    output = {"directory": out_dir, "geoid": False}
    epsg = grid_epsg(scene.grid)
    if epsg is not None:
        output["epsg"] = epsg
    return {
        "input": {"sensors": sensors, "pairing": [[a, b] for a, b, *_ in pairs],
                  "initial_elevation": None, "roi": roi_geojson(scene.grid, config.roi_margin_m)},
        "orchestrator": {"mode": "multiprocessing", "nb_workers": int(workers)},
        "tie_points": {"applications": {"1": {"sparse_matching": {
            "elevation_delta_lower_bound": -delta, "elevation_delta_upper_bound": delta,
            "minimum_nb_matches": 10,
            "disparity_bounds_estimation": {"activated": True, "percentile": 1,
                                            "lower_margin": margin, "upper_margin": margin}}}}},
        "surface_modeling": {"applications": {"1": {"dem_generation": {
            "min_dem": -delta, "max_dem": delta, "height_margin": margin}}}},
        "output": output,
    }


# ---------------------------------------------------------------------------------- running
def _last_line(log: Path) -> str:
    """The last line of CARS's log that says what went wrong (its 'error:' line if any)."""
    try:
        lines = [ln.strip(" │╭╮╰╯─\t") for ln in log.read_text(errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [ln for ln in lines if ln]
    errors = [ln for ln in lines if "Error:" in ln or "error:" in ln]
    return (errors or lines or [""])[-1][:200]


def run_cars(exe: str, workdir: Path, cars_config: dict, timeout_s: float) -> Path:
    """Write ``cars_config`` into ``workdir`` and run ``exe`` on it (output and errors into
    ``workdir/cars.log``); the folder holding ``dsm.tif``, else :class:`CARSFailed` naming the
    log."""
    workdir = Path(workdir)
    cfg_path = workdir / CONFIG_FILE
    cfg_path.write_text(json.dumps(cars_config, indent=1))
    log = workdir / LOG_FILE
    env = {**os.environ, **_ONE_THREAD}
    with open(log, "wb") as fh:
        try:
            proc = subprocess.run([exe, str(cfg_path)], stdout=fh, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, cwd=workdir, env=env,
                                  timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise CARSFailed(f"cars: CARS ran past timeout_s={timeout_s:g} s and was stopped; "
                             f"its log: {log}") from None
        except OSError as exc:
            raise CARSFailed(f"cars: cannot run {exe} ({exc.strerror or exc})") from None
    dsm_dir = Path(cars_config["output"]["directory"]) / "dsm"
    if proc.returncode != 0 or not (dsm_dir / "dsm.tif").is_file():
        what = f"exited with code {proc.returncode}" if proc.returncode else "wrote no dsm/dsm.tif"
        last = _last_line(log)
        raise CARSFailed(f"cars: CARS {what}{f' ({last})' if last else ''}; its log: {log}")
    return dsm_dir


# ---------------------------------------------------------------------------------- outputs
def read_cars_dsm(dsm_dir: Path) -> dict:
    """CARS's DSM and filling codes as plain arrays and georeferencing (a checkpoint's form)."""
    import rasterio

    with rasterio.open(Path(dsm_dir) / "dsm.tif") as ds:
        elev = ds.read(1, masked=True).astype(np.float32).filled(np.nan)
        transform, crs = tuple(ds.transform)[:6], ds.crs.to_wkt()
    filling = None
    path = Path(dsm_dir) / "filling.tif"
    if path.is_file():
        with rasterio.open(path) as ds:
            filling = ds.read(1).astype(np.uint8)
        if filling.shape != elev.shape:
            raise CARSFailed(f"cars: {path} is {filling.shape}, its dsm.tif {elev.shape}")
    return {"dsm": elev, "transform": transform, "crs": crs, "filling": filling}


def to_grid(src: dict, grid) -> tuple[np.ndarray, np.ndarray | None]:
    """CARS's DSM on ``grid`` (bilinear over valid cells, NaN where it has none) and the
    ``filled`` raster (1 filled, 0 matched, NaN no height; nearest, as the codes are classes)."""
    # CARS writes a compound CRS (UTM + ellipsoidal height): GDAL warps its horizontal part;
    # the heights stay as they are (ellipsoidal, output.geoid false, as the suite's)
    elev = warp_to_grid(np.asarray(src["dsm"], dtype=np.float32), src["transform"], src["crs"],
                        grid)
    if src["filling"] is None:
        return elev, None
    codes = warp_to_grid(np.asarray(src["filling"], dtype=np.uint8), src["transform"],
                         src["crs"], grid, "nearest", FILL_NODATA)
    filled = np.where(codes > FILL_MATCHED, 1.0, 0.0).astype(np.float32)
    filled[(codes == FILL_NODATA) | ~np.isfinite(elev)] = np.nan
    return elev, filled


def filled_share(filled: np.ndarray | None) -> float | None:
    """Share of the grid cells with a height that CARS filled (not matched)."""
    if filled is None or not np.isfinite(filled).any():
        return None
    return float(np.nanmean(filled))
