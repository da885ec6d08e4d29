"""datagen.mitsuba.merged: every shape rendered as one Mitsuba mesh (spheres and cylinders as proxies
refined analytically) gives the same G-buffer as one Mitsuba shape per object (instance / semantic /
NIR pixel for pixel on a scene without coplanar faces; depth bit-exact on boxes, rectangles and
meshes, within 1e-4 m on analytic shapes, where Mitsuba's own analytic hit is float32), exact depth
against an independent trimesh cast, the same bytes for the same seed, and correct ids after the
pool is reused for a smaller scene."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from scenes.geometry import camera_rays
from scenes.raycast import TrimeshRayCaster
from scenes.scene import Camera, Light, Material, Scene, Shape
from scenes.transforms import camera_look_at, pose, rot_x, rot_z

W, H = 96, 72


def _scene(n_boxes: int = 12, seed: int = 0) -> Scene:
    """Separated boxes of distinct materials on a floor (no two faces coplanar and overlapping), an open
    two-triangle mesh, one textured box, a cylinder and a sphere; ids 1.."""
    rng = np.random.default_rng(seed)
    shapes = [Shape("rectangle", pose((0.0, 0.0, 0.0)), (6.0, 6.0, 0.0),
                    Material("floor", (0.5, 0.45, 0.4), 0.35, roughness=0.9), 1, 1, name="floor")]
    iid = 2
    for i in range(n_boxes):
        x, y = -2.0 + 1.1 * (i % 4), -1.5 + 1.1 * (i // 4)
        size = tuple(rng.uniform(0.3, 0.7, 3))
        R = rot_z(rng.uniform(0, np.pi)) @ rot_x(rng.uniform(-0.2, 0.2))
        mat = Material(f"m{i}", tuple(rng.uniform(0.05, 0.9, 3)), float(rng.uniform(0.05, 0.9)),
                       roughness=float(rng.uniform(0.1, 0.9)), metallic=float(rng.uniform(0, 1)))
        shapes.append(Shape("box", pose((x, y, size[2] / 2 + 0.05 + 0.01 * i), R), size, mat, iid, 9 + i % 5,
                            name=f"box{i}"))
        iid += 1
    tex = Material("tex", (0.6, 0.2, 0.1), 0.5, texture={"kind": "checker", "scale": 0.05, "albedo2": [0.1, 0.6, 0.2]})
    shapes.append(Shape("box", pose((2.3, 1.9, 0.3)), (0.4, 0.5, 0.6), tex, iid, 7, name="textured"))
    shapes.append(Shape("mesh", pose((0.2, 2.2, 0.9)), (1.0, 1.0, 1.0), Material("sheet", (0.2, 0.3, 0.8), 0.7),
                        iid + 1, 19, vertices=np.array([[-0.4, -0.3, 0.0], [0.4, -0.3, 0.1], [0.4, 0.3, 0.3],
                                                          [-0.4, 0.3, 0.2]]),
                        faces=np.array([[0, 1, 2], [0, 2, 3]]), name="sheet"))
    shapes.append(Shape("cylinder", pose((-2.4, 2.0, 0.5)), (0.2, 0.2, 1.0), Material("pole", (0.3, 0.3, 0.3), 0.4),
                        iid + 2, 26, name="pole"))
    shapes.append(Shape("sphere", pose((1.5, -2.3, 0.35)), (0.3, 0.3, 0.3), Material("ball", (0.8, 0.1, 0.1), 0.6),
                        iid + 3, 19, name="ball"))
    K = np.array([[70.0, 0.0, W / 2 + 0.3], [0.0, 70.0, H / 2 - 0.2], [0.0, 0.0, 1.0]])
    cam = Camera("rgb", K, camera_look_at((0.3, -4.5, 4.0), (0.0, 0.2, 0.2)), W, H, near=0.01, far=50.0)
    lights = [Light("area", pose((0.0, 0.0, 5.0), rot_x(np.pi)), (8.0, 8.0, 8.0), (2.0, 2.0)),
              Light("constant", np.eye(4), (0.2, 0.2, 0.25))]
    return Scene("merge_test", seed, shapes, lights, [cam])


@pytest.fixture(scope="module")
def renderers():
    from datagen.mitsuba.renderer import Renderer

    r = {True: Renderer(threads=2, merge=True), False: Renderer(threads=2, merge=False)}
    yield r
    r.clear()
    gc.collect()


def _shapes(r) -> int:
    return sum(len(loaded.mi_scene.shapes()) for loaded in r.pool._loaded.values())


def test_merged_gbuffer_equals_unmerged_and_has_fewer_shapes(renderers):
    scene = _scene()
    fm = renderers[True].render(scene, spp=1, denoise=True, seed=3)
    fu = renderers[False].render(scene, spp=1, denoise=True, seed=3)
    for key in ("instance", "semantic", "nir_reflectance"):
        np.testing.assert_array_equal(getattr(fm, key), getattr(fu, key), err_msg=key)
    analytic = np.isin(fu.instance, [s.instance_id for s in scene.shapes if s.kind in ("sphere", "cylinder")])
    assert analytic.sum() > 20  # the pole and the ball are in view
    np.testing.assert_array_equal(fm.depth[~analytic], fu.depth[~analytic])
    np.testing.assert_allclose(fm.depth[analytic], fu.depth[analytic], rtol=0, atol=1e-4)
    np.testing.assert_allclose(fm.normal[~analytic], fu.normal[~analytic], atol=1e-6)
    np.testing.assert_allclose(fm.normal[analytic], fu.normal[analytic], atol=1e-3)
    assert len(np.unique(fm.instance)) >= 12  # most objects are in view
    from datagen.mitsuba.pool import MERGED_MIN_LIGHTS

    assert _shapes(renderers[True]) == 1 + MERGED_MIN_LIGHTS["area"]  # the merged mesh and the area-light panels
    # the ray caster (LiDAR / ToF rays from elsewhere) agrees as well
    rng = np.random.default_rng(1)
    d = rng.standard_normal((4000, 3))
    d[:, 2] = -np.abs(d[:, 2])
    o = np.array([0.1, -0.3, 2.5])
    hm, hu = fm.raycaster.cast(o, d), fu.raycaster.cast(o, d)
    for key in ("hit", "instance", "semantic", "nir_reflectance"):
        np.testing.assert_array_equal(getattr(hm, key), getattr(hu, key), err_msg=key)
    np.testing.assert_allclose(hm.range, hu.range, rtol=0, atol=1e-4)
    np.testing.assert_allclose(hm.normal, hu.normal, atol=1e-3)


def test_merged_depth_matches_trimesh_at_every_pixel(renderers):
    scene = _scene(seed=2)
    f = renderers[True].render(scene, spp=1, denoise=False, seed=0)
    cam = scene.cameras[0]
    o, d = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height)
    hits = TrimeshRayCaster(scene).cast(np.broadcast_to(o, d.shape), d)
    forward = np.asarray(cam.T_world_cam)[:3, 2]
    z = (hits.range.astype(np.float64) * (d @ forward)).reshape(H, W)
    kinds = {s.instance_id: s.kind for s in scene.shapes}
    on_mesh = np.isin(hits.instance.reshape(H, W), [i for i, k in kinds.items() if k in ("box", "rectangle", "mesh")])
    assert on_mesh.mean() > 0.5
    err = np.abs(f.depth.astype(np.float64) - z)[on_mesh]
    assert err.max() < 1e-3, err.max()
    np.testing.assert_array_equal(f.instance[on_mesh], hits.instance.reshape(H, W)[on_mesh])
    # spheres and cylinders: trimesh refines its inscribed tessellation analytically, the renderer its
    # circumscribed proxy; where both see the same object the depths agree
    inst = hits.instance.reshape(H, W)
    both = ~on_mesh & (inst > 0) & (f.instance == inst)
    assert both.sum() > 20
    assert np.abs(f.depth.astype(np.float64) - z)[both].max() < 1e-3


def test_same_seed_same_bytes_and_pool_reuse_keeps_ids(renderers):
    r = renderers[True]
    big, small = _scene(12, seed=4), _scene(5, seed=5)
    a = r.render(big, spp=2, seed=7)
    s1 = r.render(small, spp=2, seed=8)  # fewer merged faces, written into the same structure
    b = r.render(big, spp=2, seed=7)
    for key in ("rgb", "depth", "normal", "instance", "semantic", "nir_reflectance"):
        assert getattr(a, key).tobytes() == getattr(b, key).tobytes(), key
    ref = renderers[False].render(small, spp=2, seed=8)
    np.testing.assert_array_equal(s1.instance, ref.instance)
    np.testing.assert_array_equal(s1.nir_reflectance, ref.nir_reflectance)


def test_structure_key_has_no_shape_slots_when_merged():
    from datagen.mitsuba.pool import StructureKey

    scene = _scene(12)
    merged, unmerged = StructureKey.needs(scene), StructureKey.needs(scene, merge=False)
    assert merged.slots() == 0
    assert (unmerged.n_mesh, unmerged.n_sphere, unmerged.n_cylinder) == (15, 1, 1)  # floor, 12 boxes, box, sheet
    assert not merged.fits(unmerged) and not unmerged.fits(merged)


def test_a_ray_through_the_proxy_but_past_the_shape_sees_what_is_behind(renderers):
    """Sphere and cylinder proxies enclose the analytic shape; a ray between the two (outside the shape,
    inside the proxy) is looked through and reports the wall behind it, at the wall's range."""
    from scenes.mesh import proxy_mesh_data

    wall = Shape("rectangle", pose((0.0, 3.0, 1.0), rot_x(np.pi / 2)), (8.0, 4.0, 0.0),
                 Material("wall", (0.6, 0.6, 0.6), 0.5), 1, 1, name="wall")
    pole = Shape("cylinder", pose((0.0, 0.0, 1.0)), (0.2, 0.2, 2.0), Material("pole", (0.3, 0.3, 0.3), 0.4), 2, 2,
                 name="pole")
    ball = Shape("sphere", pose((1.5, 0.0, 1.0)), (0.3, 0.3, 0.3), Material("ball", (0.8, 0.1, 0.1), 0.6), 3, 3,
                 name="ball")
    K = np.array([[60.0, 0.0, W / 2], [0.0, 60.0, H / 2], [0.0, 0.0, 1.0]])
    cam = Camera("rgb", K, camera_look_at((0.5, -4.0, 1.0), (0.5, 0.0, 1.0)), W, H)
    scene = Scene("proxy_test", 0, [wall, pole, ball], [Light("constant", np.eye(4), (1.0, 1.0, 1.0))], [cam])
    f = renderers[True].render(scene, spp=1, denoise=False, seed=0)
    o, d = [], []
    for s in (pole, ball):
        c = np.asarray(s.pose)[:3, 3]
        corner = proxy_mesh_data(s).positions - c
        mid = np.abs(corner[:, 2]) < 1e-9 if s.kind == "sphere" else np.ones(len(corner), bool)
        x_out = corner[mid, 0].max()  # the proxy reaches this far in +x at the shape's centre height
        r = s.size[0]
        assert x_out > r
        for x in (r * 0.999, (r + x_out) / 2, x_out * 1.001):  # inside the shape, in the sliver, outside both
            o.append(c + [x, -2.0, 0.0])
            d.append([0.0, 1.0, 0.0])
    hits = f.raycaster.cast(np.array(o), np.array(d))
    # per shape: the shape itself at its analytic range, then the wall twice
    for k, s in enumerate((pole, ball)):
        i = 3 * k
        np.testing.assert_array_equal(hits.instance[i:i + 3], [s.instance_id, 1, 1])
        xi = o[i][0] - np.asarray(s.pose)[0, 3]
        np.testing.assert_allclose(hits.range[i], 2.0 - np.sqrt(s.size[0] ** 2 - xi ** 2), atol=1e-5)
        np.testing.assert_allclose(hits.range[i + 1:i + 3], 5.0, atol=1e-5)


