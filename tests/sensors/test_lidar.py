"""LiDAR model: ring geometry, subsets, ranges, radiometry, parallax, azimuth window."""

from __future__ import annotations

import numpy as np
import pytest
from analytic_raycaster import Box, Plane, look_at, make_frame, make_K, street_scene

import sensors
from sensors.lidar import ELEVATION_TABLES, LidarParams, lidar_pose, simulate_lidar


@pytest.fixture(scope="module")
def ground():
    """A camera 1.65 m above an infinite ground plane looking along +x (KITTI-like, small)."""
    objs = [Plane((0, 0, 0), (0, 0, 1), nir=0.3, instance=1, semantic=1)]
    w, h = 304, 88
    K = make_K(w, h, 180.0, 180.0, 152, 37)
    return make_frame(objs, K, w, h, look_at((0, 0, 1.65), (10, 0, 1.65)))


def _elevation_deg(frame, p, raw):
    T_lw = np.linalg.inv(lidar_pose(frame, p))
    pts_w = raw.extras["points"].astype(np.float64) @ frame.T_world_cam[:3, :3].T + frame.T_world_cam[:3, 3]
    pl = pts_w @ T_lw[:3, :3].T + T_lw[:3, 3]
    return np.degrees(np.arctan2(pl[:, 2], np.hypot(pl[:, 0], pl[:, 1]))), pts_w


def test_hdl64e_table():
    t = ELEVATION_TABLES["hdl64e"]
    assert len(t) == 64 and t[0] == pytest.approx(2.0) and t[-1] == pytest.approx(-24.9)
    assert np.all(np.diff(t) < 0)
    up, low = np.diff(t[:32]), np.diff(t[32:])
    assert np.allclose(up, up[0]) and abs(-up[0] - 1 / 3) < 0.02  # ~1/3 deg upper block
    assert np.allclose(low, low[0]) and abs(-low[0] - 0.5) < 0.03  # ~1/2 deg lower block
    assert len(ELEVATION_TABLES["hdl32e"]) == 32 and len(ELEVATION_TABLES["vlp16"]) == 16


@pytest.mark.parametrize("name", ["lidar_hdl64", "lidar_hdl32", "lidar_vlp16"])
def test_every_ground_return_lies_on_a_ring_of_the_table(ground, name):
    s = sensors.get(name)
    raw = s(ground, np.random.default_rng(0))
    assert len(raw.extras["points"]) > 50
    el, pts_w = _elevation_deg(ground, s.params, raw)
    table = s.params.elevations()
    np.testing.assert_allclose(el, table[raw.extras["ring"]], atol=1e-3)
    # returns are on the ground (1 cm range noise)
    assert np.abs(pts_w[:, 2]).max() < 0.1
    # the projected depth holds exactly the on-image, unoccluded returns
    pix = raw.extras["pixel"]
    assert (raw.depth > 0).sum() == (pix >= 0).sum()
    np.testing.assert_allclose(raw.depth.ravel()[pix[pix >= 0]], raw.extras["points"][pix >= 0, 2], rtol=1e-6)
    assert raw.extras["intensity"].min() >= 0 and raw.extras["intensity"].max() <= 1


def _exact(p: LidarParams) -> LidarParams:
    import dataclasses

    return dataclasses.replace(p, range_noise_m=0.0, azimuth_phase_random=False, detect_softness=0.0)


@pytest.mark.parametrize("name,step", [("lidar_hdl64_16", 4), ("lidar_hdl64_4", 16)])
def test_line_subsets_keep_exactly_every_kth_ring(ground, name, step):
    full = simulate_lidar(ground, _exact(sensors.get("lidar_hdl64").params), np.random.default_rng(0))
    sub_p = _exact(sensors.get(name).params)
    assert sub_p.ring_step == step
    sub = simulate_lidar(ground, sub_p, np.random.default_rng(0))
    rings_full = set(full.extras["ring"].tolist())
    assert set(sub.extras["ring"].tolist()) == {r for r in rings_full if r % step == 0}
    # the subset's points are exactly the full sweep's points on those rings
    keep = full.extras["ring"] % step == 0
    np.testing.assert_array_equal(sub.extras["points"], full.extras["points"][keep])
    # with an offset: rings congruent to it
    off = simulate_lidar(ground, _exact(sensors.get(name, ring_offset=1).params), np.random.default_rng(0))
    assert set(off.extras["ring"].tolist()) == {r for r in rings_full if r % step == 1}


def test_random_ring_offset_is_drawn_per_sample(ground):
    s = sensors.get("lidar_hdl64_4", ring_offset=-1)
    offsets = {int(s(ground, np.random.default_rng(k)).extras["ring"][0]) % 16 for k in range(12)}
    assert len(offsets) > 1


