"""The geometry of a set of views that several parts of the suite read from their affine
cameras: each view's ray direction, the convergence angle of two views, the widest convergence
of a set, and a deterministic choice of N views that spreads their directions.

Users: the stereo pairs of ``cars`` (:mod:`methods.cars.pipeline`), the few-view guard
(:mod:`bench.few_views`) and the few-view protocol (``bench run --views N``,
:mod:`bench.view_subset`). A leaf: it imports numpy and nothing of this project.
"""
from __future__ import annotations

import itertools

import numpy as np


def view_direction(camera) -> np.ndarray:
    """Unit direction of a view's rays in world axes (E, N, Up), pointing up: the direction
    along which the affine camera's (u, v) stay constant (``camera.A``'s first two rows)."""
    A = np.asarray(camera.A, dtype=np.float64)
    d = np.cross(A[0], A[1])
    d = d / np.linalg.norm(d)
    return -d if d[2] < 0 else d


def angle_deg(d1: np.ndarray, d2: np.ndarray) -> float:
    """The angle between two unit ray directions, degrees (a ray has no sign)."""
    cos = float(np.clip(abs(np.dot(d1, d2)), -1.0, 1.0))
    return float(np.degrees(np.arccos(cos)))


def off_nadir_deg(camera) -> float:
    """The angle between a view's rays and the vertical, degrees."""
    return angle_deg(view_direction(camera), np.array([0.0, 0.0, 1.0]))


def convergence_angles(views) -> dict[tuple[str, str], float]:
    """The angle between the rays of every two views (by name, in name order), degrees."""
    dirs = {v.name: view_direction(v.camera) for v in views}
    return {(a, b): angle_deg(dirs[a], dirs[b])
            for a, b in itertools.combinations(sorted(dirs), 2)}


def widest_convergence_deg(views) -> float:
    """The largest convergence angle of any two of ``views``, degrees (0 for fewer than two)."""
    return max(convergence_angles(views).values(), default=0.0)


def spread_views(views, n: int) -> list:
    """``n`` of ``views`` chosen to spread their ray directions (farthest-point sampling):
    the view nearest nadir first, then each time the view whose smallest angle to the views
    chosen so far is largest; ties by name. Deterministic (no random draw); returns the chosen
    views in the order of ``views``."""
    views = list(views)
    if not 1 <= n <= len(views):
        raise ValueError(f"cannot choose {n} of {len(views)} views")
    dirs = {v.name: view_direction(v.camera) for v in views}
    up = np.array([0.0, 0.0, 1.0])
    names = sorted(dirs)
    chosen = [min(names, key=lambda k: (angle_deg(dirs[k], up), k))]
    while len(chosen) < n:
        best, best_angle = None, -1.0
        for k in names:  # in name order: the first of equal angles wins
            if k in chosen:
                continue
            nearest = min(angle_deg(dirs[k], dirs[c]) for c in chosen)
            if nearest > best_angle:
                best, best_angle = k, nearest
        chosen.append(best)
    keep = set(chosen)
    return [v for v in views if v.name in keep]
