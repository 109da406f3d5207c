"""Ray-cast rendering of a :class:`World` height field through a :class:`SynthCamera`, with cast
shadows (a ray toward the sun), an ambient term in shadow, facades with their own albedo, seasonal
tree colour and per-view radiometry (gain, offset, haze, sensor noise)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from bench.synthetic.camera import SynthCamera
from bench.synthetic.layout import CLS_TREE, World

AMBIENT = 0.28
DIFFUSE = 0.9
FACADE_MIN_STEP = 0.25  # metres: a hit this far below the cell top is on a wall


@dataclass(frozen=True)
class Radiometry:
    gain: np.ndarray  # (3,)
    offset: np.ndarray  # (3,)
    haze: float
    noise: float
    tree_tint: np.ndarray  # (3,)


def tree_tint(month: int) -> np.ndarray:
    """Seasonal canopy colour (the tree albedo is 0.5 x texture, tinted by this)."""
    summer = np.array([0.34, 0.62, 0.24])
    autumn = np.array([0.80, 0.52, 0.22])
    winter = np.array([0.56, 0.50, 0.40])
    spring = np.array([0.46, 0.74, 0.30])
    seasons = [winter, winter, spring, spring, spring, summer, summer, summer, autumn, autumn,
               autumn, winter]
    return seasons[(month - 1) % 12]


class Surface:
    """Nearest-cell look-ups into the world rasters."""

    def __init__(self, world: World):
        self.w = world
        self.n_rows, self.n_cols = world.shape
        smooth = ndimage.gaussian_filter(world.height, 1.0)
        gy, gx = np.gradient(smooth, world.cell)
        # rows go south: d/dN = -d/drow
        self.grad_e, self.grad_n = gx, -gy
        hy, hx = np.gradient(world.height, world.cell)
        steep = np.hypot(hx, hy) > 1.5  # roof / facade edges: treat the top as flat
        self.top_ge = np.where(steep, 0.0, hx)
        self.top_gn = np.where(steep, 0.0, -hy)

    def index(self, E, N):
        c = np.clip(((E - self.w.origin[0]) / self.w.cell).astype(np.int64), 0, self.n_cols - 1)
        r = np.clip(((self.w.origin[1] - N) / self.w.cell).astype(np.int64), 0, self.n_rows - 1)
        return r, c

    def height(self, E, N):
        r, c = self.index(E, N)
        return self.w.height[r, c]


def cast_rays(surf: Surface, cam: SynthCamera, h_top: float, h_bot: float, step: float,
              rows: slice):
    """First hit of each pixel ray (pixel centres of image rows ``rows``) with the height field.
    Returns E, N, h of the hit and whether it lies on a facade."""
    ys = np.arange(cam.height)[rows] + 0.5
    xs = np.arange(cam.width) + 0.5
    X, Y = np.meshgrid(xs, ys)
    base, slope = cam.ray(X.ravel(), Y.ravel())
    e0, n0 = base[:, 0], base[:, 1]
    npx = e0.size
    hi = np.full(npx, h_top)
    lo = np.full(npx, h_bot)
    found = np.zeros(npx, bool)
    prev = np.full(npx, h_top)
    for h in np.arange(h_top - step, h_bot - step, -step):
        todo = ~found
        if not todo.any():
            break
        idx = np.nonzero(todo)[0]
        s = surf.height(e0[idx] + slope[0] * h, n0[idx] + slope[1] * h)
        hit = h <= s
        hi[idx[hit]] = prev[idx[hit]]
        lo[idx[hit]] = h
        found[idx[hit]] = True
        prev[idx] = h
    for _ in range(14):  # bisection inside the bracket [lo, hi]
        mid = 0.5 * (lo + hi)
        below = mid <= surf.height(e0 + slope[0] * mid, n0 + slope[1] * mid)
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    E, N = e0 + slope[0] * hi, n0 + slope[1] * hi
    s_lo = surf.height(e0 + slope[0] * lo, n0 + slope[1] * lo)
    on_facade = (s_lo - lo) > FACADE_MIN_STEP
    # a facade hit belongs to the wall's cell (the one the ray enters), a top hit to its own cell
    E = np.where(on_facade, e0 + slope[0] * lo, E)
    N = np.where(on_facade, n0 + slope[1] * lo, N)
    return E, N, hi, on_facade


def in_shadow(surf: Surface, E, N, h, sun: np.ndarray, h_max: float) -> np.ndarray:
    """True where the ray from (E, N, h) toward the sun meets the height field."""
    cos_el = np.hypot(sun[0], sun[1])
    dt = 0.5 * surf.w.cell / max(cos_el, 1e-3)
    shadow = np.zeros(E.shape, bool)
    t = dt
    h = h + 0.05
    while True:
        hz = h + t * sun[2]
        active = ~shadow & (hz < h_max)
        if not active.any():
            break
        idx = np.nonzero(active)[0]
        s = surf.height(E[idx] + t * sun[0], N[idx] + t * sun[1])
        shadow[idx[s > hz[idx]]] = True
        t += dt
    return shadow


def render_view(world: World, cam: SynthCamera, sun: np.ndarray, radio: Radiometry,
                rng: np.random.Generator, h_bounds: tuple[float, float], surf: Surface | None = None,
                chunk_rows: int = 128) -> np.ndarray:
    """Render one view as uint8 (H, W, 3)."""
    surf = surf or Surface(world)
    h_top, h_bot = h_bounds[1] + 1.0, h_bounds[0] - 1.0
    out = np.zeros((cam.height, cam.width, 3), np.float64)
    view_dir = np.array([*(-(np.linalg.inv(cam.P[:, :2]) @ cam.P[:, 2])), 1.0])  # toward satellite
    for r0 in range(0, cam.height, chunk_rows):
        rows = slice(r0, min(cam.height, r0 + chunk_rows))
        E, N, h, facade = cast_rays(surf, cam, h_top, h_bot, 0.5, rows)
        r, c = surf.index(E, N)
        cls = world.cls[r, c]
        albedo = world.albedo[r, c].astype(np.float64)
        tree = (cls == CLS_TREE) & ~facade
        albedo[tree] = albedo[tree] * radio.tree_tint
        # facades: windows every 3 m of height on the building's facade colour
        floors = (np.mod(h, 3.0) > 1.1) & (np.mod(h, 3.0) < 2.1)
        fac = world.facade[r, c].astype(np.float64) * np.where(floors, 0.55, 1.0)[:, None]
        albedo = np.where(facade[:, None], fac, albedo)
        # normals: tops from the (edge-free) slope, facades horizontal facing down-slope
        n_top = np.stack([-surf.top_ge[r, c], -surf.top_gn[r, c], np.ones_like(E)], axis=1)
        ge, gn = surf.grad_e[r, c], surf.grad_n[r, c]
        g = np.hypot(ge, gn) + 1e-9
        n_fac = np.stack([-ge / g, -gn / g, np.zeros_like(E)], axis=1)
        # a wall seen by the camera faces it: flip normals that point away from the satellite
        flip = (n_fac @ view_dir) < 0
        n_fac[flip] *= -1
        normal = np.where(facade[:, None], n_fac, n_top)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        direct = np.clip(normal @ sun, 0.0, None)
        lit = ~in_shadow(surf, E, N, h, sun, h_top)
        rad = albedo * (AMBIENT + DIFFUSE * direct * lit)[:, None]
        out[rows] = rad.reshape(rows.stop - rows.start, cam.width, 3)
    img = out * radio.gain + radio.offset
    img = img * (1 - radio.haze) + radio.haze * np.array([0.78, 0.82, 0.9])
    img = img + rng.normal(0.0, radio.noise, img.shape)
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
