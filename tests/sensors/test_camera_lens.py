"""Sensors projecting into a camera 0 with Brown-Conrady distortion (`Frame.distortion`): each return
lands on the pixel whose (undistorted) ray sees the same surface point, so reprojection stays exact."""

from __future__ import annotations

import numpy as np
import pytest

import sensors
from scenes import distortion as lens
from scenes.raycast import TrimeshRayCaster
from scenes.scene import Camera, Material, Scene, Shape

W, H = 120, 90
DIST = (-0.3, 0.1, 0.002, -0.001, -0.02)  # strong barrel: ~10 px at the image corners


def _scene(distortion) -> Scene:
    """A wall 2.2 m ahead, tilted 35 deg about the vertical (depth varies across the image), and a box."""
    T_wc = np.eye(4)
    T_wc[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera looks along +x
    t = np.radians(35.0)
    n = np.array([-np.cos(t), np.sin(t), 0.0])
    x = np.cross([0.0, 0.0, 1.0], n)
    x /= np.linalg.norm(x)
    wall = np.eye(4)
    wall[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    wall[:3, 3] = (2.2, 0.0, 0.0)
    box = np.eye(4)
    box[:3, 3] = (1.6, 0.25, 0.1)
    matte = Material("m", (0.6, 0.6, 0.6), 0.7, roughness=0.9)
    K = np.array([[100.0, 0.0, 60.7], [0.0, 99.0, 44.6], [0.0, 0.0, 1.0]])
    return Scene("lens", 0, [Shape("rectangle", wall, (8.0, 8.0, 0.0), matte, 1, 2),
                             Shape("box", box, (0.3, 0.3, 0.3), matte, 2, 9)], [],
                 [Camera("rgb", K, T_wc, W, H, distortion=tuple(distortion))])


@pytest.fixture(scope="module")
def lensed():
    sc = _scene(DIST)
    sc.cameras[0].validate()
    return TrimeshRayCaster(sc).frame(0)


SENSORS = {
    "lidar_vlp16": dict(range_noise_m=0.0, detect_softness=0.0, azimuth_phase_random=False),
    # a ToF 4 cm beside camera 0 (its own rays, then a z-buffer into camera 0), noise off
    "tof_ds77c": dict(offset_m=(0.04, 0.0, 0.0), use_rig=False, sigma0_m=0.0, amplitude_noise_rel=0.0,
                      mixed_pixels=False, multipath_bias_m=0.0),
}


@pytest.mark.parametrize("name", sorted(SENSORS))
def test_returns_land_on_the_pixel_that_sees_them_in_a_distorted_camera0(lensed, name):
    f = lensed
    assert f.distortion == DIST
    raw = sensors.get(name, **SENSORS[name])(f, np.random.default_rng(0))
    got = raw.depth > 0
    # away from the box's silhouette (where a shifted sensor sees around it)
    inner = got & (f.instance == 1)
    inner[1:-1, 1:-1] &= (f.instance[:-2, 1:-1] == 1) & (f.instance[2:, 1:-1] == 1) \
        & (f.instance[1:-1, :-2] == 1) & (f.instance[1:-1, 2:] == 1)
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    assert inner.sum() > 100
    # a return lies somewhere inside its pixel, whose centre ray is exact: on the tilted wall its depth
    # may differ from the pixel's by up to the local depth step to a neighbour; a pinhole projection
    # puts returns up to ~10 px away
    d = f.depth.astype(np.float64)
    step = np.zeros_like(d)
    step[1:-1, 1:-1] = np.max([np.abs(d[1:-1, 1:-1] - d[1:-1, :-2]), np.abs(d[1:-1, 1:-1] - d[1:-1, 2:]),
                               np.abs(d[1:-1, 1:-1] - d[:-2, 1:-1]), np.abs(d[1:-1, 1:-1] - d[2:, 1:-1])], axis=0)
    tol = step + 1e-4
    err = np.abs(raw.depth - d)
    assert (err[inner] <= tol[inner]).all(), float((err[inner] - tol[inner]).max())
    # the same returns projected as if camera 0 were a pinhole land elsewhere
    f.distortion = ()
    try:
        pin = sensors.get(name, **SENSORS[name])(f, np.random.default_rng(0))
    finally:
        f.distortion = DIST
    both = (pin.depth > 0) & inner
    off = np.abs(pin.depth - d)[both] > tol[both]  # beyond the neighbouring pixels' depths
    assert off.mean() > 0.05, off.mean()  # the LiDAR rings sit near the centre band, the ToF fills the image


def test_lidar_points_project_through_the_lens_onto_their_pixel(lensed):
    """The LiDAR's camera-frame points (extras) and the pixel each was kept at agree with
    scenes.distortion.project: the z-buffer used the distorted projection."""
    raw = sensors.get("lidar_vlp16", **SENSORS["lidar_vlp16"])(lensed, np.random.default_rng(0))
    pix = raw.extras["pixel"]
    kept = pix >= 0
    uv, z = lens.project(raw.extras["points"][kept].astype(np.float64), lensed.K, DIST)
    expect = np.floor(uv[:, 1]).astype(np.int64) * W + np.floor(uv[:, 0]).astype(np.int64)
    # float32 points: a return within 1e-4 px of a pixel border may fall either side
    frac = np.minimum(np.abs(uv - np.round(uv)), 1.0).min(axis=1)
    sure = frac > 1e-3
    assert sure.sum() > 50
    np.testing.assert_array_equal(pix[kept][sure], expect[sure])
    np.testing.assert_allclose(raw.depth.ravel()[pix[kept]], z.astype(np.float32), rtol=1e-6)
