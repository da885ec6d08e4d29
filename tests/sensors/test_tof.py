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


# ---------------------------------------------------------------------------------------------
# issue 12: the processing chain, reason bits, specular term, lens model

from sensors import tof_filters as tf  # noqa: E402
from sensors.errors import SensorConfigError  # noqa: E402


def _tilted_plane_frame(dist: float, rho: float, tilt_deg: float, roughness: float | None, w=160, h=120, fx=140.0):
    """A plane through (dist, 0, 0) facing the camera, its normal tilted by `tilt_deg` about the
    vertical axis; `roughness` (when given) is carried per pixel as `frame.roughness`."""
    t = np.radians(tilt_deg)
    objs = [Plane((dist, 0, 0), (-np.cos(t), np.sin(t), 0), nir=rho, instance=1, semantic=1)]
    f = make_frame(objs, make_K(w, h, fx), w, h, look_at((0, 0, 0), (1, 0, 0)))
    if roughness is not None:
        f.roughness = np.where(f.depth > 0, roughness, 1.0).astype(np.float32)
    return f


def test_extras_have_the_shard_contract_dtypes(warehouse):
    for name in ("tof_ds77c", "mixed_ds77c", "tof_o3r", "tof_femto"):
        raw = sensors.get(name)(warehouse, np.random.default_rng(0))
        amp, rs = raw.extras["amplitude"], raw.extras["invalid_reasons"]
        assert amp.dtype == np.float32 and amp.shape == warehouse.depth.shape, name
        assert rs.dtype == np.uint16 and rs.shape == warehouse.depth.shape, name
        np.testing.assert_array_equal(rs == 0, raw.depth > 0)
        assert np.all(rs[raw.depth == 0] & tf.INVALID)
    # the fast path keeps the amplitude of invalidated pixels (re-filtering needs it)
    raw = sensors.get("tof_ds77c")(warehouse, np.random.default_rng(0))
    black = _interior(warehouse.instance == 2)
    assert (raw.depth[black] == 0).all() and (raw.extras["amplitude"][black] > 0).all()
    assert np.all(raw.extras["amplitude"][warehouse.depth == 0] == 0)


def test_black_plate_vanishes_with_the_removing_steps_bit():
    f = _plane_frame(1.5, 0.03)
    raw = sensors.get("tof_ds77c")(f, np.random.default_rng(0))
    assert (raw.depth == 0).all()
    rs = raw.extras["invalid_reasons"]
    # rho 0.03 at 1.5 m: A = 0.013 < amplitude_min 0.02 on axis -> low amplitude, first in the chain
    assert (rs[50:70, 70:90] == tf.INVALID | tf.LOWAMP).all()
    # without the amplitude step the reflectivity gate (rho_est 0.03 < 0.06) removes it instead (the phase left
    # out: at A = 0.013 the two frequencies' noise is ~5 cm and some wrap counts come out wrong, which moves
    # the range the gate compensates with, test_tof_phase)
    raw2 = sensors.get("tof_ds77c", filters=["saturation", "range", "reflectivity"], modulation_mhz=())(
        f, np.random.default_rng(0))
    assert (raw2.depth == 0).all()
    assert (raw2.extras["invalid_reasons"] == tf.INVALID | tf.REFLECTIVITY).all()
    # a cardboard plate at the same place returns everywhere
    card = sensors.get("tof_ds77c")(_plane_frame(1.5, 0.6), np.random.default_rng(0))
    assert (card.depth > 0).mean() > 0.99


