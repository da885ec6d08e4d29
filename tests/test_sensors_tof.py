"""ToF and Mixed models on exact analytic geometry (no renderer)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from analytic_raycaster import Box, Plane, look_at, make_frame, make_K, warehouse_scene

import sensors
from sensors.tof import ToFParams, simulate_tof


def _interior(mask: np.ndarray, px: int = 3) -> np.ndarray:
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)


@pytest.fixture(scope="module")
def warehouse():
    objs, K, T = warehouse_scene(320, 240)
    return make_frame(objs, K, 320, 240, T)


def _plane_frame(dist: float, rho: float, w=160, h=120, fx=140.0):
    """Fronto-parallel plane `dist` metres in front of a camera at the origin looking along +x."""
    objs = [Plane((dist, 0, 0), (-1, 0, 0), nir=rho, instance=1, semantic=1)]
    T = look_at((0, 0, 0), (1, 0, 0))
    return make_frame(objs, make_K(w, h, fx), w, h, T)


def test_black_box_vanishes_and_cardboard_returns_under_ds77c(warehouse):
    f = warehouse
    tof = sensors.get("tof_ds77c")
    raw = tof(f, np.random.default_rng(0))
    black, card = _interior(f.instance == 2), _interior(f.instance == 3)
    # the box tops are 1.5 m from the camera
    assert np.allclose(np.median(f.depth[black]), 1.5, atol=0.01)
    assert np.allclose(np.median(f.depth[card]), 1.5, atol=0.01)
    assert black.sum() > 1000 and card.sum() > 1000
    assert (raw.depth[black] == 0).mean() >= 0.95
    assert (raw.depth[card] > 0).mean() >= 0.95
    assert raw.depth.dtype == np.float32 and raw.depth.shape == f.depth.shape
    assert raw.extras["amplitude"].shape == f.depth.shape
    np.testing.assert_array_equal(raw.extras["valid"], raw.depth > 0)
    # returned cardboard depths are close to the truth
    v = card & (raw.depth > 0)
    assert np.abs(raw.depth[v] - f.depth[v]).mean() < 0.01


def test_black_box_vanishes_on_reprojection_path(warehouse):
    """Same scene through the cast-and-reproject path (ToF on its own native grid with a baseline)."""
    f = warehouse
    raw = sensors.get("tof_ds77c", grid="native", width=200, height=150, offset_m=(0.03, 0.0, 0.0))(
        f, np.random.default_rng(1))
    black, card = _interior(f.instance == 2, 5), _interior(f.instance == 3, 5)
    assert (raw.depth[black] == 0).mean() >= 0.95
    got = raw.depth[card] > 0
    # 200x150 over a 70x50 deg FOV is coarser than the 320x240 camera: sparse but regular coverage
    assert 0.2 < got.mean() < 0.9
    v = card & (raw.depth > 0)
    assert np.abs(raw.depth[v] - f.depth[v]).mean() < 0.01


@pytest.mark.parametrize("dist,rho", [(1.0, 0.8), (2.0, 0.8), (3.0, 0.8), (2.0, 0.4), (2.0, 0.2)])
def test_range_noise_follows_the_amplitude_law(dist, rho):
    p = ToFParams(amplitude_noise_rel=0.0, mixed_pixels=False, multipath_bias_m=0.0, amplitude_min=1e-4)
    f = _plane_frame(dist, rho)
    raw = simulate_tof(f, p, np.random.default_rng(2))
    x = (np.arange(f.width) + 0.5 - f.K[0, 2]) / f.K[0, 0]
    y = (np.arange(f.height) + 0.5 - f.K[1, 2]) / f.K[1, 1]
    norm = np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1)
    A = rho * (1 / norm) ** (p.falloff_exponent + 1) / (f.depth * norm) ** 2  # cos(theta) = cos(alpha) here
    sigma = p.sigma0_m * p.amplitude_ref / A
    r = (raw.depth - f.depth) * norm / sigma
    assert np.all(raw.depth > 0)
    assert abs(r.std() - 1) < 0.03 and abs(r.mean()) < 0.03


def test_noise_grows_with_distance_and_falling_reflectance():
    p = ToFParams(amplitude_noise_rel=0.0, mixed_pixels=False, multipath_bias_m=0.0, amplitude_min=1e-4)

    def spread(dist, rho):
        f = _plane_frame(dist, rho)
        c = (slice(50, 70), slice(70, 90))
        return float((simulate_tof(f, p, np.random.default_rng(3)).depth - f.depth)[c].std())

    by_dist = [spread(d, 0.8) for d in (1.0, 2.0, 3.0)]
    by_rho = [spread(2.0, r) for r in (0.8, 0.4, 0.2)]
    assert by_dist[0] < by_dist[1] < by_dist[2]
    assert by_rho[0] < by_rho[1] < by_rho[2]
    # sigma ~ R^2 / rho: tripling the distance is ~9x, a quarter of the reflectance ~4x
    assert 7 < by_dist[2] / by_dist[0] < 11
    assert 3.3 < by_rho[2] / by_rho[0] < 4.8


def _edge_scene(w=200, h=150):
    objs = [Plane((4.0, 0, 0), (-1, 0, 0), nir=0.9, instance=1, semantic=1),
            Box((2.0, 0.0, 0.0), (0.2, 0.8, 0.6), nir=0.8, instance=2, semantic=2)]
    return make_frame(objs, make_K(w, h, 160.0), w, h, look_at((0, 0, 0), (1, 0, 0)))


def _discontinuity(depth: np.ndarray, rel: float = 0.05) -> np.ndarray:
    d = np.pad(depth, 1, mode="edge")
    c = d[1:-1, 1:-1]
    jump = np.zeros_like(c)
    for nb in (d[1:-1, 2:], d[1:-1, :-2], d[2:, 1:-1], d[:-2, 1:-1]):
        jump = np.maximum(jump, np.abs(nb - c) / np.minimum(nb, c))
    return jump > rel


def test_flying_pixels_only_at_discontinuities():
    f = _edge_scene()
    p = ToFParams(multipath_bias_m=0.0, exposure=4.0)
    raw = simulate_tof(f, p, np.random.default_rng(4))
    v = raw.depth > 0
    err = np.abs(raw.depth - f.depth)
    flying = v & (err > 0.05)  # >> the few-mm noise of these bright surfaces
    assert flying.sum() > 20  # a 0.8 x 0.6 box edge has hundreds of edge pixels; many are mixed
    assert not (flying & ~_discontinuity(f.depth)).any()
    # mixed values lie between the two surfaces
    assert np.all((raw.depth[flying] > 2.0 - 0.05) & (raw.depth[flying] < 4.0 + 0.05))
    assert not (raw.extras["mixed"] & ~_discontinuity(f.depth)).any()
    # without mixed pixels there are none
    raw0 = simulate_tof(f, ToFParams(multipath_bias_m=0.0, exposure=4.0, mixed_pixels=False),
                        np.random.default_rng(4))
    assert not ((raw0.depth > 0) & (np.abs(raw0.depth - f.depth) > 0.05)).any()


def test_edge_filter_removes_large_jumps():
    f = _edge_scene()
    raw = simulate_tof(f, ToFParams(multipath_bias_m=0.0, exposure=4.0, edge_filter_m=0.8), np.random.default_rng(4))
    disc = _discontinuity(f.depth)
    assert (raw.depth[disc] == 0).mean() > 0.9
    assert (raw.depth[~disc & (f.depth > 0)] > 0).mean() > 0.99


def test_saturation_and_range_limits():
    near = _plane_frame(0.3, 0.9)
    d = sensors.get("tof_ds77c")(near, np.random.default_rng(0)).depth
    assert (d[40:80, 60:100] == 0).all()  # saturated on axis: A = 0.9 / 0.3^2 = 10 > 8
    assert (d[:3, :3] > 0).all()  # the corners, 35 deg off axis: A = 10 cos^3 = 5.5 < 8
    far = _plane_frame(6.0, 0.9)
    strong = sensors.get("tof_ds77c", exposure=100.0, amplitude_max=1e6)
    assert (strong(far, np.random.default_rng(0)).depth == 0).all()  # beyond range_max_m = 5
    mid = _plane_frame(4.0, 0.9)
    assert (strong(mid, np.random.default_rng(0)).depth > 0).mean() > 0.99


def test_multipath_bias_in_concave_corner_only():
    """Floor meeting a wall: the range is lengthened near the corner and not on open planes."""
    objs = [Plane((3.0, 0, 0), (-1, 0, 0), nir=0.9, instance=1, semantic=1),
            Plane((0, 0, -1.0), (0, 0, 1), nir=0.9, instance=2, semantic=1)]
    w, h = 200, 150
    f = make_frame(objs, make_K(w, h, 120.0), w, h, look_at((0, 0, 0), (3, 0, -1.0)))
    p = ToFParams(sigma0_m=0.0, amplitude_noise_rel=0.0, mixed_pixels=False, multipath_bias_m=0.05,
                  amplitude_min=0.0)
    raw = simulate_tof(f, p, np.random.default_rng(0))
    bias = np.where(raw.depth > 0, raw.depth - f.depth, 0)
    corner = cv2.dilate((cv2.Canny((f.instance * 100).astype(np.uint8), 50, 150) > 0).astype(np.uint8),
                        np.ones((3, 3), np.uint8)).astype(bool)
    far = ~cv2.dilate(corner.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool) & (f.depth > 0)
    assert bias[corner].mean() > 0.005
    assert np.abs(bias[far]).max() < 1e-4
    assert bias.min() > -1e-4


def test_mixed_pattern_density_and_absorption(warehouse):
    f = warehouse
    raw = sensors.get("mixed_ds77c")(f, np.random.default_rng(5))
    assert abs(float(raw.extras["tof_pixel_ratio"]) - 0.2) < 0.01
    bright = _interior(f.instance == 3, 6) | _interior(f.instance == 4, 6)
    assert 0.15 < (raw.depth[bright] > 0).mean() < 0.25  # resolution sparsity ~20 %
    assert (raw.depth[_interior(f.instance == 2, 6)] == 0).mean() > 0.97  # absorption holes
    v = raw.depth > 0
    assert np.median(np.abs(raw.depth[v] - f.depth[v])) < 0.01


def test_tof_is_deterministic_per_seed(warehouse):
    for name, kw in (("tof_ds77c", {}), ("mixed_ds77c", {}), ("tof_kinect_nfov", {"width": 160, "height": 144})):
        s = sensors.get(name, **kw)
        a, b = s(warehouse, np.random.default_rng(9)), s(warehouse, np.random.default_rng(9))
        np.testing.assert_array_equal(a.depth, b.depth)
        for k in a.extras:
            np.testing.assert_array_equal(a.extras[k], b.extras[k])
        c = s(warehouse, np.random.default_rng(10))
        assert not np.array_equal(a.depth, c.depth)


def test_tof_uses_rig_pose(warehouse):
    """A `frame.rig["tof"]` pose moves the sensor (no fast path) and the geometry stays exact."""
    import dataclasses

    T = warehouse.T_world_cam.copy()
    T[:3, 3] += T[:3, :3] @ np.array([0.05, 0.0, 0.0])
    f = dataclasses.replace(warehouse, rig={"tof": T})
    raw = sensors.get("tof_ds77c")(f, np.random.default_rng(0))
    v = raw.depth > 0
    assert 0.5 < v.mean() < 1.0
    assert np.median(np.abs(raw.depth[v] - f.depth[v])) < 0.01  # floor rho 0.35 at 1.8 m: sigma ~ 5.5 mm
    assert f.raycaster.rays_cast > 0


def test_tof_rejects_chaining_and_missing_raycaster(warehouse):
    import dataclasses

    with pytest.raises(ValueError, match="source sensor"):
        sensors.get("tof_ds77c")(warehouse, np.random.default_rng(0), depth=warehouse.depth)
    f = dataclasses.replace(warehouse, raycaster=None)
    with pytest.raises(ValueError, match="raycaster"):
        sensors.get("mixed_ds77c")(f, np.random.default_rng(0))