def test_merged_arrays_are_each_shapes_own_mesh_in_scene_order(renderers):
    """The merged mesh is built per shape kind in whole-array passes; its vertices, normals, uv, faces and
    per-face tables are still exactly the per-shape meshes (`mesh_data` / `proxy_mesh_data`) concatenated
    in scene order, with kinds interleaved."""
    from scenes.materials import texture_tile_metres
    from scenes.mesh import mesh_data, proxy_mesh_data

    scene = _scene(8, seed=6)
    extra = [Shape("sphere", pose((-1.0 + 0.6 * i, -2.6, 0.3), rot_z(0.4 * i)), (0.1 + 0.05 * i,) * 3,
                   Material(f"s{i}", (0.2, 0.5, 0.3), 0.4), 100 + i, 27, name=f"s{i}") for i in range(3)]
    extra += [Shape("cylinder", pose((2.6, -1.0 + 0.7 * i, 0.4), rot_x(0.2 * i)), (0.08, 0.08, 0.3 + 0.2 * i),
                    Material(f"c{i}", (0.4, 0.4, 0.4), 0.3), 200 + i, 26, name=f"c{i}") for i in range(3)]
    shapes = scene.shapes + extra
    scene.shapes = [shapes[i] for i in np.random.default_rng(0).permutation(len(shapes))]
    loaded, _ = renderers[True].pool.get(scene)
    eye = np.asarray(scene.cameras[0].T_world_cam)[:3, 3]
    parts, base = [], 0
    for s in scene.shapes:
        if s.kind in ("sphere", "cylinder"):
            m = proxy_mesh_data(s)
        else:
            m = mesh_data(s, texture_tile_metres(s.material), eye)
        parts.append((m.positions, m.normals, m.uv, m.faces + base, np.full(len(m.faces), s.instance_id)))
        base += len(m.positions)
    pos, nrm, uv, faces, inst = (np.concatenate(a) for a in zip(*parts))
    got_pos, got_faces, got_uv = loaded.mesh_geometry["merged"]
    assert got_pos.tobytes() == pos.astype(np.float32).tobytes()
    assert got_uv.tobytes() == uv.astype(np.float32).tobytes()
    np.testing.assert_array_equal(got_faces, faces)
    got_nrm = np.array(loaded.params["merged.vertex_normals"], np.float32)
    assert got_nrm.tobytes() == nrm.astype(np.float32).ravel().tobytes()
    np.testing.assert_array_equal(loaded.merged_faces["instance"], inst)
    quad = [s for s in scene.shapes if s.kind in ("sphere", "cylinder")]
    inv = np.linalg.inv(np.array([s.pose for s in quad]))
    np.testing.assert_array_equal(loaded.merged_quadrics["A"], inv[:, :3, :3])
    np.testing.assert_array_equal(loaded.merged_quadrics["radius"], [s.size[0] for s in quad])


@pytest.mark.parametrize("kind", ["box", "sphere", "rectangle"])
def test_a_bad_shape_is_refused_with_its_name(renderers, kind):
    scene = _scene(4, seed=7)
    bad = next(s for s in scene.shapes if s.kind == kind)
    bad.pose = np.array(bad.pose, np.float64)
    bad.pose[1, 1] = np.nan
    with pytest.raises(ValueError, match=f"shape {bad.name!r}.*finite 4x4"):
        renderers[True].render(scene, spp=1, denoise=False)
    bad.pose[1, 1] = 1.0
    bad.material = Material("odd", (0.5, 0.5, 0.5), 0.5, texture={"kind": "marble", "scale": 0.1, "albedo2": [0, 0, 0]})
    with pytest.raises(ValueError, match=f"shape {bad.name!r}: unknown texture kind 'marble'"):
        renderers[True].render(scene, spp=1, denoise=False)
