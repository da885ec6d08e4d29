"""datagen.mitsuba.raycaster: the preliminary-intersection fast path (numpy normals and albedo from the slot data)
gives the same hits, ranges, ids, normals and albedo as Mitsuba's full surface interaction, on generated
scenes, both with every shape in the merged mesh (sphere / cylinder proxies refined analytically, atlas
albedo) and with one Mitsuba shape per object (meshes, spheres, cylinders with disk caps, light panels),
and after a pool slot has been parked."""

from __future__ import annotations

import gc

import numpy as np
import pytest

import scenes
from datagen.mitsuba.constants import CLS_OBJECT, CLS_PASS
from datagen.mitsuba.pool import ScenePool
from scenes.geometry import camera_rays

MESH_NORMAL_TOL = 1e-6  # same float32 vertices and winding; only the rounding of the cross product differs
# analytic shapes: Mitsuba evaluates the normal in float32 from the float32 hit point (error ~ 1e-6 m / radius,
# up to ~1e-4 on the thin street poles); the fast path uses the same t in float64
ANALYTIC_NORMAL_TOL = 2e-4
ALBEDO_TOL = 2e-4  # bilinear texture lookups at uv that differ by float32 rounding (measured max 5e-5)


@pytest.fixture(scope="module", params=[True, False], ids=["merged", "per-object"])
def any_pool(request):
    p = ScenePool("llvm_ad_rgb", merge=request.param)
    yield p
    del p
    gc.collect()  # do not leave a large live Mitsuba scene slowing later tests' kernels


@pytest.fixture(scope="module")
def pool():
    p = ScenePool("llvm_ad_rgb", merge=False)
    yield p
    del p
    gc.collect()


def _rays(scene, n_random: int, seed: int):
    """Every 3rd pixel ray of camera 0 plus random directions from the camera and from points around it
    (these reach ceilings, light panels, pole sides and caps)."""
    cam = scene.cameras[0]
    o, d = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height)
    d = d[::3]
    rng = np.random.default_rng(seed)
    dr = rng.standard_normal((n_random, 3))
    dr /= np.linalg.norm(dr, axis=1, keepdims=True)
    orr = o + rng.uniform(-3.0, 3.0, (n_random, 3)) * (1.0, 1.0, 0.3)
    return np.concatenate([np.broadcast_to(o, d.shape), orr]), np.concatenate([d, dr])


def _compare(loaded, o, d):
    from datagen.mitsuba.raycaster import _intersect_jit_fast, _intersect_jit_full
    from datagen.mitsuba.surface import PART_MESH, geometry

    fast = _intersect_jit_fast(loaded, o, d, False, True)
    full = _intersect_jit_full(loaded, o, d, False, True)
    np.testing.assert_array_equal(fast["cls"], full["cls"])
    np.testing.assert_array_equal(fast["t"], full["t"])
    obj = fast["cls"] == CLS_OBJECT
    for key in ("instance", "semantic", "nir"):
        np.testing.assert_array_equal(fast[key], full[key])
    assert (fast["normal"][~obj] == 0).all()
    nf, nm = fast["normal"][obj], full["normal"][obj]
    np.testing.assert_allclose(np.linalg.norm(nf, axis=1), 1.0, atol=1e-6)
    assert (np.einsum("ij,ij->i", nf.astype(np.float64), d[obj]) <= 0).all()  # facing the ray
    # which part kind each hit is on, from the same registry ids
    import drjit as dr
    import mitsuba as mi

    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[obj, k].astype(np.float32)) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(d[obj, k].astype(np.float32)) for k in range(3)]))
    pi = loaded.mi_scene.ray_intersect_preliminary(ray, False)
    part = geometry(loaded)["part"][np.array(dr.reinterpret_array(mi.UInt32, pi.shape), np.int64)]
    err = np.abs(nf - nm).max(axis=1)
    mesh = part == PART_MESH
    assert err[mesh].max() <= MESH_NORMAL_TOL
    if (~mesh).any():
        assert err[~mesh].max() <= ANALYTIC_NORMAL_TOL
    # albedo: same bitmaps, uv from the barycentrics / object-space hit point in float64 instead of float32
    assert (fast["albedo"][~obj] == 0).all()
    np.testing.assert_allclose(fast["albedo"][obj], full["albedo"][obj], atol=ALBEDO_TOL)
    return part, fast


