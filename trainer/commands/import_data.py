"""`trainer import KIND:PATH --out DIR`: a capture folder (or any dataset reader) as datagen shards.

    trainer import folder:captures/ --out data/captures [--shard-size 64] [--depth-from gt|raw] [--overwrite]

Writes DIR/manifest.json + DIR/shards/part-NNNNN.parquet with datagen's own schema, row builder and
atomic shard writer (`datagen.schema`, `datagen.sample.build_row`, `datagen.writer.ShardWriter`), then
checks the result with `datagen validate`'s checker, so `trainer fit` reads it like rendered shards
(`data.sources: [{path: DIR, kind: shards}]`, `data.raw_input: native`). Each frame is one row:
  depth       the ground truth (gt/), or with --depth-from raw the raw depth itself;
  raw_native  the frame's raw depth in the RGB camera (reprojected as the reader does), plus every other
              raw column the reader ships (e.g. KITTI's raw_lidar_hdl64_16 / _4);
  K; T_world_cam = identity; instance / semantic / nir / normal = 0 (not measured, so geometry-aware
              on-the-fly sensors such as the ToF do not apply: train on `native` or image-space patterns);
  scene_json  {"source": KIND, "path": PATH, "key": the reader's frame key}, plus what the reader records
              of a frame's origin (a rosbag: the bag name, its topics and each message's header stamp).
Rows are numbered in the reader's (sorted) frame order. A killed import resumes: shards whose file
matches its manifest entry (size and SHA-256) are kept, the rest are rewritten; a DIR holding a different
dataset is refused unless --overwrite.
"""

from __future__ import annotations

import json
import math
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("import", help="write a capture folder (or another dataset reader) as validated shards")
    p.add_argument("source", help="KIND:PATH, e.g. folder:captures/ (README 'Bring your own data') or "
                                  "rosbag:BAG?gt=TOPIC (README 'From a robot's recordings')")
    p.add_argument("--out", required=True, type=Path, help="dataset folder to write (manifest.json + shards/)")
    p.add_argument("--shard-size", type=int, default=64, help="rows per shard file")
    p.add_argument("--row-group", type=int, default=1,
                   help="rows per Parquet row group (1: the loader reads each shuffled row alone)")
    p.add_argument("--depth-from", choices=("gt", "raw"), default="gt",
                   help="training target: the gt/ depth (default) or the raw depth itself (no gt/)")
    p.add_argument("--overwrite", action="store_true", help="replace a different dataset already in --out")


class _Source:
    """The `scene` datagen's row builder records: where a row came from (JSON)."""

    def __init__(self, kind: str, path: str, key: str, extra: dict | None = None):
        self.d = {"source": kind, "path": path, "key": key, **(extra or {})}

    def to_json(self) -> str:
        return json.dumps(self.d, sort_keys=True)


