"""RPC evaluation through GDAL: coefficient order, pixel convention, RPC-to-affine fit."""
import numpy as np
import pytest

from bench import rpc as rpcmod


def hand_rpc00b(L, P, H):
    """The 20 RPC00B terms, written out by hand in the standard order."""
    return [1, L, P, H, L * P, L * H, P * H, L * L, P * P, H * H, P * L * H, L ** 3, L * P * P,
            L * H * H, L * L * P, P ** 3, P * H * H, L * L * H, P * P * H, H ** 3]


def make_rpc_dict(col_num=None, row_num=None, quad=0.0):
    z = [0.0] * 20
    cn = list(col_num) if col_num is not None else z.copy()
    rn = list(row_num) if row_num is not None else z.copy()
    if col_num is None:
        cn[1], cn[3], cn[7] = 1.0, 0.25, quad
    if row_num is None:
        rn[2], rn[3] = -1.0, 0.1
    den = [1.0] + [0.0] * 19
    return {"row_offset": 200.0, "col_offset": 210.0, "lat_offset": 30.3, "lon_offset": -81.6,
            "alt_offset": 20.0, "row_scale": 200.0, "col_scale": 210.0, "lat_scale": 0.001,
            "lon_scale": 0.0011, "alt_scale": 40.0, "row_num": rn, "row_den": den,
            "col_num": cn, "col_den": list(den)}


def test_rpc00b_term_order_matches_hand_computation():
    rng = np.random.default_rng(3)
    num = rng.uniform(-0.05, 0.05, 20)
    num[1] = 1.0  # keep it well conditioned
    den = np.r_[1.0, rng.uniform(-0.01, 0.01, 19)]
    d = make_rpc_dict(col_num=num)
    d["col_den"] = den.tolist()
    rpc = rpcmod.rpc_from_dict(d)
    lon, lat, h = -81.6004, 30.3007, 35.0
    L = (lon - d["lon_offset"]) / d["lon_scale"]
    P = (lat - d["lat_offset"]) / d["lat_scale"]
    H = (h - d["alt_offset"]) / d["alt_scale"]
    t = np.array(hand_rpc00b(L, P, H))
    col_rpc = d["col_offset"] + d["col_scale"] * (num @ t) / (den @ t)
    x, _ = rpcmod.project(rpc, lon, lat, h)
    # GDAL / our continuous pixel coordinate = RPC's integer-centre coordinate + 0.5
    assert float(x) == pytest.approx(col_rpc + 0.5, abs=1e-6)


def test_localize_inverts_project():
    rpc = rpcmod.rpc_from_dict(make_rpc_dict(quad=0.02))
    rng = np.random.default_rng(0)
    x, y, h = rng.uniform(0, 400, 500), rng.uniform(0, 400, 500), rng.uniform(-10, 60, 500)
    lon, lat = rpcmod.localize(rpc, x, y, h)
    x2, y2 = rpcmod.project(rpc, lon, lat, h)
    assert np.abs(x2 - x).max() < 1e-5 and np.abs(y2 - y).max() < 1e-5


def test_rpc_dict_round_trip_and_errors():
    d = make_rpc_dict()
    assert rpcmod.rpc_to_dict(rpcmod.rpc_from_dict(d)) == d
    bad = dict(d)
    del bad["row_num"]
    with pytest.raises(rpcmod.RPCError, match="row_num"):
        rpcmod.rpc_from_dict(bad)
    bad = dict(d, col_den=[1.0] * 19)
    with pytest.raises(rpcmod.RPCError, match="20 terms"):
        rpcmod.rpc_from_dict(bad)


def _fit(quad):
    cam = rpcmod.CameraGeometry(rpcmod.rpc_from_dict(make_rpc_dict(quad=quad)), 420, 400, -10.0, 50.0)
    crs = rpcmod.utm_crs_for(-81.6, 30.3)
    frame = rpcmod.scene_frame([cam], crs)
    return rpcmod.fit_affine(cam, crs, frame), frame


def test_affine_fit_exact_for_near_affine_rpc_and_third_row():
    fit, frame = _fit(0.0)
    assert fit.max_px < 0.01  # only the UTM curvature over ~100 m
    # third row of A is (0, 0, s): altitude in metres
    np.testing.assert_allclose(fit.camera.A[2], [0, 0, frame.scale], atol=1e-6)
    assert abs(fit.camera.b[2]) < 1e-6


def test_affine_fit_residual_on_nonlinear_rpc():
    mild, _ = _fit(0.002)
    strong, _ = _fit(0.05)
    # a quadratic col term of q * L^2 bends columns by up to q * col_scale px over the image
    assert 0.05 < mild.max_px < 0.5
    assert strong.max_px > 0.5
    assert strong.rms_px < strong.max_px


def test_scene_frame_centre_and_scale():
    cam = rpcmod.CameraGeometry(rpcmod.rpc_from_dict(make_rpc_dict()), 420, 400, -10.0, 50.0)
    crs = rpcmod.utm_crs_for(-81.6, 30.3)
    frame = rpcmod.scene_frame([cam], crs)
    ground = rpcmod.corner_vertices(cam, crs, [0.0])
    np.testing.assert_allclose(frame.center[:2], ground[:, :2].mean(0))
    assert frame.center[2] == 0.0
    verts = rpcmod.corner_vertices(cam, crs, [-10.0, 50.0])
    assert frame.scale == pytest.approx(np.linalg.norm(verts - frame.center, axis=1).max())
    assert str(crs) == "EPSG:32617"


def test_sun_direction():
    d = rpcmod.sun_direction(90.0, 0.0)
    np.testing.assert_allclose(d, [0, 0, 1], atol=1e-12)
    d = rpcmod.sun_direction(30.0, 90.0)  # east, 30 degrees up
    np.testing.assert_allclose(d, [np.cos(np.radians(30)), 0, 0.5], atol=1e-12)
