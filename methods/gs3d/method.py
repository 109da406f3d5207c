"""``3dgs``: 3D Gaussian Splatting (Kerbl et al. 2023) on the suite's affine camera, with its own
objective and density control and no satellite modelling (docs/gs3d.md).

What it shares with EOGS, so that the two rows differ only in the method: the affine
projection and rasterizer, the initialisation (random Gaussians in the scene box with k-NN
scales, the same seed; 3DGS's random initialisation, opacity 0.1, grey), and the DSM export
(:meth:`methods.eogs.method.EOGSMethod.export_dsm`: the nadir view's composited altitude over
the DSM grid). What is 3DGS's own: colours from spherical harmonics up to degree 3, one more band
every ``sh_degree_interval`` steps, seen along the view's one ray direction
(:mod:`methods.gs3d.sh`); the loss ``0.8 L1 + 0.2 (1 - SSIM)`` (3DGS eq. 7) against the image,
with no shadow, ambient, per-image colour, sparsity or consistency term; a fixed black
background; adaptive density control (:mod:`methods.eogs.density`) and opacity resets; the
position rate decaying exponentially; Adam on every parameter. As in 3DGS, densification runs
after the backward and before the optimiser step, so the step of an event updates nothing
(its new parameter tensors have no gradient yet).

The scene extent of 3DGS (1.1 x the radius of its camera centres) does not exist for satellite
views; here it is what EOGS's code (a 3DGS derivative) puts in its place, the spatial scale ``R``
of the initial cloud (``2 max |mean - centroid|``; :func:`methods.eogs.model.spatial_lr_scale`),
as ``2dgs`` does: it scales the position rate and the clone / split and world-size thresholds.
"""
from __future__ import annotations

import random
from collections import defaultdict

import torch

from methods.eogs import losses as L
from methods.eogs.cameras import Camera
from methods.eogs.density import DensityControl, ndc_gradient
from methods.eogs.method import EOGSMethod, image_gsd
from methods.eogs.model import GaussianModel, spatial_lr_scale

from .config import GS3DConfig, apply_preset
from .sh import num_coefficients, sh_colours, view_direction

STATE_FORMAT = "3dgs-state/1"
MAX_SH_DEGREE = 3


