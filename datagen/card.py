"""`DIR/README.md`: the Hugging Face dataset card of a datagen dataset, rebuilt from its manifest.

The card's YAML front matter has `configs` / `data_files` (so `datasets.load_dataset(DIR)` loads the
shards directly), `dataset_info.features` (the shards' own features, `datagen.schema.hf_features`), a
`license` field and a `datagen` key (format, schema version, scene, seed, samples): that key, never the
name README.md alone, is how the foreign-content check of `datagen render` (`datagen.out_dir`) tells
the card from a README of the user's own. The body gives the commands (the manifest's runs) with their
package versions and the seed, the scene and sensor presets with their parameters, units and
conventions, and the meaning of every column.

`datagen.manifest` writes the card each time it rewrites the manifest, under the manifest's lock
(`--resume`, `--overwrite`, Slurm array tasks, Ray tasks, `trainer import`), so the card always matches
the manifest: `write_temporary` first (a full disk fails before the manifest changes), then the
manifest is replaced, then `publish` renames the card into place.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import yaml

from datagen import schema

CARD_NAME = "README.md"
FORMAT_KEY = "datagen"
LICENSE = "other"  # renders of the project's procedural scenes and of the user's assets: theirs to choose

_UNITS = """- Depth (`depth`, every `raw_*`) is planar z along the optical axis in metres, float32; 0 means
  "no measurement" (no surface, or the sensor gave no return). No value is NaN, inf or negative.
- Camera frame: OpenCV's (x right, y down, z forward). `K` is row-major 3x3 in pixels, with pixel
  (u, v) centred at (u + 0.5, v + 0.5); `T_world_cam` is the row-major 4x4 camera-to-world pose.
