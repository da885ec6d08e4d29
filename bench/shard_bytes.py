"""Bytes and write time of rendered rows in each shard layout: schema 3 (maps as bytes, zstd 3) against
schema 4 (Arrow nested lists, BYTE_STREAM_SPLIT on the smooth float maps, amplitude rounded to 11
significant bits) at several zstd levels, and the read time of the loader's columns. Prints one table.

    python bench/shard_bytes.py DIR [--rows 32] [--levels 1,3,5,7,9]

DIR is a rendered dataset (any schema version: its rows are read back as arrays). The same rows are
written into each layout in one process, one after the other, so the ratios compare on one machine load.
Write time is the process CPU time of the writer (`datagen.writer.ShardWriter`: Arrow wrapping, the
storage codec, Parquet encoding, zstd, fsync, SHA-256) per row; read time the CPU time of
`read_row_group` of the columns a training sample with the on-the-fly ToF reads.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def rows_of(out_dir: Path, n: int) -> tuple[list[dict], dict]:
    """The first n rows of a dataset with every map as raw bytes (the writer's input), and its sensors."""
    import numpy as np

    from datagen import manifest, schema

    m = manifest.read(out_dir)
    sensors = {s["name"]: s.get("model") for s in m["dataset"]["sensors"]}
    rows = []
    for r in schema.iter_dataset_rows(out_dir, limit=n):
        rows.append({k: np.ascontiguousarray(v).tobytes() if isinstance(v, np.ndarray) else v for k, v in r.items()})
    return rows, sensors


def write(rows, sensors, path: Path, version: int, level: int | None, row_group: int):
    """(KiB per row, CPU ms per row, {column: KiB per row}) of writing `rows` into one shard."""
    import pyarrow.parquet as pq

    from datagen import schema
    from datagen.writer import ShardWriter

    old = schema.ZSTD_LEVEL
    if level is not None:
        import datagen.arrow_layout as al

        al.ZSTD_LEVEL = level
    try:
        t = time.process_time()
        w = ShardWriter(path, sensors, 0, len(rows), row_group, version=version)
        for i, r in enumerate(rows):
            w.add(dict(r, index=i))
        info = w.commit()
        cpu = time.process_time() - t
    finally:
        import datagen.arrow_layout as al

        al.ZSTD_LEVEL = old
    md = pq.ParquetFile(path).metadata
    cols: dict[str, int] = {}
    for g in range(md.num_row_groups):
        rg = md.row_group(g)
        for c in range(rg.num_columns):
            name = rg.column(c).path_in_schema.split(".")[0]
            cols[name] = cols.get(name, 0) + rg.column(c).total_compressed_size
    n = len(rows)
    return info.bytes / n / 1024, 1000 * cpu / n, {k: v / n / 1024 for k, v in cols.items()}


def read_ms(path: Path, columns: list[str]) -> float:
    import pyarrow.parquet as pq

    pf = pq.ParquetFile(path)
    t = time.process_time()
    rows = 0
    for g in range(pf.num_row_groups):
        rows += pf.read_row_group(g, columns=columns, use_threads=False).num_rows
    return 1000 * (time.process_time() - t) / rows


def amplitude_check(rows, sensors_models: dict) -> list[tuple[str, int, int, int]]:
    """(sensor, pixels, pixels whose refiltered valid/missing differs, pixels whose reason bits differ) of
    `sensors.tof_filters.refilter` on each row's exact depth with the stored float32 amplitude against the
    amplitude after version 4's storage codec (deterministic: no noise draw)."""
    import numpy as np

    import sensors
    from datagen import schema
    from sensors.tof_filters import refilter

    out = []
    for name, model in sensors_models.items():
        col = f"amp_{name}"
        if model not in ("tof", "mixed") or col not in rows[0]:
            continue
        params = sensors.get(name).params
        codec = schema.store_codec(col)
        px = flips = bits = 0
        for r in rows:
            h, w = r["height"], r["width"]
            depth = schema.decode_map("depth", r["depth"], h, w)
            amp = schema.decode_map(col, r[col], h, w)
            K = np.asarray(r["K"], np.float64).reshape(3, 3)
            a = refilter(depth, amp, params, K)
            b = refilter(depth, codec(amp), params, K)
            px += depth.size
            flips += int(((a.depth > 0) != (b.depth > 0)).sum())
            bits += int((a.extras["invalid_reasons"] != b.extras["invalid_reasons"]).sum())
        out.append((name, px, flips, bits))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--rows", type=int, default=32)
    ap.add_argument("--row-group", type=int, default=16)
    ap.add_argument("--levels", default="-1,1,3,5,9")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each layout; the least CPU time is kept")
    ap.add_argument("--amp-rows", type=int, default=0, help="also refilter this many rows with the stored and the "
                    "codec'd amplitude and count the pixels that change (docs/shard_codecs.md)")
    args = ap.parse_args()
    from datagen import schema

    rows, sensors = rows_of(args.dir, args.rows)
    loader = ["rgb", "depth", "K", "instance", "semantic", "nir", "normal", "roughness", "metallic"]
    layouts = [("schema 3 (bytes), zstd 3", 3, None)] + [
        (f"schema 4, zstd {lv}", schema.SCHEMA_VERSION, int(lv)) for lv in args.levels.split(",")]
    best: dict[str, list] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):  # layouts interleaved, the least CPU of each kept (a shared machine)
            for name, version, level in layouts:
                path = Path(tmp) / f"{version}-{level}.parquet"
                kib, ms, cols = write(rows, sensors, path, version, level, args.row_group)
                rms = read_ms(path, [c for c in loader if c in cols])
                prev = best.get(name)
                best[name] = [kib, min(ms, prev[1]) if prev else ms, min(rms, prev[2]) if prev else rms, cols]
                path.unlink()
    results = [(name, *best[name]) for name, _, _ in layouts]
    h, w = rows[0]["height"], rows[0]["width"]
    print(f"\nshard bytes: {len(rows)} rows of {args.dir} ({w}x{h}, sensors {', '.join(sensors)}), "
          f"row groups of {args.row_group}; CPU times of this process, least of {args.repeat} interleaved runs, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"| layout | KiB/row | vs schema 3 | write CPU ms/row | read CPU ms/row ({len(loader)} loader columns) |")
    print("|---|---:|---:|---:|---:|")
    base = results[0][1]
    for name, kib, ms, rms, _ in results:
        print(f"| {name} | {kib:.0f} | {kib / base:.2f} | {ms:.1f} | {rms:.1f} |")
    default = next(r for r in results if r[0] == f"schema 4, zstd {schema.ZSTD_LEVEL}") if any(
        r[0] == f"schema 4, zstd {schema.ZSTD_LEVEL}" for r in results) else results[-1]
    print(f"\nper column, KiB/row: schema 3 vs {default[0]}")
    print("| column | schema 3 | schema 4 |")
    print("|---|---:|---:|")
    for c, v in sorted(results[0][4].items(), key=lambda kv: -kv[1]):
        print(f"| {c} | {v:.1f} | {default[4].get(c, 0.0):.1f} |")
    if args.amp_rows:
        amp_rows, _ = rows_of(args.dir, args.amp_rows) if args.amp_rows > len(rows) else (rows[:args.amp_rows], None)
        print(f"\namplitude codec ({schema.STORE_CODECS['amp_'][0]}), refilter of {len(amp_rows)} rows on their exact "
              "depth, stored vs codec'd amplitude")
        print("| sensor | pixels | valid/missing changed | reason bits changed |")
        print("|---|---:|---:|---:|")
        for name, px, flips, bits in amplitude_check(amp_rows, sensors):
            print(f"| {name} | {px} | {flips} ({100 * flips / px:.4f} %) | {bits} ({100 * bits / px:.4f} %) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
