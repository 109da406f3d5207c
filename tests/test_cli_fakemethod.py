"""Fake methods for the CLI / harness tests, and a fabricator of run records for report tests.

Other test modules (and benchmarks/bench_report.py) import this module; pytest also collects
its own few tests of the fakes.

* ``test-plane``: a flat plane at the scene's mid altitude (from the camera metadata, never the
  truth) plus seeded smooth noise of ``noise`` metres; exports ``opacity``, ``C_dom``, ``H_dom``,
  ``R_HLC`` and ``R_HLC_pre`` diagnostics. Config: nested ``schedule.iterations`` and
  ``hlc.tau_c`` / ``hlc.eta_max`` (so sweeps address nested fields), ``fail_at`` (raise at
  that step), ``sleep`` (seconds per step), ``device``.
* ``test-noisy``: the same with 3 m of noise (worse than ``test-plane``).
* ``test-reuse``: ``checkpoint_source = "test-plane"``: trains from scratch, or starts from a
  finished ``test-plane`` run's checkpoint whose config agrees with its own.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from methods.base import DSMResult, Method
from methods.registry import available, register


@dataclass
class FakeSchedule:
    iterations: int = 6


@dataclass
class FakeHLC:
    tau_c: float = 0.45
    eta_max: float = 0.015

    def __post_init__(self):
        if not 0.0 <= self.tau_c < 1.0:
            raise ValueError(f"tau_c must be in [0, 1), got {self.tau_c}")


@dataclass
class FakeConfig:
    schedule: FakeSchedule = field(default_factory=FakeSchedule)
    hlc: FakeHLC = field(default_factory=FakeHLC)
    noise: float = 0.3
    fail_at: int = 0
    sleep: float = 0.0
    device: str = "cpu"


def _smooth_noise(rng, shape, amp):
    from scipy.ndimage import gaussian_filter

    f = gaussian_filter(rng.standard_normal(shape), 2.0)
    return (amp * f / (f.std() + 1e-12)).astype(np.float32)


class _FakeBase(Method):
    config_class = FakeConfig
    seen_truth = []  # every scene.truth setup() received (must stay all None)

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        if preset not in ("cpu", "paper", "tiny"):
            raise ValueError(f"unknown preset {preset!r}; choose one of cpu, paper, tiny")
        iters = {"cpu": 6, "paper": 20, "tiny": 4}[preset]
        return FakeConfig(schedule=FakeSchedule(iterations=iters), noise=cls.default_noise)

    default_noise = 0.3

    def setup(self, scene, config, seed):
        type(self).seen_truth.append(scene.truth)
        self.config, self.seed = config, int(seed)
        self.level = 0.5 * (scene.min_alt + scene.max_alt)
        self.loss = 1.0
        self.trained = 0

    @property
    def num_steps(self):
        return int(self.config.schedule.iterations)

    def train_step(self, step):
        if self.config.fail_at and step == self.config.fail_at:
            raise RuntimeError(f"planned failure at step {step}")
        if self.config.sleep:
            time.sleep(self.config.sleep)
        self.loss *= 0.5
        self.trained += 1
        return {"total": self.loss, "l1": 0.8 * self.loss}

    def export_dsm(self, grid):
        rng = np.random.default_rng([self.seed, 7])
        shape = grid.shape
        elev = np.full(shape, self.level, np.float32) + _smooth_noise(rng, shape, self.config.noise)
        c = rng.uniform(0.0, 1.0, shape).astype(np.float32)
        risk = rng.uniform(0.0, 1.0, shape).astype(np.float32)
        return DSMResult(elevation=elev, diagnostics={
            "opacity": np.ones(shape, np.float32), "C_dom": c,
            "H_dom": elev + _smooth_noise(rng, shape, 0.2), "R_HLC": risk,
            "R_HLC_pre": np.clip(risk + 0.1, 0, 1)})

    def state_dict(self):
        return {"level": self.level, "loss": self.loss, "trained": self.trained,
                "tau_c": self.config.hlc.tau_c}

    def load_state_dict(self, state):
        self.level, self.loss, self.trained = state["level"], state["loss"], state["trained"]

    def info(self):
        return {"parameters": 1, "trained_steps": self.trained}


def _register(cls):
    if cls.name not in available():
        register(cls)
    return cls


@_register
class FakePlane(_FakeBase):
    name = "test-plane"


@_register
class FakeNoisy(_FakeBase):
    name = "test-noisy"
    default_noise = 3.0


@_register
class FakeReuse(_FakeBase):
    name = "test-reuse"
    checkpoint_source = "test-plane"


def bench_process(args: list[str], cwd, **popen):
    """``python -m bench ARGS`` in a child process with the fake methods registered (for the
    tests that kill a run); a :class:`subprocess.Popen`."""
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[1]
    script = ("import sys; sys.path[:0] = [{repo!r}, {tests!r}]; import test_cli_fakemethod; "
              "from bench.cli import main; sys.exit(main(sys.argv[1:]))").format(
        repo=str(repo), tests=str(repo / "tests"))
    return subprocess.Popen([sys.executable, "-c", script, *args], cwd=cwd, **popen)


# ---------------------------------------------------------------------------- record fabricator
def fabricate(out, method, aoi, seed, error, diag=None, diff=None, preset="cpu", times=None,
              transform=(0.5, 0.0, 1000.0, 0.0, -0.5, 2000.0), crs="EPSG:32617",
              fingerprint="fp", dominant_error=None, finished="2026-01-01T00:00:00Z",
              data_root=None, extra=None):
    """Commit a run record with a given error map (and diagnostics) without training: what the
    harness writes, with metrics computed from ``error`` by :func:`metrics.error_metrics`.

    ``data_root``: a data root with the AOI's truth (e.g. from :func:`fake_aoi_data`): the DSM
    is then truth + error and the record lists the root's files and digests as its inputs, as
    a real run's does; ``extra``: more record fields (e.g. ``class_breakdown``)."""
    from bench import records
    from bench.hashing import canonical_json, sha256_text
    from metrics.raster_io import write_raster
    from metrics.scores import error_metrics

    diff = dict(diff or {})
    rhash = sha256_text(canonical_json({"m": method, "d": diff, "p": preset, "fp": fingerprint}))
    final = records.run_dir(out, aoi, method, f"{seed}-{rhash[:8]}")
    st = records.Staging(final)
    error = np.asarray(error, np.float32)
    write_raster(st.path / "error.tif", error, transform, crs)
    base = 10.0
    inputs = {"fingerprint": fingerprint}
    if data_root is not None:
        from bench.hashing import input_digests
        from metrics.raster_io import read_raster
        from metrics.layout import AOIPaths

        base = read_raster(AOIPaths(data_root, aoi).truth_dsm).data
        inputs["files"] = input_digests(data_root, aoi)
    write_raster(st.path / "dsm.tif", np.where(np.isfinite(error), base + error, np.nan),
                 transform, crs)
    outputs = {"error.tif": "x", "dsm.tif": "x"}
    for name, arr in (diag or {}).items():
        write_raster(st.path / f"diag_{name}.tif", np.asarray(arr, np.float32), transform, crs)
        outputs[f"diag_{name}.tif"] = "x"
    if dominant_error is not None:
        write_raster(st.path / "error_H_dom.tif", np.asarray(dominant_error, np.float32),
                     transform, crs)
        outputs["error_H_dom.tif"] = "x"
    valid = np.isfinite(error)
    config = {"schedule": {"iterations": 10}, "hlc": {"tau_c": 0.45, "eta_max": 0.015}}
    for k, v in diff.items():
        node = config
        *head, last = k.split(".")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = v
    t = times or {"load": 0.1, "setup": 0.2, "train": 60.0, "export": 2.0, "eval": 1.0}
    t = dict(t, total=sum(t.values()))
    rec = {"status": "ok", "method": method, "aoi": aoi, "seed": seed, "preset": preset,
           "config": config, "config_hash": rhash, "run_hash": rhash, "config_diff": diff,
           "protocol": {"id": "eogs", "version": "1"}, "metrics": error_metrics(error[valid]),
           "evaluation": {"shift": {"dx": 0.0, "dy": 0.0, "dz": 0.0}}, "steps": 10,
           "times_s": t, "memory": {"peak_rss_bytes": 2**28, "peak_cuda_bytes": None},
           "device": {"kind": "cpu"}, "inputs": inputs,
           "data": {"synthetic_preset": "tiny",
                    "root": None if data_root is None else str(data_root)},
           "outputs": outputs, "finished": finished, **(extra or {})}
    st.commit(rec)
    return final


