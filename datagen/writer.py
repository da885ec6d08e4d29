"""Atomic, streaming Parquet shard writer and the per-shard lock.

A shard `part-NNNNN.parquet` is written row group by row group to `part-NNNNN.parquet.tmp-<pid>`
(the options of `datagen.arrow_layout.parquet_options`: zstd, BYTE_STREAM_SPLIT on the smooth float
maps, no dictionary for the large arrays, statistics only on the small scalar columns so readers can
prune row groups by `index`), fsynced, hashed (SHA-256 of the final bytes) and then
moved into place with `os.replace`, so a reader never sees a half-written shard under its final
name. `ShardLock` guarantees that two runs (local processes, Slurm array tasks, Ray tasks) never
write the same shard at the same time: an exclusive `flock` on `part-NNNNN.parquet.lock`, which the
kernel drops when the holder dies (SIGKILL included), so a killed run leaves no stale lock behind.
"""

from __future__ import annotations

import fcntl
import glob
import hashlib
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from datagen import schema
from scenes.atomic import fsync_dir

SHARD_GLOB = "part-*.parquet"


def shard_name(j: int) -> str:
    return f"part-{int(j):05d}.parquet"


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


@dataclass(frozen=True)
class ShardInfo:
    """What the manifest records per shard: file name, rows, sample range [start, stop), checksum."""

    name: str
    rows: int
    start: int
    stop: int
    sha256: str
    bytes: int

    def to_dict(self) -> dict:
        return asdict(self)


class ShardLock:
    """Exclusive, non-blocking lock on one shard (see module docstring). `acquire()` -> bool."""

    def __init__(self, shard_path: str | os.PathLike):
        self.path = Path(str(shard_path) + ".lock")
        self._fd: int | None = None

    def acquire(self) -> bool:
        while True:
            fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return False
            # The previous holder may have unlinked the file between our open and flock; then we
            # hold a lock on an orphan inode and must retry on the current file.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.uname().nodename} {os.getpid()}\n".encode())
                self._fd = fd
                return True
            os.close(fd)

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.path)  # unlink while still locked: nobody can lock this inode after us
        except FileNotFoundError:
            pass
        os.close(self._fd)
        self._fd = None

    def holder(self) -> str:
        """'host pid' of the run holding the lock, as it wrote it (for error messages)."""
        try:
            return self.path.read_text().strip() or "unknown"
        except OSError:
            return "unknown"

    def __enter__(self) -> ShardLock:
        if not self.acquire():
            raise BlockingIOError(f"{self.path}: shard is being written by another run")
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def remove_temporaries(shard_path: str | os.PathLike) -> None:
    """Delete leftovers `<shard>.tmp-*` of killed writers (call only while holding the shard lock)."""
    for p in glob.glob(glob.escape(str(shard_path)) + ".tmp-*"):
        try:
            os.unlink(p)
        except FileNotFoundError:
            pass


def _binary_array(value, type_):
    """A one-value Arrow binary array over `value`'s own bytes (bytes, bytearray, memoryview)."""
    import numpy as np
    import pyarrow as pa

    data = pa.py_buffer(value)
    offsets = pa.py_buffer(np.array([0, data.size], np.int32))
    return pa.Array.from_buffers(type_, 1, [None, offsets, data])


def _map_array(column: str, value, type_, row: dict, version: int):
    """A one-value Arrow map array (`datagen.arrays`) over the row's bytes of `column`, after the column's
    lossy storage codec if it has one (`datagen.arrow_layout.STORE_CODECS`). `value` may also be the
    (H, W[, C]) array itself (a row read back with `datagen.schema.table_rows`)."""
    import numpy as np

    from datagen import arrays

    h, w = int(row["height"]), int(row["width"])
    ch = schema.channels_of(column)
    dt = arrays.map_leaf_dtype(type_).str
    codec = schema.store_codec(column, version)
    if codec is not None:
        value = codec(value if isinstance(value, np.ndarray) else
                      np.asarray(value, dt) if isinstance(value, list) else schema.decode_array(value, dt, h, w, ch))
    try:
        return arrays.wrap(value, dt, h, w, ch)
    except ValueError as e:
        raise ValueError(f"column {column}: {e}") from None


def _one_value_array(value, type_):
    """A one-value Arrow array of `type_`; binary values (also inside a struct such as `rgb`) wrapped
    in place. Never `pa.array` on a memoryview: pyarrow's converter keeps its buffer export (measured
    with pyarrow 26.0.1: docs/reliability.md, "Row transport"), which pins the row's whole receive
    buffer, so the parent grew by a row's size per frame."""
    import pyarrow as pa

    if value is not None and pa.types.is_binary(type_):
        return _binary_array(value, type_)
    if isinstance(value, dict) and pa.types.is_struct(type_):
        fields = list(type_)
        return pa.StructArray.from_arrays([_one_value_array(value.get(f.name), f.type) for f in fields], fields=fields)
    return pa.array([value], type=type_)


