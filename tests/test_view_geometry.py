"""methods/view_geometry.py: ray directions, convergence angles and the farthest-point choice of
N views (the few-view protocol's)."""
import json

import numpy as np
import pytest

from bench.dataset import read_aoi
from methods.scene import AffineCamera
from methods.view_geometry import (angle_deg, convergence_angles, off_nadir_deg, spread_views,
                                   view_direction, widest_convergence_deg)

AOI = "SYN_SUBURB"


class _View:
    def __init__(self, name, off_nadir, azimuth):
        """A view looking ``off_nadir`` degrees from the vertical toward ``azimuth``: its
        camera's null direction (the ray) is d, with two rows orthogonal to it."""
        th, ph = np.radians([off_nadir, azimuth])
        d = np.array([np.sin(th) * np.sin(ph), np.sin(th) * np.cos(ph), np.cos(th)])
        a = np.cross(d, [0.0, 1.0, 0.0] if abs(d[1]) < 0.9 else [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        self.name = name
        self.camera = AffineCamera(A=np.stack([a, b, [0, 0, 100.0]]), b=np.zeros(3), width=8,
                                   height=8)
        self.direction = d


def test_view_direction_of_a_synthetic_view(tiny_root):
    """The affine camera's ray direction has the generator's off-nadir angle."""
    scene = read_aoi(tiny_root, AOI)
    for v in scene.views:
        meta = json.loads((tiny_root / "rpcs" / AOI / f"{v.name}.json").read_text())
        assert off_nadir_deg(v.camera) == pytest.approx(meta["synthetic"]["off_nadir_deg"],
                                                        abs=0.5)
        assert view_direction(v.camera)[2] > 0  # pointing up


def test_convergence_of_planted_directions():
    views = [_View("a", 0.0, 0.0), _View("b", 10.0, 90.0), _View("c", 10.0, 270.0)]
    for v in views:
        assert np.allclose(view_direction(v.camera), v.direction)
    angles = convergence_angles(views)
    assert list(angles) == [("a", "b"), ("a", "c"), ("b", "c")]
    assert angles[("a", "b")] == pytest.approx(10.0)
    assert angles[("b", "c")] == pytest.approx(20.0)
    assert widest_convergence_deg(views) == pytest.approx(20.0)
    assert widest_convergence_deg(views[:1]) == 0.0
    assert angle_deg(views[1].direction, -views[1].direction) < 1e-5  # a ray has no sign


def test_spread_views_picks_a_tri_stereo_out_of_a_near_nadir_crowd():
    """Seven views within 3 degrees of nadir, one fore and one aft at 12 degrees: three spread
    views are the most nadir one, the fore and the aft (the first three would converge by 4
    degrees at most)."""
    crowd = [_View(f"c{k}", 1.0 + 0.3 * k, 50.0 * k) for k in range(7)]
    views = crowd[:3] + [_View("fore", 12.0, 0.0)] + crowd[3:] + [_View("aft", 12.0, 180.0)]
    got = spread_views(views, 3)
    assert [v.name for v in got] == ["c0", "fore", "aft"]  # in the input order
    assert widest_convergence_deg(got) == pytest.approx(24.0, abs=0.5)
    assert widest_convergence_deg(views[:3]) < 4.0
    assert spread_views(views, 3) == got  # deterministic
    assert spread_views(views, len(views)) == views
    with pytest.raises(ValueError, match="cannot choose 10 of 9"):
        spread_views(views, 10)


def test_spread_views_is_greedy_farthest_point(tiny_root):
    """On a built-in AOI: the first choice is the most nadir view, and each further one has
    the largest smallest angle to the ones before it (recomputed here by brute force)."""
    views = read_aoi(tiny_root, AOI).train_views
    dirs = {v.name: view_direction(v.camera) for v in views}
    for n in range(1, len(views) + 1):
        got = {v.name for v in spread_views(views, n)}
        assert len(got) == n
    order = []
    for n in range(1, len(views) + 1):  # the choice of n holds the choice of n - 1
        new = {v.name for v in spread_views(views, n)} - set(order)
        assert len(new) == 1
        order.append(new.pop())
    by_name = {v.name: v for v in views}
    assert order[0] == min(dirs, key=lambda k: off_nadir_deg(by_name[k].camera))
    for i in range(1, len(order)):
        def gap(k):
            return min(angle_deg(dirs[k], dirs[c]) for c in order[:i])
        assert gap(order[i]) == pytest.approx(max(gap(k) for k in dirs if k not in order[:i]))
