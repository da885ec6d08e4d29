"""The shard row schema: the contract between `datagen render` (writer) and `trainer` (reader).

A facade over three modules, so readers import one name: the column table (`datagen.columns`: names,
dtypes and kinds of every column by schema version, documented there), the Arrow schema, Hugging Face
features and Parquet options (`datagen.arrow_layout`), and the byte codecs (`datagen.codecs`). It adds the
row readers used outside the trainer (`datagen export`, previews, tests): `iter_dataset_rows` and
`decode_row`. Imports neither Mitsuba nor torch; pyarrow alone reads every shard, and
`datasets.load_dataset("parquet", ...)` decodes `rgb` as an image and, from schema version 4 on, every
map as an (H, W[, C]) array.
"""

from __future__ import annotations

import json

import numpy as np

from datagen import arrays
from datagen.arrow_layout import (  # noqa: F401
    AMP_BITS,
    BSS_COLUMNS,
    HF_META_KEY,
    STORE_CODECS,
    ZSTD_LEVEL,
    arrow_schema,
    hf_features,
    parquet_options,
    store_codec,
)
from datagen.codecs import (  # noqa: F401
    MATERIAL_SCALE,
    PNG_MAGIC,
    POINT_FIELDS,
    QOI_MAGIC,
    decode_array,
    decode_png,
    decode_points,
    decode_rgb,
    decode_rig,
    decode_unit,
    encode_array,
    encode_png,
    encode_rgb,
    encode_rig,
    encode_unit,
    rgb_size,
    round_significand,
    unit_from_q,
)
from datagen.columns import (  # noqa: F401
    ARRAY_COLUMNS,
    AUX_COLUMNS,
    BASE_COLUMNS,
    CHANNELS,
    FIRST_ARROW_MAP_VERSION,
    LEGACY_DTYPES,
    MAP_EXTRAS,
    MATERIAL_COLUMNS,
    META_KEY,
    RAW_DTYPE,
    RAW_PREFIX,
    READABLE_VERSIONS,
    SCHEMA_VERSION,
    VALIDATED_VERSIONS,
    aux_columns,
    channels_of,
    column_kind,
    column_names,
    decode_map,
    dtype_of,
    file_metadata,
    is_map_column,
    raw_column,
    sample_id,
    schema_version_of,
    sensor_columns,
    sensor_models,
    sensor_models_of_schema,
    sensors_of_schema,
    stored_dtype,
)


def map_value(column: str, value, height: int, width: int) -> np.ndarray:
    """A map column's value as its (height, width[, C]) array: a version-4 row holds the array already
    (checked here against the row's size), a version-1..3 row the raw bytes (`decode_map`). ValueError when
    the sizes disagree. Nested Python lists (a version-4 row from pyarrow's `to_pylist`) are taken too."""
    if isinstance(value, list):
        try:
            value = np.asarray(value, dtype=dtype_of(column))
        except ValueError:
            raise ValueError("map rows are ragged") from None
    if isinstance(value, np.ndarray):
        c = channels_of(column)
        want = (height, width) if c == 1 else (height, width, c)
        if value.shape != want:
            raise ValueError(f"array is {'x'.join(map(str, value.shape))}, expected {'x'.join(map(str, want))}")
        return value
    return decode_map(column, value, height, width)


def decode_row(row: dict) -> dict:
    """A shard row (as `iter_dataset_rows` gives it: pyarrow's `to_pylist`, map columns as arrays from
    version 4 on, raw bytes before) -> numpy arrays and plain values.

    Returns keys: index, seed, sample_id, scene, height, width, rgb (H, W, 3) uint8, depth, nir
    (H, W) float32, roughness, metallic (H, W) float32 in [0, 1] when the shard has them,
    instance, semantic (H, W) uint16 (int32 from version-1/2 shards), K (3, 3), T_world_cam (4, 4)
    float64, raw: {sensor name: (H, W) float32}, scene_json, sensors (parsed sensors_json)."""
    h, w = int(row["height"]), int(row["width"])
    out = {k: row[k] for k in ("index", "seed", "sample_id", "scene", "scene_json") if k in row}
    out["rig"] = decode_rig(row.get("rig_json"))
    out["height"], out["width"] = h, w
    out["rgb"] = decode_rgb(row["rgb"]["bytes"])
    for c in ARRAY_COLUMNS:
        if c in row:  # version-1 shards have no normal
            out[c] = map_value(c, row[c], h, w)
    for c in MATERIAL_COLUMNS:
        if row.get(c) is not None:  # optional (datagen.columns)
            out[c] = unit_from_q(map_value(c, row[c], h, w))
    out["K"] = np.asarray(row["K"], np.float64).reshape(3, 3)
    out["T_world_cam"] = np.asarray(row["T_world_cam"], np.float64).reshape(4, 4)
    out["raw"] = {c[len(RAW_PREFIX):]: map_value(c, row[c], h, w) for c in row if c.startswith(RAW_PREFIX)}
    out["aux"] = {}
    for c, v in row.items():
        for specs in AUX_COLUMNS.values():
            for prefix, (kind, _) in specs.items():
                if c.startswith(prefix) and v is not None:
                    if kind == "map":
                        out["aux"][c] = map_value(c, v, h, w)
                    elif kind == "points":
                        out["aux"][c] = decode_points(v)
                    else:
                        out["aux"][c] = np.asarray(v, np.float64).reshape(4, 4)
    out["sensors"] = json.loads(row["sensors_json"]) if "sensors_json" in row else {}
    return out


def table_rows(table) -> list[dict]:
    """The rows of a shard table as dicts: pyarrow's `to_pylist` for scalar columns, and for version-4
    map columns (nested lists) zero-copy (H, W[, C]) numpy views (`datagen.arrays.view`), never Python
    lists of floats. ValueError when a map's rows are ragged."""
    cols = {}
    for name in table.column_names:
        col = table.column(name)
        cols[name] = arrays.column_views(col) if arrays.is_map_type(col.type) else col.to_pylist()
    return [{k: v[r] for k, v in cols.items()} for r in range(table.num_rows)]


def iter_dataset_rows(out_dir, limit: int | None = None, columns: list[str] | None = None):
    """Yield rows (dicts, `table_rows`) of a dataset directory's shards in sample-index order, one row
    group at a time (streams: memory bounded by one row group)."""
    from pathlib import Path

    import pyarrow.parquet as pq

    files = sorted((Path(out_dir) / "shards").glob("part-*.parquet"))
    count = 0
    for f in files:
        pf = pq.ParquetFile(f)
        for g in range(pf.num_row_groups):
            try:
                rows = table_rows(pf.read_row_group(g, columns=columns))
            except ValueError as e:
                raise ValueError(f"{f}: row group {g}: {e}") from None
            for row in rows:
                if limit is not None and count >= limit:
                    return
                yield row
                count += 1