TRANSFORM = (0.5, 0.0, 1000.0, 0.0, -0.5, 2000.0)


def fake_aoi_data(root, aoi, shape, seed=0, transform=TRANSFORM, crs="EPSG:32617"):
    """A minimal data root for ``aoi``: a truth DSM (ground, blocks and a slope), its class
    raster and one RGB view, in the real layout (no RPCs: enough for reports, not training)."""
    from metrics.raster_io import write_raster, write_rgb
    from metrics.layout import AOIPaths

    rng = np.random.default_rng([seed, len(aoi)])
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    dsm = 20.0 + 0.05 * xx + 0.5 * _smooth_noise(rng, shape, 1.0)
    cls = np.full(shape, 2, np.uint8)
    for _ in range(max(2, h * w // 400)):
        r, c = rng.integers(0, h - 4), rng.integers(0, w - 4)
        bh, bw = rng.integers(3, max(4, h // 5)), rng.integers(3, max(4, w // 5))
        dsm[r:r + bh, c:c + bw] += rng.uniform(4.0, 20.0)
        cls[r:r + bh, c:c + bw] = 6
    truth = AOIPaths(root, aoi).truth
    write_raster(AOIPaths(root, aoi).truth_dsm, dsm.astype(np.float32), transform, crs)
    write_raster(truth / f"{aoi}_CLS.tif", cls, transform, crs)
    shade = (dsm - dsm.min()) / max(float(np.ptp(dsm)), 1e-6)
    rgb = np.stack([shade * 200 + 30, shade * 170 + 50, (1 - shade) * 120 + 60], -1)
    write_rgb(Path(root) / "images" / aoi / f"{aoi}_001_RGB.tif", rgb.astype(np.uint8))
    return dsm


STUDY_METHODS = {"eogs": 2.0, "eogs-replacement": 1.8, "dispersion-reg": 2.1,
                 "hlcgs-no-rm": 1.2, "hlcgs-no-drc": 1.1, "hlcgs-no-sls": 1.5, "hlcgs": 1.0,
                 "third-party-a": 1.9, "third-party-b": 1.4}


def fabricate_study(out, data_root, aois, methods=STUDY_METHODS, seeds=(0, 1, 2),
                    shape=(64, 64)) -> int:
    """Fake records of a whole study without training: per AOI a data root (truth, classes, a
    view), per (method, seed) an error map ``scale x`` a shared seeded field; the layer
    methods carry C_dom / R_HLC diagnostics, eogs a dominant-height error, hlcgs a pre-HLC
    risk; every record has a per-class breakdown. Returns the number of records."""
    from metrics.analyses import class_breakdown

    n = 0
    for a, aoi in enumerate(aois):
        fake_aoi_data(data_root, aoi, shape, seed=a)
        from metrics.raster_io import read_raster

        cls = read_raster(Path(data_root) / "truth" / aoi / f"{aoi}_CLS.tif").data
        for seed in seeds:
            rng = np.random.default_rng([a, seed])
            base = rng.normal(0.0, 1.0, shape).astype(np.float32)
            base[: max(1, shape[0] // 12)] = np.nan
            c_dom = rng.uniform(0, 1, shape).astype(np.float32)
            risk = np.abs(np.nan_to_num(base)) + rng.uniform(0, 0.5, shape).astype(np.float32)
            for method, scale in methods.items():
                err = (scale * base).astype(np.float32)
                diag, dom = {}, None
                if method.startswith("hlcgs") or method == "eogs-replacement":
                    diag = {"C_dom": c_dom, "R_HLC": np.clip(risk / 4, 0, 1)}
                if method == "hlcgs":
                    diag["R_HLC_pre"] = np.clip(risk / 2, 0, 1)
                if method == "eogs":
                    diag = {"C_dom": c_dom}
                    dom = 0.9 * err
                valid = np.isfinite(err)
                breakdown = class_breakdown(err, cls, valid).to_dict(orient="records")
                fabricate(out, method, aoi, seed, err, diag=diag, dominant_error=dom,
                          data_root=data_root, extra={"class_breakdown": breakdown},
                          times={"train": 60.0 * scale, "export": 2.0, "eval": 1.0})
                n += 1
    return n


# ---------------------------------------------------------------------------- tests of the fakes
def test_fakes_are_registered_and_configurable():
    assert {"test-plane", "test-noisy", "test-reuse"} <= set(available())
    cfg = FakePlane.default_config("tiny")
    assert cfg.schedule.iterations == 4 and cfg.hlc.tau_c == 0.45
    with pytest.raises(ValueError):
        FakePlane.default_config("nope")
    with pytest.raises(ValueError):
        FakeHLC(tau_c=1.5)


def test_fabricate_commits_a_record(tmp_path):
    from bench.records import read_record

    err = np.array([[1.0, -1.0], [np.nan, 3.0]], np.float32)
    folder = fabricate(tmp_path, "eogs", "SYN_A", 0, err)
    rec = read_record(folder)
    assert rec["metrics"]["mae"] == pytest.approx(5.0 / 3.0)
    assert (folder / "error.tif").is_file()
