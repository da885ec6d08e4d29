"""`datagen export DIR --format png16|exr --out FOLDER`: per-sample files for folder-based tools.

Layout (one sub-folder per modality, file stem = 6-digit sample index):
    FOLDER/rgb/000000.png                 8-bit sRGB
    FOLDER/depth/000000.png|.exr          ground-truth planar depth
    FOLDER/raw_<sensor>/000000.png|.exr   each sensor's raw depth (0 = no return)
    FOLDER/intrinsics/000000.json         K (3x3, pixel-centre convention), T_world_cam (4x4),
                                          width, height, depth units/encoding, sample id, seed
Encodings:
    png16: uint16 PNG in millimetres (value / 1000 = metres; 1 mm steps, max 65.535 m; the common
           "millimetre uint16" convention, docs/datasets.md sec. 1). Depth is rounded to the
           nearest millimetre; depths beyond 65.535 m cannot be represented and are written as 0
           (invalid), their count is printed.
    exr:   float32 single-channel "Z" EXR, ZIP compression (lossless), metres; header carries K.
Every file is written to a temporary name and renamed.

Shards are untrusted input: a sub-folder name comes from a column name (`raw_<sensor>`), so only
names of letters, digits, `_`, `.` and `-` (not starting with a dot) are accepted and every target
is checked to resolve inside FOLDER; a row whose height x width disagrees with the byte length of
its arrays or with its PNG header is rejected before anything is decoded (datagen.validate.check_row_sizes).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np

from datagen import schema
from scenes.atomic import atomic_path, atomic_write_bytes

FORMATS = ("png16", "exr")
MM_MAX = 65535
_SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")


class ExportError(ValueError):
    """Input that cannot be exported safely (a crafted shard, an output path that is not a folder)."""


def safe_subfolder(folder: Path, name: str, where: str) -> Path:
    """folder/name, refused unless `name` is a plain folder name that stays inside `folder`."""
    if not _SAFE_NAME.fullmatch(name) or name in (".", ".."):
        raise ExportError(f"{where}: column name {name!r} is not a safe folder name (letters, digits, _ . -); "
                          "refusing to export this shard")
    target = (folder / name).resolve()
    root = folder.resolve()
    if target.parent != root:
        raise ExportError(f"{where}: column name {name!r} resolves outside --out ({target}); refusing to export")
    return target


def _atomic_bytes(path: Path, data: bytes) -> None:
    atomic_write_bytes(path, data, durable=False)  # a full disk leaves no half file behind


def depth_to_png16(depth: np.ndarray) -> tuple[bytes, int]:
    """(H, W) metres -> (uint16 millimetre PNG bytes, number of pixels too far to encode)."""
    mm = np.rint(np.asarray(depth, np.float64) * 1000.0)
    too_far = mm > MM_MAX
    mm[too_far | ~np.isfinite(mm) | (mm < 0)] = 0
    ok, buf = cv2.imencode(".png", mm.astype(np.uint16))
    if not ok:
        raise OSError("16-bit PNG encoding failed")
    return buf.tobytes(), int(too_far.sum())


def write_exr(path: Path, depth: np.ndarray, K: np.ndarray) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "depthUnits": "metres", "depthConvention": "planar z, 0 = invalid",
              "K": np.asarray(K, np.float64).reshape(3, 3)}  # stored as an M33d attribute
    with atomic_path(path, durable=False) as tmp:  # OpenEXR 3.x picks the format from the ".exr" suffix
        OpenEXR.File(header, {"Z": np.ascontiguousarray(depth, np.float32)}).write(str(tmp))


def export_dataset(out_dir: str | Path, fmt: str, folder: str | Path, limit: int | None = None) -> dict:
    """Export the dataset in `out_dir`; returns {"samples": n, "clipped_pixels": c, "folder": path,
    "schema_version": the version its manifest (else its first shard) records}."""
    from datagen.validate import check_row_sizes, dataset_version

    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ExportError(f"--out {folder}: is a file, not a folder")
    clipped = 0
    n = 0
    ext = ".png" if fmt == "png16" else ".exr"
    for row in schema.iter_dataset_rows(out_dir, limit=limit):
        idx = row.get("index")
        where = f"{out_dir}: sample {idx}"
        if not isinstance(idx, int) or idx < 0:
            raise ExportError(f"{where}: index must be a non-negative integer")
        problem = check_row_sizes(row)
        if problem:
            raise ExportError(f"{where}: {problem}; refusing to export it (datagen validate names every defect)")
        subs = {c: safe_subfolder(folder, c, where) for c in row if c == "depth" or c.startswith(schema.RAW_PREFIX)}
        s = schema.decode_row(row)
        stem = f"{s['index']:06d}"
        maps = {"depth": s["depth"]} | {schema.raw_column(k): v for k, v in s["raw"].items()}
        folder.mkdir(parents=True, exist_ok=True)
        for sub in ("rgb", "intrinsics"):
            (folder / sub).mkdir(exist_ok=True)
        for sub in subs.values():
            sub.mkdir(exist_ok=True)
        rgb = row["rgb"]["bytes"]  # PNG as stored up to schema version 2; QOI (version 3) is re-encoded
        _atomic_bytes(folder / "rgb" / f"{stem}.png",
                      rgb if bytes(rgb[:8]) == schema.PNG_MAGIC else schema.encode_png(s["rgb"]))
        for col, d in maps.items():
            if fmt == "png16":
                data, c = depth_to_png16(d)
                clipped += c
                _atomic_bytes(subs[col] / f"{stem}{ext}", data)
            else:
                write_exr(subs[col] / f"{stem}{ext}", d, s["K"])
        meta = {
            "sample_id": s["sample_id"], "index": s["index"], "seed": s["seed"], "scene": s["scene"],
            "width": s["width"], "height": s["height"], "K": s["K"].tolist(), "T_world_cam": s["T_world_cam"].tolist(),
            "depth_encoding": "uint16 millimetres, 0 = invalid" if fmt == "png16" else "float32 metres (EXR Z)",
            "depth_convention": "planar z along the optical axis (OpenCV camera frame)",
            "pixel_convention": "pixel (u, v) centre at (u + 0.5, v + 0.5)",
            "sensors": s["sensors"],
        }
        _atomic_bytes(folder / "intrinsics" / f"{stem}.json", json.dumps(meta, indent=1).encode())
        n += 1
    if n == 0:
        raise ValueError(f"{out_dir}: no samples to export")
    version = dataset_version(out_dir)
    if version is None:
        import pyarrow.parquet as pq

        version = schema.schema_version_of(pq.read_schema(sorted((Path(out_dir) / "shards").glob("part-*.parquet"))[0]))
    return {"samples": n, "clipped_pixels": clipped, "folder": str(folder), "schema_version": version}
