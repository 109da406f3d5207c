"""The few-view protocol (``bench run --views N``, docs/stereo.md): a job that trains on N of
its AOI's training views, chosen to spread their ray directions
(:func:`methods.view_geometry.spread_views`: the view nearest nadir, then farthest-point; no
random draw, so every seed and every method gets the same N). The test views stay. N is in the
run hash and the record (``views``); the record also names the chosen views
(``train_views``)."""
from __future__ import annotations

import dataclasses

from bench.errors import JobError


def subset_scene(scene, n: int):
    """``scene`` with only ``n`` of its training views (all of them for ``n`` 0)."""
    if not n:
        return scene
    from methods.view_geometry import spread_views

    train = scene.train_views
    if n > len(train):
        raise JobError(f"--views {n}: AOI {scene.name} has {len(train)} training view(s)")
    keep = {v.name for v in spread_views(train, n)}
    views = tuple(v for v in scene.views if v.split != "train" or v.name in keep)
    return dataclasses.replace(scene, views=views)


def check_views(n: int) -> int:
    """``--views`` as given: 0 (every training view) or a count >= 1."""
    if n < 0:
        raise JobError(f"--views {n}: must be >= 1 (or 0 for every training view)")
    return int(n)
