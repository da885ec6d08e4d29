"""scenes.mesh / scenes.raycast: world-space tessellation of every shape kind and exact ray hits."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from scenes.frame import RayHits
from scenes.mesh import scene_to_trimesh, shape_to_trimesh
from scenes.raycast import TrimeshRayCaster
from scenes.scene import Camera, Material, Scene, Shape
from scenes.transforms import camera_top_down, pose, rot_x, rot_z

GREY = Material("concrete", (0.3, 0.3, 0.3), 0.35)
CARD = Material("brown_cardboard", (0.4, 0.25, 0.12), 0.6)
BLACK = Material("black_poly_mailer", (0.02, 0.02, 0.02), 0.03)


def analytic_scene() -> Scene:
    """Floor rectangle at z = 0 (10 x 10 m) and a 0.4 x 0.3 x 0.2 box centred at (0.5, -0.2, 0.1)
    rotated 30 deg about z, a sphere and a cylinder lying on its side, and a tetrahedron mesh."""
    shapes = [
        Shape("rectangle", pose((0, 0, 0)), (10.0, 10.0, 0.0), GREY, 1, 1),
        Shape("box", pose((0.5, -0.2, 0.1), rot_z(np.pi / 6)), (0.4, 0.3, 0.2), CARD, 2, 9),
        Shape("sphere", pose((-1.5, 1.5, 0.5)), (0.5, 0.5, 0.5), BLACK, 3, 19),
        Shape("cylinder", pose((2.0, 2.0, 0.3), rot_x(np.pi / 2)), (0.3, 0.3, 1.0), GREY, 4, 26),
        Shape("mesh", pose((-2.0, -2.0, 0.0)), (1.0, 1.0, 1.0), CARD, 7, 10,
              vertices=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
              faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])),
    ]
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    cam = Camera("rgb", K, camera_top_down((0.0, 0.0, 3.0)), 64, 48, near=0.01, far=100.0)
    return Scene("analytic", 0, shapes, [], [cam])


@pytest.fixture(scope="module")
def caster() -> TrimeshRayCaster:
    return TrimeshRayCaster(analytic_scene())


def down(x, y, z=5.0):
    return np.array([[x, y, z]]), np.array([[0.0, 0.0, -1.0]])


def test_hits_box_top_floor_and_miss(caster):
    o = np.array([[0.5, -0.2, 5.0], [3.0, -3.0, 5.0], [20.0, 0.0, 5.0], [3.0, -3.0, -1.0]])
    d = np.array([[0, 0, -2.0], [0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0]])  # unnormalized on purpose
    h = caster.cast(o, d)
    assert isinstance(h, RayHits)
    assert h.hit.tolist() == [True, True, False, True]
    assert h.range[:2] == pytest.approx([4.8, 5.0], abs=1e-6) and h.range[3] == pytest.approx(1.0, abs=1e-6)
    assert h.instance.tolist() == [2, 1, 0, 1] and h.semantic.tolist() == [9, 1, 0, 1]
    assert h.nir_reflectance == pytest.approx([0.6, 0.35, 0.0, 0.35])
    # normal faces the ray: up for rays from above, down for the ray from below the floor
    assert np.allclose(h.normal, [[0, 0, 1], [0, 0, 1], [0, 0, 0], [0, 0, -1]], atol=1e-6)
    assert h.range.dtype == np.float32 and h.instance.dtype == np.int32 and h.normal.dtype == np.float32


def test_box_side_hit_range_and_normal(caster):
    # horizontal ray at z = 0.1 aimed at the box centre along the box's local -x direction
    ax = rot_z(np.pi / 6)[:, 0]
    o = np.array([0.5, -0.2, 0.1]) + 2.0 * ax
    h = caster.cast(o[None], -ax[None])
    assert h.hit[0] and h.instance[0] == 2
    assert h.range[0] == pytest.approx(2.0 - 0.2, abs=1e-6)
    assert np.allclose(h.normal[0], ax, atol=1e-6)


def test_sphere_and_cylinder_are_exact(caster):
    # sphere radius 0.5 centred (-1.5, 1.5, 0.5): along a diagonal ray through the centre
    c = np.array([-1.5, 1.5, 0.5])
    dirn = np.array([1.0, -2.0, -3.0]) / np.sqrt(14.0)
    h = caster.cast((c - 3.0 * dirn)[None], dirn[None])
    assert h.instance[0] == 3 and h.range[0] == pytest.approx(2.5, abs=1e-6)
    assert np.allclose(h.normal[0], -dirn, atol=1e-6)
    # off-centre ray: analytic chord, not the tessellated one
    o = np.array([-1.5 + 0.3, 1.5, 5.0])
    h = caster.cast(o[None], np.array([[0, 0, -1.0]]))
    assert h.range[0] == pytest.approx(5.0 - (0.5 + np.sqrt(0.25 - 0.09)), abs=1e-6)
    # cylinder r 0.3, axis along world y at (2, *, 0.3): side hit from above and cap hit along the axis
    h = caster.cast(np.array([[2.1, 2.0, 3.0], [2.0, 5.0, 0.3]]), np.array([[0, 0, -1.0], [0, -1.0, 0]]))
    assert h.instance.tolist() == [4, 4]
    assert h.range[0] == pytest.approx(3.0 - (0.3 + np.sqrt(0.09 - 0.01)), abs=1e-6)
    assert np.allclose(h.normal[0], [0.1 / 0.3, 0, np.sqrt(0.08) / 0.3], atol=1e-6)
    assert h.range[1] == pytest.approx(5.0 - 2.5, abs=1e-6) and np.allclose(h.normal[1], [0, 1, 0], atol=1e-6)


def test_mesh_shape_hit(caster):
    # tetrahedron at (-2, -2, 0): slanted face x + y + z = 1 (object frame), hit from above at (0.2, 0.2)
    h = caster.cast(np.array([[-1.8, -1.8, 4.0]]), np.array([[0, 0, -1.0]]))
    assert h.instance[0] == 7 and h.range[0] == pytest.approx(4.0 - 0.6, abs=1e-6)
    assert np.allclose(h.normal[0], np.ones(3) / np.sqrt(3), atol=1e-6)


def test_frame_depth_is_planar_z_everywhere(caster):
    f = caster.frame(0)
    assert f.depth.shape == (48, 64) and f.rgb.shape == (48, 64, 3) and f.rgb.dtype == np.uint8
    # camera 3 m above the floor looking straight down: floor pixels have depth exactly 3 incl. corners
    floor = f.instance == 1
    assert floor[0, 0] and floor[-1, -1] and floor[0, -1] and floor[-1, 0]
    assert np.abs(f.depth[floor] - 3.0).max() < 1e-5
    top = (f.instance == 2) & (f.normal[..., 2] < -0.9999)  # box top (its sides are seen in perspective)
    assert top.sum() > 20 and np.abs(f.depth[top] - 2.8).max() < 1e-5
    assert np.allclose(f.normal[floor], [0, 0, -1], atol=1e-6)  # camera frame: facing the camera (-z)
    assert np.all(f.nir_reflectance[floor] == np.float32(0.35))
    assert f.raycaster is caster


def test_frame_far_clip_and_background():
    s = analytic_scene()
    s.cameras[0].far = 2.9
    f = TrimeshRayCaster(s).frame(0)
    assert set(np.unique(f.instance)) == {0, 2}
    assert np.all(f.depth[f.instance == 0] == 0) and np.all(f.normal[f.instance == 0] == 0)


def test_shape_to_trimesh_world_coordinates_every_kind():
    s = analytic_scene()
    kinds = {sh.kind for sh in s.shapes}
    assert kinds == {"box", "rectangle", "sphere", "cylinder", "mesh"}
    box = shape_to_trimesh(s.shapes[1])
    assert box.is_watertight and box.volume == pytest.approx(0.4 * 0.3 * 0.2)
    assert np.allclose(box.vertices.mean(0), [0.5, -0.2, 0.1])
    rect = shape_to_trimesh(s.shapes[0])
    assert len(rect.faces) == 2 and np.allclose(rect.face_normals, [0, 0, 1]) and np.allclose(rect.area, 100.0)
    sph = shape_to_trimesh(s.shapes[2])
    assert np.allclose(np.linalg.norm(sph.vertices - [-1.5, 1.5, 0.5], axis=1), 0.5)
    cyl = shape_to_trimesh(s.shapes[3])
    assert cyl.is_watertight and np.allclose(cyl.bounds, [[1.7, 1.5, 0.0], [2.3, 2.5, 0.6]], atol=1e-9)
    tet = shape_to_trimesh(s.shapes[4])
    assert np.allclose(tet.vertices, s.shapes[4].vertices + [-2, -2, 0]) and tet.volume == pytest.approx(1 / 6)
    whole = scene_to_trimesh(s)
    own = whole.face_attributes["shape_index"]
    assert sorted(set(own.tolist())) == list(range(5))
    assert sorted(set(whole.face_attributes["instance"].tolist())) == [1, 2, 3, 4, 7]
    assert len(whole.faces) == sum(len(shape_to_trimesh(x).faces) for x in s.shapes)


def test_generated_scenes_convert_and_box_tops_match_geometry():
    s = scenes.generate("warehouse_black", 4, width=80, height=60)
    whole = scene_to_trimesh(s)
    assert set(whole.face_attributes["instance"].tolist()) == {sh.instance_id for sh in s.shapes}
    f = TrimeshRayCaster(s).frame(0)
    assert (f.depth > 0).all()  # the floor fills the view of a top-down cell
    cam = s.cameras[0]
    rays = np.stack(np.meshgrid(np.arange(80) + 0.5, np.arange(60) + 0.5), -1)
    checked = 0
    for sh in s.shapes:
        if sh.kind != "box" or sh.semantic != 9:
            continue
        # pixels of a box package whose normal points up: the top face at z = centre + sz/2
        m = (f.instance == sh.instance_id) & ((f.normal.reshape(-1, 3) @ cam.T_world_cam[:3, :3].T)[:, 2] > 0.999
                                              ).reshape(60, 80)
        if not m.any():
            continue
        z_top = sh.pose[2, 3] + sh.size[2] / 2
        uv = rays[m]
        d_cam = np.column_stack([(uv - cam.K[:2, 2]) / np.diag(cam.K)[:2], np.ones(len(uv))])
        d_w = d_cam @ cam.T_world_cam[:3, :3].T
        t = (z_top - cam.T_world_cam[2, 3]) / d_w[:, 2]  # planar depth: d_cam.z == 1
        assert np.abs(f.depth[m] - t).max() < 1e-4
        checked += 1
    assert checked >= 1
    for name in ("indoor_room", "street"):
        sc = scenes.generate(name, 1, width=40, height=30)
        fr = TrimeshRayCaster(sc).frame(0)
        assert (fr.depth > 0).mean() > 0.3 and np.all(fr.depth[fr.instance == 0] == 0)


def test_labels_and_tape_lie_on_top_of_their_packages():
    """Rays from straight above through any interior point of a label or tape strip (box or bag)
    hit it, unless something stacked above (not its own package) hides it."""
    from scenes.geometry import transform as transform_points
    from scenes.mesh import shape_object_mesh

    n_bag_labels = 0
    for seed in range(6):
        s = scenes.generate("warehouse_black", seed, width=32, height=24, packages={"label_probability": 1.0})
        rc = TrimeshRayCaster(s)
        for sh in s.shapes:
            if sh.semantic not in (11, 12):
                continue
            v, _ = shape_object_mesh(sh)
            c = v.mean(0)
            p = transform_points(sh.pose, c + (v - c) * 0.95)
            h = rc.cast(p + [0.0, 0.0, 3.0], np.tile([0.0, 0.0, -1.0], (len(p), 1)))
            hit_z = p[:, 2] + 3.0 - h.range
            own = (h.instance == sh.instance_id) | ((hit_z > p[:, 2] + 0.005) & (h.instance != sh.parent_id))
            if sh.semantic == 12:  # tape may lie under a label or a crossing strip
                own |= np.isin(h.instance, [x.instance_id for x in s.shapes if x.parent_id == sh.parent_id])
            assert own.all(), (seed, sh.name)
            n_bag_labels += sh.kind == "mesh"
    assert n_bag_labels >= 3
