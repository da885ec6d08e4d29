"""`datagen validate DIR`: prove that a dataset directory is complete and every array is sound.

Checks, each problem reported with its file (and row where there is one):
- the manifest parses, is a datagen manifest, and its schema version is one this code checks (3 or 4:
  a consistent schema-3 dataset passes; `dataset_version` says which one was found);
- every shard the manifest expects (0 .. num_shards-1) is present on disk and recorded;
- files under shards/ that the manifest does not know (strays, leftovers of killed writers);
- size and SHA-256 of each file match the manifest, and so do row count and sample range;
- the Parquet schema has exactly the expected columns and types of its version (maps as nested lists
  from version 4, bytes before), its metadata names the same sensors and the manifest's schema version;
- row by row: index sequence, sample_id, seed, scene; every map is height x width (x channels) of
  its dtype (not ragged); RGB decodes as an 8-bit 3-channel QOI (PNG before schema version 3) of that size;
  depth and raw depths are finite and >= 0; K and T_world_cam are finite.
A shard whose checksum does not match is still opened and checked, so its actual defect (a NaN,
a truncated file) is named too.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen import manifest, schema
from datagen.manifest import ManifestError
from datagen.writer import sha256_file

SHARDS_DIR = "shards"
MAX_PIXELS = 1 << 26  # 67 Mpx (8192 x 8192): far above any frame this service renders
_column_kind = schema.column_kind


def _versions_text() -> str:
    return "-".join(str(v) for v in (min(schema.VALIDATED_VERSIONS), max(schema.VALIDATED_VERSIONS)))


def check_row_sizes(row: dict) -> str | None:
    """What is wrong with a row's sizes, before any of its arrays or its image is decoded (so a crafted
    height x width cannot make a reader allocate gigabytes); None when they agree.

    height and width must be positive ints with height x width <= MAX_PIXELS; every array column
    must hold exactly height x width elements of its dtype (version 4: be an array of that shape); the RGB
    QOI / PNG header must say width x height."""
    h, w = row.get("height"), row.get("width")
    if not (isinstance(h, int) and isinstance(w, int) and not isinstance(h, bool) and h > 0 and w > 0):
        return f"bad image size {h!r}x{w!r}"
    if h * w > MAX_PIXELS:
        return f"image size {h}x{w} exceeds the {MAX_PIXELS} pixel limit"
    for c, v in row.items():
        kind = _column_kind(c)
        if kind is None or kind[0] == "pose":
            continue
        if isinstance(v, np.ndarray) and kind[0] == "map":
            try:
                schema.map_value(c, v, h, w)
            except ValueError as e:
                return f"{c}: {e}"
            continue
        if not isinstance(v, bytes | bytearray):
            return f"{c} is not bytes"
        item = np.dtype(kind[1]).itemsize
        if kind[0] == "map":  # labels of version-1/2 shards are int32
            item = np.dtype(schema.stored_dtype(c, len(v), h, w)).itemsize
        if kind[0] == "points":
            if len(v) % (len(schema.POINT_FIELDS) * item):
                return f"{c} has {len(v)} bytes, not a whole number of {len(schema.POINT_FIELDS)}-float points"
            continue
        ch = schema.channels_of(c)
        if len(v) != h * w * ch * item:
            return f"{c} has {len(v)} bytes, expected {h}x{w}" + (f"x{ch}" if ch > 1 else "") + f"x{item}"
    rgb = row.get("rgb")
    size = schema.rgb_size((rgb or {}).get("bytes") or b"") if isinstance(rgb, dict) else None
    if size is None:
        return "rgb is not a QOI or PNG image"
    if size != (w, h):
        fmt = "QOI" if bytes(rgb["bytes"][:4]) == schema.QOI_MAGIC else "PNG"
        return f"rgb {fmt} header says {size[0]}x{size[1]}, expected {w}x{h}"
    return None


@dataclass(frozen=True)
class Problem:
    file: str
    message: str
    row: int | None = None

    def __str__(self) -> str:
        where = self.file if self.row is None else f"{self.file} row {self.row}"
        return f"{where}: {self.message}"


def _column_values(col) -> list:
    """A column's values: maps (nested lists, version 4) as numpy views, a ValueError in place of a ragged
    one; the other columns as Python values."""
    from datagen import arrays

    if not arrays.is_map_type(col.type):
        return col.to_pylist()
    out = []
    for chunk in col.chunks:
        for i in range(len(chunk)):
            try:
                out.append(arrays.view(chunk, i))
            except ValueError as e:
                out.append(e)
    return out


def _check_rows(table, name: str, start: int, sensors: dict[str, str | None], dataset: dict) -> list[Problem]:
    out: list[Problem] = []
    cols = {c: _column_values(table.column(c)) for c in table.column_names}
    n = table.num_rows
    seed = dataset.get("seed")
    scene = dataset.get("scene")
    for r in range(n):
        def bad(msg: str, r=r) -> None:
            out.append(Problem(name, msg, r))

        idx = cols["index"][r]
        if idx != start + r:
            bad(f"index {idx}, expected {start + r}")
        if seed is not None and cols["seed"][r] != seed:
            bad(f"seed {cols['seed'][r]}, manifest says {seed}")
        if scene is not None and cols["scene"][r] != scene:
            bad(f"scene {cols['scene'][r]!r}, manifest says {scene!r}")
        if cols["sample_id"][r] != schema.sample_id(cols["scene"][r], cols["seed"][r], idx):
            bad(f"sample_id {cols['sample_id'][r]!r} does not match scene/seed/index")
        h, w = cols["height"][r], cols["width"][r]
        if not (isinstance(h, int) and isinstance(w, int) and h > 0 and w > 0):
            bad(f"bad image size {h}x{w}")
            continue
        if h * w > MAX_PIXELS:
            bad(f"image size {h}x{w} exceeds the {MAX_PIXELS} pixel limit")
            continue
        rgb = cols["rgb"][r]
        size = schema.rgb_size((rgb or {}).get("bytes") or b"")
        if size is not None and size != (w, h):
            bad(f"rgb is {size[0]}x{size[1]}, expected {w}x{h}")
        elif size is None:
            bad("rgb: rgb bytes are neither a QOI nor a PNG image")
        else:
            try:
                img = schema.decode_rgb(rgb["bytes"])
                if img.shape != (h, w, 3):
                    bad(f"rgb is {img.shape[1]}x{img.shape[0]}, expected {w}x{h}")
            except ValueError as e:
                bad(f"rgb: {e}")
        aux = {c: spec for sname, model in sensors.items() for c, spec in schema.aux_columns(sname, model).items()}
        array_cols = (list(schema.ARRAY_COLUMNS) + [c for c in schema.MATERIAL_COLUMNS if c in cols]
                      + [schema.raw_column(s) for s in sensors] + list(aux))
        for c in array_cols:
            buf = cols[c][r]
            if buf is None:
                bad(f"{c} is null")
                continue
            kind = aux.get(c, ("map", ""))[0]
            try:
                if isinstance(buf, ValueError):
                    raise buf
                if kind == "points":
                    a = schema.decode_points(buf)
                elif kind == "pose":
                    a = np.asarray(buf, np.float64)
                    if a.shape != (16,):
                        raise ValueError(f"must be 16 numbers, got {a.shape}")
                else:
                    a = schema.map_value(c, buf, h, w)
            except ValueError as e:
                bad(f"{c}: {e}")
                continue
            if a.dtype.kind == "f":
                nonfinite = int((~np.isfinite(a)).sum())
                if nonfinite:
                    bad(f"{c} has {nonfinite} NaN/inf pixels")
                if c == "depth" or c.startswith(schema.RAW_PREFIX):
                    neg = int((a < 0).sum())
                    if neg:
                        bad(f"{c} has {neg} negative depths")
        for c, size in (("K", 9), ("T_world_cam", 16)):
            v = cols[c][r]
            if v is None or len(v) != size or not np.all(np.isfinite(np.asarray(v, np.float64))):
                bad(f"{c} must be {size} finite numbers")
        try:
            json.loads(cols["scene_json"][r])
            sj = json.loads(cols["sensors_json"][r])
            if sorted(sj) != sorted(schema.raw_column(s) for s in sensors):
                bad(f"sensors_json names {sorted(sj)}, expected the raw columns of {list(sensors)}")
        except (TypeError, json.JSONDecodeError) as e:
            bad(f"scene_json/sensors_json is not JSON ({e})")
    return out


def check_shard(path: Path, entry: dict | None, sensors: dict[str, str | None], dataset: dict,
                version: int | None = None) -> list[Problem]:
    """Problems of one shard file; `sensors` is {name: model} as the manifest records them (or names);
    `version`: the schema version the manifest records (None: the shard's own, if this code checks it)."""
    sensors = schema.sensor_models(sensors)
    import pyarrow as pa
    import pyarrow.parquet as pq

    name = path.name
    out: list[Problem] = []
    if entry is not None:
        size = path.stat().st_size
        if size != entry.get("bytes"):
            out.append(Problem(name, f"file has {size} bytes, manifest says {entry.get('bytes')} "
                               "(truncated or rewritten)"))
        elif sha256_file(path) != entry.get("sha256"):
            out.append(Problem(name, "SHA-256 does not match the manifest"))
    try:
        pf = pq.ParquetFile(path)
        file_schema = pf.schema_arrow
    except (pa.ArrowException, OSError) as e:
        out.append(Problem(name, f"not a readable Parquet file ({str(e).splitlines()[0]})"))
        return out
    found = schema.schema_version_of(file_schema)
    if version is not None and found != version:
        out.append(Problem(name, f"schema version {found}, the manifest says {version}"))
    if found not in schema.VALIDATED_VERSIONS:
        out.append(Problem(name, f"schema version {found}: datagen validate checks versions {_versions_text()}"))
        return out
    try:
        file_sensors = schema.sensors_of_schema(file_schema)
    except (ValueError, KeyError) as e:
        out.append(Problem(name, str(e)))
        return out
    if file_sensors != list(sensors):
        out.append(Problem(name, f"sensors {file_sensors}, manifest says {list(sensors)}"))
    expected = schema.arrow_schema(sensors, found)
    for f in expected:
        if f.name not in file_schema.names:
            if f.name not in schema.MATERIAL_COLUMNS:  # optional: version-2 shards written before them
                out.append(Problem(name, f"missing column {f.name!r}"))
        elif not file_schema.field(f.name).type.equals(f.type):
            out.append(Problem(name, f"column {f.name!r} has type {file_schema.field(f.name).type}, expected {f.type}"))
    material = [c for c in schema.MATERIAL_COLUMNS if c in file_schema.names]
    if material and len(material) != len(schema.MATERIAL_COLUMNS):
        out.append(Problem(name, f"column {material[0]!r} without the other material columns "
                                 f"({', '.join(schema.MATERIAL_COLUMNS)}: both or neither)"))
    extra = [c for c in file_schema.names if c not in expected.names]
    if extra:
        out.append(Problem(name, f"unexpected columns {extra}"))
    if any(p.message.startswith(("missing column", "column ")) for p in out):
        return out
    if schema.HF_META_KEY not in (file_schema.metadata or {}):
        out.append(Problem(name, "no huggingface features metadata (datasets would not decode rgb as an Image)"))
    rows = pf.metadata.num_rows
    start = entry["start"] if entry else None
    if entry is not None and rows != entry.get("rows"):
        out.append(Problem(name, f"{rows} rows, manifest says {entry.get('rows')}"))
    offset = 0
    for g in range(pf.num_row_groups):
        try:
            table = pf.read_row_group(g)
        except (pa.ArrowException, OSError) as e:
            out.append(Problem(name, f"row group {g} unreadable ({str(e).splitlines()[0]})"))
            return out
        first = start if start is not None else (table.column("index")[0].as_py() if table.num_rows else 0)
        for p in _check_rows(table, name, first + offset, sensors, dataset):
            out.append(Problem(p.file, p.message, None if p.row is None else p.row + offset))
        if start is None:
            start = first
        offset += table.num_rows
    return out


def validate_dataset(out_dir: str | Path) -> list[Problem]:
    """All problems found in dataset directory `out_dir` (empty list = valid and complete)."""
    out_dir = Path(out_dir)
    mpath = out_dir / manifest.MANIFEST_NAME
    try:
        m = manifest.read(out_dir)
    except ManifestError as e:
        return [Problem(str(mpath), str(e).split(": ", 1)[-1])]
    if m is None:
        if not out_dir.exists():
            return [Problem(str(out_dir), "no such directory")]
        return [Problem(str(mpath), "missing (not a datagen dataset directory)")]
    problems: list[Problem] = []
    version = m.get("schema_version")
    if version not in schema.VALIDATED_VERSIONS:
        problems.append(Problem(manifest.MANIFEST_NAME, f"schema version {version}: datagen validate checks "
                                f"versions {_versions_text()} (this datagen writes {schema.SCHEMA_VERSION})"))
        return problems
    dataset = m["dataset"]
    sensors = {s["name"]: s.get("model") for s in dataset.get("sensors", [])}
    shards_dir = out_dir / SHARDS_DIR
    expected = manifest.expected_shard_names(m)
    on_disk = {p.name for p in shards_dir.glob("part-*.parquet")} if shards_dir.is_dir() else set()
    n = int(dataset.get("n", 0))
    k = int(dataset.get("shard_size", 1))
    for j, name in enumerate(expected):
        entry = m["shards"].get(name)
        start, stop = j * k, min((j + 1) * k, n)
        if name not in on_disk:
            why = "recorded in the manifest" if entry else "not written yet (run datagen render --resume)"
            problems.append(Problem(name, f"missing shard (samples {start}..{stop - 1}; {why})"))
            continue
        if entry is None:
            problems.append(Problem(name, "file exists but the manifest has no entry (unfinished run?)"))
        elif (entry.get("start"), entry.get("stop"), entry.get("rows")) != (start, stop, stop - start):
            problems.append(Problem(name, f"manifest range [{entry.get('start')}, {entry.get('stop')}) x "
                                    f"{entry.get('rows')} rows, expected [{start}, {stop})"))
        problems.extend(check_shard(shards_dir / name, entry, sensors, dataset, version))
    for name in sorted(on_disk - set(expected)):
        problems.append(Problem(name, "shard not part of this dataset (stray file)"))
    for p in sorted(shards_dir.glob("part-*.parquet.tmp-*")) if shards_dir.is_dir() else []:
        problems.append(Problem(p.name, "leftover temporary file of an interrupted writer"))
    return problems


def dataset_version(out_dir: str | Path) -> int | None:
    """The schema version the manifest of `out_dir` records (None when it has none)."""
    try:
        m = manifest.read(out_dir)
    except ManifestError:
        return None
    v = (m or {}).get("schema_version")
    return v if isinstance(v, int) else None