class GS3DMethod(EOGSMethod):
    """3DGS with an affine camera; rendering and the DSM export come from EOGSMethod."""

    name = "3dgs"
    config_class = GS3DConfig

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        return apply_preset(cls.config_class(), preset)

    # ------------------------------------------------------------------ setup
    def setup(self, scene, config, seed: int) -> None:
        scene, views = self._begin_setup(scene, config, seed, GS3DConfig)
        self.pivot = 0.5 * (scene.min_alt + scene.max_alt)  # of the exported altitude moments
        self.linspace_grid = False
        self.cameras, self.images, self.directions, self.gsd = [], [], [], []
        for v in views:
            cam, img = self._view_tensors(v)
            self.cameras.append(cam)
            self.images.append(img)
            self.directions.append(view_direction(cam.A.double()).float())
            self.gsd.append(image_gsd(cam, scene.frame.scale))

        oc = config.optim
        params = self._initial_params(config.init, 1.0)
        n = params["means"].shape[0]
        params["f_rest"] = torch.zeros(n, num_coefficients(MAX_SH_DEGREE) - 1, 3)
        self.extent = spatial_lr_scale(params["means"])  # 3DGS's cameras_extent role
        lrs = {"means": self._position_rate(oc, oc.lr_xyz * self.extent), "f_dc": oc.lr_f_dc,
               "f_rest": oc.lr_f_rest, "opacity_logit": oc.lr_opacity,
               "log_scales": oc.lr_scaling, "quats": oc.lr_rotation}
        self.model = GaussianModel(params, lrs, oc.eps, self.device)
        self.n_initial = n
        self.density = DensityControl(n, self.device)
        self.densified = {"cloned": 0, "split": 0, "pruned": 0, "events": 0, "resets": 0}
        self._py_random = random.Random(self.seed)  # camera order
        self._stack: list[int] = []
        self._generator = torch.Generator().manual_seed(self.seed)  # background, split samples
        self.step = 0
        self.timings: dict[str, float] = defaultdict(float)

    def sh_degree(self, step: int) -> int:
        """The SH bands in use at ``step``: one more every ``sh_degree_interval`` steps."""
        return min(self.config.sh_degree, step // self.config.schedule.sh_degree_interval)

    # ------------------------------------------------------------------ training
    def train_step(self, step: int) -> dict[str, float]:
        if step != self.step + 1 or step > self.num_steps:
            raise ValueError(f"{self.name}: train_step({step}) out of order (last step "
                             f"{self.step}, {self.num_steps} in all)")
        cfg, sc, lc = self.config, self.config.schedule, self.config.losses
        self._set_gaussian_rates(step)
        i = self._next_view()
        cam = self.cameras[i]
        bg = (torch.rand(3, generator=self._generator) if cfg.random_background
              else torch.zeros(3)).to(self.device)
        with self._timed("main_render"):
            m = self.model
            colours = sh_colours(m.params["f_dc"], m.params["f_rest"], self.directions[i],
                                 self.sh_degree(step))
            res, proj, _ = self._render(cam, colours, 0, bg)
            proj.means2d.retain_grad()  # the view-space gradient of density control
        with self._timed("losses"):
            loss = L.photometric(res.features, self.images[i], lc.l1, lc.dssim, lc.ssim_window,
                                 lc.ssim_sigma)
        with self._timed("backward"):
            loss.backward()
        with self._timed("densification"):
            self._density_control(step, cam, proj)
        with self._timed("optimiser"):
            self.model.step()
            self.model.zero_grad()
        self.step = step
        value = float(loss.detach())
        return {"photometric": value, "total": value}

    def _density_control(self, step: int, cam: Camera, proj) -> None:
        sc, dc = self.config.schedule, self.config.density
        if step >= sc.densify_until:
            return
        self.density.add_stats(ndc_gradient(proj.means2d.grad, cam.width, cam.height), proj.radii)
        if step > sc.densify_from and step % sc.densify_interval == 0:
            counts = self.density.densify_and_prune(
                self.model, dc, self.extent, step > sc.opacity_reset_interval, self._generator)
            for key in ("cloned", "split", "pruned"):
                self.densified[key] += counts[key]
            self.densified["events"] += 1
        if step % sc.opacity_reset_interval == 0:
            self.density.reset_opacity(self.model, dc.reset_opacity)
            self.densified["resets"] += 1

    def state_dict(self) -> dict:
        return {"format": STATE_FORMAT, "method": self.name, "step": self.step,
                "n_initial": self.n_initial, "extent": self.extent,
                "n_cameras": len(self.cameras), "model": self.model.state_dict(),
                "density": self.density.state_dict(),
                "densified": dict(self.densified),
                "rng": self._rng_state()}

    def load_state_dict(self, state: dict) -> None:
        self._check_state(state, STATE_FORMAT, "a 3DGS")
        self.step = int(state["step"])
        self.n_initial = int(state["n_initial"])
        self.extent = float(state["extent"])
        self.model.load_state_dict(state["model"])
        self.density.load_state_dict(state["density"])
        self.densified = dict(state["densified"])
        self._load_rng_state(state["rng"])

    def info(self) -> dict:
        n = len(self.model)
        per_gaussian = sum(p[0].numel() for p in self.model.params.values())
        return {"gaussians": n, "initial_gaussians": self.n_initial,
                "parameters": n * per_gaussian, "step": self.step, "extent": self.extent,
                "sh_degree": self.sh_degree(self.step), "densification": dict(self.densified),
                "timings_s": dict(self.timings), **self._init_info()}
