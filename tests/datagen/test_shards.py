"""datagen service building blocks that need no renderer: seeding, schema/HF metadata, the atomic
shard writer and its lock, the manifest, validate's shard checks."""

from __future__ import annotations

import json
import multiprocessing as mp
import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from datagen import manifest, schema, seeding
from datagen.validate import check_shard
from datagen.writer import ShardLock, ShardWriter, shard_name

SENSORS = ["tof_ds77c", "holes"]


def _row(i: int, h: int = 6, w: int = 8, seed: int = 3) -> dict:
    """A schema-conformant row of synthetic arrays (for writer/validator tests only)."""
    rng = np.random.default_rng(i)
    depth = rng.uniform(0.5, 4.0, (h, w)).astype(np.float32)
    row = {
        "sample_id": schema.sample_id("t", seed, i), "index": i, "seed": seed, "scene": "t",
        "scene_json": json.dumps({"i": i}), "rig_json": "{}",
        "sensors_json": json.dumps({schema.raw_column(s): {} for s in SENSORS}),
        "height": h, "width": w,
        "rgb": {"bytes": schema.encode_png(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)), "path": None},
        "depth": schema.encode_array(depth, "<f4"),
        "instance": schema.encode_array(np.ones((h, w)), "<u2"),
        "semantic": schema.encode_array(np.full((h, w), 2), "<u2"),
        "nir": schema.encode_array(np.full((h, w), 0.3), "<f4"),
        "normal": schema.encode_array(np.broadcast_to([0.0, 0.0, -1.0], (h, w, 3)), "<f4"),
        "roughness": schema.encode_unit(np.full((h, w), 0.3)), "metallic": schema.encode_unit(np.zeros((h, w))),
        "K": [float(x) for x in np.eye(3).reshape(9)], "T_world_cam": [float(x) for x in np.eye(4).reshape(16)],
    }
    for s in SENSORS:
        row[schema.raw_column(s)] = schema.encode_array(depth * (rng.random((h, w)) > 0.5), "<f4")
    return row


def _write(path, start, stop, rgs=2):
    w = ShardWriter(path, SENSORS, start, stop, rgs)
    for i in range(start, stop):
        w.add(_row(i))
    return w.commit()


def test_seeds_depend_only_on_seed_and_index():
    a, b = seeding.derive(5, 17), seeding.derive(5, 17)
    assert a == b
    assert a.sensor_rng("tof_ds77c").random(4).tolist() == b.sensor_rng("tof_ds77c").random(4).tolist()
    others = {seeding.derive(5, i).scene for i in range(200)} | {seeding.derive(6, 17).scene}
    assert len(others) == 201  # no collisions among neighbours
    assert a.scene != a.render
    assert not np.allclose(a.sensor_rng("tof_ds77c").random(4), a.sensor_rng("holes").random(4))
    # seeding version 2: 64-bit scene seeds (version 1's 31 bits gave ~230 duplicate scenes per
    # million samples), 32-bit render seeds (Mitsuba's sampler seed width)
    assert 0 <= a.scene < 2**64 and 0 <= a.render < 2**32
    assert max(seeding.derive(5, i).scene for i in range(64)) >= 2**62
    assert seeding.SEEDING_VERSION == 2
    with pytest.raises(ValueError, match="index"):
        seeding.derive(0, -1)


def test_hf_features_metadata_matches_arrow_schema():
    datasets = pytest.importorskip("datasets")
    sch = schema.arrow_schema(SENSORS)
    feats = datasets.Features.from_arrow_schema(sch)  # what `datasets` reads from the metadata
    assert isinstance(feats["rgb"], datasets.Image)
    assert feats == datasets.Features.from_dict(schema.hf_features(SENSORS))
    assert feats["depth"] == datasets.List(datasets.List(datasets.Value("float32")))
    assert feats["normal"] == datasets.List(datasets.List(datasets.List(datasets.Value("float32"))))
    assert feats["instance"] == datasets.List(datasets.List(datasets.Value("uint16")))
    # datasets' own Arrow type differs only in field names and nullability: a table of ours casts to it
    assert [f.name for f in feats.arrow_schema] == sch.names
    assert schema.sensors_of_schema(sch) == SENSORS and schema.schema_version_of(sch) == schema.SCHEMA_VERSION
    v3 = schema.arrow_schema(SENSORS, 3)  # the layout version-3 shards have, which validate checks them against
    assert v3.field("depth").type == "binary" and schema.schema_version_of(v3) == 3


