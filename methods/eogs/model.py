"""The Gaussian scene model: parameters, EOGS initialisation, Adam and pruning (docs/eogs.md 3.1,
4.1, 4.3, 4.4).

Parameters per Gaussian (normalised world units): mean (3), SH degree-0 colour ``f_dc`` (3),
opacity logit (1), log-scales (3), quaternion (w, x, y, z) (4). Colour is
``0.5 + C0 f_dc``, unclamped; opacity is ``sigmoid(logit)``.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import torch
from scipy.spatial import cKDTree

SH_C0 = 0.28209479177387814
PARAM_NAMES = ("means", "f_dc", "opacity_logit", "log_scales", "quats")


def rgb_to_sh(rgb):
    return (rgb - 0.5) / SH_C0


def sh_to_rgb(f_dc):
    return 0.5 + SH_C0 * f_dc


def init_box(min_world: np.ndarray, max_world: np.ndarray, margin: float,
             about_centre: bool) -> tuple[np.ndarray, np.ndarray]:
    """The initialisation box: ``margin`` x the scene box, intersected with [-1, 1]^3.

    EOGS keeps points inside ``(margin min_world, margin max_world)``, which grows the box only
    when ``min < 0 < max`` (spec 4.1); ``about_centre`` grows it about its centre instead
    (docs/design.md).
    """
    lo, hi = np.asarray(min_world, np.float64), np.asarray(max_world, np.float64)
    if about_centre:
        c, half = (lo + hi) / 2.0, (hi - lo) / 2.0
        lo, hi = c - margin * half, c + margin * half
    else:
        lo, hi = margin * lo, margin * hi
    lo, hi = np.maximum(lo, -1.0), np.minimum(hi, 1.0)
    if np.any(hi <= lo):
        raise ValueError(f"empty initialisation box {lo.tolist()} .. {hi.tolist()}")
    return lo, hi


def knn_log_scale(points: np.ndarray, k: int, min_sq: float) -> np.ndarray:
    """``log sqrt(max(mean squared distance to the k nearest neighbours, min_sq))`` per point."""
    if len(points) < 2:
        return np.full(len(points), 0.5 * math.log(min_sq))
    kk = min(k, len(points) - 1)
    dist, _ = cKDTree(points).query(points, k=kk + 1)
    d2 = np.mean(dist[:, 1:] ** 2, axis=1)
    return 0.5 * np.log(np.maximum(d2, min_sq))


def initial_gaussians(lo: np.ndarray, hi: np.ndarray, scale_m: float, density: float,
                      colour: float, opacity: float, knn: int, min_sq: float,
                      scale_factor: float, rng: np.random.Generator,
                      max_count: int = 0) -> dict[str, torch.Tensor]:
    """Uniform random Gaussians in the box ``[lo, hi]`` (normalised units) at ``density`` per
    cubic metre (spec 4.1), at most ``max_count`` of them when > 0, as float32 tensors keyed by
    :data:`PARAM_NAMES`.

    EOGS draws ``int(0.13 * 8 s^3)`` points in [-1, 1]^3 and keeps those in the box; drawing
    ``int(density * box volume)`` points in the box directly has the same density. A cap draws
    fewer points in the same box (a lower density; the k-NN scales grow to match).
    """
    volume_m3 = float(np.prod(hi - lo)) * scale_m ** 3
    n = int(density * volume_m3)
    if max_count > 0:
        n = min(n, int(max_count))
    if n < 1:
        raise ValueError(f"density {density}/m^3 over {volume_m3:.1f} m^3 gives no Gaussian")
    pts = uniform_points(lo, hi, n, rng)
    log_s = knn_log_scale(pts, knn, min_sq) + math.log(scale_factor)
    return gaussian_rows(pts, np.full((n, 3), colour), opacity,
                         np.repeat(log_s[:, None], 3, axis=1))


def uniform_points(lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator
                   ) -> np.ndarray:
    """``n`` points (n, 3) uniform in the box ``[lo, hi]``, drawn from ``rng``."""
    return lo + (hi - lo) * rng.random((n, 3))


def gaussian_rows(means: np.ndarray, colours: np.ndarray, opacity: float,
                  log_scales: np.ndarray) -> dict[str, torch.Tensor]:
    """Gaussians at ``means`` (n, 3) with RGB ``colours`` (n, 3), one ``opacity``, log-scales
    (n, 3) and the identity rotation, as float32 tensors keyed by :data:`PARAM_NAMES`."""
    n = len(means)
    f32 = torch.float32
    quats = torch.zeros(n, 4, dtype=f32)
    quats[:, 0] = 1.0
    return {
        "means": torch.as_tensor(np.asarray(means), dtype=f32).reshape(n, 3),
        "f_dc": torch.as_tensor(rgb_to_sh(np.asarray(colours, np.float64)), dtype=f32
                                ).reshape(n, 3),
        "opacity_logit": torch.full((n,), math.log(opacity / (1.0 - opacity)), dtype=f32),
        "log_scales": torch.as_tensor(np.ascontiguousarray(log_scales), dtype=f32
                                      ).reshape(n, 3),
        "quats": quats,
    }


def spatial_lr_scale(means: torch.Tensor) -> float:
    """``R = 2 max_k ||mu_k - mean(mu)||`` over the initial means (spec 4.1)."""
    return 2.0 * float((means - means.mean(0)).norm(dim=1).max())


class GaussianModel:
    """Gaussian parameters with one Adam group each (spec 4.3), in-place pruning and, for
    methods with density control, appending and resetting.

    Adam runs with ``eps = 1e-15`` and constant learning rates. :meth:`prune` drops rows from
    both the parameters and Adam's moments, so training continues as if those Gaussians had
    never been there; :meth:`append` adds rows with zero moments.
    """

    def __init__(self, params: dict[str, torch.Tensor], lrs: dict[str, float], eps: float,
                 device=None):
        missing = set(PARAM_NAMES) - set(params)
        if missing:
            raise ValueError(f"missing Gaussian parameters: {sorted(missing)}")
        # PARAM_NAMES first, then a method's own per-Gaussian rows (3DGS's higher SH bands)
        self.names = PARAM_NAMES + tuple(k for k in params if k not in PARAM_NAMES)
        self.params = {k: torch.nn.Parameter(params[k].detach().to(device).clone())
                       for k in self.names}
        self.lrs = dict(lrs)
        self.eps = eps
        self.optimizer = self._make_optimizer()

    def _make_optimizer(self) -> torch.optim.Adam:
        groups = [{"params": [self.params[k]], "lr": self.lrs[k], "name": k} for k in self.names]
        return torch.optim.Adam(groups, lr=0.0, eps=self.eps)

    def __len__(self) -> int:
        return int(self.params["means"].shape[0])

    @property
    def means(self):
        return self.params["means"]

    @property
    def log_scales(self):
        return self.params["log_scales"]

    @property
    def quats(self):
        return self.params["quats"]

    @property
    def opacity_logit(self):
        return self.params["opacity_logit"]

    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.params["opacity_logit"])

    def colours(self) -> torch.Tensor:
        return sh_to_rgb(self.params["f_dc"])

    def set_lr_factor(self, factor: float, extra: dict[str, float] | None = None) -> None:
        """Every group's learning rate becomes ``factor`` times its configured value (times
        ``extra[name]`` for the groups it names)."""
        extra = extra or {}
        for group in self.optimizer.param_groups:
            group["lr"] = self.lrs[group["name"]] * factor * extra.get(group["name"], 1.0)

    def step(self) -> None:
        self.optimizer.step()

    def zero_grad(self) -> None:
        self.optimizer.zero_grad(set_to_none=True)

    @torch.no_grad()
    def prune(self, keep: torch.Tensor) -> int:
        """Keep the Gaussians where ``keep`` (bool [N]) holds; returns how many were dropped."""
        dropped = int((~keep).sum())
        if dropped == 0:
            return 0
        for group in self.optimizer.param_groups:
            old = group["params"][0]
            new = torch.nn.Parameter(old.detach()[keep].clone())
            state = self.optimizer.state.pop(old, None)
            if state is not None:
                for key in ("exp_avg", "exp_avg_sq"):
                    state[key] = state[key][keep].clone()
                self.optimizer.state[new] = state
            group["params"][0] = new
            self.params[group["name"]] = new
        return dropped

    @torch.no_grad()
    def append(self, rows: dict[str, torch.Tensor]) -> int:
        """Add Gaussians (one tensor per parameter name, same row count) with zero Adam moments,
        as if they had been there with no gradient so far (3DGS's densification postfix)."""
        if set(rows) != set(self.names):
            raise ValueError(f"append needs every parameter {list(self.names)}, got {sorted(rows)}")
        n = {int(t.shape[0]) for t in rows.values()}
        if len(n) != 1:
            raise ValueError(f"append: row counts differ between parameters: {sorted(n)}")
        for group in self.optimizer.param_groups:
            old = group["params"][0]
            extra = rows[group["name"]].detach().to(old)
            new = torch.nn.Parameter(torch.cat([old.detach(), extra]))
            state = self.optimizer.state.pop(old, None)
            if state is not None:
                for key in ("exp_avg", "exp_avg_sq"):
                    state[key] = torch.cat([state[key], torch.zeros_like(extra)])
                self.optimizer.state[new] = state
            group["params"][0] = new
            self.params[group["name"]] = new
        return n.pop()

    @torch.no_grad()
    def replace(self, name: str, values: torch.Tensor) -> None:
        """Overwrite parameter ``name`` with ``values`` and zero its Adam moments (3DGS's
        opacity reset: the reset values start afresh)."""
        param = self.params[name]
        if values.shape != param.shape:
            raise ValueError(f"replace {name!r}: shape {tuple(values.shape)}, expected "
                             f"{tuple(param.shape)}")
        param.copy_(values)
        state = self.optimizer.state.get(param)
        if state is not None:
            for key in ("exp_avg", "exp_avg_sq"):
                state[key].zero_()

    @torch.no_grad()
    def reset_opacity(self, value: float) -> None:
        """3DGS's opacity reset: every opacity becomes ``min(opacity, value)``, with zero Adam
        moments."""
        self.replace("opacity_logit",
                     self.opacity_logit.clamp(max=math.log(value / (1.0 - value))))

    def state_dict(self) -> dict:
        return {"params": {k: v.detach().cpu().clone() for k, v in self.params.items()},
                "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        device = self.params["means"].device
        self.names = PARAM_NAMES + tuple(k for k in state["params"] if k not in PARAM_NAMES)
        self.params = {k: torch.nn.Parameter(state["params"][k].detach().to(device).clone())
                       for k in self.names}
        self.optimizer = self._make_optimizer()
        # torch's Optimizer.load_state_dict keeps the given moment tensors (no copy when dtype and
        # device match): without the copy, two models loaded from one state would share them.
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