- Images are H x W, rows first. `rgb` is 8-bit sRGB (QOI, lossless).
- Sample i depends only on (seed, i): the same row comes out on any worker, engine or machine."""

_MEANING = {
    "sample_id": "string `<scene>/<seed>/<index>`, unique and stable",
    "index": "global sample index i",
    "seed": "global seed of the run (sample i depends only on (seed, i))",
    "scene": "scene generator name",
    "scene_json": "JSON description of the rendered scene (shapes, materials, lights, cameras)",
    "rig_json": "JSON {sensor: row-major 4x4 T_cam_sensor} of the sensor rig, relative to camera 0",
    "sensors_json": "JSON {raw column: {model, params}} of the sensors that made the raw columns (per row)",
    "height": "image height H in pixels",
    "width": "image width W in pixels",
    "rgb": "RGB image, uint8 sRGB (H, W, 3), QOI",
    "depth": "exact planar depth (H, W) float32, metres, 0 = no surface",
    "instance": "instance id (H, W) uint16, 0 = background",
    "semantic": "semantic class id (H, W) uint16, 0 = background",
    "nir": "near-infrared reflectance (H, W) float32",
    "normal": "unit surface normal (H, W, 3) float32 in the camera frame (OpenCV axes), 0 = no surface",
    "roughness": "material roughness (H, W) uint8, r = q / 255; 255 where nothing was hit",
    "metallic": "material metallic weight (H, W) uint8, m = q / 255; 0 where nothing was hit",
    "K": "intrinsics, row-major 3x3 (9 float64)",
    "T_world_cam": "camera-to-world pose, row-major 4x4 (16 float64)",
}
_PREFIX_MEANING = {
    schema.RAW_PREFIX: "raw depth of sensor `{s}` (H, W) float32, metres, 0 = no return",
    "amp_": "ToF return amplitude of `{s}` (H, W) float32 in camera 0's grid, the model's normalised unit, "
            "noise-free; stored rounded to 11 significant bits (relative rounding error <= 2^-11 = 0.049 %, "
            "steps between 2^-11 and 2^-10 of the value)",
    "reasons_": "why `{s}` gave no return (H, W) uint16: bits of the filter that removed it, 0 = valid",
    "points_": "LiDAR returns of `{s}`: float32 N x 5 [x, y, z, intensity, ring] in the LiDAR frame "
               "(x forward, y left, z up; metres), raw little-endian bytes",
    "pose_": "row-major 4x4 T_cam_sensor of `{s}` (LiDAR frame -> camera 0 frame)",
}


def yaml_feature(f: dict):
    """A Hugging Face feature dict (`Features.to_dict()` form) in the card's YAML form (what
    `Features._to_yaml_list` writes), without the name."""
    t = f.get("_type")
    if t == "Value":
        return {"dtype": f["dtype"]}
    if t == "Image":
        return {"dtype": "image"}
    if t == "List":
        inner = yaml_feature(f["feature"])
        out = {"list": inner["dtype"] if set(inner) == {"dtype"} else inner}
        if f.get("length", -1) != -1:
            out["length"] = f["length"]
        return out
    raise ValueError(f"no card form for feature type {t!r}")


def column_meaning(c: str) -> str:
    if c in _MEANING:
        return _MEANING[c]
    for prefix, text in _PREFIX_MEANING.items():
        if c.startswith(prefix):
            return text.format(s=c[len(prefix):])
    return ""


def _sensors(dataset: dict) -> dict[str, str | None]:
    return {s["name"]: s.get("model") for s in dataset.get("sensors", []) if isinstance(s, dict) and "name" in s}


def front_matter(m: dict) -> dict:
    d = m.get("dataset", {})
    version = int(m.get("schema_version", schema.SCHEMA_VERSION))
    feats = schema.hf_features(_sensors(d), version)
    rows = sum(int(e.get("rows", 0)) for e in m.get("shards", {}).values())
    return {
        FORMAT_KEY: {"format": m.get("format"), "schema_version": version, "scene": d.get("scene"),
                     "seed": d.get("seed"), "samples_planned": d.get("n"), "samples_written": rows,
                     "complete": bool(m.get("complete"))},
        "license": LICENSE,
        "pretty_name": f"any2full datagen: {d.get('scene')}",
        "tags": ["synthetic", "rgb-d", "depth-completion", "depth-estimation"],
        "configs": [{"config_name": "default", "default": True,
                     "data_files": [{"split": "train", "path": "shards/part-*.parquet"}]}],
        "dataset_info": {"features": [{"name": c, **yaml_feature(f)} for c, f in feats.items()]},
    }


def _command(run: dict) -> str:
    argv = " ".join(str(a) for a in run.get("argv", [])) or "(unknown)"
    versions = ", ".join(f"{k} {v}" for k, v in sorted((run.get("versions") or {}).items()))
    return (f"- `{argv}` ({run.get('engine')}, {run.get('workers')} worker(s), {run.get('host')}, "
            f"{run.get('started_utc')}); {versions}")


EXAMPLE_PATH = "path/to/this/folder"  # the loading example's stand-in for the dataset folder


def cache_bytes_per_pixel(sensors: dict[str, str | None]) -> int:
    """Bytes a pixel of one row's maps in `datasets`' Arrow cache, which holds them uncompressed as stored:
    float32 4, uint16 2, uint8 1, times the channels, plus the int32 offset of each pixel's channel list
    (`normal`: 12 + 4). RGB stays QOI there; the row offsets and the JSON columns add about 2 %. Measured on
    a 640x480 warehouse_black row with tof_ds77c and mixed_ds77c (`datasets` 5.2): 15.64 MB in the cache,
    50.9 B a pixel, where this gives 50 (15.36 MB), against 1.87 MB for the row in its shard."""
    total = 0
    for c in schema.column_names(sensors):
        if schema.is_map_column(c) and c != "rgb":
            ch = schema.channels_of(c)
            total += ch * np.dtype(schema.dtype_of(c)).itemsize + (4 if ch > 1 else 0)
    return total


def example_columns(sensors: dict[str, str | None]) -> list[str]:
    """The maps the loading example selects: RGB, the exact depth and the first sensor's raw depth."""
    return ["rgb", "depth", *[schema.raw_column(s) for s in list(sensors)[:1]]]


def _frame_size(d: dict) -> tuple[int, int] | None:
    cfg = {**(d.get("scene_defaults") or {}), **(d.get("config") or {})}
    h, w = cfg.get("height"), cfg.get("width")
    return (h, w) if isinstance(h, int) and isinstance(w, int) else None


def loading_section(m: dict) -> list[str]:
    """The card's loading example (streaming first, the maps named) and what the non-streaming cache costs.
    tests/datagen/test_card.py runs the example's code block as the card prints it."""
    d = m.get("dataset", {})
    sensors = _sensors(d)
    cols = example_columns(sensors)
    bpp = cache_bytes_per_pixel(sensors)
    rows = sum(int(e.get("rows", 0)) for e in m.get("shards", {}).values())
    shard_bytes = sum(int(e.get("bytes", 0)) for e in m.get("shards", {}).values())
    size = _frame_size(d)
    cost = f"{bpp} bytes a pixel of maps"
    if size is not None:
        row = bpp * size[0] * size[1]
        cost += f", about {_mb(row)} a {size[1]}x{size[0]} row"
        if rows and shard_bytes:
            cost += f" against {_mb(shard_bytes / rows)} in the shards"
        if d.get("n"):
            cost += f", {_mb(row * int(d['n']))} for all {d['n']} samples"
    return ["```python",
            "import datasets",
            f"ds = datasets.load_dataset({json.dumps(EXAMPLE_PATH)}, split=\"train\", streaming=True)"
            "  # reads the shards",
            f"ds = ds.select_columns({json.dumps(cols)}).with_format(\"numpy\")  # the maps you need",
            "row = next(iter(ds))",
            "row[\"depth\"]   # (H, W) float32 metres; \"rgb\" (H, W, 3) uint8; \"normal\", if selected, (H, W, 3)",
            "```", "",
            "`streaming=True` reads the Parquet shards as they are, row by row. Without it, `load_dataset` first "
            "copies every row into `datasets`' uncompressed Arrow cache (`~/.cache/huggingface/datasets`, or "
            f"`cache_dir=`): {cost}. For random access, cache only the maps you need: "
            f"`datasets.load_dataset(DIR, split=\"train\", columns={json.dumps(cols)})`."]