def test_isolated_speckle_is_removed():
    """A 1-pixel bright target on a black wall: a lone valid pixel."""
    w, h, fx = 160, 120, 140.0
    objs = [Plane((1.5, 0, 0), (-1, 0, 0), nir=0.01, instance=1, semantic=1),
            # 6 mm across on the ray of pixel (80, 60) at 1.4 m, where pixels are 10 mm apart
            Box((1.4, -0.0357 * 0.1395, -0.0357 * 0.1395), (0.01, 0.006, 0.006), nir=0.9, instance=2, semantic=2)]
    f = make_frame(objs, make_K(w, h, fx), w, h, look_at((0, 0, 0), (1, 0, 0)))
    assert (f.instance == 2).sum() == 1
    off = sensors.get("tof_ds77c", isolated_min_neighbours=0, mixed_pixels=False)(f, np.random.default_rng(0))
    on = sensors.get("tof_ds77c", mixed_pixels=False)(f, np.random.default_rng(0))
    spot = f.instance == 2
    assert (off.depth[spot] > 0).all() and (off.depth > 0).sum() == spot.sum()
    assert (on.depth == 0).all()
    assert (on.extras["invalid_reasons"][spot] == tf.INVALID | tf.ISOLATED).all()


def test_glossy_plate_returns_at_normal_incidence_only():
    p = dict(specular=True, filters=["low_amplitude", "saturation", "range"], mixed_pixels=False)
    s = sensors.get("tof_ds77c", **p)
    c = (slice(55, 65), slice(75, 85))  # on axis
    # a glossy black film (rho 0.03, roughness 0.3) 1.5 m away, facing the camera: specular return
    head_on = s(_tilted_plane_frame(1.5, 0.03, 0.0, 0.3), np.random.default_rng(0))
    assert (head_on.depth[c] > 0).all()
    assert np.abs(head_on.depth[c] - 1.5).max() < 0.02
    # the same film at 45 deg sends the pulse away: no return, low-amplitude bit
    tilted = s(_tilted_plane_frame(1.5, 0.03, 45.0, 0.3), np.random.default_rng(0))
    assert (tilted.depth == 0).all()
    assert (tilted.extras["invalid_reasons"][c] == tf.INVALID | tf.LOWAMP).all()
    # a matte one (roughness 1) of the same reflectance returns neither way; without roughness
    # information the model is diffuse only
    assert (s(_tilted_plane_frame(1.5, 0.03, 0.0, 1.0), np.random.default_rng(0)).depth[c] == 0).all()
    assert (s(_tilted_plane_frame(1.5, 0.03, 0.0, None), np.random.default_rng(0)).depth[c] == 0).all()
    # cardboard (matte, bright) returns at 45 deg
    assert (s(_tilted_plane_frame(1.5, 0.6, 45.0, 0.9), np.random.default_rng(0)).depth[c] > 0).all()