def test_writer_is_atomic_streams_row_groups_and_round_trips(tmp_path):
    path = tmp_path / shard_name(0)
    w = ShardWriter(path, SENSORS, 0, 5, row_group_size=2)
    for i in range(3):
        w.add(_row(i))
    assert not path.exists() and w.tmp_path.exists()  # nothing under the final name until commit
    with pytest.raises(ValueError, match="expected sample 3"):
        w.add(_row(4))
    for i in (3, 4):
        w.add(_row(i))
    info = w.commit()
    assert path.exists() and not w.tmp_path.exists()
    assert (info.rows, info.start, info.stop, info.bytes) == (5, 0, 5, path.stat().st_size)
    pf = pq.ParquetFile(path)
    assert pf.num_row_groups == 3 and pf.metadata.row_group(0).column(0).compression == "ZSTD"
    back = schema.decode_row(schema.table_rows(pf.read())[4])
    ref = _row(4)
    assert np.array_equal(back["depth"], schema.decode_array(ref["depth"], "<f4", 6, 8))
    assert back["raw"]["holes"].tobytes() == ref["raw_holes"]
    assert back["rgb"].tobytes() == schema.decode_png(ref["rgb"]["bytes"]).tobytes()


def test_incomplete_shard_cannot_commit_and_abort_leaves_nothing(tmp_path):
    w = ShardWriter(tmp_path / shard_name(1), SENSORS, 4, 8)
    w.add(_row(4))
    with pytest.raises(ValueError, match="expected up to 8"):
        w.commit()
    w.abort()
    assert list(tmp_path.iterdir()) == []


def _hold_lock(path, ready, release):
    lock = ShardLock(path)
    assert lock.acquire()
    ready.set()
    release.wait(20)
    lock.release()


def test_shard_lock_excludes_other_processes_and_dies_with_holder(tmp_path):
    path = tmp_path / shard_name(0)
    ctx = mp.get_context("spawn")
    ready, release = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_hold_lock, args=(path, ready, release))
    p.start()
    assert ready.wait(60)
    assert not ShardLock(path).acquire()
    p.kill()  # SIGKILL: the kernel drops the flock, so the shard can be taken over
    p.join()
    lock = ShardLock(path)
    assert lock.acquire()
    lock.release()
    assert not lock.path.exists()


def test_manifest_identity_and_shard_records(tmp_path):
    ds = {"scene": "t", "seed": 1, "n": 6}
    run = manifest.run_record(["datagen", "render"], "local", 2)
    manifest.start_run(tmp_path, ds, 2, run)
    with pytest.raises(manifest.ManifestError, match="another dataset"):
        manifest.start_run(tmp_path, {**ds, "seed": 2}, 2, run)
    info = _write(tmp_path / shard_name(0), 0, 4)
    m = manifest.record_shard(tmp_path, info)
    assert not m["complete"] and m["shards"][shard_name(0)]["sha256"] == info.sha256
    m = manifest.record_shard(tmp_path, _write(tmp_path / shard_name(1), 4, 6))
    assert m["complete"] and len(m["runs"]) == 1
    assert "pyarrow" in m["runs"][0]["versions"]
    manifest.start_run(tmp_path, {**ds, "seed": 2}, 1, run, replace=True)
    assert manifest.read(tmp_path)["shards"] == {}
    (tmp_path / manifest.MANIFEST_NAME).write_text('{"format": "x"}')
    with pytest.raises(manifest.ManifestError, match="not an any2full"):
        manifest.read(tmp_path)


def test_check_shard_names_rows_with_nan_and_bad_sizes(tmp_path):
    path = tmp_path / shard_name(0)
    rows = [_row(i) for i in range(3)]
    rows[1]["depth"] = schema.encode_array(np.full((6, 8), np.nan), "<f4")
    w = ShardWriter(path, SENSORS, 0, 3)
    with pytest.raises(ValueError, match="raw_holes: map has 12 bytes, expected 6x8"):
        w.add(dict(rows[2], raw_holes=b"\x00" * 12, index=0))  # the writer refuses a map of the wrong size
        w._flush()
    w.abort()
    w = ShardWriter(path, SENSORS, 0, 3)
    for r in rows:
        w.add(r)
    info = w.commit()
    # a shard written by other code: a 3x8 raw map in a 6x8 row, and a ragged one
    import pyarrow as pa

    from datagen import arrays

    t = pq.read_table(path)
    maps = [arrays.wrap(np.zeros((h, 8), np.float32), "<f4", h, 8) for h in (6, 6, 3)]
    t = t.set_column(t.schema.get_field_index("raw_holes"), t.schema.field("raw_holes"), pa.chunked_array(maps))
    ragged = pa.array([[[1.0, 2.0], [3.0]]] * 3, t.schema.field("raw_tof_ds77c").type)
    t = t.set_column(t.schema.get_field_index("raw_tof_ds77c"), t.schema.field("raw_tof_ds77c"), ragged)
    pq.write_table(t, path)
    problems = [str(p) for p in check_shard(path, None, SENSORS, {"seed": 3, "scene": "t"})]
    assert any("row 1" in p and "depth has 48 NaN/inf" in p for p in problems), problems
    assert any("row 2" in p and "raw_holes" in p and "expected 6x8" in p for p in problems), problems
    assert any("row 0" in p and "raw_tof_ds77c" in p and "ragged" in p for p in problems), problems
    info = _write(path, 0, 3)
    os.truncate(path, path.stat().st_size // 2)
    problems = [str(p) for p in check_shard(path, info.to_dict(), SENSORS, {})]
    assert any("truncated" in p for p in problems) and any("not a readable Parquet" in p for p in problems)
