"""Schema version 3 storage: QOI rgb and uint16 label maps, with version-1/2 shards (PNG, int32) still read."""

from __future__ import annotations

import io

import numpy as np
import pytest
from shard_fixtures import synthetic_frame, write_shards

from datagen import schema
from trainer.data.errors import DataError
from trainer.data.shards import ShardDataset


def _rgb(h=37, w=53, seed=0):
    return synthetic_frame(h, w, np.random.default_rng(seed))["rgb"]


def test_qoi_rgb_round_trips_losslessly_and_old_png_still_decodes():
    rgb = _rgb()
    q = schema.encode_rgb(rgb)
    assert q[:4] == schema.QOI_MAGIC and q == schema.encode_rgb(rgb)  # deterministic bytes
    assert np.array_equal(schema.decode_rgb(q), rgb)
    assert np.array_equal(schema.decode_rgb(np.frombuffer(q, np.uint8)), rgb)  # zero-copy views too
    png = schema.encode_png(rgb)
    assert np.array_equal(schema.decode_rgb(png), rgb)
    assert schema.rgb_size(q) == schema.rgb_size(png) == (53, 37)
    assert schema.rgb_size(b"GIF89a" + bytes(30)) is None
    with pytest.raises(ValueError, match="QOI"):
        schema.decode_rgb(q[: len(q) // 2])
    with pytest.raises(ValueError, match="uint8"):
        schema.encode_rgb(rgb.astype(np.float32))


def test_qoi_rgb_decodes_with_pillow_as_the_hugging_face_image_feature_does():
    from PIL import Image

    rgb = _rgb(seed=3)
    img = Image.open(io.BytesIO(schema.encode_rgb(rgb)))
    assert img.format == "QOI" and np.array_equal(np.asarray(img.convert("RGB")), rgb)


def test_labels_are_uint16_and_out_of_range_ids_are_refused():
    assert schema.dtype_of("instance") == schema.dtype_of("semantic") == "<u2"
    lab = np.array([[0, 1], [65535, 7]], np.int32)
    buf = schema.encode_array(lab, "<u2")
    assert len(buf) == 8
    assert np.array_equal(schema.decode_map("instance", buf, 2, 2), lab)
    for bad in (np.array([[65536]], np.int32), np.array([[-1]], np.int64)):
        with pytest.raises(ValueError, match="does not fit uint16"):
            schema.encode_array(bad, "<u2")
    # a version-2 int32 map is recognised by its length
    old = schema.decode_map("instance", schema.encode_array(lab, "<i4"), 2, 2)
    assert old.dtype == np.int32 and np.array_equal(old, lab)
    with pytest.raises(ValueError, match="bytes"):
        schema.decode_map("instance", buf[:6], 2, 2)


@pytest.mark.parametrize("version", [2, 3])
def test_shard_dataset_reads_both_versions_to_the_same_arrays(tmp_path, version):
    ref = write_shards(tmp_path / "v3", n=4, h=24, w=32, per_shard=2, row_group=1)
    other = write_shards(tmp_path / f"v{version}", n=4, h=24, w=32, per_shard=2, row_group=1, version=version)
    a, b = ShardDataset(ref, split="all"), ShardDataset(other, split="all")
    for i in range(4):
        sa, sb = a[i], b[i]
        assert np.array_equal(sa.rgb, sb.rgb) and np.array_equal(sa.depth, sb.depth)
        assert np.array_equal(sa.instance, sb.instance) and np.array_equal(sa.semantic, sb.semantic)
        assert sa.instance.dtype == np.uint16
        assert sb.instance.dtype == (np.uint16 if version == 3 else np.int32)
    # the same frames: the version-3 shard holds the labels in half the bytes before compression
    row = schema.decode_row(next(schema.iter_dataset_rows(tmp_path / "v3")))
    assert row["instance"].dtype == np.uint16 and row["rgb"].shape == (24, 32, 3)


def test_corrupt_qoi_rgb_is_one_clear_data_error(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    shards = write_shards(tmp_path, n=1, h=8, w=8, per_shard=1, row_group=1)
    f = next(shards.glob("*.parquet"))
    t = pq.read_table(f)
    rgb = t.column("rgb").to_pylist()
    rgb[0]["bytes"] = rgb[0]["bytes"][:20]
    t = t.set_column(t.schema.get_field_index("rgb"), "rgb", pa.array(rgb, t.schema.field("rgb").type))
    pq.write_table(t, f)
    with pytest.raises(DataError, match=r"part-00000.parquet: sample .*QOI"):
        ShardDataset(shards, split="all")[0]