def test_max_range_and_reflectance_dropout():
    T = look_at((0, 0, 0), (1, 0, 0))
    w, h = 200, 60
    K = make_K(w, h, 150.0)

    def n_returns(dist, rho, **kw):
        f = make_frame([Plane((dist, 0, 0), (-1, 0, 0), nir=rho)], K, w, h, T)
        s = sensors.get("lidar_hdl64", offset_m=(0.0, 0.0, 0.0), **kw)
        return len(s(f, np.random.default_rng(0)).extras["points"])

    assert n_returns(150.0, 1.0, power_min=0.0) == 0  # beyond 120 m
    assert n_returns(100.0, 1.0, power_min=0.0) > 100
    bright, dark = n_returns(40.0, 0.8), n_returns(40.0, 0.03)
    assert bright > 100 and dark < 0.1 * bright  # rho 0.03 at 40 m: P = 1.9e-5 < power_min 5e-5
    assert n_returns(10.0, 0.03) >= 0.95 * n_returns(10.0, 0.8)  # at 10 m P = 3e-4: detected


def test_parallax_bleed_through_near_occluding_edges():
    """Background returns seen by the offset LiDAR land on foreground pixels of the camera (KITTI
    artefact), and only next to the occluding box's silhouette."""
    import cv2

    objs = [Plane((12.0, 0, 0), (-1, 0, 0), nir=0.6, instance=1, semantic=1),
            Box((5.0, 0.0, 0.0), (0.5, 1.5, 1.2), nir=0.6, instance=2, semantic=2)]
    w, h = 240, 120
    f = make_frame(objs, make_K(w, h, 150.0), w, h, look_at((0, 0, 0), (1, 0, 0)))
    s = sensors.get("lidar_hdl64", offset_m=(0.4, -0.3, -0.3), azimuth_step_deg=0.1)
    raw = s(f, np.random.default_rng(0))
    bleed = (raw.depth > 0) & (raw.depth > f.depth + 1.0)
    assert bleed.sum() > 3
    box = (f.instance == 2).astype(np.uint8)
    edge_band = cv2.dilate(box, np.ones((25, 25), np.uint8)) - cv2.erode(box, np.ones((25, 25), np.uint8))
    assert edge_band[bleed].all()
    assert (f.instance[bleed] == 2).all()


def test_azimuth_window_loses_no_on_image_return():
    objs, K, T = street_scene(304, 88, 180.4)
    f = make_frame(objs, K, 304, 88, T)
    p = _exact(sensors.get("lidar_hdl64").params)
    f.raycaster.rays_cast = 0
    a = simulate_lidar(f, p, np.random.default_rng(0))
    cast_window = f.raycaster.rays_cast
    import dataclasses

    wide = dataclasses.replace(p, window_margin_deg=30.0, window_min_depth_m=0.3)
    f.raycaster.rays_cast = 0
    b = simulate_lidar(f, wide, np.random.default_rng(0))
    np.testing.assert_array_equal(a.depth, b.depth)
    assert cast_window < 0.35 * 64 * 360 / p.azimuth_step_deg  # far less than a full revolution
    assert cast_window < f.raycaster.rays_cast


def test_lidar_density_is_kitti_like():
    """HDL-64E at half KITTI resolution (same FOV): ~4 % of pixels, 16 lines ~1/4 of that."""
    objs, K, T = street_scene(608, 176, 360.75)
    f = make_frame(objs, K, 608, 176, T)
    d64 = sensors.get("lidar_hdl64")(f, np.random.default_rng(0)).density
    d16 = sensors.get("lidar_hdl64_16")(f, np.random.default_rng(0)).density
    # each pixel covers 4 KITTI pixels; the ~0.17 x 0.33-0.5 deg point lattice is coarser than the
    # 0.16 deg pixels, so few points collide and the density is ~4x KITTI's 4.26 %
    assert 0.12 < d64 < 0.20
    assert 0.18 < d16 / d64 < 0.32


def test_lidar_deterministic_and_rejects_chaining(ground):
    s = sensors.get("lidar_hdl64", laser_bias_m=0.05)
    a, b = s(ground, np.random.default_rng(3)), s(ground, np.random.default_rng(3))
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.extras["points"], b.extras["points"])
    assert not np.array_equal(a.depth, s(ground, np.random.default_rng(4)).depth)
    with pytest.raises(ValueError, match="source sensor"):
        s(ground, np.random.default_rng(0), depth=ground.depth)


def test_lidar_uses_rig_pose(ground):
    import dataclasses

    T = lidar_pose(ground, sensors.get("lidar_hdl64").params).copy()
    T[2, 3] += 0.5  # half a metre higher than the default mount
    f = dataclasses.replace(ground, rig={"lidar": T})
    s = sensors.get("lidar_hdl64")
    raw = s(f, np.random.default_rng(0))
    el, pts_w = _elevation_deg(f, s.params, raw)
    np.testing.assert_allclose(el, s.params.elevations()[raw.extras["ring"]], atol=1e-3)
    assert np.abs(pts_w[:, 2]).max() < 0.1