def test_saturated_patch_gets_a_halo_when_enabled():
    """A bright patch saturates; the stray-light filter removes a ring around it."""
    w, h, fx = 160, 120, 140.0
    objs = [Plane((1.5, 0, 0), (-1, 0, 0), nir=0.3, instance=1, semantic=1),
            Box((1.45, 0.0, 0.0), (0.1, 0.1, 0.1), nir=0.9, instance=2, semantic=2)]
    f = make_frame(objs, make_K(w, h, fx), w, h, look_at((0, 0, 0), (1, 0, 0)))
    # patch: A = 0.9 / 1.4^2 = 0.46 > amplitude_max 0.4; background 0.3 / 1.5^2 = 0.13
    kw = dict(mixed_pixels=False, amplitude_max=0.4, halo_sigma_px=4.0, halo_ratio=0.5,
              filters=["low_amplitude", "saturation", "range", "halo"])
    off = sensors.get("tof_ds77c", **kw, halo_fraction=0.0)(f, np.random.default_rng(0))
    on = sensors.get("tof_ds77c", **kw, halo_fraction=1.0)(f, np.random.default_rng(0))
    patch = f.instance == 2
    rs_off, rs_on = off.extras["invalid_reasons"], on.extras["invalid_reasons"]
    assert (rs_off[_interior(patch, 1)] == tf.INVALID | tf.SATURATED).all()
    assert not (rs_off & tf.DYNAMIC_AMPLITUDE).any() and (off.depth[~patch] > 0).all()
    ring = cv2.dilate(patch.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~patch
    assert (rs_on[ring] == tf.INVALID | tf.DYNAMIC_AMPLITUDE).mean() > 0.9
    far = ~cv2.dilate(patch.astype(np.uint8), np.ones((61, 61), np.uint8)).astype(bool)
    assert (on.depth[far] > 0).all()  # the halo is local
    assert (rs_on[_interior(patch, 1)] == tf.INVALID | tf.SATURATED).all()  # saturation came first


def test_reason_bit_is_the_first_removing_step():
    R = np.full((5, 5), 1.0, np.float32)
    A = np.full((5, 5), 0.5, np.float32)
    A[2, 2] = 0.001  # low amplitude
    A[0, 0] = 50.0  # saturated
    R[4, 4] = 9.0  # out of range
    hit = np.ones((5, 5), bool)
    hit[0, 4] = False
    p = ToFParams(isolated_min_neighbours=0)
    valid, rs = tf.apply_chain(p, R, A, hit)
    assert rs[2, 2] == tf.INVALID | tf.LOWAMP and rs[0, 0] == tf.INVALID | tf.SATURATED
    assert rs[4, 4] == tf.INVALID | tf.INVALID_RANGE and rs[0, 4] == tf.INVALID | tf.LOWAMP
    assert valid.sum() == 21 and (rs[valid] == 0).all()
    # order matters: with "range" before "saturation", a pixel failing both gets the range bit
    A[4, 4] = 50.0
    _, rs1 = tf.apply_chain(ToFParams(filters=("saturation", "range")), R, A, hit)
    _, rs2 = tf.apply_chain(ToFParams(filters=("range", "saturation")), R, A, hit)
    assert rs1[4, 4] == tf.INVALID | tf.SATURATED and rs2[4, 4] == tf.INVALID | tf.INVALID_RANGE


def test_flying_filter_sets_the_mixed_pixel_bit():
    f = _edge_scene()
    raw = simulate_tof(f, ToFParams(multipath_bias_m=0.0, exposure=4.0, edge_filter_m=0.8), np.random.default_rng(4))
    rs = raw.extras["invalid_reasons"]
    disc = _discontinuity(f.depth)
    assert (rs[disc & (raw.depth == 0)] == tf.INVALID | tf.MIXEDPIXEL).all()


def test_refilter_relaxes_and_tightens_a_stored_sample(warehouse):
    f = warehouse
    s = sensors.get("tof_ds77c", multipath_bias_m=0.0)
    raw = s(f, np.random.default_rng(0))
    amp = raw.extras["amplitude"]
    # same chain on the ToF's own output keeps its valid pixels (nothing new is removed)
    same = tf.refilter(raw.depth, np.where(raw.depth > 0, amp, 0), s.params, f.K)
    assert ((same.depth > 0) == (raw.depth > 0)).mean() > 0.999
    # relaxed on the exact depth: the black box (removed at render time) comes back
    black = _interior(f.instance == 2)
    loose = dataclasses_replace(s.params, amplitude_min=0.001, filters=("saturation", "range"))
    back = tf.refilter(f.depth, amp, loose, f.K, np.random.default_rng(1), add_noise=True)
    assert (back.depth[black] > 0).all()
    assert np.abs(back.depth[black] - f.depth[black]).mean() < 0.05
    # tightened: a high threshold removes the floor with the low-amplitude bit
    tight = tf.refilter(raw.depth, amp, dataclasses_replace(s.params, amplitude_min=0.2), f.K)
    floor = _interior(f.instance == 1) & (raw.depth > 0)
    assert (tight.depth[floor] == 0).mean() > 0.99
    assert (tight.extras["invalid_reasons"][floor & (tight.depth == 0)] & tf.LOWAMP).all()


def dataclasses_replace(p, **kw):
    import dataclasses

    return dataclasses.replace(p, **kw)


def test_materials_come_from_the_scene_behind_the_raycaster():
    import scenes
    from scenes.raycast import TrimeshRayCaster
    from sensors.tof_radiometry import frame_materials

    scene = scenes.generate("warehouse_black", seed=3, width=160, height=120)
    f = TrimeshRayCaster(scene).frame(0)
    rough, _ = frame_materials(f)
    table = {s.instance_id: s.material.sensor_roughness for s in scene.shapes}  # NIR-band where set
    ids = np.unique(f.instance[f.instance > 0])
    for i in ids[:10]:
        assert np.allclose(rough[f.instance == i], table[int(i)])
    raw = sensors.get("tof_femto")(f, np.random.default_rng(0))
    assert raw.density > 0.05


@pytest.mark.parametrize("kw,match", [
    ({"filters": ["low_amplitude", "bogus"]}, "filters.*bogus"),
    ({"filters": ["range", "range"]}, "twice"),
    ({"distortion": [0.1, 0.2, 0.0]}, "distortion.*0, 4, 5 or 8"),
    ({"grid": "native", "intrinsics": [500.0, 500.0, 320.0]}, "intrinsics"),
    ({"distortion": [0.1, 0.0, 0.0, 0.0]}, "distortion.*native or scaled"),
    ({"isolated_min_neighbours": 9}, "isolated_min_neighbours"),
    ({"halo_sigma_px": 0.0}, "halo_sigma_px"),
])
def test_bad_chain_and_lens_parameters_give_one_clear_error(kw, match):
    with pytest.raises(SensorConfigError, match=match):
        sensors.get("tof_ds77c", **kw)


def test_bad_preset_yaml_names_the_file(tmp_path, monkeypatch):
    (tmp_path / "tof_bad.yaml").write_text("model: tof\nparams:\n  filters: [low_amplitude, nope]\n")
    monkeypatch.setenv("ANY2FULL_SENSOR_CONFIGS", str(tmp_path))
    with pytest.raises(SensorConfigError, match=r"tof_bad\.yaml.*nope"):
        sensors.get("tof_bad")


def test_distorted_tof_grid_reprojects_exactly():
    """A co-located ToF with Brown-Conrady distortion on its own grid: every return lands in camera
    0 at the true depth (the lens changes where pixels look, not what they measure)."""
    f = _edge_scene(200, 150)
    p = ToFParams(grid="native", width=200, height=150, intrinsics=(160.0, 160.0, 100.0, 75.0),
                  distortion=(-0.25, 0.08, 0.001, -0.0005, -0.01), sigma0_m=0.0, amplitude_noise_rel=0.0,
                  mixed_pixels=False, multipath_bias_m=0.0, exposure=4.0, filters=("low_amplitude", "range"))
    raw = simulate_tof(f, p, np.random.default_rng(0))
    v = raw.depth > 0
    assert v.mean() > 0.5
    # a ToF sample lands somewhere inside a camera-0 pixel, not at its centre: compare off the edges
    inner = v & ~cv2.dilate(_discontinuity(f.depth).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    np.testing.assert_allclose(raw.depth[inner], f.depth[inner], rtol=0, atol=2e-5)
    # barrel distortion widens the field: the distorted ToF's returns reach the image corners
    assert v[:5, :5].any() and v[-5:, -5:].any()


def test_black_film_does_not_glint_with_its_nir_roughness():
    """A black poly mailer facing the camera 1.5 m away, under tof_ds77c with the specular term on:
    with the material table's NIR roughness it returns nothing (as on the paper's real DS77C); with
    its visible roughness alone the co-located GGX lobe would return it."""
    import dataclasses

    from scenes.raycast import TrimeshRayCaster
    from scenes.scene import Camera, Scene, Shape

    film = sensors_material("black_poly_mailer", seed=4)
    assert film.nir_roughness is not None and film.nir_roughness > film.roughness
    w, h, fx = 160, 120, 140.0
    T_wc = look_at((0, 0, 0), (1, 0, 0))
    plate = np.eye(4)
    plate[:3, :3] = np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])  # rectangle normal +z -> -x (faces the camera)
    plate[:3, 3] = (1.5, 0, 0)

    def frame(material):
        sc = Scene("t", 0, [Shape("rectangle", plate, (2.0, 2.0, 0.0), material, 1, 10)], [],
                   [Camera("c", make_K(w, h, fx), T_wc, w, h)])
        return TrimeshRayCaster(sc).frame(0)

    s = sensors.get("tof_ds77c")
    assert s.params.specular
    c = (slice(50, 70), slice(70, 90))
    assert (s(frame(film), np.random.default_rng(0)).depth == 0).all()
    glossy = s(frame(dataclasses.replace(film, nir_roughness=None)), np.random.default_rng(0))
    assert (glossy.depth[c] > 0).mean() > 0.9


