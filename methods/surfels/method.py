"""``2dgs``: 2D Gaussian splatting (Huang et al., SIGGRAPH 2024) on the affine satellite camera,
behind the :class:`methods.base.Method` interface (docs/surfels.md).

One training step (2DGS's train.py): pop a camera from a shuffled stack, render it with the
surfel rasterizer (colour, opacity, altitude, normal, distortion), and minimise 2DGS paper eq. 15:
``L = 0.8 L1 + 0.2 D-SSIM + alpha L_d + beta L_n`` with the depth distortion L_d (eq. 13, on the
altitude normalised over the scene's altitude range) after ``distortion_start`` and the normal
consistency L_n (eq. 14: rendered normal against the normal of the rendered expected-altitude
surface) after ``normal_start``; Adam; 2DGS's density control (3DGS's: methods/eogs/density.py).
No shadow, no sun view, no per-image radiometry: 2DGS models none of them.

The DSM is the nadir view's **expected** altitude ``sum w a / sum w`` (2DGS's
``render_depth_expected``, its ``depth_ratio = 0``, which its README recommends for large
unbounded scenes; the median depth is piecewise constant in the parameters and aliases disks),
back-projected and splatted on the grid exactly as EOGS's export (methods/eogs/export.py).

Same data and information as every method: the scene without truth, EOGS's initialisation box
from the RPC altitude bounds, the job's seed for every random draw.
"""
from __future__ import annotations

import copy
import random
from collections import defaultdict

import torch
import torch.nn.functional as F

from methods.base import DSMResult
from methods.eogs import losses as L
from methods.eogs.cameras import Camera, pixel_uv
from methods.eogs.density import DensityControl
from methods.eogs.export import NadirView, back_project, nadir_camera
from methods.eogs.method import EOGSMethod
from methods.eogs.model import GaussianModel, spatial_lr_scale
from methods.eogs.stereo_start import StereoStart

from .config import SurfelConfig, apply_preset
from .rasterizer import SurfelRaster, project_surfels, rasterize_surfels

STATE_FORMAT = "2dgs-state/1"


def surface_normals(cam: Camera, altitude: torch.Tensor) -> torch.Tensor:
    """World unit normals [H, W, 3] of the surface of per-pixel altitudes (2DGS's
    ``depth_to_normal``): each pixel back-projected to the world, ``A^-1 ((u, v, a) - b)``,
    the normal the cross product of central differences along the columns and the rows, facing
    the viewer; zero on the one-pixel border."""
    H, W = altitude.shape
    u, v = pixel_uv(W, H, device=altitude.device, dtype=altitude.dtype)
    uva = torch.stack([u[None, :].expand(H, W), v[:, None].expand(H, W), altitude], -1)
    Ainv = torch.linalg.inv(cam.A.to(altitude))
    pts = (uva - cam.b.to(altitude)) @ Ainv.T
    d_row = pts[2:, 1:-1] - pts[:-2, 1:-1]
    d_col = pts[1:-1, 2:] - pts[1:-1, :-2]
    n = F.normalize(torch.linalg.cross(d_row, d_col, dim=-1), dim=-1)
    toward = Ainv[:, 2]  # world direction of increasing altitude at fixed (u, v)
    with torch.no_grad():
        sign = torch.where((n @ toward) < 0, -1.0, 1.0).to(n)
    out = torch.zeros(H, W, 3, dtype=altitude.dtype, device=altitude.device)
    out[1:-1, 1:-1] = n * sign[..., None]
    return out


def screen_radius(binv: torch.Tensor) -> torch.Tensor:
    """3 x the largest screen standard deviation (px) of each surfel's ellipse, from B^-1."""
    b0, b1, b2, b3 = binv.unbind(1)
    a, b, c = b0 * b0 + b2 * b2, b0 * b1 + b2 * b3, b1 * b1 + b3 * b3  # conic B^-T B^-1
    lam_min = 0.5 * (a + c) - torch.sqrt((0.25 * (a - c) ** 2 + b * b).clamp(min=0))
    return torch.where(lam_min > 0, 3.0 / torch.sqrt(lam_min.clamp(min=1e-30)),
                       torch.zeros_like(lam_min))


