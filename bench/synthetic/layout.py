"""Procedural urban scenes on a raster: surface heights, classes, albedo and building ids.

The surface is piecewise constant on cells of ``cell`` metres (a height field), so the truth DSM
is exactly the surface the images are rendered from. The world raster extends the DSM tile by a
margin on every side so that oblique views see content everywhere.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

CLS_GROUND, CLS_TREE, CLS_BUILDING, CLS_WATER = 2, 5, 6, 9


@dataclass
class World:
    """Rasters over the world extent; row 0 is the north edge."""

    height: np.ndarray  # (H, W) float64 surface altitude, metres
    terrain: np.ndarray  # (H, W) bare ground altitude
    cls: np.ndarray  # (H, W) uint8 ASPRS classes
    albedo: np.ndarray  # (H, W, 3) float32 top-surface albedo (trees neutral: tinted per view)
    facade: np.ndarray  # (H, W, 3) float32 facade albedo of the building covering the cell
    cell: float  # metres per cell
    origin: tuple[float, float]  # (E of the west edge, N of the north edge)

    @property
    def shape(self):
        return self.height.shape


@dataclass(frozen=True)
class Style:
    """What makes one built-in AOI different from another."""

    lot: float  # building lot size, metres
    road: float  # road width between lot blocks, metres
    height_range: tuple[float, float]  # building heights above ground, metres
    p_building: float  # share of lots holding a building
    tree_density: float  # trees per 100 m^2 of free ground
    slope: tuple[float, float]  # terrain gradient (dE, dN), metres per metre
    relief: float  # amplitude of gentle terrain undulation, metres
    base_alt: float  # terrain altitude at the centre, metres
    water: bool  # add a pond (CLS 9)
    roof_mix: tuple[float, float, float, float]  # p(flat, gabled, multilevel, courtyard)
    l_shape: float = 0.5  # share of flat roofs cut to an L
    # Layer-mixing features (0 = off; a style without them draws no random number for them):
    overhang_trees: float = 0.0  # mean number of trees per building planted at its walls
    masts: float = 0.0  # thin tall structures (masts, 1-1.5 m wide) per hectare of free ground
    chimneys: float = 0.0  # share of buildings with a chimney (1-1.5 m wide) on the roof


def _smooth_noise(rng, shape, sigma):
    return ndimage.gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")


def _texture(rng, shape, scales=(1.0, 3.0, 8.0), weights=(0.5, 0.3, 0.2)):
    """Multi-scale noise normalised to unit standard deviation."""
    t = sum(w * _smooth_noise(rng, shape, s) / max(_smooth_noise(rng, (64, 64), s).std(), 1e-6)
            for s, w in zip(scales, weights))
    return t / max(t.std(), 1e-6)


ROOF_COLOURS = np.array([[0.55, 0.27, 0.22], [0.42, 0.42, 0.45], [0.70, 0.68, 0.62],
                         [0.30, 0.32, 0.36], [0.62, 0.52, 0.40], [0.80, 0.80, 0.78],
                         [0.35, 0.24, 0.20], [0.50, 0.55, 0.58]], dtype=np.float32)
FACADE_COLOURS = np.array([[0.78, 0.74, 0.66], [0.66, 0.62, 0.58], [0.85, 0.84, 0.80],
                           [0.60, 0.50, 0.42], [0.72, 0.70, 0.74]], dtype=np.float32)


def _rot_coords(X, Y, cx, cy, ang):
    c, s = np.cos(ang), np.sin(ang)
    dx, dy = X - cx, Y - cy
    return c * dx + s * dy, -s * dx + c * dy


def _building(rng, X, Y, cx, cy, size, style):
    """Footprint mask and roof height (above the footprint's base) of one building."""
    ang = rng.uniform(-0.35, 0.35)
    a, b = _rot_coords(X, Y, cx, cy, ang)
    hx, hy = rng.uniform(0.3, 0.5, 2) * size
    h0 = rng.uniform(*style.height_range)
    kind = rng.choice(4, p=np.asarray(style.roof_mix) / np.sum(style.roof_mix))
    body = (np.abs(a) <= hx) & (np.abs(b) <= hy)
    roof = np.full(X.shape, h0)
    if kind == 0 and rng.random() < style.l_shape:  # L-shaped flat roof
        cut = (a > hx * rng.uniform(-0.2, 0.3)) & (b > hy * rng.uniform(-0.2, 0.3))
        body &= ~cut
    elif kind == 1:  # gabled: ridge along the long axis, 25-40 degree pitch
        pitch = np.tan(np.radians(rng.uniform(25, 40)))
        half = min(hx, hy)
        d = np.abs(b) if hx >= hy else np.abs(a)
        h0 = min(h0, 9.0)
        roof = h0 + pitch * np.clip(half - d, 0, None)
        if rng.random() < 0.5:  # L-shaped: a wing
            wing = (np.abs(a - hx * 0.5) <= hx * 0.5) & (b < -hy) & (b >= -hy - 0.6 * size * 0.4)
            roof = np.where(wing, h0 + pitch * np.clip(hx * 0.5 - np.abs(a - hx * 0.5), 0, None), roof)
            body |= wing
    elif kind == 2:  # multi-level: a tower block on a podium
        tower = (np.abs(a - hx * 0.25) <= hx * 0.5) & (np.abs(b + hy * 0.2) <= hy * 0.6)
        roof = np.where(tower, h0 * rng.uniform(1.4, 2.2), h0 * rng.uniform(0.35, 0.6))
    elif kind == 3:  # courtyard block
        inner = (np.abs(a) <= hx * rng.uniform(0.35, 0.6)) & (np.abs(b) <= hy * rng.uniform(0.35, 0.6))
        body &= ~inner
    roof = np.minimum(roof, 40.0)
    return body, roof


def build_world(style: Style, extent: float, cell: float, center_en: tuple[float, float],
                rng: np.random.Generator) -> World:
    """A square world of side ``extent`` metres centred on ``center_en`` (UTM)."""
    n = int(round(extent / cell))
    E0, N0 = center_en[0] - extent / 2, center_en[1] + extent / 2
    xs = (np.arange(n) + 0.5) * cell - extent / 2  # local east of cell centres
    ys = extent / 2 - (np.arange(n) + 0.5) * cell  # local north (row 0 = north)
    X, Y = np.meshgrid(xs, ys)
    shape = X.shape

    terrain = (style.base_alt + style.slope[0] * X + style.slope[1] * Y
               + style.relief * _smooth_noise(rng, shape, 40.0 / cell) * (40.0 / cell) ** 0.5 * 0.35)
    cls = np.full(shape, CLS_GROUND, np.uint8)
    ground_tex = _texture(rng, shape, scales=(0.7, 2.0, 6.0))
    grass = np.array([0.30, 0.42, 0.20], np.float32)
    soil = np.array([0.48, 0.42, 0.32], np.float32)
    mix = np.clip(0.5 + 0.35 * _texture(rng, shape, scales=(6.0, 15.0)), 0, 1)[..., None]
    albedo = (mix * grass + (1 - mix) * soil) * (1 + 0.18 * ground_tex[..., None])
    height = terrain.copy()
    facade = np.zeros(shape + (3,), np.float32)

    # roads on a grid of blocks of 2 x 2 lots
    block = 2 * style.lot + style.road
    rx = np.mod(X + extent, block) < style.road
    ry = np.mod(Y + extent, block) < style.road
    road = rx | ry
    asphalt = np.array([0.28, 0.28, 0.30], np.float32) * (1 + 0.08 * ground_tex[..., None])
    albedo = np.where(road[..., None], asphalt, albedo)
    lane = road & ((np.abs(np.mod(X + extent, block) - style.road / 2) < 0.2) & ry
                   | (np.abs(np.mod(Y + extent, block) - style.road / 2) < 0.2) & rx)
    albedo = np.where(lane[..., None], np.float32(0.75), albedo)

    # one building per lot, on flattened ground
    occupied = road.copy()
    centers = np.arange(-extent / 2, extent / 2, block)
    for bx in centers:
        for by in centers:
            for i in range(2):
                for j in range(2):
                    cx = bx + style.road + (i + 0.5) * style.lot
                    cy = by + style.road + (j + 0.5) * style.lot
                    if abs(cx) > extent / 2 or abs(cy) > extent / 2 or rng.random() > style.p_building:
                        continue
                    sel = (np.abs(X - cx) < style.lot) & (np.abs(Y - cy) < style.lot)
                    body, roof = _building(rng, X[sel], Y[sel], cx, cy, style.lot, style)
                    lot_mask = np.zeros(shape, bool)
                    lot_mask[sel] = body
                    lot_mask &= ~occupied
                    if not lot_mask.any():
                        continue
                    base = float(np.min(terrain[lot_mask]))
                    full_roof = np.zeros(shape)
                    full_roof[sel] = roof
                    height = np.where(lot_mask, base + full_roof, height)
                    cls[lot_mask] = CLS_BUILDING
                    colour = ROOF_COLOURS[rng.integers(len(ROOF_COLOURS))]
                    tex = 1 + 0.10 * ground_tex[lot_mask][:, None]
                    albedo[lot_mask] = colour * tex
                    facade[lot_mask] = FACADE_COLOURS[rng.integers(len(FACADE_COLOURS))]
                    occupied |= ndimage.binary_dilation(lot_mask, iterations=2)

    if style.water:
        wx, wy = rng.uniform(-0.25, 0.25, 2) * extent
        rr = np.hypot((X - wx) / rng.uniform(6, 10), (Y - wy) / rng.uniform(5, 9))
        pond = (rr < 1.0 + 0.15 * _smooth_noise(rng, shape, 3.0 / cell)) & ~occupied
        if pond.any():
            level = float(np.min(terrain[pond])) - 0.3
            height[pond] = level
            terrain[pond] = level
            cls[pond] = CLS_WATER
            albedo[pond] = np.array([0.10, 0.16, 0.22], np.float32) * (1 + 0.05 * ground_tex[pond][:, None])
            occupied |= ndimage.binary_dilation(pond, iterations=3)

    # trees: irregular canopies on free ground
    free_area = np.count_nonzero(~occupied) * cell * cell
    n_trees = rng.poisson(style.tree_density * free_area / 100.0)
    canopy = np.zeros(shape)
    for _ in range(n_trees):
        tx, ty = rng.uniform(-extent / 2, extent / 2, 2)
        r0 = rng.uniform(2.0, 4.5)
        col, row = int((tx + extent / 2) / cell), int((extent / 2 - ty) / cell)
        if not (0 <= row < n and 0 <= col < n) or occupied[row, col]:
            continue
        sel = (np.abs(X - tx) < 2 * r0) & (np.abs(Y - ty) < 2 * r0)
        ang = np.arctan2(Y[sel] - ty, X[sel] - tx)
        lobes = 1 + 0.25 * np.sin(3 * ang + rng.uniform(0, 6.3)) + 0.15 * np.sin(5 * ang + rng.uniform(0, 6.3))
        d = np.hypot(X[sel] - tx, Y[sel] - ty) / (r0 * lobes)
        crown = rng.uniform(5.0, 14.0) * np.sqrt(np.clip(1 - d ** 2, 0, None))
        vals = np.where(occupied[sel], 0.0, crown)
        canopy[sel] = np.maximum(canopy[sel], vals)
    tree = canopy > 1.0
    leaf_tex = 1 + 0.25 * _texture(rng, shape, scales=(0.6, 1.5))
    height = np.where(tree, np.maximum(height, terrain + canopy + 0.3 * leaf_tex), height)
    cls[tree] = CLS_TREE
    albedo[tree] = np.float32(0.5) * leaf_tex[tree][:, None]  # modulated; tinted per view
    if style.overhang_trees > 0 or style.masts > 0 or style.chimneys > 0:
        _add_layering(style, X, Y, terrain, height, cls, albedo, facade, occupied, leaf_tex,
                      cell, rng)
    return World(height=height, terrain=terrain, cls=cls, albedo=np.clip(albedo, 0, 1).astype(np.float32),
                 facade=facade, cell=cell, origin=(E0, N0))


MAST_ALBEDO = np.array([0.62, 0.62, 0.64], np.float32)
MAX_TREE = 20.0  # metres above the ground


def _add_layering(style: Style, X, Y, terrain, height, cls, albedo, facade, occupied, leaf_tex,
                  cell: float, rng: np.random.Generator) -> None:
    """In place: the configurations where height layers mix in one pixel's footprint --
    chimneys on roofs, free-standing masts, and trees at buildings' walls whose crowns overhang
    the roof (a canopy above a roof above the ground within a few metres)."""
    labels, n_buildings = ndimage.label(cls == CLS_BUILDING)
    boxes = ndimage.find_objects(labels)
    rel = height - terrain
    for lab, box in enumerate(boxes, start=1):  # chimneys: 2-3 cells square, 1.5-4 m above
        if style.chimneys <= 0 or rng.random() >= style.chimneys:
            continue
        inner = ndimage.binary_erosion(labels[box] == lab, iterations=3)
        cand = np.argwhere(inner)
        if not len(cand):
            continue
        r, c = cand[rng.integers(len(cand))] + [box[0].start, box[1].start]
        w = int(rng.integers(2, 4))
        sl = (slice(r, r + w), slice(c, c + w))
        top = float(np.max(height[sl])) + rng.uniform(1.5, 4.0)
        on = labels[sl] == lab
        height[sl] = np.where(on, top, height[sl])
        albedo[sl] = np.where(on[..., None], facade[sl] * np.float32(0.8), albedo[sl])
    free_area = np.count_nonzero(~occupied) * cell * cell
    n = X.shape[0]
    for _ in range(rng.poisson(style.masts * free_area / 10_000.0)):  # masts: 12-25 m
        r, c = (int(v) for v in rng.integers(0, n, 2))
        w = int(rng.integers(2, 4))
        sl = (slice(r, r + w), slice(c, c + w))
        if occupied[sl].any() or cls[sl].max() != CLS_GROUND:
            continue
        height[sl] = float(np.max(terrain[sl])) + rng.uniform(12.0, 25.0)
        cls[sl] = CLS_BUILDING
        albedo[sl] = MAST_ALBEDO
        facade[sl] = MAST_ALBEDO
        occupied[sl] = True
    if style.overhang_trees <= 0:
        return
    ring_all = ndimage.binary_dilation(labels > 0, iterations=4) & (labels == 0)
    near_lab = ndimage.grey_dilation(labels, size=(9, 9))  # the building a ring cell belongs to
    for lab, box in enumerate(boxes, start=1):  # crowns 1.5-4 m above the roof, r 2.5-4.5 m
        k = rng.poisson(style.overhang_trees)
        if not k:
            continue
        roof = float(np.max(rel[box][labels[box] == lab]))
        grown = tuple(slice(max(b.start - 6, 0), b.stop + 6) for b in box)
        cand = np.argwhere(ring_all[grown] & (near_lab[grown] == lab))
        if not len(cand):
            continue
        for _ in range(k):
            r, c = cand[rng.integers(len(cand))] + [grown[0].start, grown[1].start]
            tx, ty, r0 = X[r, c], Y[r, c], rng.uniform(2.5, 4.5)
            top = min(roof + rng.uniform(1.5, 4.0), MAX_TREE)  # below a tower's roof: beside it
            sel = (np.abs(X - tx) < r0) & (np.abs(Y - ty) < r0)
            d = np.hypot(X[sel] - tx, Y[sel] - ty) / r0
            crown = top * np.sqrt(np.clip(1 - d ** 2, 0, None))
            surface = terrain[sel] + crown + 0.3 * leaf_tex[sel]
            wins = (crown > 1.0) & (surface > height[sel])
            idx = tuple(a[wins] for a in np.nonzero(sel))
            height[idx] = surface[wins]
            cls[idx] = CLS_TREE
            albedo[idx] = np.float32(0.5) * leaf_tex[idx][:, None]
            facade[idx] = 0.0  # like every tree cell


STYLES = {
    "SYN_SUBURB": Style(lot=14.0, road=6.0, height_range=(3.5, 8.0), p_building=0.8,
                        tree_density=1.2, slope=(0.01, 0.0), relief=1.0, base_alt=12.0,
                        water=False, roof_mix=(0.35, 0.45, 0.05, 0.15)),
    "SYN_DOWNTOWN": Style(lot=22.0, road=8.0, height_range=(10.0, 28.0), p_building=0.95,
                          tree_density=0.15, slope=(0.0, 0.005), relief=0.5, base_alt=8.0,
                          water=False, roof_mix=(0.35, 0.0, 0.4, 0.25)),
    "SYN_HILLSIDE": Style(lot=16.0, road=5.0, height_range=(3.0, 12.0), p_building=0.6,
                          tree_density=0.8, slope=(0.08, 0.12), relief=2.0, base_alt=35.0,
                          water=True, roof_mix=(0.3, 0.4, 0.2, 0.1)),
    # Appended last: the generator seeds each AOI by its index, so the others stay as they were.
    "SYN_LAYERED": Style(lot=15.0, road=6.0, height_range=(5.0, 16.0), p_building=0.85,
                         tree_density=0.4, slope=(0.0, 0.01), relief=0.6, base_alt=18.0,
                         water=False, roof_mix=(0.55, 0.05, 0.1, 0.3), l_shape=0.9,
                         overhang_trees=1.5, masts=6.0, chimneys=0.6),
}
