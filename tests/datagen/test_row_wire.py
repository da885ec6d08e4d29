"""Row transport worker -> parent (datagen.row_wire) and the shard writer's zero-copy row batches."""

from __future__ import annotations

import fcntl
import os
import sys
import threading

import numpy as np
import pyarrow.parquet as pq
import pytest

from datagen import row_wire, schema
from datagen.writer import ShardWriter


def _row(index: int, h: int = 120, w: int = 160, rng=None) -> dict:
    rng = rng or np.random.default_rng(index)
    depth = rng.random((h, w), dtype=np.float32) * 10
    return {
        "sample_id": schema.sample_id("warehouse", 3, index), "index": index, "seed": 3, "scene": "warehouse",
        "scene_json": '{"shapes": []}', "rig_json": "{}", "sensors_json": '{"raw_tof": {}}',
        "height": h, "width": w,
        "rgb": {"bytes": schema.encode_rgb(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)), "path": None},
        "depth": schema.encode_array(depth, "<f4"),
        "instance": schema.encode_array(rng.integers(0, 9, (h, w)), "<u2"),
        "semantic": schema.encode_array(np.ones((h, w)), "<u2"),
        "nir": schema.encode_array(depth / 10, "<f4"),
        "normal": schema.encode_array(np.zeros((h, w, 3)), "<f4"),
        "roughness": schema.encode_unit(np.full((h, w), 0.5)),
        "metallic": schema.encode_unit(np.zeros((h, w))),
        "K": [float(x) for x in range(9)], "T_world_cam": [float(x) for x in np.eye(4).reshape(16)],
        "raw_tof": schema.encode_array(depth * (depth > 5), "<f4"),
    }


def _send(row: dict):
    """Send `row` through a real pipe (a thread writes: rows are larger than the pipe) -> received row."""
    r, w = os.pipe()
    header, blobs = row_wire.split(row)
    t = threading.Thread(target=lambda: (row_wire.write_blobs(w, blobs), os.close(w)))
    t.start()
    try:
        got = row_wire.read_blobs(r, header)
        assert os.read(r, 1) == b""  # exactly the row's bytes were read, nothing left behind
    finally:
        t.join(10)
        os.close(r)
    return header, got


def test_a_row_crosses_whole_with_large_values_raw_and_small_ones_in_the_header():
    row = _row(5)
    header, got = _send(row)
    assert got == row  # memoryview == bytes compares contents
    assert isinstance(header["depth"], row_wire.Blob) and header["depth"].nbytes == len(row["depth"])
    assert isinstance(header["rgb"]["bytes"], row_wire.Blob) and header["rgb"]["path"] is None
    assert header["scene_json"] == row["scene_json"] and header["K"] == row["K"]  # small: pickled as is
    assert isinstance(got["depth"], memoryview) and got["depth"].readonly
    d = schema.decode_array(got["depth"], "<f4", 120, 160)
    assert np.array_equal(d, np.frombuffer(row["depth"], "<f4").reshape(120, 160))
    assert np.array_equal(schema.decode_rgb(got["rgb"]["bytes"]), schema.decode_rgb(row["rgb"]["bytes"]))
    # the header is what crosses the Connection: small, and free of the arrays
    import pickle

    assert len(pickle.dumps(header)) < 4096 < sum(b.nbytes for b in row_wire.split(row)[1])


def test_a_pipe_that_ends_early_is_an_eof_not_a_short_row():
    header, blobs = row_wire.split(_row(1))
    r, w = os.pipe()
    os.write(w, bytes(blobs[0][:100]))
    os.close(w)
    with pytest.raises(EOFError, match="after 100 of"):
        row_wire.read_blobs(r, header)
    os.close(r)


def test_a_row_without_large_values_needs_no_raw_bytes():
    header, blobs = row_wire.split({"index": 1, "x": b"tiny", "rgb": {"bytes": b"q", "path": None}})
    assert blobs == [] and header["x"] == b"tiny"
    r, w = os.pipe()
    os.close(w)
    assert row_wire.read_blobs(r, header) == header  # reads nothing, so an ended pipe is fine
    os.close(r)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="F_SETPIPE_SZ is Linux's")
def test_the_result_pipe_is_enlarged_on_linux():
    r, w = os.pipe()
    try:
        row_wire.enlarge_pipe(r)
        assert fcntl.fcntl(r, fcntl.F_GETPIPE_SZ) >= min(row_wire.PIPE_BYTES, 1 << 16)
        limit = int(open("/proc/sys/fs/pipe-max-size").read())
        if limit >= row_wire.PIPE_BYTES:
            assert fcntl.fcntl(r, fcntl.F_GETPIPE_SZ) == row_wire.PIPE_BYTES
    finally:
        os.close(r)
        os.close(w)


def test_received_rows_write_the_same_shard_as_the_original_rows(tmp_path):
    """The writer wraps memoryviews into the receive buffer (no copy) and bytes alike: both shards
    hold the same table, and both equal what the rows say."""
    rows = [_row(i) for i in range(5)]
    received = [_send(r)[1] for r in rows]
    tables = []
    for name, rs in (("a", rows), ("b", received)):
        wr = ShardWriter(tmp_path / f"{name}.parquet", ["tof"], 0, 5, row_group_size=2)
        for r in rs:
            wr.add(r)
        wr.commit()
        tables.append(pq.read_table(tmp_path / f"{name}.parquet"))
    assert tables[0].equals(tables[1])
    assert pq.ParquetFile(tmp_path / "b.parquet").num_row_groups == 3
    back = schema.table_rows(tables[1])  # maps come back as (H, W[, C]) arrays of the same bytes
    for got, row in zip(back, rows):
        assert {k: got[k].tobytes() if schema.is_map_column(k) else got[k] for k in got} == row
    assert tables[1].schema.equals(schema.arrow_schema(["tof"]))
    assert schema.sensors_of_schema(tables[1].schema) == ["tof"]


def _exported(buf: bytearray) -> bool:
    """True while some view of `buf` is alive (a bytearray cannot be resized then)."""
    try:
        buf.append(0)
    except BufferError:
        return True
    buf.pop()
    return False


def test_a_written_row_lets_go_of_its_receive_buffer(tmp_path):
    """Once its row group is written, nothing holds a received row's buffer: a parent that kept them
    (pyarrow's converter keeps a memoryview's export) grew by a whole row, ~12 MB, per frame."""
    import gc

    rows = [_send(_row(i))[1] for i in range(3)]
    buffers = [r["depth"].obj for r in rows]
    assert all(isinstance(b, bytearray) and _exported(b) for b in buffers)
    wr = ShardWriter(tmp_path / "a.parquet", ["tof"], 0, 3, row_group_size=2)
    for r in rows:
        wr.add(r)
    wr.commit()
    del rows, r
    gc.collect()
    assert not any(_exported(b) for b in buffers)
