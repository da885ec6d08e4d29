"""scenes/: determinism, every generator, config overrides and errors, the material table."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import scenes
from scenes import SceneConfigError
from scenes.materials import (
    MATERIALS,
    SEMANTIC_CLASSES,
    TEXTURE_KEYS,
    TEXTURE_KINDS,
    bake_texture,
    evaluate_texture,
    sample_material,
    texture_weight,
)
from scenes.packages import size_class_of
from scenes.scene import SHAPE_KINDS, Material, Scene

ALL = ("indoor_room", "street", "warehouse", "warehouse_black")
SMALL = {"width": 64, "height": 48}


def small(name: str) -> dict:
    return {"width": 76, "height": 22} if name == "street" else dict(SMALL)


def test_names_lists_every_scene():
    assert set(ALL) <= set(scenes.names())
    assert scenes.names() == sorted(scenes.names())


@pytest.mark.parametrize("name", ALL)
def test_same_seed_same_scene_and_json(name):
    a = scenes.generate(name, 123, **small(name))
    np.random.seed(999)  # the global RNG must not matter
    b = scenes.generate(name, 123, **small(name))
    assert a.to_json() == b.to_json()
    for sa, sb in zip(a.shapes, b.shapes):
        assert np.array_equal(sa.pose, sb.pose) and sa.material == sb.material
    assert Scene.from_json(a.to_json()).to_json() == a.to_json()
    assert scenes.generate(name, 124, **small(name)).to_json() != a.to_json()


@pytest.mark.parametrize("name", ALL)
def test_generated_scene_is_well_formed(name):
    for seed in range(6):
        s = scenes.generate(name, seed, **small(name))
        ids = [sh.instance_id for sh in s.shapes]
        assert len(ids) == len(set(ids)) and min(ids) >= 1
        idset = set(ids)
        counts = dict.fromkeys(SHAPE_KINDS, 0)
        for sh in s.shapes:
            counts[sh.kind] += 1
            assert sh.semantic in SEMANTIC_CLASSES and sh.semantic != 0
            assert sh.parent_id == 0 or sh.parent_id in idset
            assert np.allclose(sh.pose[:3, :3] @ sh.pose[:3, :3].T, np.eye(3), atol=1e-9)
            assert np.isclose(np.linalg.det(sh.pose[:3, :3]), 1.0)
            m = sh.material
            assert m.name in MATERIALS
            assert all(0.0 <= c <= 1.0 for c in m.albedo) and 0.0 <= m.nir_reflectance <= 1.0
            assert 0.0 <= m.roughness <= 1.0 and 0.0 <= m.metallic <= 1.0
            if m.texture is not None:
                assert set(m.texture) <= set(TEXTURE_KEYS) and m.texture["kind"] in TEXTURE_KINDS
                assert m.texture["scale"] > 0 and len(m.texture["albedo2"]) == 3
            if sh.kind == "mesh":
                assert sh.vertices.shape[1] == 3 and sh.faces.max() < len(sh.vertices)
                assert len(sh.vertices) <= s.max_shapes["mesh_vertices"]
                assert len(sh.faces) <= s.max_shapes["mesh_faces"]
            else:
                assert all(x > 0 for x in sh.size[:2]) and sh.vertices is None
        for kind, n in counts.items():  # the pool bound holds for every seed
            assert n <= s.max_shapes[kind], (kind, n, s.max_shapes[kind])
        assert s.max_shapes == scenes.max_shapes(name, **small(name))
        cam = s.cameras[0]
        assert (cam.width, cam.height) == (small(name)["width"], small(name)["height"])
        assert np.allclose(cam.T_world_cam[:3, :3] @ cam.T_world_cam[:3, :3].T, np.eye(3))
        assert s.lights and all(light.weight > 0 for light in s.lights)
        if name == "indoor_room":  # a closed room: its window's sky panel is the only daylight
            assert {light.kind for light in s.lights} == {"area"}
        else:
            assert any(light.kind == "constant" for light in s.lights)


def test_indoor_room_is_closed_but_for_the_sky_panel():
    """Every ray from the camera that leaves the room without hitting a shape goes through the window's
    sky panel, so an environment light would be invisible inside (the generator has none)."""
    from scenes.raycast import TrimeshRayCaster

    checked = 0
    for seed in range(6):
        s = scenes.generate("indoor_room", seed, **small("indoor_room"))
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(20000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = s.cameras[0].T_world_cam[:3, 3]
        miss = ~TrimeshRayCaster(s).cast(np.broadcast_to(o, d.shape).copy(), d).hit
        window = s.params["derived"]["window_wall"]
        if window < 0:
            assert not miss.any(), seed
            continue
        panels = [lt for lt in s.lights if lt.kind == "area" and lt.pose[:3, 2] @ (o - lt.pose[:3, 3]) > 0.3]
        through = np.zeros(len(d), bool)
        for lt in panels:  # rays that meet the panel rectangle from its emitting side
            n, c = lt.pose[:3, 2], lt.pose[:3, 3]
            t = ((c - o) @ n) / (d @ n)
            p = o + t[:, None] * d - c
            u, v = p @ lt.pose[:3, 0], p @ lt.pose[:3, 1]
            through |= (t > 0) & (np.abs(u) <= lt.size[0] / 2) & (np.abs(v) <= lt.size[1] / 2)
        assert miss.any() and through[miss].all(), seed
        checked += 1
    assert checked > 0


def test_intrinsics_scale_with_resolution():
    full = scenes.generate("warehouse_black", 5)
    half = scenes.generate("warehouse_black", 5, width=320, height=240)
    assert (full.cameras[0].width, full.cameras[0].height) == (640, 480)
    Kf, Kh = full.cameras[0].K, half.cameras[0].K
    assert np.allclose(Kh[:2], Kf[:2] / 2) and np.allclose(Kh[2], [0, 0, 1])
    assert np.array_equal(full.cameras[0].T_world_cam, half.cameras[0].T_world_cam)
    st = scenes.generate("street", 0)
    K = st.cameras[0].K
    assert (st.cameras[0].width, st.cameras[0].height) == (1216, 352)
    assert abs(K[0, 0] - 721.5377) < 0.011 * 721.5377 and abs(K[0, 2] - 609.5593) <= 3.0001


def test_warehouse_rig_camera_and_packages():
    n_black = n_pkg = 0
    classes = set()
    for seed in range(12):
        s = scenes.generate("warehouse_black", seed, **SMALL)
        cam = s.cameras[0].T_world_cam
        assert cam[:3, 2] @ np.array([0, 0, -1.0]) > np.cos(np.deg2rad(4))  # looks (nearly) straight down
        tof = s.rig["tof"]
        assert np.allclose(tof[:3, :3], cam[:3, :3])
        base = np.linalg.norm(tof[:3, 3] - cam[:3, 3])
        assert 0.02 - 1e-9 <= base <= 0.05 + 1e-9
        pk = [sh for sh in s.shapes if SEMANTIC_CLASSES[sh.semantic] in ("box_package", "poly_bag")]
        assert len(pk) == s.params["derived"]["packages_placed"] <= s.params["max_packages"]
        support_top = min(sh.pose[2, 3] - (sh.size[2] / 2 if sh.kind == "box" else 0.0) for sh in pk) if pk else None
        if support_top is not None:
            assert 1.2 - 0.05 <= cam[2, 3] - support_top <= 2.5 + 1e-6
        for sh in pk:
            n_pkg += 1
            black = sh.material.name.startswith("black")
            n_black += black
            if black:
                assert sh.material.nir_reflectance <= 0.1 and max(sh.material.albedo) < 0.06
            dims = sh.size if sh.kind == "box" else tuple(sh.vertices.max(0) - sh.vertices.min(0))
            classes.add(size_class_of(dims))
            if sh.kind == "mesh":
                m = trimesh.Trimesh(sh.vertices, sh.faces, process=False)
                assert m.is_watertight and m.volume > 0 and 200 <= len(sh.faces) <= 800
        labels = [sh for sh in s.shapes if SEMANTIC_CLASSES[sh.semantic] in ("label", "tape")]
        assert all(s.instance_table()[sh.parent_id].semantic in (9, 10) for sh in labels)
    assert n_pkg > 40
    assert 0.35 < n_black / n_pkg < 0.65  # default about half
    assert classes == {"small", "medium", "large"}
    common = [sh for seed in range(12) for sh in scenes.generate("warehouse", seed, **SMALL).shapes
              if sh.material.name.startswith("black") and sh.semantic in (9, 10)]
    assert len(common) <= 2  # ~0.5 % black in the common case


def test_street_rig_is_kitti_like():
    s = scenes.generate("street", 3, **small("street"))
    cam = s.cameras[0].T_world_cam
    assert 1.63 <= cam[2, 3] <= 1.67
    lidar = s.rig["lidar"]
    assert 1.71 <= lidar[2, 3] <= 1.75
    fwd = lidar[:3, 0]
    assert np.isclose((cam[:3, 3] - lidar[:3, 3])[:2] @ fwd[:2], 0.27)
    assert cam[:3, 2] @ fwd > np.cos(np.deg2rad(3))  # camera optical axis along the lidar's x (forward)
    far = max(sh.pose[0, 3] for sh in s.shapes if SEMANTIC_CLASSES[sh.semantic] == "building")
    assert far > 80.0 and s.cameras[0].far >= 80.0
    kinds = {SEMANTIC_CLASSES[sh.semantic] for sh in s.shapes}
    assert {"road", "sidewalk", "building", "car", "pole", "vegetation", "window"} <= kinds


def test_overrides_merge_nested_and_change_the_scene():
    s = scenes.generate("warehouse_black", 1, packages={"count": [12, 12], "black_fraction": 1.0}, **SMALL)
    assert s.params["packages"]["count"] == [12, 12]
    assert s.params["packages"]["label_probability"] == scenes.load_config("warehouse_black")["packages"][
        "label_probability"]
    pk = [sh for sh in s.shapes if sh.semantic in (9, 10)]
    assert pk and all(sh.material.name.startswith("black") for sh in pk)
    s0 = scenes.generate("warehouse_black", 1, packages={"count": [0, 0]}, **SMALL)
    assert not [sh for sh in s0.shapes if sh.semantic in (9, 10)]
    assert scenes.generate("indoor_room", 2, camera={"height": [1.5, 1.5]}, **SMALL).cameras[0].T_world_cam[2, 3] \
        == pytest.approx(1.5)


@pytest.mark.parametrize("overrides, key", [
    ({"widht": 64}, "widht"),
    ({"packages": {"cuont": [1, 2]}}, "packages.cuont"),
    ({"width": "640"}, "width"),
    ({"width": 64.0}, "width"),
    ({"width": True}, "width"),
    ({"packages": {"count": [1]}}, "packages.count"),
    ({"packages": 3}, "packages"),
    ({"packages": {"black_fraction": 1.5}}, "packages.black_fraction"),
    ({"packages": {"count": [9, 3]}}, "packages.count"),
    ({"packages": {"count": [3, 31]}}, "packages.count"),
    ({"support": {"weights": {"conveyor": 1.0, "shelf": 1.0}}}, "support.weights"),
    ({"camera": {"height": [0.1, 2.0]}}, "camera.height"),
    ({"width": 0}, "width"),
    ({"spp": 4}, "spp"),
])
def test_bad_overrides_give_one_clear_error(overrides, key):
    with pytest.raises(SceneConfigError) as e:
        scenes.generate("warehouse_black", 0, **overrides)
    assert key in str(e.value) and "warehouse_black" in str(e.value)
    assert isinstance(e.value, ValueError)


def test_bad_scene_name_lists_valid_names():
    with pytest.raises(SceneConfigError) as e:
        scenes.generate("warehous", 0)
    msg = str(e.value)
    assert "warehous" in msg and all(n in msg for n in ALL)
    with pytest.raises(SceneConfigError):
        scenes.load_config("nope")
    with pytest.raises(SceneConfigError, match="seed"):
        scenes.generate("warehouse", -1)


def test_every_config_has_top_level_resolution_and_no_spp():
    for n in scenes.names():
        cfg = scenes.load_config(n)
        assert isinstance(cfg["width"], int) and isinstance(cfg["height"], int) and "spp" not in cfg


def test_material_table_and_sampling():
    assert SEMANTIC_CLASSES[0] == "background"
    rng = np.random.default_rng(0)
    for name in MATERIALS:
        m = sample_material(name, rng)
        assert isinstance(m, Material) and m.name == name
        spec = MATERIALS[name]
        assert spec.nir[0] <= m.nir_reflectance <= spec.nir[1]
    # the issue's NIR ranges
    issue = {"black_poly_mailer": (0.02, 0.06), "black_plastic_wrap": (0.02, 0.06), "black_cardboard": (0.05, 0.1),
             "brown_cardboard": (0.5, 0.7), "white_label": (0.8, 0.9), "conveyor_rubber": (0.05, 0.1),
             "painted_wall": (0.6, 0.8), "asphalt": (0.1, 0.2), "vegetation": (0.4, 0.6)}
    for name, (lo, hi) in issue.items():
        assert lo <= MATERIALS[name].nir[0] <= MATERIALS[name].nir[1] <= hi, name
    assert MATERIALS["car_paint"].nir[1] - MATERIALS["car_paint"].nir[0] >= 0.5
    a = sample_material("brown_cardboard", np.random.default_rng(7))
    assert a == sample_material("brown_cardboard", np.random.default_rng(7))
    with pytest.raises(SceneConfigError, match="unknown material"):
        sample_material("unobtainium", rng)


def test_textures_evaluate_as_documented():
    u = np.array([0.01, 0.03, 0.01, 0.03])
    v = np.array([0.01, 0.01, 0.03, 0.03])
    w = texture_weight({"kind": "checker", "scale": 0.02, "albedo2": [0, 0, 0]}, u, v)
    assert w.tolist() == [0.0, 1.0, 1.0, 0.0]
    w = texture_weight({"kind": "stripes", "scale": 0.04, "albedo2": [0, 0, 0]}, np.array([0.01, 0.03]),
                       np.zeros(2))
    assert w.tolist() == [0.0, 1.0]
    tex = {"kind": "noise", "scale": 0.1, "albedo2": [0.0, 0.0, 0.0], "seed": 5}
    g = np.linspace(0, 1, 50)
    n1 = texture_weight(tex, g, g[::-1])
    assert np.array_equal(n1, texture_weight(tex, g, g[::-1])) and 0 <= n1.min() and n1.max() <= 1 and n1.std() > 0.05
    assert not np.array_equal(n1, texture_weight({**tex, "seed": 6}, g, g[::-1]))
    m = Material("x", (1.0, 0.5, 0.25), 0.5, texture={"kind": "checker", "scale": 0.5, "albedo2": [0.0, 0.0, 0.0]})
    rgb = evaluate_texture(m, np.array([0.25, 0.75]), np.array([0.25, 0.25]))
    assert np.allclose(rgb, [[1.0, 0.5, 0.25], [0, 0, 0]])
    img = bake_texture(m, 1.0, 0.5, pixels_per_metre=10)
    assert img.shape == (5, 10, 3) and img.dtype == np.float32


def test_lights_point_into_the_scene():
    for seed in range(8):
        w = scenes.generate("warehouse_black", seed, **SMALL)
        cam_z = w.cameras[0].T_world_cam[2, 3]
        areas = [x for x in w.lights if x.kind == "area"]
        assert 2 <= len(areas) <= 4
        for a in areas:  # LED panels above the camera, emitting (+z of the pose) downward
            assert a.pose[2, 2] < -0.999 and a.pose[2, 3] > cam_z and min(a.radiance) > 0
        room = scenes.generate("indoor_room", seed, **SMALL)
        W, D, H = room.params["derived"]["room"]
        centre = np.array([W / 2, D / 2, H / 2])
        for a in (x for x in room.lights if x.kind == "area"):
            p = a.pose[:3, 3]
            if a.pose[2, 2] < -0.999:  # ceiling lamps and floor-lamp diffusers: down, inside the room
                assert 0 < p[0] < W and 0 < p[1] < D and 0 < p[2] < H
            else:  # the window's sky: outside the walls, facing into the room
                assert not (0 < p[0] < W and 0 < p[1] < D) and a.pose[:3, 2] @ (centre - p) > 0
            assert np.isclose(np.linalg.det(a.pose[:3, :3]), 1.0) and min(a.radiance) > 0
        st = scenes.generate("street", seed, **small("street"))
        sun = [x for x in st.lights if x.kind == "directional"]
        assert len(sun) == 1 and sun[0].pose[2, 2] < -np.sin(np.deg2rad(14.9))  # travels downward
        assert np.isclose(np.linalg.det(sun[0].pose[:3, :3]), 1.0)


def _separation(a, b) -> float:
    """Signed separation of two yawed footprint rectangles (m): > 0 gap (largest separating-axis
    gap), < 0 penetration (smallest overlap over the four axes)."""
    def corners(sh):
        sx, sy = (sh.size[0], sh.size[1]) if sh.kind == "box" else tuple(np.ptp(sh.vertices[:, :2], axis=0))
        loc = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2
        return loc @ sh.pose[:2, :2].T + sh.pose[:2, 3]

    ca, cb = corners(a), corners(b)
    best_gap, best_overlap = -np.inf, np.inf
    for c in (ca, cb):
        for k in range(2):
            axis = c[(k + 1)] - c[k]
            axis = np.array([-axis[1], axis[0]]) / np.linalg.norm(axis)
            pa, pb = ca @ axis, cb @ axis
            gap = max(pb.min() - pa.max(), pa.min() - pb.max())
            best_gap = max(best_gap, gap)
            best_overlap = min(best_overlap, -gap)
    return best_gap if best_gap > 0 else -best_overlap


def test_packages_touch_but_do_not_interpenetrate():
    touching = total = 0
    for seed in range(10):
        s = scenes.generate("warehouse_black", seed, **SMALL)
        pk = [sh for sh in s.shapes if sh.semantic in (9, 10)]
        bottom = {sh.instance_id: sh.pose[2, 3] - (sh.size[2] / 2 if sh.kind == "box" else 0.0) for sh in pk}
        for a in pk:
            seps = [_separation(a, b) for b in pk if b is not a and abs(bottom[a.instance_id] - bottom[b.instance_id])
                    < 1e-6]
            if seps:
                total += 1
                touching += min(seps) < 0.006
                assert min(seps) > -0.004, (seed, a.name, min(seps))  # same-level neighbours never overlap
    assert total > 20 and touching / total > 0.5


@pytest.mark.parametrize("name, overrides", [
    ("indoor_room", {"room": {"width": [2.0, 2.0], "depth": [2.0, 2.0], "height": [2.0, 2.0]}}),
    ("indoor_room", {"furniture": {"tables": [2, 2], "chairs_per_table": [6, 6], "shelves": [3, 3],
                                   "shelf_levels": [5, 5], "items_per_level": [8, 8], "sofas": [1, 1]}}),
    ("street", {"street": {"length": [20.0, 20.0], "building_width": [3.0, 3.0]}, "oncoming_cars": [3, 3]}),
    ("warehouse_black", {"packages": {"count": [30, 30]}, "support": {"weights": {"conveyor": 0.0, "pallet": 0.0}}}),
    ("warehouse_black", {"max_packages": 4, "packages": {"count": [4, 4], "stack_probability": 1.0}}),
])
def test_extreme_valid_configs_generate_within_bounds(name, overrides):
    for seed in range(15):
        s = scenes.generate(name, seed, width=16, height=12, **overrides)
        for kind in SHAPE_KINDS:
            assert sum(sh.kind == kind for sh in s.shapes) <= s.max_shapes[kind]


def test_scene_json_identical_across_processes():
    """No hash-order or global-state dependence: fresh interpreters with different hash seeds agree."""
    import hashlib
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = ("import hashlib, scenes; print(';'.join(hashlib.sha256(scenes.generate(n, 42, width=32, height=24)"
            ".to_json().encode()).hexdigest() for n in scenes.names()))")
    repo = str(Path(__file__).resolve().parents[2])
    outs = []
    for hs in ("1", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": hs, "PYTHONPATH": repo}
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=repo,
                           timeout=120)
        assert r.returncode == 0, r.stderr
        outs.append(r.stdout.strip())
    here = ";".join(hashlib.sha256(scenes.generate(n, 42, width=32, height=24).to_json().encode()).hexdigest()
                    for n in scenes.names())
    assert outs[0] == outs[1] == here
