"""The shard row schema: one Parquet row per rendered sample.

This module is the contract between `datagen render` (writer) and `trainer` (reader); it imports
neither Mitsuba nor torch. Arrays are stored losslessly as raw little-endian bytes in `binary`
columns, with the image size in `height`/`width`; the RGB image uses the Hugging Face image
convention (struct<bytes, path> holding PNG bytes) and the schema carries the `huggingface`
metadata so `datasets.load_dataset("parquet", ...)` decodes it. pyarrow alone reads everything.

Columns (SCHEMA_VERSION 1):
    sample_id     string   "<scene>/<global_seed>/<index>", unique and stable
    index         int64    global sample index i
    seed          int64    global seed S of the run (sample i depends only on (S, i))
    scene         string   scene generator name
    scene_json    string   Scene.to_json() of what was rendered
    sensors_json  string   {sensor column name: {"model": ..., "params": {...}}}
    height, width int32
    rgb           struct<bytes: binary, path: string>   PNG, uint8 sRGB HxWx3
    depth         binary   float32 HxW planar metres, 0 = no hit (exact ground truth)
    instance      binary   int32 HxW, 0 = background
    semantic      binary   int32 HxW, 0 = background
    nir           binary   float32 HxW NIR reflectance
    K             list<float64>[9]   row-major 3x3
    T_world_cam   list<float64>[16]  row-major 4x4
    raw_<name>    binary   float32 HxW raw depth of sensor <name>, 0 = no return

The file-level metadata key b"any2full" holds JSON {"schema_version", "sensors": [names]}.
"""

from __future__ import annotations

import json

import numpy as np

SCHEMA_VERSION = 1
META_KEY = b"any2full"
RAW_PREFIX = "raw_"

# column -> numpy dtype of the HxW array it stores
ARRAY_COLUMNS: dict[str, str] = {
    "depth": "<f4",
    "instance": "<i4",
    "semantic": "<i4",
    "nir": "<f4",
}
RAW_DTYPE = "<f4"
BASE_COLUMNS = (
    "sample_id",
    "index",
    "seed",
    "scene",
    "scene_json",
    "sensors_json",
    "height",
    "width",
    "rgb",
    "depth",
    "instance",
    "semantic",
    "nir",
    "K",
    "T_world_cam",
)


def raw_column(sensor_name: str) -> str:
    return RAW_PREFIX + sensor_name


def encode_array(a: np.ndarray, dtype: str) -> bytes:
    return np.ascontiguousarray(a, dtype=np.dtype(dtype)).tobytes()


def decode_array(buf: bytes, dtype: str, height: int, width: int) -> np.ndarray:
    """Zero-copy (read-only) view of the stored bytes as an (height, width) array of `dtype`; copied
    only when the bytes are not aligned to the element size (OpenCV and some numpy paths need it)."""
    a = np.frombuffer(buf, dtype=np.dtype(dtype))
    if a.size != height * width:
        raise ValueError(f"array has {a.size} elements, expected {height}x{width}")
    if not a.flags.aligned:
        a = a.copy()
    return a.reshape(height, width)


def dtype_of(column: str) -> str:
    if column.startswith(RAW_PREFIX):
        return RAW_DTYPE
    return ARRAY_COLUMNS[column]


def sample_id(scene: str, seed: int, index: int) -> str:
    return f"{scene}/{int(seed)}/{int(index)}"


def file_metadata(sensors: list[str]) -> dict[bytes, bytes]:
    return {META_KEY: json.dumps({"schema_version": SCHEMA_VERSION, "sensors": list(sensors)}).encode()}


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
    "sensors_json": {"dtype": "string", "_type": "Value"},
    "height": {"dtype": "int32", "_type": "Value"},
    "width": {"dtype": "int32", "_type": "Value"},
    "rgb": {"_type": "Image"},
    "depth": _HF_BINARY,
    "instance": _HF_BINARY,
    "semantic": _HF_BINARY,
    "nir": _HF_BINARY,
    "K": {"feature": {"dtype": "float64", "_type": "Value"}, "length": 9, "_type": "List"},
    "T_world_cam": {"feature": {"dtype": "float64", "_type": "Value"}, "length": 16, "_type": "List"},
}
HF_META_KEY = b"huggingface"


