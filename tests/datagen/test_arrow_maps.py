"""Schema version 4: every column of a shard written by datagen's writer reads back with no project code,
through `datasets` (.with_format("numpy")), pyarrow alone, Polars and DuckDB; older shards still load."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from shard_fixtures import MODELS, fixture_row, write_shards

from datagen import arrays, schema
from datagen.writer import ShardWriter
from trainer.data.shards import ShardDataset

H, W = 12, 16


def _shard(tmp_path, n=3, h=H, w=W):
    rows = [fixture_row(i, h, w) for i in range(n)]
    path = tmp_path / "part-00000.parquet"
    wr = ShardWriter(path, MODELS, 0, n, row_group_size=2)
    for r in rows:
        wr.add(r)
    wr.commit()
    return path, rows


def _expected(row: dict, c: str):
    """What column c of a fixture row should read back as (maps as arrays after the storage codec)."""
    v = row[c]
    if schema.is_map_column(c):
        a = schema.decode_map(c, v, row["height"], row["width"])
        codec = schema.store_codec(c)
        return codec(a) if codec else a
    return v


def test_round_trip_through_datasets_numpy_format(tmp_path):
    datasets = pytest.importorskip("datasets")
    path, rows = _shard(tmp_path)
    ds = datasets.load_dataset("parquet", data_files=str(path), split="train", cache_dir=str(tmp_path / "hf"))
    assert ds.features == datasets.Features.from_dict(schema.hf_features(MODELS))
    got = ds.with_format("numpy")
    maps = [c for c in rows[0] if schema.is_map_column(c)]
    assert {"depth", "normal", "instance", "roughness", "raw_tof_ds77c", "amp_tof_ds77c",
            "reasons_tof_ds77c"} <= set(maps)
    for i, row in enumerate(rows):
        r = got[i]
        for c in row:
            want = _expected(row, c)
            if c in maps:
                # integer maps come back as int64 (datasets' numpy formatter widens every integer)
                assert r[c].shape == want.shape and np.array_equal(r[c], want), c
                assert r[c].dtype == (want.dtype if want.dtype.kind == "f" else np.int64), c
            elif c == "rgb":
                assert np.array_equal(r[c], schema.decode_rgb(row[c]["bytes"]))
            elif c.startswith("points_"):
                assert r[c] == row[c]  # binary, as before (a variable-length N x 5 list)
            elif isinstance(want, list):  # K, poses: the numpy formatter makes every float float32
                assert np.array_equal(r[c], np.float32(want)) and ds[i][c] == want, c
            else:
                assert r[c] == want, c
    assert got[0]["depth"].shape == (H, W) and got[0]["normal"].shape == (H, W, 3)
    assert ds.features["instance"].feature.feature.dtype == "uint16"  # the stored type says uint16


def test_round_trip_through_pyarrow_alone(tmp_path):
    path, rows = _shard(tmp_path)
    t = pq.read_table(path)
    for c in rows[0]:
        col = t.column(c).combine_chunks()
        if schema.is_map_column(c):
            flat = col.flatten().flatten()  # plain pyarrow: the leaf values of every row, in row order
            if schema.channels_of(c) > 1:
                flat = flat.flatten()
            want = np.stack([_expected(r, c) for r in rows])
            assert np.array_equal(flat.to_numpy().reshape(want.shape), want), c
            assert np.array_equal(np.asarray(col[1].as_py(), want.dtype), want[1]), c  # or row by row
        elif c == "rgb":
            assert [v["bytes"] for v in col.to_pylist()] == [r["rgb"]["bytes"] for r in rows]
        else:
            assert col.to_pylist() == [r[c] for r in rows], c
    # and the loader's zero-copy view is that same buffer
    depth = t.column("depth").chunk(0)
    v = arrays.view(depth, 1)
    assert not v.flags.writeable and np.shares_memory(v, depth.flatten().flatten().to_numpy())


def test_lossless_maps_are_bit_exact_and_amplitude_is_within_its_bound(tmp_path):
    path, rows = _shard(tmp_path)
    back = [schema.decode_row(r) for r in schema.table_rows(pq.read_table(path))]
    for r, b in zip(rows, back):
        assert b["depth"].tobytes() == r["depth"] and b["normal"].tobytes() == r["normal"]
        assert b["raw"]["tof_ds77c"].tobytes() == r["raw_tof_ds77c"]
        amp = schema.decode_map("amp_tof_ds77c", r["amp_tof_ds77c"], H, W)
        got = b["aux"]["amp_tof_ds77c"]
        assert np.all(np.abs(got - amp) <= amp * 2.0**-schema.AMP_BITS) and np.array_equal(got > 0, amp > 0)


def test_float_maps_use_byte_stream_split_on_the_leaf_path(tmp_path):
    path, _ = _shard(tmp_path)
    md = pq.ParquetFile(path).metadata.row_group(0)
    enc = {md.column(i).path_in_schema: md.column(i).encodings for i in range(md.num_columns)}
    for c in ("depth", "raw_tof_ds77c", "amp_tof_ds77c"):
        assert "BYTE_STREAM_SPLIT" in enc[f"{c}.list.element.list.element"], c
    assert "BYTE_STREAM_SPLIT" not in enc["nir.list.element.list.element"]  # piecewise constant: zstd alone


def test_polars_and_duckdb_read_the_maps(tmp_path):
    path, rows = _shard(tmp_path)
    want = schema.decode_map("depth", rows[2]["depth"], H, W)
    pl = pytest.importorskip("polars")
    df = pl.read_parquet(path)
    assert df.schema["depth"] == pl.List(pl.List(pl.Float32))
    assert np.array_equal(df["depth"].cast(pl.Array(pl.Float32, (H, W))).to_numpy()[2], want)
    duckdb = pytest.importorskip("duckdb")
    ((got,),) = duckdb.sql(f"SELECT depth FROM '{path}' WHERE \"index\" = 2").fetchall()
    assert np.array_equal(np.asarray(got, np.float32), want)  # BYTE_STREAM_SPLIT decoded too
    ((inst,),) = duckdb.sql(f"SELECT instance[3][5] FROM '{path}' WHERE \"index\" = 2").fetchall()  # 1-based
    assert inst == schema.decode_map("instance", rows[2]["instance"], H, W)[2, 4]


def test_imported_rows_of_another_size_keep_one_arrow_type(tmp_path):
    datasets = pytest.importorskip("datasets")
    a = ShardWriter(tmp_path / "a.parquet", MODELS, 0, 1)
    a.add(fixture_row(0, 8, 10))
    a.commit()
    b = ShardWriter(tmp_path / "b.parquet", MODELS, 1, 2)
    b.add(fixture_row(1, 6, 4))
    b.commit()
    assert pq.read_schema(tmp_path / "a.parquet").equals(pq.read_schema(tmp_path / "b.parquet"))
    ds = datasets.load_dataset("parquet", data_files=[str(tmp_path / "a.parquet"), str(tmp_path / "b.parquet")],
                               split="train", cache_dir=str(tmp_path / "hf")).with_format("numpy")
    assert ds[0]["depth"].shape == (8, 10) and ds[1]["depth"].shape == (6, 4)


@pytest.mark.parametrize("version", [1, 2, 3])
def test_older_schema_shards_load_to_the_same_arrays(tmp_path, version):
    cur = ShardDataset(write_shards(tmp_path / "v4", n=3, h=H, w=W, per_shard=3, row_group=2), split="all")
    old = ShardDataset(write_shards(tmp_path / f"v{version}", n=3, h=H, w=W, per_shard=3, row_group=2,
                                    version=version), split="all", labels=["instance", "nir", "normal"])
    cur.keep_labels(["instance", "nir", "normal"])
    assert pq.read_schema(next(iter(cur.files))).field("depth").type != pq.read_schema(old.files[0]).field("depth").type
    for i in range(3):
        a, b = cur[i], old[i]
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
        assert np.array_equal(a.instance, b.instance) and np.array_equal(a.nir, b.nir)
        assert np.array_equal(a.normal, b.normal)


def test_loader_names_a_ragged_map(tmp_path):
    shards = write_shards(tmp_path, n=1, h=4, w=5, per_shard=1, row_group=1)
    f = next(shards.glob("*.parquet"))
    t = pq.read_table(f)
    ragged = pa.array([[[1.0] * 5] * 3 + [[1.0] * 4]], t.schema.field("depth").type)
    pq.write_table(t.set_column(t.schema.get_field_index("depth"), t.schema.field("depth"), ragged), f)
    from trainer.data.errors import DataError

    with pytest.raises(DataError, match=r"part-00000.parquet: sample .*column depth: map rows are ragged"):
        ShardDataset(shards, split="all")[0]
