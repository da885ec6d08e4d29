"""Test data writers: tiny datagen shards (pyarrow, `datagen/schema.py` layout) and tiny Hypersim trees (h5py).

The synthetic frames are a tilted floor plane with a few fronto-parallel boxes in front of it:
planar depth is exact by construction, colours are shaded by depth plus texture, so RGB and depth
are correlated the way rendered data is. Baked raw columns mimic a ToF (holes on dark boxes, 1 cm
quantization) and a 64-line LiDAR (every 4th row, every 2nd column).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datagen import schema
from scenes.frame import Frame

SENSORS = ("tof_ds77c", "lidar_hdl64")
MODELS = {"tof_ds77c": "tof", "lidar_hdl64": "lidar"}  # the model selects a sensor's aux columns


def synthetic_frame(h: int, w: int, rng: np.random.Generator) -> dict:
    """RGB-D frame of a floor plane and boxes: rgb uint8, depth float32 (planar m), labels, K."""
    f = 0.8 * w
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], np.float64)
    rows = np.arange(h, dtype=np.float32)[:, None] + 0.5
    base = rng.uniform(3.0, 6.0)
    slope = rng.uniform(0.3, 0.8)
    depth = np.repeat(base / (1.0 + slope * (rows / h)), w, axis=1).astype(np.float32)  # floor, nearer at bottom
    # the floor is the plane ((1 + slope/2) / base) z + (slope f / (h base)) y = 1 (substitute
    # v = f y / z + h/2 into 1/z = (1 + slope v / h) / base); its normal faces the camera
    n_floor = -np.array([0.0, slope * f / (h * base), (1.0 + slope / 2) / base])
    normal = np.broadcast_to((n_floor / np.linalg.norm(n_floor)).astype(np.float32), (h, w, 3)).copy()
    instance = np.zeros((h, w), np.int32)
    semantic = np.ones((h, w), np.int32)  # 1 = floor
    albedo = np.full((h, w, 3), 0.6, np.float32) * np.array([0.9, 0.85, 0.7], np.float32)
    for i in range(int(rng.integers(2, 5))):
        bh, bw = int(rng.integers(h // 5, h // 2)), int(rng.integers(w // 6, w // 3))
        y0, x0 = int(rng.integers(0, h - bh)), int(rng.integers(0, w - bw))
        z = float(rng.uniform(1.0, base * 0.8))
        region = (slice(y0, y0 + bh), slice(x0, x0 + bw))
        closer = depth[region] > z
        depth[region] = np.where(closer, z, depth[region])
        instance[region] = np.where(closer, i + 1, instance[region])
        normal[region] = np.where(closer[..., None], np.float32([0.0, 0.0, -1.0]), normal[region])
        semantic[region] = np.where(closer, 2, semantic[region])
        dark = rng.random() < 0.4
        col = np.array([0.04, 0.04, 0.05]) if dark else rng.uniform(0.3, 0.9, 3)
        albedo[region] = np.where(closer[..., None], col.astype(np.float32), albedo[region])
    shade = np.clip(2.0 / depth, 0.2, 1.0)[..., None]
    tex = rng.normal(0.0, 0.03, (h, w, 1)).astype(np.float32)
    rgb = (np.clip(albedo * shade + tex, 0, 1) * 255).astype(np.uint8)
    depth[0, : max(1, w // 10)] = 0.0  # a few invalid (no-hit) pixels
    normal[0, : max(1, w // 10)] = 0.0
    nir = np.where(albedo.mean(axis=-1) < 0.1, 0.03, 0.5).astype(np.float32) * (depth > 0)
    return {"rgb": rgb, "depth": depth, "instance": instance, "semantic": semantic, "K": K, "normal": normal,
            "nir": nir}


def fake_raw(frame: dict, sensor: str) -> np.ndarray:
    d = frame["depth"].copy()
    if sensor.startswith("tof"):
        dark = frame["rgb"].max(axis=-1) < 30
        d[dark] = 0.0
        return (np.round(d * 100.0) / 100.0).astype(np.float32)
    out = np.zeros_like(d)
    out[::4, ::2] = d[::4, ::2]
    return out


def same_row(a: dict, b: dict) -> bool:
    """Two rows of `datagen.schema.table_rows` / `iter_dataset_rows` hold the same values (maps are arrays:
    compared bit for bit, dtype included)."""
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k]) and a[k].dtype == b[k].dtype if isinstance(a[k], np.ndarray) else a[k] == b[k]
        for k in a)


def same_rows(a: dict, b: dict) -> bool:
    """{index: row} mappings of the same samples with the same values (`same_row`)."""
    return a.keys() == b.keys() and all(same_row(a[i], b[i]) for i in a)


def sensor_models(sensors) -> dict[str, str | None]:
    return {s: MODELS.get(s) for s in sensors}


def shard_arrow_schema(sensors, version: int = schema.SCHEMA_VERSION) -> pa.Schema:
    """The datagen schema of `version` (from version 4 on, datagen's own; before it, maps as binary)."""
    if version >= schema.FIRST_ARROW_MAP_VERSION:
        return schema.arrow_schema(sensor_models(sensors), version)
    types = {
        "sample_id": pa.string(), "index": pa.int64(), "seed": pa.int64(), "scene": pa.string(),
        "scene_json": pa.string(), "rig_json": pa.string(), "sensors_json": pa.string(),
        "height": pa.int32(), "width": pa.int32(),
        "rgb": pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
        "K": pa.list_(pa.float64(), 9), "T_world_cam": pa.list_(pa.float64(), 16),
    }
    models = sensor_models(sensors)
    cols = list(schema.BASE_COLUMNS) + list(schema.MATERIAL_COLUMNS) + [schema.raw_column(s) for s in sensors]
    for s, m in models.items():
        for c, (kind, _) in schema.aux_columns(s, m).items():
            cols.append(c)
            if kind == "pose":
                types[c] = pa.list_(pa.float64(), 16)
    fields = [pa.field(c, types.get(c, pa.binary())) for c in cols]
    meta = schema.file_metadata(models)
    info = json.loads(meta[schema.META_KEY])
    info["schema_version"] = version
    return pa.schema(fields, metadata={schema.META_KEY: json.dumps(info).encode()})


def fake_aux(frame: dict, sensor: str, raw: np.ndarray) -> dict:
    """Aux columns of a fixture sensor: a ToF amplitude rho cos / z^2, or the LiDAR's returns as a point list."""
    out = {}
    for c, (kind, dt) in schema.aux_columns(sensor, MODELS.get(sensor)).items():
        if kind == "map" and c.startswith("amp_"):
            z = np.maximum(frame["depth"], 1e-6)
            amp = frame["nir"] * np.abs(frame["normal"][..., 2]) / (z * z) * (frame["depth"] > 0)
            out[c] = schema.encode_array(amp, dt)
        elif kind == "map":  # reasons: bit 1 (invalid) where the fake ToF has no return
            out[c] = schema.encode_array((raw == 0).astype(np.uint16), dt)
        elif kind == "points":
            v, u = np.nonzero(raw > 0)
            z = raw[v, u]
            K = frame["K"]
            pts = np.stack([(u + 0.5 - K[0, 2]) * z / K[0, 0], (v + 0.5 - K[1, 2]) * z / K[1, 1], z], axis=1)
            table = np.column_stack([pts, np.full(len(z), 0.5), v // 4]).astype(np.float32)
            out[c] = schema.encode_array(table, dt)
        else:
            out[c] = np.eye(4).reshape(-1).tolist()
    return out


def fixture_row(i: int, h: int = 48, w: int = 64, seed: int = 0, scene: str = "synthetic", sensors=SENSORS,
                version: int = schema.SCHEMA_VERSION) -> dict:
    """Sample i of the synthetic frames as a shard row (maps as raw bytes, the writer's input); version < 3
    uses what versions 1-2 stored: PNG rgb and int32 label maps."""
    legacy = version < 3
    encode_rgb = schema.encode_png if legacy else schema.encode_rgb
    label_dt = schema.LEGACY_DTYPES["instance"] if legacy else schema.dtype_of("instance")
    rng = np.random.default_rng([seed, i])
    fr = synthetic_frame(h, w, rng)
    row = {
        "sample_id": schema.sample_id(scene, seed, i), "index": i, "seed": seed, "scene": scene,
        "scene_json": json.dumps({"name": scene}), "rig_json": "{}",
        "sensors_json": json.dumps({schema.raw_column(s): {"model": s, "params": {}} for s in sensors}),
        "height": h, "width": w,
        "rgb": {"bytes": encode_rgb(fr["rgb"]), "path": None},
        "depth": schema.encode_array(fr["depth"], "<f4"),
        "instance": schema.encode_array(fr["instance"], label_dt),
        "semantic": schema.encode_array(fr["semantic"], label_dt),
        "nir": schema.encode_array(fr["nir"], "<f4"),
        "normal": schema.encode_array(fr["normal"], "<f4"),
        # matte dielectric everywhere (drop_columns=MATERIAL_COLUMNS gives a shard from before them)
        "roughness": schema.encode_unit(np.full((h, w), 0.9)), "metallic": schema.encode_unit(np.zeros((h, w))),
        "K": fr["K"].reshape(-1).tolist(), "T_world_cam": np.eye(4).reshape(-1).tolist(),
    }
    for s in sensors:
        raw = fake_raw(fr, s)
        row[schema.raw_column(s)] = schema.encode_array(raw, "<f4")
        row.update(fake_aux(fr, s, raw))
    return row


def write_shards(out_dir: str | Path, n: int, h: int = 48, w: int = 64, per_shard: int = 6, row_group: int = 3,
                 seed: int = 0, scene: str = "synthetic", sensors=SENSORS, drop_columns=(),
                 version: int = schema.SCHEMA_VERSION) -> Path:
    """Write n samples (`fixture_row`) into part-NNNNN.parquet files under out_dir/shards; returns that
    folder. version < 4 writes maps as raw bytes (binary columns), version < 3 what versions 1-2 stored:
    PNG rgb and int32 label maps. Version 4 rows go through datagen's own writer (`datagen.writer.row_batch`)."""
    from datagen.writer import row_batch

    out = Path(out_dir) / "shards"
    out.mkdir(parents=True, exist_ok=True)
    sch = shard_arrow_schema(sensors, version)
    rows = [fixture_row(i, h, w, seed, scene, sensors, version) for i in range(n)]
    for j, start in enumerate(range(0, n, per_shard)):
        part = rows[start:start + per_shard]
        if version >= schema.FIRST_ARROW_MAP_VERSION:
            t = pa.Table.from_batches([row_batch(r, sch, version) for r in part], schema=sch)
        else:
            t = pa.Table.from_pylist(part, schema=sch)
        if drop_columns:
            t = t.drop_columns(list(drop_columns))
        path = out / f"part-{j:05d}.parquet"
        pq.write_table(t, path, row_group_size=row_group, compression="zstd")
    return out


def write_hypersim(root: str | Path, scenes=("ai_001_001", "ai_001_002"), frames: int = 3, h: int = 48, w: int = 64,
                   seed: int = 1, split_csv: bool = True, camera_csv: bool = False, skip_depth: bool = False) -> Path:
    """A Hypersim-layout tree: HDR colour, distance-to-centre depth, render_entity_id, semantic."""
    import h5py

    root = Path(root)
    split_rows = []
    f = (w / 2) / math.tan(math.pi / 6)
    x = np.arange(w) - w / 2 + 0.5
    y = np.arange(h) - h / 2 + 0.5
    xx, yy = np.meshgrid(x, y)
    factor = f / np.sqrt(xx**2 + yy**2 + f**2)
    for si, scene in enumerate(scenes):
        for cam in ("cam_00",):
            final = root / scene / "images" / f"scene_{cam}_final_hdf5"
            geom = root / scene / "images" / f"scene_{cam}_geometry_hdf5"
            final.mkdir(parents=True, exist_ok=True)
            geom.mkdir(parents=True, exist_ok=True)
            for fi in range(frames):
                rng = np.random.default_rng([seed, si, fi])
                fr = synthetic_frame(h, w, rng)
                planar = fr["depth"]
                eid = np.where(planar > 0, fr["instance"] + 1, -1).astype(np.int32)
                dist = np.where(planar > 0, planar / factor, np.nan).astype(np.float32)
                color = (fr["rgb"].astype(np.float32) / 255.0) ** 2.2 * rng.uniform(0.5, 4.0)
                stem = f"frame.{fi:04d}"
                with h5py.File(final / f"{stem}.color.hdf5", "w") as hf:
                    hf["dataset"] = color.astype(np.float16)
                if not skip_depth:
                    with h5py.File(geom / f"{stem}.depth_meters.hdf5", "w") as hf:
                        hf["dataset"] = dist.astype(np.float16)
                with h5py.File(geom / f"{stem}.render_entity_id.hdf5", "w") as hf:
                    hf["dataset"] = eid
                with h5py.File(geom / f"{stem}.semantic.hdf5", "w") as hf:
                    hf["dataset"] = np.where(planar > 0, fr["semantic"], -1).astype(np.int16)
                part = "train" if si < len(scenes) - 1 or len(scenes) == 1 else "val"
                split_rows.append([scene, cam, fi, "True", "", part])
    if split_csv:
        with open(root / "metadata_images_split_scene_v1.csv", "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["scene_name", "camera_name", "frame_id", "included_in_public_release", "exclude_reason",
                         "split_partition_name"])
            wr.writerows(split_rows)
    if camera_csv:
        with open(root / "metadata_camera_parameters.csv", "w", newline="") as fh:
            wr = csv.writer(fh)
            cols = [f"M_cam_from_uv_{i}{j}" for i in range(3) for j in range(3)]
            wr.writerow(["scene_name", *cols])
            half = math.tan(math.pi / 6)
            M = np.diag([half, half * h / w, -1.0])
            for scene in scenes:
                wr.writerow([scene, *M.reshape(-1).tolist()])
    return root


def shard_frame(w=160, h=120, seed=0) -> Frame:
    """What the trainer has from a shard row: rgb, depth, instance, semantic, K; no geometry."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (1.0 + 4.0 * yy / h + 0.5 * np.sin(xx / 9.0)).astype(np.float32)
    depth[:6, :] = 0  # a strip of no-hit
    inst = np.ones((h, w), np.int32)
    inst[20:50, 20:60] = 2
    inst[60:100, 90:140] = 3
    inst[80:95, 10:30] = 4
    sem = np.where(inst > 1, inst + 10, 1).astype(np.int32)
    checker = (((xx // 8) + (yy // 8)) % 2).astype(np.float32)
    rgb = np.stack([60 + 120 * checker] * 3, -1) + rng.integers(0, 10, (h, w, 3))
    rgb[10:20, 100:130] = 250  # a specular highlight
    rgb[30:40, 100:110] = (3, 2, 5)  # a black patch
    rgb[30:40, 120:125] = (3, 20, 5)  # dark but not black (G > 5)
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    K = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    z = np.zeros((h, w), np.float32)
    return Frame(rgb=rgb, depth=depth, normal=np.zeros((h, w, 3), np.float32), instance=inst, semantic=sem,
                 nir_reflectance=z, K=K, T_world_cam=np.eye(4), raycaster=None)


def tiny_fit_config(shards, out, optim: dict | None = None, log_every: int = 1, **top):
    """A 4-step `vitt` training config on `shards` at a 42-pixel input (checkpoints every 2 steps, no
    validation), for the trainer's loop tests; `optim` and `top` override its keys."""
    from trainer.run.config import config_from_dict

    return config_from_dict({
        "out_dir": str(out), "seed": 3, "device": "cpu", "amp": "none", "deterministic": True,
        "model": {"encoder": "vitt", "mode": "fixed", "input_size": 42},
        "data": {"sources": [{"path": str(shards), "kind": "shards", "name": "render"}], "crop": [42, 56],
                 "raw_input": "paper", "val_fraction": 0.2, "shuffle_buffer": 4, "num_workers": 0},
        "optim": {"lr": 2e-3, "steps": 4, "warmup_steps": 1, "batch_size": 2, "grad_accum": 1,
                  "clip_grad_norm": 1.0, **(optim or {})},
        "checkpoint": {"every": 2, "keep_last": 3},
        "log": {"every": log_every, "image_every": 0, "tensorboard": False, "progress": False},
        "val": {"every": 0, "max_samples": 0, "patterns": ["paper"]},
        **top,
    })