def sensors_material(name, seed):
    from scenes.materials import sample_material

    return sample_material(name, np.random.default_rng(seed))


@pytest.mark.parametrize("lens", [(), (-0.25, 0.08, 0.001, -0.0005, -0.01)], ids=["pinhole", "distorted"])
def test_cast_rays_and_reprojection_equal_the_plain_float64_formulas(warehouse, lens):
    """The ToF's own rays, -n.d, the ToF-frame normals and the reprojection are written per component
    into reused buffers, on the separable (1, W) / (H, 1) grid of a pinhole (sensors.tof); they give
    bit-identical values to the plain formulas: d = R (x, y, 1) / |(x, y, 1)|, P = z R (x, y, 1) + t."""
    from sensors import geometry, tof

    f = warehouse
    p = ToFParams(grid="native", width=200, height=150, intrinsics=(150.0, 148.0, 101.3, 74.6), distortion=lens,
                  offset_m=(0.04, 0.01, -0.005), multipath_bias_m=0.01)
    K, w, h = tof.tof_grid(f, p)
    T = tof.tof_pose(f, p)
    g = tof._gbuffer_from_rays(f, K, w, h, lens, T, p, True)
    x, y = tof.rays(K, w, h, lens)
    x = np.broadcast_to(x, (h, w)).ravel().astype(np.float64)
    y = np.broadcast_to(y, (h, w)).ravel().astype(np.float64)
    norm = np.sqrt(x * x + y * y + 1.0)
    ray = np.stack([x, y, np.ones_like(x)], axis=1)
    d = geometry.rotate(T[:3, :3], ray) / norm[:, None]
    hits = f.raycaster.cast(np.ascontiguousarray(np.broadcast_to(T[:3, 3], d.shape)), d)
    n = np.asarray(hits.normal, np.float64)
    cos = (-(n[:, 0] * d[:, 0] + n[:, 1] * d[:, 1] + n[:, 2] * d[:, 2])).astype(np.float32)
    assert g.hit.mean() > 0.5
    np.testing.assert_array_equal(g.cos_inc.ravel(), cos)
    np.testing.assert_array_equal(g.range.ravel(), np.where(hits.hit, hits.range, 0).astype(np.float32))
    np.testing.assert_array_equal(g.ray_norm.ravel(), norm.astype(np.float32))
    n_tof = geometry.rotate(T[:3, :3].T, n).astype(np.float32).reshape(h, w, 3)
    for sub in (1, 2):
        np.testing.assert_array_equal(g.normals(sub), n_tof[::sub, ::sub])
    z = np.random.default_rng(1).uniform(0.3, 4.0, len(x))
    grid = tof.ray_grid(K, w, h, lens)
    np.testing.assert_array_equal(tof.to_camera0(T, grid, z.reshape(h, w)),
                                  geometry.rotate(T, ray) * z[:, None] + T[:3, 3])
    # the same points as transforming z (x, y, 1), to float64 rounding
    np.testing.assert_allclose(tof.to_camera0(T, grid, z.reshape(h, w)),
                               geometry.transform(T, ray * z[:, None]), rtol=0, atol=1e-12)
