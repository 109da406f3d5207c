"""The ``cars`` method: CARS (CNES's multi-view stereo pipeline) on the AOI's training views and
their RPCs, its DSM resampled to the AOI's DSM grid (docs/classical.md).

One "training step" runs CARS; its time is the job's train time, as every other method's
optimisation. Nothing of the truth and no test view reaches CARS.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from methods.base import DSMResult, Method
from methods.cars import pipeline as cp
from methods.cars.config import CARSConfig, preset_config
from methods.names import FILLED
from methods.scene import DSMGrid, Scene


class CARSMethod(Method):
    name = "cars"
    config_class = CARSConfig
    photometric = False  # stereo: the few-view guard does not speak for it

    @classmethod
    def default_config(cls, preset: str = "cpu") -> CARSConfig:
        return preset_config(preset)

    def setup(self, scene: Scene, config, seed: int) -> None:
        if not isinstance(config, CARSConfig):
            raise TypeError(f"{self.name}: config must be a CARSConfig, got "
                            f"{type(config).__name__}")
        self.exe = cp.find_cars()  # one line when CARS is not installed
        scene = scene.for_training()
        views = scene.train_views
        if len(views) < 2:
            raise ValueError(f"{self.name}: scene {scene.name!r} has {len(views)} training "
                             "view(s); stereo needs 2")
        missing = [v.name for v in views if v.rpc is None]
        if missing:
            raise ValueError(f"{self.name}: training view(s) {', '.join(missing)} carry no RPC "
                             "(View.rpc); CARS needs each image's sensor model")
        self.config, self.scene, self.seed = config, scene, int(seed)  # CARS has no seed
        self.pairs = cp.choose_pairs(views, config)
        self.workers = int(config.workers) or _job_threads()
        self.src: dict | None = None
        self.cars_s = 0.0
        self.cars_rss_mib: float | None = None
        self._filled_share: float | None = None
        self._valid_share: float | None = None

    @property
    def num_steps(self) -> int:
        return 1

    def train_step(self, step: int) -> dict[str, float]:
        used = {a for a, b, _ in self.pairs} | {b for a, b, _ in self.pairs}
        views = [v for v in self.scene.train_views if v.name in used]
        workdir = Path(tempfile.mkdtemp(prefix=f"hlcbench-cars-{self.scene.name}-"))
        images = {}
        for i, v in enumerate(views):
            images[v.name] = str(cp.write_sensor_image(v, workdir / f"view_{i:02d}.tif"))
        cars_config = cp.build_config(self.scene, self.config, images, self.pairs,
                                      self.workers, str(workdir / "out"))
        t0 = time.perf_counter()
        dsm_dir = cp.run_cars(self.exe, workdir, cars_config, self.config.timeout_s)
        self.cars_s = time.perf_counter() - t0
        self.cars_rss_mib = _largest_child_rss_mib()
        self.src = cp.read_cars_dsm(dsm_dir)
        shutil.rmtree(workdir, ignore_errors=True)  # kept after a failure: its log is named
        return {}

    def export_dsm(self, grid: DSMGrid) -> DSMResult:
        if self.src is None:
            raise RuntimeError(f"{self.name}: export before CARS ran (train_step or a checkpoint)")
        elev, filled = cp.to_grid(self.src, grid)
        self._valid_share = float(np.isfinite(elev).mean())
        self._filled_share = cp.filled_share(filled)
        return DSMResult(elevation=elev, diagnostics={} if filled is None else {FILLED: filled})

    def state_dict(self) -> dict:
        if self.src is None:
            return {}
        state = {"dsm": self.src["dsm"], "transform": list(self.src["transform"]),
                 "crs": self.src["crs"], "cars_s": float(self.cars_s)}
        if self.src["filling"] is not None:
            state["filling"] = self.src["filling"]
        return state

    def load_state_dict(self, state: dict) -> None:
        self.src = {"dsm": np.asarray(state["dsm"], dtype=np.float32),
                    "transform": tuple(state["transform"]), "crs": state["crs"],
                    "filling": (np.asarray(state["filling"], dtype=np.uint8)
                                if "filling" in state else None)}
        self.cars_s = float(state.get("cars_s", 0.0))

    def info(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "pairs": [[a, b] for a, b, _ in self.pairs],
            "pair_angles_deg": [round(ang, 2) for _, _, ang in self.pairs],
            "workers": self.workers, "cars_s": round(self.cars_s, 2),
        }
        if self.cars_rss_mib is not None:
            # the harness's peak memory is its own process's; CARS runs in others
            out["cars_largest_process_rss_mib"] = self.cars_rss_mib
        if self.src is not None:
            out["cars_dsm_gsd_m"] = float(abs(self.src["transform"][0]))
        if self._valid_share is not None:
            out["valid_share"] = self._valid_share
            out["filled_share"] = self._filled_share
        return out


def _largest_child_rss_mib() -> float | None:
    """The peak resident memory of the largest process this one has waited for so far, CARS or
    one of its workers (``RUSAGE_CHILDREN``: the largest, not their sum; of every child of the
    process, so a bound for this run); None where the platform has no getrusage."""
    try:
        import resource
    except ImportError:  # pragma: no cover -- not on Windows
        return None
    kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
    return round(kib / 1024.0, 1)


def _job_threads() -> int:
    """The job's thread budget: the harness sets torch's thread count from --threads."""
    import torch

    return max(1, int(torch.get_num_threads()))
