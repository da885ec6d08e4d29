"""The Arrow schema, Hugging Face features and Parquet writer options of a shard, by schema version.

Version 4 stores every map column (`datagen.columns`) as an Arrow nested list (`datagen.arrays`);
versions 1-3 stored them as raw bytes in `binary` columns (`arrow_schema(..., version=3)` is that
layout, what `datagen validate` checks version-3 shards against). `rgb` is the Hugging Face image
struct either way. The HF features JSON goes in the Parquet schema metadata under b"huggingface"
({"info": {"features": ...}}), which is what `datasets` reads to decode `rgb` as an Image; with
version 4 it returns each map as an (H, W[, C]) array under `.with_format("numpy")`.

How version 4 is written (measured on rendered warehouse_black rows, docs/shard_codecs.md): zstd at
`ZSTD_LEVEL`; Parquet's lossless BYTE_STREAM_SPLIT encoding on the leaf path of the float maps that are
smooth per pixel (`BSS_COLUMNS`: depth, raw and amplitude maps; it splits each float into its byte planes
so zstd finds the slowly varying exponent and high mantissa bytes); not on NIR or normals, piecewise
constant maps that zstd already shrinks to a few kB and that grow with it; and the lossy storage codec
of `STORE_CODECS` (ToF amplitude rounded to 11 significant bits).
"""

from __future__ import annotations

import json

import numpy as np

from datagen import arrays, columns
from datagen.codecs import round_significand

HF_META_KEY = b"huggingface"
ZSTD_LEVEL = 1  # measured against 3: +4 % bytes, about 20 ms less CPU a 640x480 row (docs/shard_codecs.md)
# map columns written with BYTE_STREAM_SPLIT (exact names, or prefixes ending in "_")
BSS_COLUMNS = ("depth", columns.RAW_PREFIX, "amp_")
# Lossy storage codecs of version 4, by column prefix: (name, function on the float32 map). Amplitude is
# read by nothing in the trainer (only `calibrate-tof`'s refilter); 11 significant bits are float16's
# precision without its range limits (max 65504, subnormals below 6e-5): in [2^e, 2^(e+1)) the step is
# 2^(e-10), up to 2^-10 of the value, and rounding to nearest errs by at most half of it, <= 2^-11 relative.
AMP_BITS = 11
STORE_CODECS = {"amp_": (f"significand rounded to {AMP_BITS} bits", lambda a: round_significand(a, AMP_BITS))}

_V = {"_type": "Value"}
_HF_BINARY = {"dtype": "binary", **_V}
_HF_LIST16 = {"feature": {"dtype": "float64", **_V}, "length": 16, "_type": "List"}
_HF_SCALARS: dict[str, dict] = {
    "sample_id": {"dtype": "string", **_V},
    "index": {"dtype": "int64", **_V},
    "seed": {"dtype": "int64", **_V},
    "scene": {"dtype": "string", **_V},
    "scene_json": {"dtype": "string", **_V},
    "rig_json": {"dtype": "string", **_V},
    "sensors_json": {"dtype": "string", **_V},
    "height": {"dtype": "int32", **_V},
    "width": {"dtype": "int32", **_V},
    "rgb": {"_type": "Image"},
    "K": {"feature": {"dtype": "float64", **_V}, "length": 9, "_type": "List"},
    "T_world_cam": _HF_LIST16,
}
_HF_DTYPES = {"<f4": "float32", "<u2": "uint16", "|u1": "uint8", "<f2": "float16"}


def _hf_map(column: str) -> dict:
    f = {"dtype": _HF_DTYPES[np.dtype(columns.dtype_of(column)).str], **_V}
    for _ in range(2 if columns.channels_of(column) == 1 else 3):
        f = {"feature": f, "_type": "List"}
    return f


def _kinds(sensors) -> dict[str, str]:
    """{column: "map" | "points" | "pose" | "other"} of a shard of `sensors`, in file order."""
    out = {}
    for c in columns.column_names(sensors):
        kind = columns.column_kind(c)
        out[c] = kind[0] if kind else "other"
    return out


def hf_features(sensors, version: int = columns.SCHEMA_VERSION) -> dict:
    """The Hugging Face `Features.to_dict()` of a shard (JSON-able)."""
    feats = {}
    for c, kind in _kinds(sensors).items():
        if kind == "map":
            feats[c] = _hf_map(c) if version >= columns.FIRST_ARROW_MAP_VERSION else dict(_HF_BINARY)
        elif kind == "pose":
            feats[c] = dict(_HF_LIST16)
        elif kind == "points":
            feats[c] = dict(_HF_BINARY)
        else:
            feats[c] = dict(_HF_SCALARS[c])
    return feats


def arrow_schema(sensors, version: int = columns.SCHEMA_VERSION):
    """The exact pyarrow schema of a shard of `version`, carrying both the any2full and the huggingface
    metadata. `sensors`: names, or a {name: model} mapping (then each model's `AUX_COLUMNS` are included)."""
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
    fields = []
    for c, kind in _kinds(sensors).items():
        if kind == "map" and version >= columns.FIRST_ARROW_MAP_VERSION:
            t = arrays.map_type(columns.dtype_of(c), columns.channels_of(c))
        elif kind == "pose":
            t = pa.list_(pa.float64(), 16)
        else:
            t = types.get(c, pa.binary())
        fields.append(pa.field(c, t))
    meta = dict(columns.file_metadata(sensors, version))
    meta[HF_META_KEY] = json.dumps({"info": {"features": hf_features(sensors, version)}}).encode()
    return pa.schema(fields, metadata=meta)


def _matches(column: str, names) -> bool:
    return any(column.startswith(n) if n.endswith("_") else column == n for n in names)


def store_codec(column: str, version: int = columns.SCHEMA_VERSION):
    """The lossy storage codec applied to `column` before it is written (None: stored exactly)."""
    if version < columns.FIRST_ARROW_MAP_VERSION:
        return None
    for prefix, (_, fn) in STORE_CODECS.items():
        if column.startswith(prefix):
            return fn
    return None


def parquet_options(schema, version: int = columns.SCHEMA_VERSION) -> dict:
    """Keyword arguments of `pyarrow.parquet.ParquetWriter` for a shard with Arrow `schema`."""
    opts = {
        "compression": "zstd",
        "use_dictionary": ["scene", "sensors_json"],  # repeated per row; the big arrays are not
        "write_statistics": ["index", "seed", "height", "width"],  # row-group pruning by index
    }
    if version >= columns.FIRST_ARROW_MAP_VERSION:
        opts["compression_level"] = ZSTD_LEVEL
        opts["column_encoding"] = {arrays.leaf_path(f.name, f.type): "BYTE_STREAM_SPLIT"
                                   for f in schema if arrays.is_map_type(f.type) and _matches(f.name, BSS_COLUMNS)
                                   and arrays.map_leaf_dtype(f.type).kind == "f"}
    return opts
