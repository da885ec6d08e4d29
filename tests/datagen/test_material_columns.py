"""The optional `roughness` / `metallic` shard columns: written by datagen from the scene's materials,
round-tripped through Parquet, accepted by `datagen validate` with or without them, and read by the
trainer, so the ToF's specular term runs at training time as at render time."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
from analytic_raycaster import look_at, make_K

import sensors
from datagen import schema
from datagen.sample import SampleSpec, build_row
from datagen.validate import check_shard
from datagen.writer import ShardWriter, shard_name
from scenes.raycast import TrimeshRayCaster
from scenes.scene import Camera, Material, Scene, Shape
from sensors.tof_radiometry import frame_materials

W, H, FX = 96, 72, 84.0


def _plate_scene(tilt_deg: float, rig: bool) -> Scene:
    """A glossy black film (NIR 0.03, roughness 0.3) 1.5 m ahead, its normal tilted by `tilt_deg`
    about the vertical axis, in front of a matte steel-free wall; `rig` puts the ToF 3 cm aside."""
    t = np.radians(tilt_deg)
    n = np.array([-np.cos(t), np.sin(t), 0.0])  # plate normal, facing the camera at the origin
    x = np.cross([0.0, 0.0, 1.0], n)
    x /= np.linalg.norm(x)
    plate = np.eye(4)
    plate[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    plate[:3, 3] = (1.5, 0.0, 0.0)
    film = Material("black_film", (0.02, 0.02, 0.02), 0.03, roughness=0.3)
    steel = Material("steel", (0.6, 0.6, 0.6), 0.5, roughness=0.4, metallic=1.0)
    rod = np.eye(4)
    rod[:3, 3] = (1.4, 0.0, 0.45)  # a small metallic bar above the plate (metallic != 0 somewhere)
    shapes = [Shape("rectangle", plate, (1.2, 1.2, 0.0), film, 1, 10),
              Shape("box", rod, (0.05, 0.6, 0.05), steel, 2, 13)]
    T_wc = look_at((0, 0, 0), (1, 0, 0))
    rig_d = {}
    if rig:
        T_wt = T_wc.copy()
        T_wt[:3, 3] += T_wc[:3, 0] * 0.03
        rig_d = {"tof": T_wt}
    return Scene("plate", 0, shapes, [], [Camera("c", make_K(W, H, FX), T_wc, W, H)], rig=rig_d)


def _shard(tmp_path, scenes_: list[Scene], drop_material: bool = False):
    spec = SampleSpec("plate", 0, {}, ())
    path = tmp_path / "shards" / shard_name(0)
    path.parent.mkdir(parents=True, exist_ok=True)
    w = ShardWriter(path, [], 0, len(scenes_))
    frames = []
    for i, sc in enumerate(scenes_):
        f = TrimeshRayCaster(sc).frame(0)
        frames.append(f)
        w.add(build_row(spec, i, sc, f, {}, "{}"))
    info = w.commit()
    if drop_material:
        t = pq.read_table(path).drop_columns(list(schema.MATERIAL_COLUMNS))
        pq.write_table(t, path, compression="zstd")
        info = None
    return path, info, frames


def test_roughness_and_metallic_round_trip_through_a_shard(tmp_path):
    path, info, (f,) = _shard(tmp_path, [_plate_scene(20.0, False)])
    rough, metal = frame_materials(f)
    assert metal is not None and metal.max() == 1.0 and np.isclose(rough[f.instance == 1], 0.3).all()
    row = schema.table_rows(pq.read_table(path))[0]
    assert row["roughness"].shape == row["metallic"].shape == (H, W)
    assert row["roughness"].dtype == row["metallic"].dtype == np.uint8  # 1 byte a pixel
    back = schema.decode_row(row)
    assert np.abs(back["roughness"] - rough).max() <= 0.5 / 255 + 1e-7
    assert np.abs(back["metallic"] - metal).max() <= 0.5 / 255 + 1e-7
    assert (back["roughness"][f.instance == 0] == 1.0).all()  # no hit: matte
    assert check_shard(path, info.to_dict(), {}, {"seed": 0, "scene": "plate"}) == []

    from trainer.data.shards import ShardDataset

    ds = ShardDataset(tmp_path, split="all", labels=list(schema.MATERIAL_COLUMNS))
    s = ds[0]
    np.testing.assert_array_equal(s.roughness, back["roughness"])
    np.testing.assert_array_equal(s.metallic, back["metallic"])


def test_validate_accepts_version2_shards_without_material_columns_and_rejects_one_alone(tmp_path):
    path, _, _ = _shard(tmp_path, [_plate_scene(0.0, False)], drop_material=True)
    assert check_shard(path, None, {}, {"seed": 0, "scene": "plate"}) == []
    from trainer.data.shards import ShardDataset

    s = ShardDataset(tmp_path, split="all", labels=list(schema.MATERIAL_COLUMNS))[0]
    assert s.roughness is None and s.metallic is None
    t = pq.read_table(path)
    t = t.append_column("roughness", pq.read_table(_shard(tmp_path / "b", [_plate_scene(0.0, False)])[0])
                        .column("roughness"))
    pq.write_table(t, path)
    problems = [str(p) for p in check_shard(path, None, {}, {})]
    assert any("roughness" in p and "both or neither" in p for p in problems), problems


@pytest.mark.parametrize("rig", [False, True], ids=["fast-path", "gbuffer-rays"])
def test_glossy_plate_loses_its_return_at_45_deg_at_training_time_as_at_render_time(tmp_path, rig):
    from trainer.data.build import configure_shards
    from trainer.data.raw_input import RawInput
    from trainer.data.shards import ShardDataset

    _, _, frames = _shard(tmp_path, [_plate_scene(0.0, rig), _plate_scene(45.0, rig)])
    ri = RawInput("tof_ds77c")
    ds = configure_shards(ShardDataset(tmp_path, split="all"), "test", [ri])
    tof = sensors.get("tof_ds77c")
    assert tof.params.specular
    centre = (slice(H // 2 - 6, H // 2 + 6), slice(W // 2 - 6, W // 2 + 6))
    got = {}
    for k, tilt in enumerate((0.0, 45.0)):
        s = ds[k]
        assert s.roughness is not None
        render = tof(frames[k], np.random.default_rng(0)).depth  # render time: the scene's materials
        train = ri(s, np.random.default_rng(0))  # training time: the shard's columns
        got[tilt] = (render[centre] > 0).mean(), (train[centre] > 0).mean()
    # head on, the black film glints back (specular lobe); at 45 deg the pulse goes away
    assert got[0.0][0] > 0.95 and got[0.0][1] > 0.95, got
    assert got[45.0][0] == 0.0 and got[45.0][1] == 0.0, got
    # an older shard without the columns: diffuse only, so the film never returns
    _shard(tmp_path / "old", [_plate_scene(0.0, rig)], drop_material=True)
    old = configure_shards(ShardDataset(tmp_path / "old", split="all"), "test", [ri])[0]
    assert old.roughness is None and (ri(old, np.random.default_rng(0))[centre] == 0).all()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -0.5])
def test_build_row_names_a_non_finite_or_negative_depth_or_map(bad):
    """The row encoder's guard (two reductions in the usual case) still rejects one bad pixel, in the
    depth and in a sensor's float map, and accepts zeros and -0.0."""
    sc = _plate_scene(20.0, True)
    f = TrimeshRayCaster(sc).frame(0)
    spec = SampleSpec("plate", 0, {}, ("tof_ds77c",))
    tof = sensors.get("tof_ds77c")
    raw = tof(f, np.random.default_rng(0))
    f.depth[3, 4] = -0.0
    build_row(spec, 5, sc, f, {"tof_ds77c": raw}, "{}", {"tof_ds77c": "tof"})
    depth = f.depth.copy()
    f.depth[7, 9] = bad
    with pytest.raises(ValueError, match="sample 5: depth has 1 non-finite or negative pixels"):
        build_row(spec, 5, sc, f, {"tof_ds77c": raw}, "{}", {"tof_ds77c": "tof"})
    f.depth = depth
    raw.extras["amplitude"][1, 2] = bad
    with pytest.raises(ValueError, match="sample 5: amplitude of tof_ds77c has 1 non-finite"):
        build_row(spec, 5, sc, f, {"tof_ds77c": raw}, "{}", {"tof_ds77c": "tof"})
