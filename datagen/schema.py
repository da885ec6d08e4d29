"""The shard row schema: one Parquet row per rendered sample.

This module is the contract between `datagen render` (writer) and `trainer` (reader); it imports
neither Mitsuba nor torch. Arrays are stored losslessly as raw little-endian bytes in `binary`
columns, with the image size in `height`/`width`; the RGB image uses the Hugging Face image
convention (struct<bytes, path> holding QOI bytes, PNG before version 3) and the schema carries the
`huggingface` metadata so `datasets.load_dataset("parquet", ...)` decodes it (Pillow reads both formats).
pyarrow alone reads everything.

Columns (SCHEMA_VERSION 3; version 1 had no `normal` and no per-sensor auxiliary columns; versions 1-2
stored `rgb` as PNG and `instance` / `semantic` as int32: readers tell them apart by the image's magic
bytes and the array's byte length, `decode_rgb` / `decode_map`):
    sample_id     string   "<scene>/<global_seed>/<index>", unique and stable
    index         int64    global sample index i
    seed          int64    global seed S of the run (sample i depends only on (S, i))
    scene         string   scene generator name
    scene_json    string   Scene.to_json() of what was rendered
    rig_json      string   {sensor: row-major 4x4 T_cam_sensor} of the scene's sensor rig, relative to
                           camera 0 (what a ToF with a baseline needs again at training time)
    sensors_json  string   {sensor column name: {"model": ..., "params": {...}}}
    height, width int32
    rgb           struct<bytes: binary, path: string>   QOI (qoiformat.org, lossless), uint8 sRGB HxWx3
    depth         binary   float32 HxW planar metres, 0 = no hit (exact ground truth)
    instance      binary   uint16 HxW, 0 = background (ids are consecutive per scene; > 65535 is an error)
    semantic      binary   uint16 HxW, 0 = background
    nir           binary   float32 HxW NIR reflectance
    normal        binary   float32 HxWx3 unit surface normal in camera 0's frame (OpenCV axes), 0 = no hit
    roughness     binary   uint8 HxW material roughness seen by the NIR sensors (`Material.sensor_roughness`),
                           quantised q = round(255 r); 255 (matte) where nothing was hit. Optional (below)
    metallic      binary   uint8 HxW material metallic weight, quantised the same way; 0 where nothing was hit
    K             list<float64>[9]   row-major 3x3
    T_world_cam   list<float64>[16]  row-major 4x4
    raw_<name>    binary   float32 HxW raw depth of sensor <name>, 0 = no return
  per sensor, by its model (`AUX_COLUMNS`), what geometry-aware sensors need again at training time:
    amp_<name>    binary   float32 HxW ToF return amplitude in camera 0's grid (tof, mixed models;
                           the model's normalised unit, noise-free, also where a filter removed the
                           return; 0 where nothing was hit)
    reasons_<name> binary  uint16 HxW why the ToF gave no return there: O3R-like bits of the step
                           that removed it (`sensors.tof_filters`), 0 = valid
    points_<name> binary   float32 Nx5 LiDAR returns [x, y, z, intensity, ring] in the LiDAR's own
                           frame (x forward, y left, z up; metres), N from the byte length
    pose_<name>   list<float64>[16]  row-major T_cam_sensor (LiDAR frame -> camera 0 frame)

`roughness` / `metallic` (`MATERIAL_COLUMNS`): every version-3 shard has both; they began as an
additive part of version 2, so version-2 shards may have both or neither, and readers (the trainer,
`datagen validate`) accept both. They let the ToF's specular term run at training time
(`trainer.data.raw_input.sample_frame`). uint8 keeps them at 2 x 300 kB raw per 640x480 row, a few kB
after zstd (constant per instance); the step 1/255 changes the GGX lobe of a roughness-0.1 surface by
under 10 % (peak ~ 1/roughness^4).

The file-level metadata key b"any2full" holds JSON {"schema_version", "sensors": [names],
"sensor_models": {name: model}}.
"""