def import_dataset(kind: str, path: str, out: Path, shard_size: int = 64, row_group: int = 1,
                   depth_from: str = "gt", overwrite: bool = False) -> dict:
    """Write the shards; returns {"rows", "shards_written", "shards_kept", "out"}. Raises DataError /
    ManifestError on bad input, ValueError when the written dataset does not validate."""
    import numpy as np

    from datagen import manifest, schema
    from datagen.manifest import ManifestError
    from datagen.sample import SampleSpec, build_row
    from datagen.service import shard_is_valid
    from datagen.validate import SHARDS_DIR, validate_dataset
    from datagen.writer import ShardLock, ShardWriter, remove_temporaries, shard_name
    from sensors.base import RawDepth
    from trainer.data.errors import DataError
    from trainer.data.raw_input import sample_frame
    from trainer.data.readers import open_reader
    from trainer.data.readers.base import NATIVE

    if shard_size < 1 or row_group < 1:
        raise DataError("--shard-size and --row-group must be >= 1")
    ds = open_reader(kind, path, "all")
    if depth_from == "gt" and not getattr(ds, "has_gt", True):  # the reader knows (a gt/ folder, a gt= topic)
        raise DataError(f"{path}: {getattr(ds, 'missing_gt', 'no gt/ folder')}; pass --depth-from raw to train on the "
                        "raw depth itself")
    if depth_from == "raw" and NATIVE not in ds.available_raw:
        raise DataError(f"{path}: {kind} data has no raw depth for --depth-from raw")
    sensors = sorted(c[len(schema.RAW_PREFIX):] for c in ds.available_raw)
    scene = f"import_{kind}"
    spec = SampleSpec(scene=scene, seed=0, sensors=tuple(sensors))
    n = len(ds)
    total = math.ceil(n / shard_size)
    dataset = {"scene": scene, "seed": 0, "n": n, "shard_size": shard_size,
               "sensors": [{"name": s, "model": "recorded", "params": {"source": kind}} for s in sensors],
               "source": {"kind": kind, "path": str(Path(ds.root).resolve()) + getattr(ds, "address_query", ""),
                          "depth_from": depth_from},
               "schema_version": schema.SCHEMA_VERSION}
    sensors_json = json.dumps({schema.raw_column(s): {"model": "recorded", "params": {"source": kind}}
                               for s in sensors})
    out.mkdir(parents=True, exist_ok=True)
    shards_dir = out / SHARDS_DIR
    shards_dir.mkdir(exist_ok=True)
    existing = manifest.read(out)
    if existing is not None and existing["dataset"] != dataset and not overwrite:
        diff = manifest.describe_dataset_difference(existing["dataset"], dataset)
        raise ManifestError(f"--out {out}: holds another dataset (differs in {diff}); use another --out "
                            f"or --overwrite")
    replace = existing is not None and existing["dataset"] != dataset
    m = manifest.start_run(out, dataset, total, manifest.run_record(manifest.argv_now(), "import", 1), replace=replace)
    if replace:  # the old dataset's shards beyond the new count would be strays
        wanted = set(manifest.expected_shard_names(m))
        for p in shards_dir.glob("part-*.parquet"):
            if p.name not in wanted:
                p.unlink()
    written = kept = 0
    for j in range(total):
        name = shard_name(j)
        if shard_is_valid(shards_dir, m["shards"].get(name)):
            kept += 1
            continue
        start, stop = j * shard_size, min((j + 1) * shard_size, n)
        with ShardLock(shards_dir / name):
            remove_temporaries(shards_dir / name)
            manifest.forget_shard(out, name)
            writer = ShardWriter(shards_dir / name, sensors, start, stop, row_group)
            try:
                for i in range(start, stop):
                    s = ds[i]
                    if depth_from == "raw":
                        s.depth = s.raw[NATIVE]
                    if not (s.depth > 0).any():
                        raise DataError(f"{path}: frame {s.key} has no valid depth to train on")
                    raws = {c[len(schema.RAW_PREFIX):]: RawDepth(np.asarray(v, np.float32)) for c, v in s.raw.items()}
                    src = _Source(kind, str(path), s.key, ds.provenance(i) if hasattr(ds, "provenance") else None)
                    writer.add(build_row(spec, i, src, sample_frame(s), raws, sensors_json))
                info = writer.commit()
            except BaseException:
                writer.abort()
                raise
        manifest.record_shard(out, info)
        written += 1
    problems = validate_dataset(out)
    if problems:
        shown = "; ".join(str(p) for p in problems[:3])
        raise ValueError(f"{out}: the imported dataset does not validate ({len(problems)} problem(s)): {shown}")
    return {"rows": n, "shards_written": written, "shards_kept": kept, "out": str(out)}


def run(args) -> int:
    from datagen.manifest import ManifestError
    from trainer.commands.paths import check_source
    from trainer.data.errors import DataError
    from trainer.data.readers import READERS, split_source
    from trainer.errors import CLIError

    kind, path = split_source(args.source)
    if kind not in READERS:
        raise CLIError(f"{args.source!r}: expected KIND:PATH with KIND one of {', '.join(READERS)}")
    check_source(args.source)  # its path and raw_to_rgb= file, before the source is scanned
    if args.out.exists() and not args.out.is_dir():
        raise CLIError(f"--out {args.out}: exists and is not a folder")
    try:
        res = import_dataset(kind, path, args.out, args.shard_size, args.row_group, args.depth_from, args.overwrite)
    except (DataError, ManifestError, ValueError) as e:
        raise CLIError(str(e)) from None
    print(f"imported {res['rows']} frame(s) from {args.source} into {res['out']} "
          f"({res['shards_written']} shard(s) written, {res['shards_kept']} kept); validated")
    return 0
