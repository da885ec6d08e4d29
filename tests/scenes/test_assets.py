"""Your own assets: an asset folder (box OBJ in cm, textured GLB, PLY in mm + assets.yaml with user
materials) rendered in a warehouse frame (ids, NIR, exact depth vs the trimesh cast, the GLB texture in RGB),
indoor furniture from assets, user materials merged over the built-in table, a scene generator registered
through the entry-point group and rendered by `datagen render`, and one clear error per bad asset."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh
import yaml
from PIL import Image

import scenes
from scenes.assets import AssetError, load_folder
from scenes.materials import SEMANTIC_IDS, sample_material

REPO = Path(__file__).resolve().parents[2]
NIR = {"box": 0.11, "tex": 0.22, "blob": 0.33}  # one fixed NIR per asset's user material


def write_glb(path: Path, rgb=(20, 200, 30), size=(0.25, 0.2, 0.25)) -> None:
    """A textured box (glTF is y-up: size is x, up, depth) with a base-colour texture of one colour."""
    m = trimesh.creation.box(size)
    img = Image.fromarray(np.tile(np.array(rgb, np.uint8), (8, 8, 1)))
    uv = (m.vertices[:, [0, 2]] - m.vertices[:, [0, 2]].min(0)) / np.ptp(m.vertices[:, [0, 2]], axis=0)
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=img, baseColorFactor=[255, 255, 255, 255])
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=mat)
    m.export(path)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("assets")
    trimesh.creation.box((30.0, 20.0, 15.0)).export(d / "box.obj")  # centimetres
    write_glb(d / "tex.glb")
    trimesh.creation.icosphere(subdivisions=2, radius=90.0).export(d / "blob.ply")  # millimetres
    (d / "assets.yaml").write_text(yaml.safe_dump({
        "units": "m",
        "materials": {f"test_{k}": {"albedo": [0.5, 0.4, 0.3], "nir": v, "roughness": 0.7,
                                    "note": "test value"} for k, v in NIR.items()},
        "assets": [
            {"file": "box.obj", "semantic": "box_package", "material": "test_box", "units": "cm", "stackable": True},
            {"file": "tex.glb", "semantic": "box_package", "material": "test_tex"},
            {"file": "blob.ply", "semantic": "poly_bag", "material": "test_blob", "scale": 0.001},
        ]}))
    return d


def asset_scene(folder: Path, seed: int = 2, **kw):
    return scenes.generate("warehouse", seed, width=96, height=72, camera={"height": [1.2, 1.3]},
                           packages={"count": [9, 9], "stack_probability": 0.0},
                           assets={"folders": [str(folder)], "weight": 1.0}, **kw)


def test_folder_loads_in_metres_z_up(folder):
    assets, mats = load_folder(folder, "package")
    ext = {a.name: a.extent for a in assets}
    np.testing.assert_allclose(ext["box"], (0.3, 0.2, 0.15), atol=1e-9)  # cm -> m
    np.testing.assert_allclose(ext["tex"], (0.25, 0.25, 0.2), atol=1e-9)  # y-up glTF -> z-up, height 0.2
    assert max(ext["blob"]) == pytest.approx(0.18, rel=1e-6)  # mm -> m
    for a in assets:
        assert a.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)  # stands on z = 0
    tex = next(a for a in assets if a.name == "tex")
    assert tex.texture and tex.uv is not None and tex.uv.shape == (len(tex.vertices), 2)
    assert set(mats) == {f"test_{k}" for k in NIR}


def test_warehouse_frame_of_assets_ids_nir_and_exact_depth(folder):
    from datagen.mitsuba.renderer import Renderer
    from scenes.raycast import TrimeshRayCaster

    scene = asset_scene(folder)
    placed = [s for s in scene.shapes if s.name in NIR]
    assert {s.name for s in placed} == set(NIR), "every asset kind is placed"
    assert len({s.instance_id for s in scene.shapes}) == len(scene.shapes)
    for s in placed:
        assert s.kind == "mesh" and s.material.nir_reflectance == pytest.approx(NIR[s.name])
        assert s.semantic == SEMANTIC_IDS["poly_bag" if s.name == "blob" else "box_package"]
    assert all(s.material.texture == {"kind": "image", "path": str(folder / "tex.glb")}
               for s in placed if s.name == "tex")
    assert scenes.Scene.from_json(scene.to_json()).to_json() == scene.to_json()  # uv round-trips

    frame = Renderer(variant="llvm_ad_rgb").render(scene, spp=4, denoise=False, seed=1)
    truth = TrimeshRayCaster(scene).frame()
    seen = 0
    for s in placed:
        px = frame.instance == s.instance_id
        if not px.any():
            continue
        seen += 1
        np.testing.assert_allclose(frame.nir_reflectance[px], NIR[s.name], atol=1e-6)
        np.testing.assert_array_equal(frame.semantic[px], s.semantic)
        both = px & (truth.instance == s.instance_id)
        assert both.sum() >= 0.9 * px.sum()  # the same pixels (silhouette edges may differ by a sample)
        assert np.abs(frame.depth[both].astype(np.float64) - truth.depth[both]).max() < 1e-4
        if s.name == "tex":  # the GLB's green texture gives the RGB
            rgb = frame.rgb[px].astype(np.float64).mean(0)
            assert rgb[1] > 1.5 * rgb[0] and rgb[1] > 1.5 * rgb[2], rgb
    assert seen >= 3


def test_indoor_furniture_from_assets(folder, tmp_path):
    d = tmp_path / "furniture"
    d.mkdir()
    trimesh.creation.box((1.2, 0.6, 0.75)).export(d / "desk.stl")
    sheet = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], [[0, 1, 2], [0, 2, 3]])  # open surface
    sheet.export(d / "screen.ply")
    (d / "assets.yaml").write_text(yaml.safe_dump({"assets": [
        {"file": "desk.stl", "semantic": "table", "material": "furniture_wood"},
        {"file": "screen.ply", "semantic": "decor", "material": "white_laminate"}]}))
    scene = scenes.generate("indoor_room", 3, width=32, height=24, assets={"folders": [str(d)], "count": [3, 3]})
    pieces = [s for s in scene.shapes if s.name in ("desk", "screen")]
    assert pieces and all(s.kind == "mesh" and s.vertices[:, 2].min() == 0 for s in pieces)
    assert scene.max_shapes["mesh"] == 3


def test_user_material_overrides_builtin_and_is_scoped(tmp_path):
    f = tmp_path / "mats.yaml"
    f.write_text(yaml.safe_dump({"concrete": {"albedo": [[0.9, 0.1, 0.1]], "nir": [0.91, 0.92], "note": "ours"},
                                 "our_belt": {"albedo": [0.1, 0.1, 0.1], "nir": 0.04, "note": "datasheet",
                                              "texture": {"kind": "noise", "scale": [0.01, 0.02]}}}))
    scene = scenes.generate("warehouse", 1, width=32, height=24, assets={"materials": [str(f)]})
    floor = next(s for s in scene.shapes if s.name == "floor")
    assert floor.material.name == "concrete" and 0.91 <= floor.material.nir_reflectance <= 0.92
    assert floor.material.albedo[0] == pytest.approx(0.9)
    # outside that generate call the built-in table is back
    assert 0.3 <= sample_material("concrete", np.random.default_rng(0)).nir_reflectance <= 0.45
    plain = scenes.generate("warehouse", 1, width=32, height=24)
    assert next(s for s in plain.shapes if s.name == "floor").material.nir_reflectance <= 0.45


PLUGIN = '''
"""A team's own cell: a belt of the user material and one box, in its own package."""
from pathlib import Path