def column_names(sensors: list[str]) -> list[str]:
    """All columns of a shard holding raw depth of `sensors`, in file order."""
    return list(BASE_COLUMNS) + [raw_column(s) for s in sensors]


def hf_features(sensors: list[str]) -> dict:
    """The Hugging Face `Features.to_dict()` of a shard (JSON-able)."""
    feats = {c: dict(_HF_COLUMNS[c]) for c in BASE_COLUMNS}
    for s in sensors:
        feats[raw_column(s)] = dict(_HF_BINARY)
    return feats


def arrow_schema(sensors: list[str]):
    """The exact pyarrow schema of a shard, carrying both the any2full and the huggingface metadata."""
    import pyarrow as pa

    types = {
        "sample_id": pa.string(),
        "index": pa.int64(),
        "seed": pa.int64(),
        "scene": pa.string(),
        "scene_json": pa.string(),
        "sensors_json": pa.string(),
        "height": pa.int32(),
        "width": pa.int32(),
        "rgb": pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
        "K": pa.list_(pa.float64(), 9),
        "T_world_cam": pa.list_(pa.float64(), 16),
    }
    fields = [pa.field(c, types.get(c, pa.binary())) for c in column_names(sensors)]
    meta = dict(file_metadata(sensors))
    meta[HF_META_KEY] = json.dumps({"info": {"features": hf_features(sensors)}}).encode()
    return pa.schema(fields, metadata=meta)


def sensors_of_schema(schema) -> list[str]:
    """Sensor names recorded in a shard's b"any2full" metadata (raises ValueError when absent)."""
    meta = schema.metadata or {}
    if META_KEY not in meta:
        raise ValueError("no any2full metadata in the Parquet schema (not a datagen shard)")
    return list(json.loads(meta[META_KEY])["sensors"])


def schema_version_of(schema) -> int | None:
    meta = schema.metadata or {}
    if META_KEY not in meta:
        return None
    return int(json.loads(meta[META_KEY]).get("schema_version", -1))


def encode_png(rgb: np.ndarray) -> bytes:
    """uint8 sRGB (H, W, 3) -> PNG bytes (lossless, deterministic for a given libpng/zlib)."""
    import cv2

    a = np.ascontiguousarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {a.dtype} {a.shape}")
    ok, buf = cv2.imencode(".png", cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def decode_png(buf: bytes) -> np.ndarray:
    """PNG bytes -> uint8 sRGB (H, W, 3); ValueError when the bytes are not a colour PNG."""
    import cv2

    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError("rgb bytes are not an 8-bit 3-channel PNG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_row(row: dict) -> dict:
    """A shard row (as pyarrow's `to_pylist` gives it) -> numpy arrays and plain values.

    Returns keys: index, seed, sample_id, scene, height, width, rgb (H, W, 3) uint8, depth, nir
    (H, W) float32, instance, semantic (H, W) int32, K (3, 3), T_world_cam (4, 4) float64,
    raw: {sensor name: (H, W) float32}, scene_json, sensors (parsed sensors_json)."""
    h, w = int(row["height"]), int(row["width"])
    out = {k: row[k] for k in ("index", "seed", "sample_id", "scene", "scene_json") if k in row}
    out["height"], out["width"] = h, w
    out["rgb"] = decode_png(row["rgb"]["bytes"])
    for c, dt in ARRAY_COLUMNS.items():
        out[c] = decode_array(row[c], dt, h, w)
    out["K"] = np.asarray(row["K"], np.float64).reshape(3, 3)
    out["T_world_cam"] = np.asarray(row["T_world_cam"], np.float64).reshape(4, 4)
    out["raw"] = {c[len(RAW_PREFIX):]: decode_array(row[c], RAW_DTYPE, h, w) for c in row if c.startswith(RAW_PREFIX)}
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
