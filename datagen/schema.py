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
    a = np.frombuffer(buf, dtype=np.dtype(dtype))
    if a.size != height * width:
        raise ValueError(f"array has {a.size} elements, expected {height}x{width}")
    return a.reshape(height, width)


def dtype_of(column: str) -> str:
    if column.startswith(RAW_PREFIX):
        return RAW_DTYPE
    return ARRAY_COLUMNS[column]


def sample_id(scene: str, seed: int, index: int) -> str:
    return f"{scene}/{int(seed)}/{int(index)}"


def file_metadata(sensors: list[str]) -> dict[bytes, bytes]:
    return {META_KEY: json.dumps({"schema_version": SCHEMA_VERSION, "sensors": list(sensors)}).encode()}
