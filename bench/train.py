"""Training-side benchmark: loader throughput and the training-step time split. Prints one table.

1. Loader (one core): samples/s decoding 640x480 datagen shards (any schema version; 4: Arrow nested
   lists, QOI RGB) into training examples, in the trainer's order (`ds.stream_order`, the shuffle
   buffer and DataLoader workers of `trainer fit`'s defaults, each worker a copy of the dataset with its
   own row-group cache, as the DataLoader makes them; their CPU is summed), stage by stage: decode only, + augmentation
   (scale/crop/flip/jitter), + raw-depth sampling with the paper recipe through `sensors`, and with
   a baked raw column instead, and with ToF presets run on the fly from the stored G-buffer
   (`--on-the-fly`; target <= 100 ms a frame at 640x480, the issue "Your sensor, your packages").
   Target: >= 100 samples/s (DESIGN.md "loader never starves training").
2. Training step (this machine's device): data wait, frozen DA-v2 forward (bare `forward_relative`,
   no grad), Any2Full forward (frozen backbone + SAPE), loss + backward + Adam step.

Shards: real rendered ones when `--shards DIR` is given, else synthetic 640x480 shards written with
pyarrow in the datagen schema (tests/shard_fixtures.py). `--compare-v2` also writes the same frames as
version-2 shards (PNG RGB, int32 labels) and prints their loader table too, measured in the same process
right before the version-3 one. Other processes on the machine skew absolute numbers; the ratios
in the table are measured in the same run.

    python bench/train.py [--shards DIR] [--compare DIR2] [--n 96] [--buffer B] [--workers W] [--encoder vitt]
                          [--crop 126 168] [--batch 4] [--steps 5] [--compare-v2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
import torch  # noqa: E402


def _rate(fn, n: int, _ds=None) -> tuple[float, float]:
    """(samples per wall-clock second, samples per CPU second of this process). With one thread the
    second is the rate of one dedicated core; it is what to read when other jobs share the machine."""
    t, c = time.perf_counter(), time.process_time()
    for i in range(n):
        fn(i)
    return n / (time.perf_counter() - t), n / max(time.process_time() - c, 1e-9)


class TrainerOrder:
    """The samples a training run decodes, in its order: stream positions 0..n-1 of `ds.stream_order`
    (seed 0, shuffle buffer `buffer`), position j in micro-batch j // batch, which DataLoader worker
    (j // batch) % workers decodes (`trainer.data.batches`). Each worker is its own copy of the dataset,
    made as the DataLoader makes it (pickled: own file handles and row-group cache), so the CPU time of
    this process is the sum the worker processes would spend."""

    def __init__(self, ds, n: int, buffer: int, workers: int, batch: int):
        import pickle

        order = ds.stream_order(0, buffer)  # sizes the row-group cache to a shuffle window
        self.copies = [pickle.loads(pickle.dumps(ds)) for _ in range(max(1, workers))]
        self.picks = [(self.copies[(j // batch) % len(self.copies)], order.locate(j)[1]) for j in range(n)]

    def __call__(self, i: int):
        d, g = self.picks[i]
        return d[g]

    def clear(self) -> None:
        for d in self.copies:
            d.clear_cache()
            d.peak_cache_nbytes = 0

    def peak_mib(self) -> float:
        return max(d.peak_cache_nbytes for d in self.copies) / 2**20


def loader_rows(shards: Path, n: int, crop: tuple[int, int], on_the_fly: tuple[str, ...] = (),
                buffer: int = 64, workers: int = 2, batch: int = 4) -> list[tuple[str, tuple[float, float], float]]:
    """(stage, (samples/s wall, samples/s per CPU-s), peak row-group cache MiB per worker) per stage."""
    from trainer.data.augment import color_jitter, random_geometry
    from trainer.data.malloc import keep_freed_memory
    from trainer.data.raw_input import RawInput
    from trainer.data.shards import ShardDataset
    from trainer.run.config import AugmentConfig

    keep_freed_memory()  # as TrainStream does in the decoding process (trainer/data/malloc.py)
    paper = RawInput("paper")
    ds = ShardDataset(shards, split="all")
    ds.keep_labels(paper.label_maps(ds.available_raw))  # what build.py reads for the paper recipe
    cols = sorted(ds.available_raw or [])
    baked = RawInput(cols[0]) if cols else None
    n = min(n, len(ds))
    orders = {"paper": TrainerOrder(ds, n, buffer, workers, batch)}
    if baked is not None:
        ds_b = ShardDataset(shards, split="all", raw_columns=[baked.column])
        ds_b.keep_labels(baked.label_maps(ds_b.available_raw))  # none: what build.py reads for a baked column
        orders["baked"] = TrainerOrder(ds_b, n, buffer, workers, batch)
    for preset in on_the_fly:  # no baked column: the model runs on the decoded sample
        ds_t = ShardDataset(shards, split="all")
        ds_t.keep_labels(RawInput(preset).optional_columns(set()))
        orders[preset] = TrainerOrder(ds_t, n, buffer, workers, batch)
    aug = AugmentConfig()
    # Warm the OS page cache (file bytes) and the allocator, not the decoded row groups: every order
    # once. The process's first few hundred MB of row groups cost ~10 us of kernel time per fresh 4 KB
    # page (allocator growth), which a training run pays once.
    for o in orders.values():
        for i in range(n):
            o(i)

    # Each stage starts with empty row-group caches, so its rate includes reading and decompressing
    # every row group (the steady state of a shuffled epoch), not just the image decoding.
    def fresh(o):
        for other in orders.values():  # each stage holds only its own row groups (bounded memory, as training)
            other.clear()
        return o

    po = orders["paper"]

    def augmented(i):
        rng = np.random.default_rng(i)
        s = random_geometry(po(i), crop, aug, rng)
        color_jitter(s.rgb, aug.color_jitter, aug.hue_jitter, rng)

    def with_sensor(i):
        rng = np.random.default_rng(i)
        s = random_geometry(po(i), crop, aug, rng)
        paper(s, rng)
        color_jitter(s.rgb, aug.color_jitter, aug.hue_jitter, rng)

    def sensor_native(i):
        paper(po(i), np.random.default_rng(i))

    # the floor every stage pays: decoding the image alone (bytes already in memory), as ShardDataset does
    import cv2
    import pyarrow.parquet as pq

    from datagen import schema

    images = []
    for f in ds.files:
        col = pq.read_table(f, columns=["rgb"]).column("rgb").combine_chunks().field("bytes")
        images += [np.frombuffer(col[i].as_buffer(), np.uint8) for i in range(len(col))]
    codec = "QOI" if bytes(images[0][:4]) == schema.QOI_MAGIC else "PNG"

    def image_only(i):
        buf = images[i % len(images)]
        schema.decode_rgb(buf) if codec == "QOI" else cv2.imdecode(buf, cv2.IMREAD_COLOR_RGB)

    labels = "+".join(c for c in ("instance", "semantic") if c in ds.columns) or "no labels"
    rows = []

    def stage(name, fn, o):
        fresh(o) if o is not None else None
        rows.append((name, _rate(fn, n), o.peak_mib() if o is not None else 0.0))

    stage(f"read + decode (rgb, depth, {labels})", po, po)
    stage(f"  of which RGB {codec} decode alone (floor)", image_only, None)
    stage(f"+ augment -> {crop[0]}x{crop[1]}", augmented, po)
    stage("+ augment + paper recipe (sensors)", with_sensor, po)
    stage("read + decode + paper recipe at full res", sensor_native, po)
    if baked is not None:
        bo = orders["baked"]

        def with_baked(i):
            rng = np.random.default_rng(i)
            s = random_geometry(bo(i), crop, aug, rng)
            baked(s, rng)

        stage(f"+ augment + baked {baked.column} (no label maps read)", with_baked, bo)
    for preset in on_the_fly:  # a ToF run on the fly from the stored G-buffer (target <= 100 ms a frame)
        ri, to = RawInput(preset), orders[preset]

        def with_tof(i, ri=ri, to=to):
            rng = np.random.default_rng(i)
            s = random_geometry(to(i), crop, aug, rng)
            ri(s, rng)
            color_jitter(s.rgb, aug.color_jitter, aug.hue_jitter, rng)

        rig = "rig pose from rig_json" if "rig_json" in to.copies[0].columns else "no rig: preset offset"
        stage(f"+ augment + on-the-fly {preset} ({rig})", with_tof, to)
    return rows


def step_rows(shards: Path, encoder: str, crop: tuple[int, int], batch: int, steps: int) -> list[tuple[str, float]]:
    from trainer.data.build import build_train_stream
    from trainer.run.config import config_from_dict
    from trainer.run.runtime import build_model, to_model_inputs
    from trainer.training.losses import Any2FullLoss

    cfg = config_from_dict({
        "model": {"encoder": encoder, "mode": "fixed", "input_size": min(crop)},
        "data": {"sources": [{"path": str(shards)}], "crop": list(crop), "num_workers": 0, "val_fraction": 0.0},
        "optim": {"batch_size": batch, "steps": 10, "warmup_steps": 1},
    })
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    model = build_model(cfg, device).train()
    opt = torch.optim.Adam(model.trainable_parameters(), lr=1e-4)
    loss_fn = Any2FullLoss()
    it = iter(build_train_stream(cfg, batch))
    amp = device.type == "cuda"
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    t = {"data": 0.0, "frozen": 0.0, "any2full_fwd": 0.0, "loss_bwd_step": 0.0}
    for i in range(steps + 1):
        t0 = time.perf_counter()
        rgb, gt, raw = to_model_inputs(next(it), device)
        sync()
        t1 = time.perf_counter()
        with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            model.forward_relative(rgb)
        sync()
        t2 = time.perf_counter()
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            out = model(rgb, raw)
        sync()
        t3 = time.perf_counter()
        loss, _ = loss_fn(out["disparity"].float(), gt, raw)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        sync()
        t4 = time.perf_counter()
        if i == 0:
            continue  # warm-up (allocator, kernels)
        for k, dt in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            t[k] += dt / steps
    total = t["data"] + t["any2full_fwd"] + t["loss_bwd_step"]
    return [("data (decode+augment+sensor, 1 core)", t["data"]),
            ("frozen DA-v2 forward (no prompt, no grad)", t["frozen"]),
            ("Any2Full forward (frozen backbone + SAPE)", t["any2full_fwd"]),
            ("  of which SAPE overhead (fwd - frozen)", t["any2full_fwd"] - t["frozen"]),
            ("loss + SAPE backward + Adam step", t["loss_bwd_step"]),
            ("training step (data + fwd + bwd)", total)], device


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shards", default=None, help="rendered shard folder (default: synthetic 640x480 shards)")
    ap.add_argument("--n", type=int, default=96, help="samples per loader stage")
    ap.add_argument("--encoder", default="vitt")
    ap.add_argument("--crop", type=int, nargs=2, default=[126, 168])
    ap.add_argument("--loader-crop", type=int, nargs=2, default=[476, 630])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=5, help="training steps timed (0: loader table only)")
    ap.add_argument("--on-the-fly", default="tof_ds77c,mixed_ds77c",
                    help="ToF presets timed on the fly from the stored G-buffer ('' = none); target <= 100 ms a frame")
    from trainer.run.config import DataConfig

    dc = DataConfig()
    ap.add_argument("--buffer", type=int, default=dc.shuffle_buffer, help="the trainer's shuffle buffer (samples)")
    ap.add_argument("--workers", type=int, default=dc.num_workers,
                    help="DataLoader workers the loader's samples are split over, batch by batch (as trainer fit)")
    ap.add_argument("--loader-batch", type=int, default=4, help="micro-batch size of the trainer's order")
    ap.add_argument("--compare", default=None,
                    help="another shard folder (e.g. the same frames in an older schema) timed in the same run")
    ap.add_argument("--compare-v2", action="store_true",
                    help="also time the same synthetic frames stored as version-2 shards (PNG rgb, int32 labels)")
    args = ap.parse_args()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    import cv2

    cv2.setNumThreads(1)
    order_args = (args.buffer, args.workers, args.loader_batch)
    with tempfile.TemporaryDirectory() as tmp:
        if args.shards:
            shards = Path(args.shards)
            src = f"rendered shards {shards}"
        else:
            from shard_fixtures import write_shards

            t = time.perf_counter()
            shards = write_shards(Path(tmp), n=args.n, h=480, w=640, per_shard=32, row_group=1)
            src = f"synthetic 640x480 shards ({args.n} rows, written in {time.perf_counter() - t:.1f} s)"
        tables = {}
        if args.compare_v2 and not args.shards:
            t = time.perf_counter()
            v2 = write_shards(Path(tmp) / "v2", n=args.n, h=480, w=640, per_shard=32, row_group=16, version=2)
            src_v2 = (f"the same frames as version-2 shards (PNG, int32 labels; written in "
                      f"{time.perf_counter() - t:.1f} s)")
            tables[src_v2] = loader_rows(v2, args.n, tuple(args.loader_crop), (), *order_args)
        otf = tuple(x for x in args.on_the_fly.split(",") if x)
        if args.compare:
            tables[f"rendered shards {args.compare} (compared, same run)"] = loader_rows(
                Path(args.compare), args.n, tuple(args.loader_crop), otf, *order_args)
        rows = loader_rows(shards, args.n, tuple(args.loader_crop), otf, *order_args)
        tables = {src: rows, **tables}
        torch.set_num_threads(threads)  # the model step uses the machine; the loader above used one core
        srows, device = (step_rows(shards, args.encoder, tuple(args.crop), args.batch, args.steps)
                         if args.steps > 0 else ([], None))
    target = 100.0
    for source, rows in tables.items():
        print(f"\n## Loader throughput, one core ({source}); target >= {target:.0f} samples/s per CPU-s\n")
        print(f"The trainer's order: {args.n} stream positions, shuffle buffer {args.buffer}, micro-batches of "
              f"{args.loader_batch} split over {args.workers} DataLoader worker(s) (each its own dataset copy; "
              "CPU summed). Peak cache: the most decompressed row-group bytes one worker held.\n")
        print("| stage | samples/s (wall) | samples/s (per CPU-s) | CPU ms / sample | CPU rate vs target 100/s "
              "| vs read + decode | peak cache MiB / worker |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        base = rows[0][1][1]  # read + decode
        for name, (wall, cpu), mib in rows:
            print(f"| {name} | {wall:.1f} | {cpu:.1f} | {1000 / cpu:.0f} | {cpu / target:.2f}x | {cpu / base:.2f} "
                  f"| {mib:.0f} |")
    if not srows:
        return 0
    print(f"\n## Training step split: {args.encoder}, batch {args.batch}, crop {args.crop[0]}x{args.crop[1]}, "
          f"device {device}, {threads} torch threads\n")
    step = srows[-1][1]
    print("| part | ms / step | share of step |")
    print("|---|---:|---:|")
    for name, dt in srows:
        print(f"| {name} | {dt * 1000:.1f} | {dt / step:.0%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