class Surfel2DGSMethod(EOGSMethod):
    """2DGS with its published objective, weights, schedule and density control. It shares
    EOGSMethod's setup helpers (config check, truth removal, device, view tensors, initial
    cloud, capped position rate), view order and timers, nothing of its training or export."""

    name = "2dgs"
    config_class = SurfelConfig

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        return apply_preset(cls.config_class(), preset)

    def setup(self, scene, config, seed: int) -> None:
        scene, views = self._begin_setup(scene, config, seed, SurfelConfig)
        self.max_alt = float(scene.max_alt)
        self.cameras, self.images = [], []
        for v in views:
            cam, img = self._view_tensors(v)
            self.cameras.append(cam)
            self.images.append(img)
        params = self._initial_params(config.init.eogs, 1.0)
        n = params["means"].shape[0]
        params["log_scales"] = params["log_scales"][:, :2].contiguous()
        self._generator = torch.Generator().manual_seed(self.seed)  # rotations, split samples
        # 2DGS's create_from_pcd: torch.rand(N, 4) rotations (normalised when used); a stereo
        # start's surface surfels (the first rows) keep the identity: flat, facing up
        flat = (self.stereo_start or {}).get("surface", 0)
        params["quats"][flat:] = torch.rand(n - flat, 4, generator=self._generator)
        self.extent = spatial_lr_scale(params["means"])  # 3DGS's cameras_extent role (EOGS's R)
        oc = config.optim
        lrs = {"means": self._position_rate(oc, oc.lr_xyz * self.extent), "f_dc": oc.lr_f_dc,
               "opacity_logit": oc.lr_opacity, "log_scales": oc.lr_scaling,
               "quats": oc.lr_rotation}
        self.model = GaussianModel(params, lrs, oc.eps, self.device)
        self.n_initial = len(self.model)
        self.density = DensityControl(self.n_initial, self.device)
        self._py_random = random.Random(self.seed)
        self._stack: list[int] = []
        self.background = torch.tensor(config.background, dtype=torch.float32,
                                       device=self.device)
        # the periods a short run can use (docs/surfels.md): a densification averages the
        # gradient over at least one pass over the views, an opacity reset is followed by at
        # least two densifications that see the opacities recover before the next reset
        sc = config.schedule
        self.densify_interval = max(int(sc.densify_interval), len(self.cameras))
        self.reset_interval = max(int(sc.opacity_reset_interval), 3 * self.densify_interval)
        self.step = 0
        self.densify_log: list[dict] = []
        self.timings: dict[str, float] = defaultdict(float)

    def _render(self, cam: Camera, colours: torch.Tensor | None):
        m = self.model
        proj = project_surfels(m.means, m.log_scales, m.quats, cam.A, cam.b, cam.width,
                               cam.height)
        feats = colours if colours is not None else torch.zeros(len(m), 1, device=self.device)
        bg = self.background if colours is not None else torch.zeros(1, device=self.device)
        span = max(self.max_alt - self.min_alt, 1e-6)
        res = rasterize_surfels(proj, m.opacities(), feats, cam.width, cam.height, bg,
                                depth_offset=self.min_alt, depth_scale=1.0 / span,
                                backend=self.config.backend)
        return res, proj

    def _altitude(self, res: SurfelRaster) -> torch.Tensor:
        return res.expected_altitude(self.min_alt, self.config.opacity_eps)

    def train_step(self, step: int) -> dict[str, float]:
        if step != self.step + 1 or step > self.num_steps:
            raise ValueError(f"{self.name}: train_step({step}) out of order (last step "
                             f"{self.step}, {self.num_steps} in all)")
        sc, lc, dc = self.config.schedule, self.config.losses, self.config.densify
        i = self._next_view()
        cam = self.cameras[i]
        terms, weights = {}, {}
        with self._timed("render"):
            res, proj = self._render(cam, self.model.colours())
            proj.center.retain_grad()
        with self._timed("losses"):
            terms["photometric"] = L.photometric(res.features, self.images[i], lc.l1, lc.dssim,
                                                 lc.ssim_window, lc.ssim_sigma)
            weights["photometric"] = 1.0
            if step > sc.distortion_start and lc.distortion > 0:
                terms["distortion"] = res.distortion.mean()  # eq. 13
                weights["distortion"] = lc.distortion
            if step > sc.normal_start and lc.normal > 0:
                surf = surface_normals(cam, self._altitude(res)) * res.opacity.detach()[..., None]
                terms["normal"] = (1.0 - (res.normal * surf).sum(-1)).mean()  # eq. 14
                weights["normal"] = lc.normal
            total = sum(weights[k] * terms[k] for k in terms)
        with self._timed("backward"):
            total.backward()
        with self._timed("optimiser"), torch.no_grad():
            if step < sc.densify_until:
                g = proj.center.grad
                g_uv = g * torch.tensor([cam.width / 2.0, cam.height / 2.0], device=g.device)
                radius = screen_radius(proj.binv.detach())
                c = proj.center.detach()
                visible = (radius > 0) & (c[:, 0] + radius > 0) & (c[:, 0] - radius < cam.width) \
                    & (c[:, 1] + radius > 0) & (c[:, 1] - radius < cam.height)
                self.density.add_stats(g_uv, radius, visible)
            self._set_gaussian_rates(step)
            self.model.step()
            self.model.zero_grad()
            if step < sc.densify_until:
                if step > sc.densify_from and step % self.densify_interval == 0:
                    info = self.density.densify_and_prune(self.model, dc, self.extent,
                                             step > self.reset_interval, self._generator)
                    self.densify_log.append({"step": step, **info})
                if step % self.reset_interval == 0:
                    self.density.reset_opacity(self.model, dc.reset_opacity)
        self.step = step
        out = {k: float(t.detach()) for k, t in terms.items()}
        out["total"] = float(total.detach())
        return out

    @torch.no_grad()
    def export_dsm(self, grid) -> DSMResult:
        """The nadir view over ``grid``: expected altitude, back-projected and splatted as
        EOGS's export (3 x 3 blocks, holes NaN); diagnostics opacity and distortion."""
        cfg = self.config
        cam_np = nadir_camera(self.scene.frame, grid, cfg.export_pixel_pitch,
                              cfg.export_margin_cells)
        cam = Camera.from_affine(cam_np, self.device)
        res, _ = self._render(cam, None)
        alt = self._altitude(res)
        u, v = pixel_uv(cam.width, cam.height, dtype=torch.float64)
        enh = back_project(cam_np, self.scene.frame, u.numpy(), v.numpy(),
                           alt.double().cpu().numpy())
        view = NadirView(cam_np, grid, enh[..., 0], enh[..., 1], cfg.export_splat_radius)
        return DSMResult(elevation=view.splat_to_grid(enh[..., 2]),
                         diagnostics={"opacity": view.splat_to_grid(res.opacity),
                                      "distortion": view.splat_to_grid(res.distortion)})

    def state_dict(self) -> dict:
        return {"format": STATE_FORMAT, "method": self.name, "step": self.step,
                "n_initial": self.n_initial, "extent": self.extent,
                "n_cameras": len(self.cameras), "model": self.model.state_dict(),
                "stats": self.density.state_dict(),
                "densify_log": [dict(e) for e in self.densify_log],
                "rng": self._rng_state()}

    def load_state_dict(self, state: dict) -> None:
        self._check_state(state, STATE_FORMAT, "a 2dgs")
        self.step = int(state["step"])
        self.n_initial = int(state["n_initial"])
        self.extent = float(state["extent"])
        self.model.load_state_dict(copy.deepcopy(state["model"]))
        self.density.load_state_dict(state["stats"])
        self.densify_log = [dict(e) for e in state.get("densify_log", [])]
        self._load_rng_state(state["rng"])

    def info(self) -> dict:
        n = len(self.model)
        return {"gaussians": n, "initial_gaussians": self.n_initial, "parameters": n * 13,
                "step": self.step, "extent": self.extent,
                "densifications": self.densify_log[-3:], "timings_s": dict(self.timings),
                **self._init_info()}


class Surfel2DGSStereo(StereoStart, Surfel2DGSMethod):
    """2DGS started from a finished ``cars`` run's DSM (the stereo start, docs/stereo.md): its
    surface surfels lie flat, facing up."""

    name = "2dgs-stereo"
