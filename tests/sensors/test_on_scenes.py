"""Sensors on the project's own scene generators through `scenes.raycast.TrimeshRayCaster` (no
Mitsuba): the rig conventions of `scenes` (rig["tof"] in OpenCV axes, rig["lidar"] in Velodyne
axes) and the warehouse black-package behaviour."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import sensors
from sensors.tof_radiometry import frame_materials

scenes = pytest.importorskip("scenes")
raycast = pytest.importorskip("scenes.raycast")


@pytest.fixture(scope="module")
def warehouse():
    # The camera is pinned 1.8-2.2 m above the support so every package lies beyond ~1.2 m, the
    # range inside which a NIR 0.03 mailer still returns under the DS77C calibration
    # (rho_min = 0.02 R^2); all packages black, a bag share so both boxes and bags are covered.
    sc = scenes.generate("warehouse_black", seed=3, width=320, height=240, camera={"height": [1.8, 2.2]},
                         packages={"black_fraction": 1.0, "bag_fraction": 0.6, "count": [8, 12]})
    return raycast.TrimeshRayCaster(sc).frame(0)


@pytest.fixture(scope="module")
def street():
    sc = scenes.generate("street", seed=0, width=304, height=88)
    return raycast.TrimeshRayCaster(sc).frame(0)


def _interior(mask, px=2):
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)


def test_tof_on_warehouse_black_loses_black_packages_and_keeps_bright_ones(warehouse):
    f = warehouse
    assert "tof" in f.rig  # the generator places the ToF beside the RGB camera: cast + reproject path
    raw = sensors.get("tof_ds77c")(f, np.random.default_rng(0))
    dark = _interior((f.nir_reflectance < 0.04) & (f.depth > 0))
    # metals (the steel frame, NIR 0.3-0.6) return only near the mirror direction with the specular
    # term on (test_tof.test_glossy_plate_returns_at_normal_incidence_only): bright means non-metal here
    metal = frame_materials(f)[1]
    bright = _interior((f.nir_reflectance > 0.5) & (f.depth > 0) & (f.depth < 3.0) & (metal < 0.5))
    assert dark.sum() > 50 and bright.sum() > 500
    assert (raw.depth[dark] == 0).mean() > 0.95
    assert (raw.depth[bright] > 0).mean() > 0.9
    v = bright & (raw.depth > 0)
    # mostly painted guards ~2.3 m away (A ~ 0.1: sigma ~ 7 mm, plus the 1 cm corner multipath bias);
    # 1.06 cm with the specular term off, 1.11 cm with it on
    assert np.median(np.abs(raw.depth[v] - f.depth[v])) < 0.015


def test_lidar_on_street_uses_the_rig_and_hits_ring_elevations(street):
    f = street
    assert "lidar" in f.rig
    s = sensors.get("lidar_hdl64")
    raw = s(f, np.random.default_rng(0))
    pts = raw.extras["points"].astype(np.float64)
    assert len(pts) > 500
    T_lw = np.linalg.inv(f.rig["lidar"])
    pw = pts @ f.T_world_cam[:3, :3].T + f.T_world_cam[:3, 3]
    pl = pw @ T_lw[:3, :3].T + T_lw[:3, 3]
    el = np.degrees(np.arctan2(pl[:, 2], np.hypot(pl[:, 0], pl[:, 1])))
    np.testing.assert_allclose(el, s.params.elevations()[raw.extras["ring"]], atol=1e-3)
    v = raw.depth > 0
    # most projected returns agree with the camera's ground truth (the rest: parallax / edges)
    assert (np.abs(raw.depth[v] - f.depth[v]) < 0.05 * f.depth[v]).mean() > 0.9