def row_batch(row: dict, arrow_schema, version: int = schema.SCHEMA_VERSION):
    """One row (a dict following `datagen.schema`, maps as raw bytes) as a one-row Arrow record batch of
    `arrow_schema` (of schema `version`).

    `pa.Table.from_pylist` copies every value into builders that grow by doubling, about 36 ms for a
    12 MB 640x480 row (docs/reliability.md, "Row transport"); binary values and the values of map
    columns are instead wrapped where they lie: the worker's bytes, or the parent's receive buffer
    (datagen.row_wire)."""
    import pyarrow as pa

    from datagen import arrays

    return pa.RecordBatch.from_arrays(
        [_map_array(f.name, row[f.name], f.type, row, version) if arrays.is_map_type(f.type)
         else _one_value_array(row[f.name], f.type) for f in arrow_schema], schema=arrow_schema)


class ShardWriter:
    """Stream rows (dicts following `datagen.schema`) into one shard; `commit()` publishes it.

    Rows must arrive in sample-index order `start, start+1, ..., stop-1`; a row group is written
    every `row_group_size` rows so memory stays bounded by one row group. `version` (default: the
    current schema) older than 4 writes the version-3 layout (maps as bytes); `bench/datagen.py` uses it
    to compare bytes and write time with the layout it replaced.
    """

    def __init__(self, final_path: str | os.PathLike, sensors: list[str] | dict[str, str], start: int, stop: int,
                 row_group_size: int = 32, version: int = schema.SCHEMA_VERSION):
        import pyarrow.parquet as pq

        if row_group_size < 1:
            raise ValueError(f"row_group_size must be >= 1, got {row_group_size}")
        self.final_path = Path(final_path)
        self.tmp_path = self.final_path.with_name(f"{self.final_path.name}.tmp-{os.getpid()}")
        self.sensors = schema.sensor_models(sensors)  # {name: model}: the model selects the aux columns
        self.start, self.stop = int(start), int(stop)
        self.row_group_size = int(row_group_size)
        self.version = int(version)
        self.schema = schema.arrow_schema(self.sensors, self.version)
        self._columns = schema.column_names(self.sensors)
        self._buffer: list[dict] = []
        self._next = self.start
        self._sealed: ShardInfo | None = None
        try:
            self._writer = pq.ParquetWriter(self.tmp_path, self.schema,
                                            **schema.parquet_options(self.schema, self.version))
        except BaseException:
            try:
                os.unlink(self.tmp_path)
            except OSError:
                pass
            raise

    @property
    def is_full(self) -> bool:
        """All rows [start, stop) have been added (ready to commit)."""
        return self._next == self.stop

    def add(self, row: dict) -> None:
        if row.get("index") != self._next:
            raise ValueError(f"{self.final_path.name}: expected sample {self._next}, got {row.get('index')}")
        missing = [c for c in self._columns if c not in row]
        extra = [c for c in row if c not in self._columns]
        if missing or extra:
            raise ValueError(f"{self.final_path.name}: row {row['index']} missing columns {missing}, extra {extra}")
        self._buffer.append(row)
        self._next += 1
        if len(self._buffer) >= self.row_group_size:
            self._flush()

    def _flush(self) -> None:
        import pyarrow as pa

        if not self._buffer:
            return
        # One record batch per row, so the large binary values are wrapped, not copied (row_batch);
        # Parquet writes the chunks of a column into one column chunk of the row group.
        table = pa.Table.from_batches([row_batch(r, self.schema, self.version) for r in self._buffer],
                                      schema=self.schema)
        self._writer.write_table(table, row_group_size=len(self._buffer))
        self._buffer.clear()

    def seal(self) -> ShardInfo:
        """Finish the temporary file (last row group, footer, fsync) and hash it; `publish` renames it."""
        if self._next != self.stop:
            raise ValueError(f"{self.final_path.name}: has rows [{self.start}, {self._next}), "
                             f"expected up to {self.stop}")
        self._flush()
        self._writer.close()
        with open(self.tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        digest = sha256_file(self.tmp_path)
        size = self.tmp_path.stat().st_size
        self._sealed = ShardInfo(self.final_path.name, self.stop - self.start, self.start, self.stop, digest, size)
        return self._sealed

    def publish(self) -> None:
        """Move the sealed file to its final name (durably: the directory is fsynced)."""
        if self._sealed is None:
            raise ValueError(f"{self.final_path.name}: publish() before seal()")
        os.replace(self.tmp_path, self.final_path)
        fsync_dir(self.final_path.parent)

    def commit(self) -> ShardInfo:
        """seal() + publish(): the shard under its final name, and what the manifest records of it."""
        info = self.seal()
        self.publish()
        return info

    def abort(self) -> None:
        try:
            self._writer.close()
        except Exception:
            pass
        try:
            os.unlink(self.tmp_path)
        except OSError:  # already gone, or its folder vanished / turned read-only: nothing to tidy here
            pass
