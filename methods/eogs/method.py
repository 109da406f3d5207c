"""EOGS behind the :class:`methods.base.Method` interface (docs/eogs.md sections 3-5).

One training step (spec 4.4): pop a camera from a shuffled stack; draw the RGB background; render
the main view (RGB + altitude); after ``shadow_start`` render the sun view (f W x f H, altitude
only) and shade the colour-corrected render with the resampled shadow map; after
``consistency_start`` render a randomly sheared view and compare altitude and raw RGB; one
backward pass over the sum of the losses; Adam on the Gaussians and on the per-image colour
models (none on the last step, which instead folds the reference camera's correction into the
colours, spec 4.5); prune every Gaussian whose opacity logit is below -6.

Hooks for subclasses (HLC-GS and other backbones' users):

* :meth:`contributors_needed` (0 here) -- how many contributors per pixel the main render keeps;
* :meth:`extra_losses` -- more loss terms from the main render's pieces, added to the total;
* :meth:`inspect_loss` -- sees the step's weighted terms before the backward (read-only: e.g.
  gradient norms by ``torch.autograd.grad(..., retain_graph=True)``);
* :meth:`export_contributors_needed` and :meth:`export_diagnostics` -- the same for the nadir view
  of the DSM export; ``nadir.view.splat_to_grid(values)`` puts any nadir-view raster onto the
  DSM grid exactly as the elevation.

No ground truth is used: :meth:`setup` drops ``scene.truth`` itself, and the init box and the
background altitude come from the scene's ``min_alt`` / ``max_alt``.
"""
from __future__ import annotations

import copy
import math
import random
import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np
import torch

from methods.base import DSMResult, Method
from methods.eogs import losses as L
from methods.eogs.allocator import retain_freed_memory
from methods.eogs.altitude import altitude_variance, composite_altitude, sigma_h
from methods.eogs.cameras import (Camera, pixel_uv, resample_from_view, sample_shear, scene_box,
                                  shear_map, sun_view_map)
from methods.eogs.config import EOGSConfig, apply_preset
from methods.eogs.export import NadirView, back_project, nadir_camera
from methods.eogs.hooks import MainRender, NadirRender
from methods.eogs.lr_schedule import is_constant, rate_factors
from methods.eogs.model import (GaussianModel, initial_gaussians, init_box, rgb_to_sh,
                                spatial_lr_scale)
from methods.eogs.radiometry import Radiometry
from methods.eogs.rasterizer import project_gaussians, rasterize
from methods.eogs.shadows import shadow_factor, sun_altitude
from methods.eogs import stereo_init

STATE_FORMAT = "eogs-state/1"


def image_gsd(cam: Camera, scale: float) -> float:
    """Ground sampling distance (m / px) of an affine view: sqrt of the ground area per pixel."""
    det = abs(float(torch.linalg.det(cam.A[:2, :2].double())))
    return math.sqrt(4.0 * scale * scale / (cam.width * cam.height * det))