from __future__ import annotations

import json

import numpy as np

# The byte codecs live in datagen.codecs; readers (the trainer, `datagen validate`) take them from here,
# beside the column table.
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
)

SCHEMA_VERSION = 3
# the trainer still reads version-1 shards (they lack `normal` and aux columns) and version-2 ones (PNG rgb,
# int32 labels)
READABLE_VERSIONS = (1, 2, 3)
META_KEY = b"any2full"
RAW_PREFIX = "raw_"

# column -> numpy dtype of the HxW(xC) array it stores
ARRAY_COLUMNS: dict[str, str] = {
    "depth": "<f4",
    "instance": "<u2",
    "semantic": "<u2",
    "nir": "<f4",
    "normal": "<f4",
}
# Optional base columns (module docstring): per-pixel material parameters in [0, 1], quantised to uint8
MATERIAL_COLUMNS: dict[str, str] = {"roughness": "|u1", "metallic": "|u1"}
# What versions 1-2 stored instead (same column, told apart by the byte length: 2 vs 4 bytes a pixel).
# uint16 halves what every reader decompresses and copies, and np.unique / resize on it are faster.
LEGACY_DTYPES: dict[str, str] = {"instance": "<i4", "semantic": "<i4"}
CHANNELS: dict[str, int] = {"normal": 3}  # columns storing HxWxC; every other array is HxW
RAW_DTYPE = "<f4"

# Per-sensor auxiliary columns, by sensor model: prefix -> (kind, dtype). "map" is HxW in camera 0's
# grid (from the RawDepth extra named in MAP_EXTRAS), "points" a variable-length Nx5 float32 list,
# "pose" a 4x4 float64 matrix.
_TOF_AUX = {"amp_": ("map", "<f4"), "reasons_": ("map", "<u2")}
AUX_COLUMNS: dict[str, dict[str, tuple[str, str]]] = {
    "tof": _TOF_AUX,
    "mixed": _TOF_AUX,
    "lidar": {"points_": ("points", "<f4"), "pose_": ("pose", "<f8")},
}
MAP_EXTRAS = {"amp_": "amplitude", "reasons_": "invalid_reasons"}  # aux map prefix -> RawDepth extra
BASE_COLUMNS = (
    "sample_id",
    "index",
    "seed",
    "scene",
    "scene_json",
    "rig_json",
    "sensors_json",
    "height",
    "width",
    "rgb",
    "depth",
    "instance",
    "semantic",
    "nir",
    "normal",
    "K",
    "T_world_cam",
)


def raw_column(sensor_name: str) -> str:
    return RAW_PREFIX + sensor_name


def aux_columns(sensor_name: str, model: str | None) -> dict[str, tuple[str, str]]:
    """{column: (kind, dtype)} of the auxiliary columns stored for sensor `sensor_name` of `model`."""
    return {prefix + sensor_name: spec for prefix, spec in AUX_COLUMNS.get(model or "", {}).items()}


def sensor_models(sensors) -> dict[str, str | None]:
    """{name: model} from a list of names (models unknown: no aux columns) or a {name: model} mapping."""
    if isinstance(sensors, dict):
        return {str(k): (None if v is None else str(v)) for k, v in sensors.items()}
    return {str(s): None for s in sensors}


def dtype_of(column: str) -> str:
    if column.startswith(RAW_PREFIX):
        return RAW_DTYPE
    if column in MATERIAL_COLUMNS:
        return MATERIAL_COLUMNS[column]
    for specs in AUX_COLUMNS.values():
        for prefix, (_, dt) in specs.items():
            if column.startswith(prefix):
                return dt
    return ARRAY_COLUMNS[column]


def channels_of(column: str) -> int:
    return CHANNELS.get(column, 1)