import numpy as np

from scenes.builder import SceneBuilder
from scenes.materials import sample_material
from scenes.transforms import camera_top_down

CONFIG = Path(__file__).with_name("their_cell.yaml")


def validate(cfg, scene):
    pass


def max_shapes(cfg):
    return {"box": 2, "rectangle": 1}


def generate(name, seed, cfg):
    rng = np.random.default_rng(seed)
    b = SceneBuilder(name, seed)
    b.rectangle((0, 0, 0), (4.0, 4.0), sample_material("concrete", rng), "floor", name="floor")
    b.box((0, 0, 0.4), (2.0, 0.6, 0.1), sample_material("their_belt", rng), "conveyor", name="belt")
    b.box((0.1, 0.05, 0.55), (0.3, 0.2, 0.2), sample_material("brown_cardboard", rng), "box_package", name="box")
    K = np.array([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]])
    b.camera("rgb", K, camera_top_down((0, 0, cfg["camera_height"]), 0.0, 0.0, 0.0), cfg["width"], cfg["height"],
             0.05, 10.0)
    b.light("constant", np.eye(4), (1.0, 1.0, 1.0))
    return b.build(dict(cfg), max_shapes(cfg))
'''


def test_plugin_scene_with_user_material_renders_through_datagen(tmp_path):
    site = tmp_path / "site"
    pkg = site / "their_cells"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    (tmp_path / "mats.yaml").write_text(yaml.safe_dump(
        {"their_belt": {"albedo": [0.05, 0.05, 0.06], "nir": [0.07, 0.08], "roughness": [0.6, 0.8],
                        "note": "belt datasheet, 940 nm"}}))
    (pkg / "their_cell.yaml").write_text(yaml.safe_dump({
        "generator": "their_cell", "width": 32, "height": 24, "camera_height": 1.5,
        "assets": {"folders": [], "materials": [str(tmp_path / "mats.yaml")]}}))
    dist = site / "their_cells-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: their-cells\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[any2full.scenes]\ntheir_cell = their_cells\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(site), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "datagen.cli", "render", "--scene", "their_cell", "--n", "2",
                          "--out", str(out), "--spp", "1", "--no-denoise", "--sensors", "random_500",
                          "--workers", "1"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = pq.read_table(next((out / "shards").glob("*.parquet"))).to_pylist()
    assert len(rows) == 2 and {r["scene"] for r in rows} == {"their_cell"}
    for r in rows:
        belt = next(s for s in json.loads(r["scene_json"])["shapes"] if s["name"] == "belt")
        assert belt["material"]["name"] == "their_belt" and 0.07 <= belt["material"]["nir_reflectance"] <= 0.08
    # the plugin is listed beside the built-in scenes
    res = subprocess.run([sys.executable, "-c", "import scenes; print(scenes.names())"], env=env,
                         capture_output=True, text=True, timeout=60)
    assert "their_cell" in res.stdout and "warehouse" in res.stdout


def bad_folder(tmp_path: Path, name: str, mesh, entry: dict | None = None, suffix: str = ".obj") -> Path:
    d = tmp_path / name
    d.mkdir()
    f = d / f"{name}{suffix}"
    if isinstance(mesh, str):
        f.write_text(mesh)
    else:
        mesh.export(f)
    (d / "assets.yaml").write_text(yaml.safe_dump({"assets": [
        {"file": f.name, "semantic": "box_package", "material": "brown_cardboard", **(entry or {})}]}))
    return d


def test_each_bad_asset_gives_its_error(tmp_path):
    box = trimesh.creation.box((0.3, 0.2, 0.1))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    pts = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
          "end_header\n0 0 0\n1 0 0\n0 1 0\n"
    cases = {
        "open": (open_box, {}, ".obj", "not a closed manifold solid (4 open edge(s)"),
        "points": (pts, {}, ".ply", "no faces"),
        "huge": (trimesh.creation.box((40.0, 1.0, 1.0)), {}, ".stl", "40 m long after scaling (units m)"),
        "badmat": (box, {"material": "unobtainium"}, ".obj", "unknown material 'unobtainium'"),
        "badsem": (box, {"semantic": "spaceship"}, ".obj", "unknown semantic class 'spaceship'"),
        "flat": (trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False), {}, ".obj",
                 "empty: all faces are degenerate"),
        "sheet": (trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False), {}, ".ply",
                  "not a closed manifold solid (3 open edge(s)); a package must be a closed solid"),
    }
    for name, (mesh, entry, suffix, expect) in cases.items():
        d = bad_folder(tmp_path, name, mesh, entry, suffix)
        with pytest.raises(AssetError) as e:
            scenes.generate("warehouse", 0, width=32, height=24, assets={"folders": [str(d)]})
        msg = str(e.value)
        assert expect in msg and f"{name}{suffix}" in msg, (name, msg)
    # the CLI: one line naming the file, non-zero exit, nothing written
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"assets": {"folders": [str(tmp_path / "huge")]}}))
    res = subprocess.run([sys.executable, "-m", "datagen.cli", "render", "--scene", "warehouse", "--n", "1",
                          "--config", str(cfg), "--out", str(tmp_path / "o")], cwd=REPO, capture_output=True,
                         text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(REPO)))
    err = res.stderr.strip()
    assert res.returncode != 0 and "huge.stl" in err and "40 m long" in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
    # a bad user material names its file and key
    mats = tmp_path / "m.yaml"
    mats.write_text(yaml.safe_dump({"x": {"albedo": [2, 0, 0], "nir": 0.5, "note": "n"}}))
    with pytest.raises(AssetError, match=r"m\.yaml: material 'x': albedo: expected"):
        scenes.generate("warehouse", 0, width=32, height=24, assets={"materials": [str(mats)]})


def test_glb_texture_orientation_in_the_render(tmp_path):
    """Texture rows run top-down in the image and trimesh's v runs up: a slab whose texture is red in its
    top rows and on its left columns must render red at +y (v = 1) and at -x (u = 0)."""
    from datagen.mitsuba.renderer import Renderer
    from scenes.assets import Asset
    from scenes.scene import Camera, Light, Scene, Shape

    img = np.zeros((16, 16, 3), np.uint8)
    img[:, :] = (0, 0, 230)
    img[:8, :8] = (230, 0, 0)  # top-left quadrant: red
    m = trimesh.creation.box((0.4, 0.4, 0.02))
    uv = (m.vertices[:, :2] - m.vertices[:, :2].min(0)) / 0.4  # u along x, v along y
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(img), baseColorFactor=[255] * 4)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=mat)
    m.export(tmp_path / "slab.glb")
    (tmp_path / "assets.yaml").write_text(yaml.safe_dump({"up": "z", "assets": [
        {"file": "slab.glb", "semantic": "box_package", "material": "white_label"}]}))
    (a,), _ = load_folder(tmp_path, "package")
    assert isinstance(a, Asset) and a.texture
    material = a.draw_material(np.random.default_rng(0))
    T_cam = np.eye(4)
    T_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down: image x = world x, image rows = world -y
    T_cam[:3, 3] = (0.0, 0.0, 1.0)
    K = np.array([[60.0, 0, 24], [0, 60.0, 24], [0, 0, 1]])
    scene = Scene("slab", 0, [Shape("mesh", np.eye(4), a.extent, material, 1, 9, vertices=a.vertices,
                                    faces=a.faces, uv=a.uv)],
                  [Light("constant", np.eye(4), (1.0, 1.0, 1.0))], [Camera("rgb", K, T_cam, 48, 48)])
    f = Renderer(variant="llvm_ad_rgb").render(scene, spp=4, denoise=False, seed=0)
    rgb = f.rgb.astype(np.float64)
    top_left, bottom_right = rgb[14:20, 14:20].mean((0, 1)), rgb[28:34, 28:34].mean((0, 1))
    assert top_left[0] > 3 * top_left[2], top_left  # +y (image top), -x (image left): red
    assert bottom_right[2] > 3 * bottom_right[0], bottom_right


def test_shipped_example_assets_load(monkeypatch):
    monkeypatch.chdir(REPO)  # the example config's paths are relative to the repository root, as in the README
    cfg = yaml.safe_load((REPO / "configs" / "assets" / "example_skus.yaml").read_text())
    found, totes = set(), []
    for seed in range(12):
        scene = scenes.generate("warehouse", seed, width=32, height=24, **cfg, support={"weights": {"tote": 1.0}})
        found |= {s.name for s in scene.shapes if s.name.startswith("sku_")}
        totes += [s.material for s in scene.shapes if s.name == "tote_floor"]
    assert found == {"sku_box", "sku_tube", "sku_printed"}
    assert totes and all(0.35 <= m.nir_reflectance <= 0.5 for m in totes)  # the user's tote_plastic


def test_bad_asset_yaml_values_name_the_file_and_key(tmp_path):
    box = trimesh.creation.box((0.3, 0.2, 0.1))
    for entry, expect in (({"units": "furlong"}, "units: expected one of"), ({"weight": "heavy"}, "weight: expected"),
                          ({"stackable": "yes"}, "stackable: expected true or false"), ({"units": "mm", "scale": 0.001},
                                                                                "'units' or 'scale', not both"),
                          ({"size_limits": [2.0, 1.0]}, "size_limits: expected"), ({"colour": "red"}, "unknown key")):
        d = tmp_path / str(abs(hash(str(entry))))
        d.mkdir()
        box.export(d / "b.obj")
        (d / "assets.yaml").write_text(yaml.safe_dump({"assets": [
            {"file": "b.obj", "semantic": "box_package", "material": "brown_cardboard", **entry}]}))
        with pytest.raises(AssetError, match=expect) as e:
            load_folder(d, "package")
        assert str(d) in str(e.value)