class EOGSMethod(Method):
    """EOGS, faithful to the spec (the named fixes off)."""

    name = "eogs"
    config_class = EOGSConfig
    resumable = True  # state_dict: parameters, both Adams' moments, camera order, generator

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        """The config for preset ``spec``, ``paper``, ``cpu`` or ``tiny`` (see config.py)."""
        return apply_preset(cls.config_class(), preset)

    @classmethod
    def prior_source(cls, config) -> str:
        """The config's ``init.stereo`` (the stereo start, :mod:`methods.eogs.stereo_init`)."""
        return stereo_init.prior_source(config)

    # ------------------------------------------------------------------ setup
    def setup(self, scene, config, seed: int) -> None:
        scene, views = self._begin_setup(scene, config, seed, EOGSConfig)
        vc = config.views
        self.pivot = 0.5 * (scene.min_alt + scene.max_alt) if vc.shear_about_mid_altitude else 0.0
        self.linspace_grid = vc.eogs_linspace_grid  # pixel centres of resampling and export

        self.cameras, self.images, self.sun_maps, self.sun_cameras, self.uv, self.gsd = \
            [], [], [], [], [], []
        for v in views:
            cam, img = self._view_tensors(v)
            sun = torch.as_tensor(np.asarray(v.sun_dir, np.float64), dtype=torch.float32,
                                  device=self.device)
            Ls, ts = sun_view_map(cam.A, sun, self.pivot, vc.sun_view_factor)
            self.cameras.append(cam)
            self.images.append(img)
            self.sun_maps.append((Ls, ts))
            self.sun_cameras.append(cam.mapped(Ls, ts, vc.sun_view_factor * cam.width,
                                               vc.sun_view_factor * cam.height))
            self.uv.append(pixel_uv(cam.width, cam.height, vc.eogs_linspace_grid, self.device))
            self.gsd.append(image_gsd(cam, scene.frame.scale))

        params = self._initial_params(config.init,
                                      0.5 if config.fixes.half_initial_scale else 1.0)
        self.spatial_lr_scale = spatial_lr_scale(params["means"])
        oc = config.optim
        lrs = {"means": self._position_rate(oc, oc.lr_xyz * self.spatial_lr_scale),
               "f_dc": oc.lr_f_dc, "opacity_logit": oc.lr_opacity, "log_scales": oc.lr_scaling,
               "quats": oc.lr_rotation}
        self.model = GaussianModel(params, lrs, oc.eps, self.device)
        self.n_initial = len(self.model)
        fx = config.fixes
        self.radiometry = Radiometry(len(views), config.radiometry.ambient_init,
                                     fx.bounded_ambient, fx.ambient_bounds).to(self.device)
        # one group per camera; a camera not rendered in a step has no gradient and stays put
        self.camera_optimizer = torch.optim.Adam(
            [{"params": self.radiometry.camera_parameters(i)} for i in range(len(views))],
            lr=oc.lr_camera)

        self._py_random = random.Random(self.seed)  # camera order (spec 4.6)
        self._stack: list[int] = []
        self._generator = torch.Generator().manual_seed(self.seed)  # background, shear
        self.step = 0
        self.timings: dict[str, float] = defaultdict(float)

    def _begin_setup(self, scene, config, seed: int, config_class: type):
        """The part of :meth:`setup` every Gaussian method shares: checks the config's type,
        drops the truth, keeps the config, seed, scene, device and the scene's lowest altitude;
        returns (the scene without truth, its training views)."""
        if not isinstance(config, config_class):
            raise TypeError(f"{self.name}: config must be a {config_class.__name__}, got "
                            f"{type(config).__name__}")
        scene = scene.for_training()  # nothing derived from the truth reaches training
        views = scene.train_views
        if not views:
            raise ValueError(f"{self.name}: scene {scene.name!r} has no training views")
        self.config = config
        self.seed = int(seed)
        self.scene = scene
        self.device = torch.device(("cuda" if torch.cuda.is_available() else "cpu")
                                   if config.device == "auto" else config.device)
        if self.device.type == "cpu":
            retain_freed_memory()  # a third of a CPU step was page faults (allocator.py)
        self.min_alt = float(scene.min_alt)
        return scene, views

    def _view_tensors(self, view) -> tuple[Camera, torch.Tensor]:
        """A training view's camera and image [H, W, 3] on the method's device."""
        cam = Camera.from_affine(view.camera, self.device)
        img = np.asarray(view.image)
        if img.shape != (cam.height, cam.width, 3):
            raise ValueError(f"view {view.name!r}: image shape {img.shape} does not match its "
                             f"camera ({cam.height}, {cam.width}, 3)")
        return cam, torch.as_tensor(img, dtype=torch.float32, device=self.device)

    def _initial_params(self, ic, scale_factor: float) -> dict[str, torch.Tensor]:
        """Spec 4.1: random Gaussians in the initialisation box, drawn with the run's seed; the
        box spans every view's footprint (EOGS: every image's corners). With ``ic.stereo`` set,
        the stereo start instead (:mod:`methods.eogs.stereo_init`: surface Gaussians on the
        scene's prior DSM first, then a fog), its summary in :attr:`stereo_start`."""
        scene = self.scene
        lo, hi = init_box(*scene_box([v.camera for v in scene.views], scene.min_alt,
                                     scene.max_alt), ic.box_margin, ic.box_about_centre)
        rng = np.random.default_rng(self.seed)
        self.stereo_start: dict | None = None
        if ic.stereo:
            if scene.prior is None:
                raise ValueError(f"{self.name}: init.stereo={ic.stereo!r} asks for a stereo "
                                 f"start, but scene {scene.name!r} carries no prior DSM (the "
                                 "harness hands it in; docs/stereo.md)")
            params, self.stereo_start = stereo_init.stereo_gaussians(
                scene, scene.prior.elevation, lo, hi, ic, scale_factor, rng)
            self.stereo_start["source"] = scene.prior.source
            return params
        return initial_gaussians(lo, hi, scene.frame.scale, ic.density, ic.colour, ic.opacity,
                                 ic.knn, ic.min_sq_dist, scale_factor, rng, ic.max_count)

    def _init_info(self) -> dict:
        """The initialisation's part of :meth:`info` (every Gaussian method's)."""
        start = getattr(self, "stereo_start", None)
        return {} if start is None else {"stereo_start": dict(start)}

    def _frame_factor(self, oc) -> float:
        """How many of the scene's normalised units one unit of ``oc.frame_scale_m``'s frame
        is (config.OptimConfig; 1 when unset: EOGS's rates in the scene's own frame)."""
        scale = getattr(oc, "frame_scale_m", 0.0)
        return scale / float(self.scene.frame.scale) if scale > 0 else 1.0

    def _position_rate(self, oc, rate: float) -> float:
        """The position rate ``rate`` (normalised units of the rates' frame per step, see
        :meth:`_frame_factor`) in the scene's normalised units, under the budget's cap of
        ``oc.max_xyz_step_m`` metres per step (config.OptimConfig; 0 = no cap)."""
        rate = rate * self._frame_factor(oc)
        if oc.max_xyz_step_m > 0:
            return min(rate, oc.max_xyz_step_m / self.scene.frame.scale)
        return rate

    @property
    def num_steps(self) -> int:
        return int(self.config.schedule.iterations)

    # ------------------------------------------------------------------ hooks
    def contributors_needed(self, step: int) -> int:
        """Contributors per pixel the main render must list at ``step`` (0: none)."""
        return 0

    def extra_losses(self, step: int, main: MainRender) -> dict[str, torch.Tensor]:
        """More loss terms, added unweighted to the total, from the main render's pieces
        (:class:`methods.eogs.hooks.MainRender`)."""
        return {}

    def inspect_loss(self, step: int, terms: dict[str, torch.Tensor],
                     weights: dict[str, float]) -> None:
        """Called once per step after the total (sum of ``weights[k] * terms[k]``) is built and
        before its backward; the graph is intact. Must not change the terms, the parameters or
        their ``.grad`` (nothing here)."""

    def export_contributors_needed(self) -> int:
        """Contributors per pixel the nadir render of :meth:`export_dsm` must list."""
        return 0

    def export_diagnostics(self, nadir: NadirRender) -> dict[str, np.ndarray]:
        """Per-cell diagnostics on the DSM grid from the nadir render's pieces
        (:class:`methods.eogs.hooks.NadirRender`); subclasses extend the returned dict."""
        return {"opacity": nadir.view.splat_to_grid(nadir.opacity),
                "sigma_h": nadir.view.splat_to_grid(nadir.sigma_h)}

    # ------------------------------------------------------------------ rendering
    def _render(self, cam: Camera, colours: torch.Tensor | None, moments: int,
                bg_rgb: torch.Tensor | None = None, num_contributors: int = 0,
                contributor_ids: bool = True):
        """Render [colours,] altitude moments ``(a - pivot)^k``, k = 1..moments, with a zero
        altitude background (``num_contributors``, ``contributor_ids``: see ``rasterize``).
        Returns (RasterResult, Projection, opacities)."""
        m = self.model
        proj = project_gaussians(m.means, m.log_scales, m.quats, cam.A, cam.b, cam.width,
                                 cam.height, backend=self.config.backend)
        rel = (proj.altitude - self.pivot)[:, None]
        feats = [rel ** (k + 1) for k in range(moments)]
        bgs = [torch.zeros(moments, device=self.device)]
        if colours is not None:
            feats.insert(0, colours)
            bgs.insert(0, bg_rgb)
        opac = m.opacities()
        res = rasterize(proj.means2d, proj.conics, opac, torch.cat(feats, dim=1), proj.altitude,
                        cam.width, cam.height, background=torch.cat(bgs),
                        num_contributors=num_contributors, backend=self.config.backend,
                        contributor_ids=contributor_ids)
        return res, proj, opac

    def _altitude(self, m1: torch.Tensor, opacity: torch.Tensor, normalised: bool) -> torch.Tensor:
        return composite_altitude(m1, opacity, self.min_alt, self.pivot, normalised,
                                  self.config.opacity_eps)

    @contextmanager
    def _timed(self, key: str):
        t0 = time.perf_counter()
        yield
        self.timings[key] += time.perf_counter() - t0

    def _next_view(self) -> int:
        if not self._stack:
            self._stack = list(range(len(self.cameras)))
            self._py_random.shuffle(self._stack)
        return self._stack.pop()

    # ------------------------------------------------------------------ training
    def train_step(self, step: int) -> dict[str, float]:
        if step != self.step + 1 or step > self.num_steps:
            raise ValueError(f"{self.name}: train_step({step}) out of order (last step "
                             f"{self.step}, {self.num_steps} in all)")
        cfg, sc, lc, vc, fx = (self.config, self.config.schedule, self.config.losses,
                               self.config.views, self.config.fixes)
        i = self._next_view()
        cam, (u, v) = self.cameras[i], self.uv[i]
        bg = (torch.rand(3, generator=self._generator) if vc.random_background
              else torch.zeros(3)).to(self.device)
        shadows_on = step > sc.shadow_start
        consistency_on = step > sc.consistency_start
        variance_on = fx.altitude_variance and step > sc.altitude_variance_start
        terms: dict[str, torch.Tensor] = {}
        weights: dict[str, float] = {}

        with self._timed("main_render"):
            colours = self.model.colours()
            res, proj, opac = self._render(cam, colours, 2 if variance_on else 1, bg,
                                           self.contributors_needed(step), contributor_ids=False)
            raw_rgb, m1, acc = res.features[..., :3], res.features[..., 3], res.opacity
            alt = self._altitude(m1, acc, fx.normalised_altitude)
            corrected = self.radiometry.correct(i, raw_rgb)

        shaded = corrected
        if shadows_on:
            with self._timed("sun_render"):
                sres, _, _ = self._render(self.sun_cameras[i], None, 1)
                sun_alt_map = self._altitude(sres.features[..., 0], sres.opacity,
                                             fx.normalised_altitude)
                Ls, ts = self.sun_maps[i]
                alt_sun = sun_altitude(sun_alt_map, u, v, alt, Ls, ts, vc.out_of_view_altitude,
                                       vc.eogs_linspace_grid)
                shadow = shadow_factor(alt, alt_sun, vc.shadow_sharpness)
                shaded = self.radiometry.shade(i, corrected, shadow)
            terms["shadow_binarisation"] = L.shadow_binarisation(shadow, lc.binarisation_clip)
            weights["shadow_binarisation"] = lc.shadow_binarisation

        if consistency_on:
            with self._timed("random_view"):
                delta = sample_shear(self._generator, vc.random_shear).to(cam.A)
                Lr, tr = shear_map(delta, self.pivot)
                rres, _, _ = self._render(cam.mapped(Lr, tr), colours, 1, bg)
                alt_r_map = self._altitude(rres.features[..., 3], rres.opacity,
                                           fx.normalised_altitude)
                maps = torch.cat([rres.features[..., :3], alt_r_map[..., None]], dim=-1)
                sampled, inside = resample_from_view(maps, u, v, alt, Lr, tr,
                                                     vc.eogs_linspace_grid)
                alt_r = sampled[..., 3]
                mask = L.consistency_mask(alt, alt_r, inside, lc.consistency_threshold_m)
            terms["consistency_altitude"] = L.consistency_altitude(alt, alt_r, mask)
            terms["consistency_rgb"] = L.consistency_rgb(raw_rgb, sampled[..., :3], mask)
            weights["consistency_altitude"] = lc.consistency_altitude
            weights["consistency_rgb"] = lc.consistency_rgb

        with self._timed("losses"):
            terms["photometric"] = L.photometric(shaded, self.images[i], lc.l1, lc.dssim,
                                                 lc.ssim_window, lc.ssim_sigma)
            weights["photometric"] = 1.0
            if step > sc.sparsity_start:
                terms["sparsity"] = L.sparsity(opac, self.n_initial)
                weights["sparsity"] = lc.sparsity
            if variance_on:
                var = altitude_variance(m1, res.features[..., 4], acc, cfg.opacity_eps)
                terms["altitude_variance"] = L.altitude_variance_penalty(var)
                weights["altitude_variance"] = fx.altitude_variance_weight
            main = MainRender(result=res, projection=proj, opacities=opac, view=i, camera=cam,
                              gsd=self.gsd[i], altitude=alt, opacity=acc, pivot=self.pivot,
                              step=step)
            extra = self.extra_losses(step, main)
            for key in extra:
                if key in terms:
                    raise ValueError(f"extra loss {key!r} clashes with an EOGS loss term")
            terms.update(extra)
            weights.update({key: 1.0 for key in extra})
            total = sum(weights[k] * terms[k] for k in terms)

        self.inspect_loss(step, terms, weights)
        with self._timed("backward"):
            total.backward()

        with self._timed("optimiser"), torch.no_grad():
            if step == self.num_steps:
                self._normalise_colours()
            else:
                self._set_learning_rates(step)
                self.model.step()
                self.camera_optimizer.step()
            self.model.zero_grad()
            self.camera_optimizer.zero_grad(set_to_none=True)
            self.model.prune(self.model.opacity_logit >= cfg.optim.prune_logit)
            every = sc.opacity_reset_every
            if every > 0 and step % every == 0 and step < self.num_steps:
                self.model.reset_opacity(cfg.init.opacity)
        self.step = step
        out = {k: float(t.detach()) for k, t in terms.items()}
        out["total"] = float(total.detach())
        return out

    def _set_gaussian_rates(self, step: int) -> float | None:
        """The Gaussians' rates of ``step`` (:func:`methods.eogs.lr_schedule.rate_factors`);
        returns the common factor, None when the rates are constant (nothing set)."""
        oc = self.config.optim
        if is_constant(oc):
            return None
        factor, xyz = rate_factors(oc, step, self.num_steps)
        self.model.set_lr_factor(factor, {"means": xyz})
        return factor

    def _set_learning_rates(self, step: int) -> None:
        """The rates of ``step`` of the Gaussians and of the per-image colour models."""
        factor = self._set_gaussian_rates(step)
        if factor is not None:
            for group in self.camera_optimizer.param_groups:
                group["lr"] = self.config.optim.lr_camera * factor

    @torch.no_grad()
    def _normalise_colours(self) -> None:
        """Spec 4.5: the first training camera becomes the colour reference."""
        colours = self.radiometry.normalise_to_reference(self.model.colours(), ref=0)
        self.model.params["f_dc"].copy_(rgb_to_sh(colours))

    # ------------------------------------------------------------------ export
    @torch.no_grad()
    def export_dsm(self, grid) -> DSMResult:
        """Spec 5: render a nadir view over ``grid`` (pitch = its GSD unless configured),
        back-project each pixel to UTM (E, N, h) and splat it onto the grid (3x3 blocks, holes
        NaN). Diagnostics: accumulated opacity and sigma_h on the same grid, plus a subclass's.

        The nadir pieces go to :meth:`export_diagnostics` as a
        :class:`methods.eogs.hooks.NadirRender`.
        """
        ec = self.config.export
        cam_np = nadir_camera(self.scene.frame, grid, ec.pixel_pitch, ec.margin_cells)
        cam = Camera.from_affine(cam_np, self.device)
        res, proj, opac = self._render(cam, None, 2,
                                       num_contributors=self.export_contributors_needed())
        m1, m2, acc = res.features[..., 0], res.features[..., 1], res.opacity
        alt = self._altitude(m1, acc, ec.normalise_altitude)
        u, v = pixel_uv(cam.width, cam.height, self.linspace_grid, dtype=torch.float64)
        enh = back_project(cam_np, self.scene.frame, u.numpy(), v.numpy(),
                           alt.double().cpu().numpy())
        view = NadirView(cam_np, grid, enh[..., 0], enh[..., 1], ec.splat_radius)
        nadir = NadirRender(result=res, projection=proj, opacities=opac, camera=cam,
                            altitude=alt, opacity=acc,
                            sigma_h=sigma_h(m1, m2, acc, self.config.opacity_eps),
                            pivot=self.pivot, view=view)
        return DSMResult(elevation=view.splat_to_grid(enh[..., 2]),
                         diagnostics=self.export_diagnostics(nadir))

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {"format": STATE_FORMAT, "method": self.name, "step": self.step,
                "n_initial": self.n_initial, "spatial_lr_scale": self.spatial_lr_scale,
                "n_cameras": len(self.cameras),
                "model": self.model.state_dict(),
                "radiometry": {k: t.detach().cpu().clone()
                               for k, t in self.radiometry.state_dict().items()},
                "camera_optimizer": self.camera_optimizer.state_dict(),
                "rng": self._rng_state()}

    def _rng_state(self) -> dict:
        """The camera order's and the torch generator's state (every Gaussian method's)."""
        return {"python": self._py_random.getstate(), "stack": list(self._stack),
                "torch": self._generator.get_state()}

    def _load_rng_state(self, rng: dict) -> None:
        self._py_random.setstate(rng["python"])
        self._stack = list(rng["stack"])
        self._generator.set_state(rng["torch"])

    def _check_state(self, state: dict, state_format: str, what: str) -> None:
        """Refuse a checkpoint of another format or another number of training cameras."""
        if state.get("format") != state_format:
            raise ValueError(f"{self.name}: not {what} checkpoint (format "
                             f"{state.get('format')!r}, expected {state_format!r})")
        if state["n_cameras"] != len(self.cameras):
            raise ValueError(f"{self.name}: checkpoint has {state['n_cameras']} training cameras, "
                             f"the scene {len(self.cameras)}")

    def load_state_dict(self, state: dict) -> None:
        self._check_state(state, STATE_FORMAT, "an EOGS")
        self.step = int(state["step"])
        self.n_initial = int(state["n_initial"])
        self.spatial_lr_scale = float(state["spatial_lr_scale"])
        self.model.load_state_dict(state["model"])
        self.radiometry.load_state_dict(state["radiometry"])
        # a copy, as in GaussianModel.load_state_dict: the optimizer would keep the state's tensors
        self.camera_optimizer.load_state_dict(copy.deepcopy(state["camera_optimizer"]))
        self._load_rng_state(state["rng"])

    def info(self) -> dict:
        n = len(self.model)
        return {"gaussians": n, "initial_gaussians": self.n_initial,
                "parameters": n * 14 + sum(p.numel() for p in self.radiometry.parameters()),
                "step": self.step, "spatial_lr_scale": self.spatial_lr_scale,
                "position_step_m": self.model.lrs["means"] * float(self.scene.frame.scale),
                "timings_s": dict(self.timings), **self._init_info()}
