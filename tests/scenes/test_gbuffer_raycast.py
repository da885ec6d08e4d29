"""scenes.gbuffer_raycast: rays cast against one view's G-buffer agree with the exact analytic scene."""

from __future__ import annotations

import dataclasses

import numpy as np
from analytic_raycaster import make_frame, warehouse_scene

import sensors
from scenes.gbuffer_raycast import GBufferRayCaster
from sensors import geometry
from sensors.tof import tof_grid, tof_pose


def _frame():
    objs, K, T = warehouse_scene(320, 240)
    return make_frame(objs, K, 320, 240, T)


def _caster(f):
    return GBufferRayCaster(f.depth, f.normal, f.nir_reflectance, f.K, f.T_world_cam, f.instance, f.semantic)


def test_mixed_rays_from_the_gbuffer_match_the_scene():
    """The Mixed pattern's ToF rays (5 cm baseline, 0.447x grid) against the analytic warehouse."""
    f = _frame()
    p = sensors.get("mixed_ds77c").params
    K_t, w_t, h_t = tof_grid(f, p)
    T_wt = tof_pose(f, p)
    x, y = geometry.ray_grid(K_t, w_t, h_t)
    d = np.stack([np.broadcast_to(x, (h_t, w_t)).ravel(), np.broadcast_to(y, (h_t, w_t)).ravel(),
                  np.ones(h_t * w_t)], axis=1)
    d_w = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ T_wt[:3, :3].T
    o = np.broadcast_to(T_wt[:3, 3], d_w.shape)
    exact, approx = f.raycaster.cast(o, d_w), _caster(f).cast(o, d_w)
    # misses only where the ToF sees past camera 0's view (the baseline's strip, disocclusions)
    assert (exact.hit == approx.hit).mean() > 0.97
    both = exact.hit & approx.hit
    err = np.abs(exact.range[both] - approx.range[both])
    assert np.quantile(err, 0.99) < 1e-4  # tangent-plane intersection: exact on the planar scene
    assert (exact.instance[both] == approx.instance[both]).mean() > 0.99
    np.testing.assert_allclose(approx.nir_reflectance[both & (exact.instance == approx.instance)],
                               exact.nir_reflectance[both & (exact.instance == approx.instance)])
    assert ((approx.normal * d_w).sum(axis=1)[approx.hit] <= 1e-6).all()  # normals face the rays


def test_sensors_on_a_gbuffer_frame_match_the_full_scene():
    f = _frame()
    f2 = dataclasses.replace(f, raycaster=_caster(f))
    for name, min_agree in (("tof_ds77c", 0.999), ("mixed_ds77c", 0.97)):
        a = sensors.get(name)(f, np.random.default_rng(0)).depth
        b = sensors.get(name)(f2, np.random.default_rng(0)).depth
        assert abs((a > 0).mean() - (b > 0).mean()) < 0.01, name
        assert ((a > 0) == (b > 0)).mean() >= min_agree, name


def test_rays_that_miss_the_view_miss():
    f = _frame()
    c = _caster(f)
    T = f.T_world_cam
    back = -T[:3, 2]  # looking backwards from camera 0: nothing it saw is there
    hits = c.cast(np.broadcast_to(T[:3, 3], (4, 3)), np.broadcast_to(back, (4, 3)))
    assert not hits.hit.any() and not hits.range.any() and not hits.instance.any()
    empty = GBufferRayCaster(np.zeros((4, 4)), np.zeros((4, 4, 3)), np.zeros((4, 4)), f.K, T)
    assert not empty.cast(np.zeros((2, 3)), np.ones((2, 3))).hit.any()