def stored_dtype(column: str, nbytes: int, height: int, width: int) -> str:
    """The dtype a map column was written with: `dtype_of(column)`, or its version-1/2 dtype
    (`LEGACY_DTYPES`) when the byte length fits that one instead (then the length check passes)."""
    dt = dtype_of(column)
    legacy = LEGACY_DTYPES.get(column)
    if legacy and nbytes == height * width * channels_of(column) * np.dtype(legacy).itemsize:
        return legacy
    return dt


def decode_map(column: str, buf, height: int, width: int) -> np.ndarray:
    """`decode_array` of a map column of any readable version (labels: uint16, int32 before version 3)."""
    return decode_array(buf, stored_dtype(column, len(buf), height, width), height, width, channels_of(column))


def sample_id(scene: str, seed: int, index: int) -> str:
    return f"{scene}/{int(seed)}/{int(index)}"


def file_metadata(sensors) -> dict[bytes, bytes]:
    """b"any2full" metadata of a shard of `sensors` (names, or a {name: model} mapping)."""
    models = sensor_models(sensors)
    return {META_KEY: json.dumps({"schema_version": SCHEMA_VERSION, "sensors": list(models),
                                  "sensor_models": models}).encode()}


# --- Arrow schema and Hugging Face features (added by datagen-service) ------------------------------
# Column -> (arrow type name, HF feature dict). The HF features JSON goes in the Parquet schema metadata
# under b"huggingface" ({"info": {"features": ...}}), which is what `datasets` reads to decode `rgb`
# as an Image; binary array columns stay raw bytes for every reader.
_HF_BINARY = {"dtype": "binary", "_type": "Value"}
_HF_COLUMNS: dict[str, dict] = {
    "sample_id": {"dtype": "string", "_type": "Value"},
    "index": {"dtype": "int64", "_type": "Value"},
    "seed": {"dtype": "int64", "_type": "Value"},
    "scene": {"dtype": "string", "_type": "Value"},
    "scene_json": {"dtype": "string", "_type": "Value"},
    "rig_json": {"dtype": "string", "_type": "Value"},
    "sensors_json": {"dtype": "string", "_type": "Value"},
    "height": {"dtype": "int32", "_type": "Value"},
    "width": {"dtype": "int32", "_type": "Value"},
    "rgb": {"_type": "Image"},
    "depth": _HF_BINARY,
    "instance": _HF_BINARY,
    "semantic": _HF_BINARY,
    "nir": _HF_BINARY,
    "normal": _HF_BINARY,
    "roughness": _HF_BINARY,
    "metallic": _HF_BINARY,
    "K": {"feature": {"dtype": "float64", "_type": "Value"}, "length": 9, "_type": "List"},
    "T_world_cam": {"feature": {"dtype": "float64", "_type": "Value"}, "length": 16, "_type": "List"},
}
HF_META_KEY = b"huggingface"


def _sensor_columns(sensors) -> dict[str, str]:
    """{column: kind} of the per-sensor columns ("raw", "map", "points", "pose"), in file order."""
    out: dict[str, str] = {}
    for name, model in sensor_models(sensors).items():
        out[raw_column(name)] = "raw"
        out.update({c: kind for c, (kind, _) in aux_columns(name, model).items()})
    return out


def column_names(sensors) -> list[str]:
    """All columns of a shard of `sensors` (names, or {name: model} to include aux columns), in file order."""
    return list(BASE_COLUMNS) + list(MATERIAL_COLUMNS) + list(_sensor_columns(sensors))


_HF_POSE = {"feature": {"dtype": "float64", "_type": "Value"}, "length": 16, "_type": "List"}


def hf_features(sensors) -> dict:
    """The Hugging Face `Features.to_dict()` of a shard (JSON-able)."""
    feats = {c: dict(_HF_COLUMNS[c]) for c in (*BASE_COLUMNS, *MATERIAL_COLUMNS)}
    for c, kind in _sensor_columns(sensors).items():
        feats[c] = dict(_HF_POSE if kind == "pose" else _HF_BINARY)
    return feats