@pytest.mark.parametrize("name", ["street", "warehouse_black"])
def test_fast_path_equals_full_interaction(any_pool, name):
    from datagen.mitsuba.surface import PART_CYLINDER, PART_DISK, PART_MESH, PART_SPHERE

    scene = scenes.generate(name, 0)
    loaded, _ = any_pool.get(scene)
    o, d = _rays(scene, 20000, 1)
    part, fast = _compare(loaded, o, d)
    kinds = {s.kind for s in scene.shapes}
    assert (part == PART_MESH).sum() > 1000
    if loaded.key.merge:
        assert (part == PART_MESH).all()
        by_id = {s.instance_id: s.kind for s in scene.shapes}
        hit_kinds = [by_id.get(int(i)) for i in fast["instance"][fast["cls"] == CLS_OBJECT]]
        for kind in {"sphere", "cylinder"} & kinds:
            assert hit_kinds.count(kind) > 20, kind
    else:
        if "sphere" in kinds:
            assert (part == PART_SPHERE).sum() > 20
        if "cylinder" in kinds:
            assert (part == PART_CYLINDER).sum() > 20 and (part == PART_DISK).sum() > 5
    if any(light.kind == "area" for light in scene.lights):
        assert (fast["cls"] == CLS_PASS).sum() > 10  # light panels are reported for look-through


@pytest.mark.parametrize("name", ["street", "warehouse_black"])
def test_intersect_with_pass_through_and_parked_slots_matches_full_path(pool, name, monkeypatch):
    """A smaller scene written into the same per-object pool (parked slots), through the public `intersect`
    (light-panel pass-through included): identical output to the full-interaction path."""
    import datagen.mitsuba.raycaster as rc

    big = scenes.generate(name, 0)
    small = scenes.generate(name, 1)
    small.shapes = small.shapes[: len(small.shapes) // 2]
    pool.get(big)
    loaded, _ = pool.get(small)
    assert loaded._used["mesh"] < loaded.key.n_mesh
    o, d = _rays(small, 20000, 2)
    o, d = o[-20000:], d[-20000:]  # few enough rays that the albedo also takes the numpy path
    fast = rc.intersect(loaded, o, d, with_albedo=True)
    monkeypatch.setattr(rc, "_intersect_jit_fast", lambda L, o, d, c, a=False: rc._intersect_jit_full(L, o, d, c, a))
    full = rc.intersect(loaded, o, d, with_albedo=True)
    for key in ("hit", "range", "instance", "semantic", "nir"):
        np.testing.assert_array_equal(fast[key], full[key], err_msg=key)
    np.testing.assert_allclose(fast["normal"], full["normal"], atol=ANALYTIC_NORMAL_TOL)
    np.testing.assert_allclose(fast["albedo"], full["albedo"], atol=ALBEDO_TOL)
    assert fast["hit"].mean() > 0.3


def test_facing_flips_exactly_the_normals_that_point_away_in_any_layout():
    """`facing`: n flipped where dot(n, d) > 0 in float64 (the float32 normal widened), zero normals kept,
    and the same bits for C- and F-ordered directions and for float32 or float64 normals."""
    from datagen.mitsuba.surface import facing, facing_sign

    rng = np.random.default_rng(3)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = rng.normal(size=(5000, 3)).astype(np.float32)
    n[:10] = 0.0
    want = n.copy()
    away = (n.astype(np.float64) * d).sum(axis=1) > 0
    want[away] *= np.float32(-1)
    for dd in (d, np.asfortranarray(d)):
        got = facing(n, dd)
        assert got.dtype == np.float32
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
        assert np.array_equal(facing_sign(n[:, 0], n[:, 1], n[:, 2], dd) < 0, away)
    assert ((facing(n, d).astype(np.float64) * d).sum(axis=1) <= 0).all()
    assert not facing(n, d)[:10].any()