def _mb(nbytes: float) -> str:
    return f"{nbytes / 1e9:.1f} GB" if nbytes >= 1e9 else f"{nbytes / 1e6:.2f} MB"


def card_text(m: dict) -> str:
    """The whole README.md of manifest `m`."""
    d = m.get("dataset", {})
    sensors = _sensors(d)
    version = int(m.get("schema_version", schema.SCHEMA_VERSION))
    fm = front_matter(m)
    lines = ["---", yaml.safe_dump(fm, sort_keys=False, width=1000).rstrip(), "---", "",
             f"# any2full datagen: {d.get('scene')}", "",
             f"Synthetic RGB-D samples rendered by `datagen` (schema version {version}): "
             f"{fm[FORMAT_KEY]['samples_written']} of {d.get('n')} samples written"
             f"{' (complete)' if m.get('complete') else ' (incomplete: `datagen render ... --resume` continues)'}, "
             f"seed {d.get('seed')}, {m.get('num_shards')} shard(s) of {d.get('shard_size')} rows under `shards/`. "
             "`manifest.json` lists every shard with its SHA-256; `datagen validate DIR` checks them.", "",
             "## Loading", "", *loading_section(m), "",
             "pyarrow, Polars and DuckDB read the shards as they are: every map is a nested list (H rows of W "
             "values). `datasets`' numpy format widens integer maps to int64 and floats to float32 "
             "(`K` and poses are float64 in the files).", "",
             "## How it was made", ""]
    lines += [_command(r) for r in m.get("runs", [])] or ["- (no run recorded)"]
    lines += ["", "## Scene and sensors", "",
              f"- scene `{d.get('scene')}`, config overrides `{json.dumps(d.get('config', {}), sort_keys=True)}`, "
              f"samples per pixel {d.get('spp')}, denoised {d.get('denoise')}",
              f"- scene defaults: `{json.dumps(d.get('scene_defaults', {}), sort_keys=True)}`"]
    for s in d.get("sensors", []):
        params = {k: v for k, v in s.items() if k not in ("name", "model")}
        lines.append(f"- sensor `{s.get('name')}` (model `{s.get('model')}`): `{json.dumps(params, sort_keys=True)}`")
    if "source" in d:
        lines.append(f"- imported from `{json.dumps(d['source'], sort_keys=True)}`")
    lines += ["", "## Units and conventions", "", _UNITS, "", "## Columns", "", "| column | meaning |", "|---|---|"]
    lines += [f"| `{c}` | {column_meaning(c)} |" for c in schema.column_names(sensors)]
    lines += ["", "## License", "",
              f"`license: {LICENSE}` until the dataset's owner sets it: the images are renders of the scene "
              "generators and of any asset files named in the scene config; their licences apply.", ""]
    return "\n".join(lines)


def card_path(out_dir) -> Path:
    return Path(out_dir) / CARD_NAME


def write_temporary(out_dir, m: dict) -> Path:
    """The card of `m` written and fsynced under a temporary name (call under the manifest lock)."""
    path = card_path(out_dir)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(card_text(m))
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return tmp


def publish(tmp: Path) -> None:
    os.replace(tmp, tmp.with_name(CARD_NAME))


def is_card(path) -> bool:
    """True when `path` is a dataset card datagen wrote: YAML front matter with the `datagen` key."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    if not text.startswith("---\n"):
        return False
    end = text.find("\n---", 4)
    if end < 0:
        return False
    try:
        fm = yaml.safe_load(text[4:end])
    except yaml.YAMLError:
        return False
    return isinstance(fm, dict) and isinstance(fm.get(FORMAT_KEY), dict) and \
        fm[FORMAT_KEY].get("format") == "any2full-datagen"
