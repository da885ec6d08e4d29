"""The shard row's column table: names, dtypes and kinds of every column, by schema version.

One Parquet row per rendered sample. `datagen.schema` is the facade the writer and the readers import
(it re-exports this module, the Arrow layout of `datagen.arrow_layout` and the codecs of
`datagen.codecs`); this module imports neither pyarrow, Mitsuba nor torch.

Columns (SCHEMA_VERSION 4). A "map" is an image-shaped array in camera 0's pixel grid: in version 4 an
Arrow nested list (H rows of W values, `datagen.arrays`), before version 4 raw little-endian bytes in a
`binary` column with the size in `height` / `width`. The dtypes are the same in versions 3 and 4:
    sample_id     string   "<scene>/<global_seed>/<index>", unique and stable
    index         int64    global sample index i
    seed          int64    global seed S of the run (sample i depends only on (S, i))
    scene         string   scene generator name
    scene_json    string   Scene.to_json() of what was rendered
    rig_json      string   {sensor: row-major 4x4 T_cam_sensor} of the scene's sensor rig, relative to
                           camera 0 (what a ToF with a baseline needs again at training time)
    sensors_json  string   {sensor column name: {"model": ..., "params": {...}}} (per row: a randomized
                           preset records each row's own draw)
    height, width int32
    rgb           struct<bytes: binary, path: string>   QOI (qoiformat.org, lossless), uint8 sRGB HxWx3
    depth         map float32 HxW planar metres, 0 = no hit (exact ground truth)
    instance      map uint16 HxW, 0 = background (ids are consecutive per scene; > 65535 is an error)
    semantic      map uint16 HxW, 0 = background
    nir           map float32 HxW NIR reflectance
    normal        map float32 HxWx3 unit surface normal in camera 0's frame (OpenCV axes), 0 = no hit
    roughness     map uint8 HxW material roughness seen by the NIR sensors (`Material.sensor_roughness`),
                           quantised q = round(255 r); 255 (matte) where nothing was hit. Optional (below)
    metallic      map uint8 HxW material metallic weight, quantised the same way; 0 where nothing was hit
    K             list<float64>[9]   row-major 3x3
    T_world_cam   list<float64>[16]  row-major 4x4
    raw_<name>    map float32 HxW raw depth of sensor <name>, 0 = no return
  per sensor, by its model (`AUX_COLUMNS`), what geometry-aware sensors need again at training time:
    amp_<name>    map float32 HxW ToF return amplitude in camera 0's grid (tof, mixed models; the
                           model's normalised unit, noise-free, also where a filter removed the return;
                           0 where nothing was hit). Version 4 stores it rounded to 11 significant bits
                           (float16's precision in float32's range; `arrow_layout.STORE_CODECS`)
    reasons_<name> map uint16 HxW why the ToF gave no return there: O3R-like bits of the step
                           that removed it (`sensors.tof_filters`), 0 = valid
    points_<name> binary   float32 Nx5 LiDAR returns [x, y, z, intensity, ring] in the LiDAR's own
                           frame (x forward, y left, z up; metres), N from the byte length
    pose_<name>   list<float64>[16]  row-major T_cam_sensor (LiDAR frame -> camera 0 frame)

Older versions (readers still take 1-3): version 1 had no `normal` and no per-sensor auxiliary columns;
versions 1-2 stored `rgb` as PNG and `instance` / `semantic` as int32 (told apart by the image's magic
bytes and the map's byte length, `decode_rgb` / `decode_map`); versions 1-3 stored maps as bytes.

`roughness` / `metallic` (`MATERIAL_COLUMNS`): every version-3/4 shard has both; they began as an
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

from datagen.codecs import decode_array

SCHEMA_VERSION = 4
# the trainer still reads version-1 shards (they lack `normal` and aux columns), version-2 ones (PNG rgb,
# int32 labels) and version-3 ones (maps as raw bytes in binary columns)
READABLE_VERSIONS = (1, 2, 3, 4)
# what `datagen validate` / `datagen export` check fully (versions 1-2 predate the column set it checks)
VALIDATED_VERSIONS = (3, 4)
FIRST_ARROW_MAP_VERSION = 4  # maps as Arrow nested lists from this version on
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


def column_kind(c: str) -> tuple[str, str] | None:
    """(kind, dtype) of an array column ("map", "points" or "pose"); None for the other columns."""
    if c in ARRAY_COLUMNS or c in MATERIAL_COLUMNS or c.startswith(RAW_PREFIX):
        return ("map", dtype_of(c))
    for specs in AUX_COLUMNS.values():
        for prefix, spec in specs.items():
            if c.startswith(prefix):
                return spec
    return None


def is_map_column(c: str) -> bool:
    kind = column_kind(c)
    return kind is not None and kind[0] == "map"


def stored_dtype(column: str, nbytes: int, height: int, width: int) -> str:
    """The dtype a map column was written with: `dtype_of(column)`, or its version-1/2 dtype
    (`LEGACY_DTYPES`) when the byte length fits that one instead (then the length check passes)."""
    dt = dtype_of(column)
    legacy = LEGACY_DTYPES.get(column)
    if legacy and nbytes == height * width * channels_of(column) * np.dtype(legacy).itemsize:
        return legacy
    return dt


def decode_map(column: str, buf, height: int, width: int) -> np.ndarray:
    """`decode_array` of a map column's bytes, any version 1-3 (labels: uint16, int32 before version 3)."""
    return decode_array(buf, stored_dtype(column, len(buf), height, width), height, width, channels_of(column))


def sample_id(scene: str, seed: int, index: int) -> str:
    return f"{scene}/{int(seed)}/{int(index)}"


def file_metadata(sensors, version: int = SCHEMA_VERSION) -> dict[bytes, bytes]:
    """b"any2full" metadata of a shard of `sensors` (names, or a {name: model} mapping)."""
    models = sensor_models(sensors)
    return {META_KEY: json.dumps({"schema_version": int(version), "sensors": list(models),
                                  "sensor_models": models}).encode()}


def sensor_columns(sensors) -> dict[str, str]:
    """{column: kind} of the per-sensor columns ("raw", "map", "points", "pose"), in file order."""
    out: dict[str, str] = {}
    for name, model in sensor_models(sensors).items():
        out[raw_column(name)] = "raw"
        out.update({c: kind for c, (kind, _) in aux_columns(name, model).items()})
    return out


def column_names(sensors) -> list[str]:
    """All columns of a shard of `sensors` (names, or {name: model} to include aux columns), in file order."""
    return list(BASE_COLUMNS) + list(MATERIAL_COLUMNS) + list(sensor_columns(sensors))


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
