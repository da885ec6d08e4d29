"""Image-shaped shard columns as Arrow nested lists (schema version 4): arrays that carry their shape
and dtype, so `datasets`, Polars, DuckDB and pyarrow read them with no project code.

An (H, W) map of dtype T is one value of `list<element: list<element: T not null> not null>` (H rows
of W values); an (H, W, C) map (the normal) one of `list<list<list<T>>>`. Every level is a variable
list: imported rows may differ in size (`trainer import`), and two files whose fixed-size types differ
(`fixed_size_list<..., W>`) break `datasets.load_dataset(DIR)`, so a dataset keeps one Arrow type
across its files. The inner fields are declared non-null (the Parquet reader decodes fewer definition
levels: measured 1.7 vs 2.4 ms for a 640x480 map, docs/shard_codecs.md). `datasets` maps the type to
`List(List(Value(T)))` and `.with_format("numpy")` returns the (H, W[, C]) array.

In memory a row keeps each map as its raw little-endian bytes (`datagen.codecs.encode_array`: what the
render workers send, `datagen.row_wire`); `wrap` turns those bytes into the one-value Arrow array
without a copy (the offsets are made, the values buffer is the bytes themselves), and `view` gives row
i of a read column back as a read-only numpy view of the Arrow values buffer (zero-copy).
Imports neither Mitsuba nor torch.
"""

from __future__ import annotations

import numpy as np

# numpy dtype string -> Arrow primitive (the leaf of a map column)
_LEAF = {"<f4": "float32", "<f2": "float16", "<u2": "uint16", "|u1": "uint8", "<i4": "int32"}


def leaf_type(dtype: str):
    import pyarrow as pa

    return getattr(pa, _LEAF[np.dtype(dtype).str])()


def _nested(t, depth: int):
    import pyarrow as pa

    for _ in range(depth):
        t = pa.list_(pa.field("element", t, nullable=False))
    return t


def map_type(dtype: str, channels: int = 1):
    """Arrow type of an (H, W) (channels == 1) or (H, W, channels) map column of `dtype`."""
    return _nested(leaf_type(dtype), 2 if channels == 1 else 3)


def is_map_type(t) -> bool:
    """True for a nested list of lists (a version-4 map column), False for binary and the rest."""
    import pyarrow as pa

    return pa.types.is_list(t) and pa.types.is_list(t.value_type)


def map_dims(t) -> int:
    """Number of axes of a map type (2 for HxW, 3 for HxWxC)."""
    import pyarrow as pa

    n = 0
    while pa.types.is_list(t):
        t, n = t.value_type, n + 1
    return n


def map_leaf_dtype(t) -> np.dtype:
    """numpy dtype of a map type's values."""
    import pyarrow as pa

    while pa.types.is_list(t):
        t = t.value_type
    return np.dtype(t.to_pandas_dtype())


def _offsets(n: int, step: int):
    import pyarrow as pa

    return pa.array(np.arange(0, (n + 1) * step, step, dtype=np.int32))


def wrap(value, dtype: str, height: int, width: int, channels: int = 1):
    """A one-value Arrow map array over `value`, the map's raw bytes (bytes, memoryview, or a numpy
    array of `dtype`; nested lists are converted), without copying them; ValueError when the byte
    length is not H x W x C of `dtype`."""
    import pyarrow as pa

    dt = np.dtype(dtype)
    count = int(height) * int(width) * int(channels)
    if isinstance(value, list):  # nested Python lists (pyarrow's to_pylist of a map)
        value = np.asarray(value, dtype=dt)
    if isinstance(value, np.ndarray):
        value = np.ascontiguousarray(value, dtype=dt)
    buf = pa.py_buffer(value)
    if buf.size != count * dt.itemsize:
        shape = f"{height}x{width}" + (f"x{channels}" if channels > 1 else "")
        raise ValueError(f"map has {buf.size} bytes, expected {shape} {dt.name} ({count * dt.itemsize} bytes)")
    leaf = pa.Array.from_buffers(leaf_type(dtype), count, [None, buf])
    arr = leaf
    for n, step in (((height * width), channels), (height, width)) if channels > 1 else ((height, width),):
        arr = pa.ListArray.from_arrays(_offsets(n, step), arr, type=_nested(arr.type, 1))
    return pa.ListArray.from_arrays(_offsets(1, height), arr, type=_nested(arr.type, 1))


def view(arr, i: int) -> np.ndarray | None:
    """Row i of a map column (a ListArray of lists) as a read-only numpy array (H, W[, C]) viewing the
    Arrow values buffer (zero-copy); None when the row is null. ValueError when the rows are ragged
    (not every row of the map W values long, or not every pixel C channels)."""
    if arr.null_count and not arr[i].is_valid:
        return None
    dims = map_dims(arr.type)
    shape = []
    lo, hi = i, i + 1
    level = arr
    for _ in range(dims):
        offs = level.offsets.to_numpy(zero_copy_only=False)[lo:hi + 1]
        lengths = np.diff(offs)
        if shape:
            if lengths.size and not (lengths == lengths[0]).all():
                raise ValueError(f"map rows are ragged at axis {len(shape)} (lengths {int(lengths.min())}.."
                                 f"{int(lengths.max())})")
            shape.append(int(lengths[0]) if lengths.size else 0)
        else:
            shape.append(int(lengths[0]))
        lo, hi = int(offs[0]), int(offs[-1])
        level = level.values
    if level.null_count:
        raise ValueError("map holds null values")
    flat = level.to_numpy(zero_copy_only=True)[lo:hi]
    if flat.size != int(np.prod(shape)):  # ragged at an inner axis with an empty first list
        raise ValueError(f"map has {flat.size} values, its shape says {'x'.join(map(str, shape))}")
    return flat.reshape(shape)


def column_views(column) -> list[np.ndarray | None]:
    """Every row of a (chunked) map column as `view`s."""
    import pyarrow as pa

    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    return [view(c, i) for c in chunks for i in range(len(c))]


def leaf_path(column: str, t) -> str:
    """The Parquet leaf path of map column `column` of Arrow type `t` (what `column_encoding` needs:
    named by the column alone an encoding is silently ignored), e.g. "depth.list.element.list.element"."""
    return column + ".list.element" * map_dims(t)