def arrow_schema(sensors):
    """The exact pyarrow schema of a shard, carrying both the any2full and the huggingface metadata.
    `sensors`: names, or a {name: model} mapping (then each model's `AUX_COLUMNS` are included)."""
    import pyarrow as pa

    types = {
        "sample_id": pa.string(),
        "index": pa.int64(),
        "seed": pa.int64(),
        "scene": pa.string(),
        "scene_json": pa.string(),
        "rig_json": pa.string(),
        "sensors_json": pa.string(),
        "height": pa.int32(),
        "width": pa.int32(),
        "rgb": pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
        "K": pa.list_(pa.float64(), 9),
        "T_world_cam": pa.list_(pa.float64(), 16),
    }
    kinds = _sensor_columns(sensors)
    fields = [pa.field(c, pa.list_(pa.float64(), 16) if kinds.get(c) == "pose" else types.get(c, pa.binary()))
              for c in column_names(sensors)]
    meta = dict(file_metadata(sensors))
    meta[HF_META_KEY] = json.dumps({"info": {"features": hf_features(sensors)}}).encode()
    return pa.schema(fields, metadata=meta)


def sensors_of_schema(schema) -> list[str]:
    """Sensor names recorded in a shard's b"any2full" metadata (raises ValueError when absent)."""
    meta = schema.metadata or {}
    if META_KEY not in meta:
        raise ValueError("no any2full metadata in the Parquet schema (not a datagen shard)")
    return list(json.loads(meta[META_KEY])["sensors"])


def sensor_models_of_schema(schema) -> dict[str, str | None]:
    """{sensor name: model} recorded in a shard's metadata (models None for version-1 shards)."""
    meta = json.loads((schema.metadata or {})[META_KEY])
    models = meta.get("sensor_models")
    return sensor_models(models if isinstance(models, dict) else meta["sensors"])


def schema_version_of(schema) -> int | None:
    meta = schema.metadata or {}
    if META_KEY not in meta:
        return None
    return int(json.loads(meta[META_KEY]).get("schema_version", -1))


def decode_row(row: dict) -> dict:
    """A shard row (as pyarrow's `to_pylist` gives it) -> numpy arrays and plain values.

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
            out[c] = decode_map(c, row[c], h, w)
    for c in MATERIAL_COLUMNS:
        if row.get(c) is not None:  # optional (module docstring)
            out[c] = decode_unit(row[c], h, w)
    out["K"] = np.asarray(row["K"], np.float64).reshape(3, 3)
    out["T_world_cam"] = np.asarray(row["T_world_cam"], np.float64).reshape(4, 4)
    out["raw"] = {c[len(RAW_PREFIX):]: decode_array(row[c], RAW_DTYPE, h, w) for c in row if c.startswith(RAW_PREFIX)}
    out["aux"] = {}
    for c, v in row.items():
        for specs in AUX_COLUMNS.values():
            for prefix, (kind, dt) in specs.items():
                if c.startswith(prefix) and v is not None:
                    if kind == "map":
                        out["aux"][c] = decode_array(v, dt, h, w)
                    elif kind == "points":
                        out["aux"][c] = decode_points(v)
                    else:
                        out["aux"][c] = np.asarray(v, np.float64).reshape(4, 4)
    out["sensors"] = json.loads(row["sensors_json"]) if "sensors_json" in row else {}
    return out


def iter_dataset_rows(out_dir, limit: int | None = None, columns: list[str] | None = None):
    """Yield raw rows (dicts) of a dataset directory's shards in sample-index order, one row group at
    a time (streams: memory bounded by one row group)."""
    from pathlib import Path

    import pyarrow.parquet as pq

    files = sorted((Path(out_dir) / "shards").glob("part-*.parquet"))
    count = 0
    for f in files:
        pf = pq.ParquetFile(f)
        for g in range(pf.num_row_groups):
            for row in pf.read_row_group(g, columns=columns).to_pylist():
                if limit is not None and count >= limit:
                    return
                yield row
                count += 1
