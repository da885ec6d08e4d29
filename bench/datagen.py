"""Benchmark of the data service: pipeline overhead over the bare render, bytes, memory, scaling.

    python bench/datagen.py [--scenes warehouse_black,warehouse,indoor_room,street] [--n 6] [--skip-cli]
    python bench/datagen.py --scene street [--n 6]      (one scene, with the per-stage table)

With --scenes (the default: all four) every scene runs in its own process and the summary prints one
row per scene: bare and pipeline frames/s, overhead (and the median of its per-frame ratios, which
one frame's hiccup on a shared machine does not move), KiB/sample, the 1-worker `datagen render`
frames/s and the default run's overhead (unless --skip-cli) and peak RSS. Per scene, in one run, on
the same frames (samples 0..n-1 of seed 0, the scene's default sensors):
  bare      `datagen.render_frame` only (warm renderer, kernels compiled), frames/s
  pipeline  the in-process data path of one worker: scene generation + render + sensors + row
            encoding + zstd Parquet shard write, frames/s  -> overhead = bare_fps / pipeline_fps - 1
  datagen   `datagen render` end to end (spawned workers, including their start-up and kernel
            compilation) with 1 worker x C threads and with 2 workers x C/2 threads
  bare x2   the bare render of the same samples in 2 spawned processes x C/2 threads (the default
            run's layout, each after one warm-up frame), so the default run's overhead is measured
            against a bare render laid out the same way (1 x C threads is the slower layout: its
            threads wait on each other; dividing by it would hide the sensors' cost)
plus bytes per sample on disk and peak RSS (this process, and the largest worker).
CPU accounting: process CPU seconds per frame (all threads; worker processes included) of the bare
render and of the data path, in process and in the 2-worker layout; the target (DESIGN.md) is that the
default run (2 workers) costs <= 10 % more CPU per frame than the bare render laid out the same way
("x2 CPU overhead"). Bytes and the write stage before and after: every pipeline row is also written
in the schema-3 layout (maps as bytes, zstd 3: what this service wrote before schema 4), so KiB/sample
and the write stage's time of both layouts are measured on the same rows, side by side. The stage
table shows where the in-process overhead goes (the sensor models dominate). The default run
(workers = cores) overlaps the sensors and the Parquet writes of one frame with the render of
another, but both cores are busy rendering, so there the data path still costs its CPU time: the
"x2 overhead" column (steady 2-worker engine vs bare x2, wall time) is that run's overhead. The
machine is shared, so compare the lines of one run with each other, not with other runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _bare_worker(spec, threads: int, indices: list[int], barrier, queue) -> None:
    """One process of the bare parallel run: `render_frame` of `indices` only (their scenes generated
    before the clock starts), after one warm-up frame that compiles the kernels."""
    from datagen import seeding
    from datagen.sample import SampleMaker

    maker = SampleMaker(spec, threads=threads)
    scenes_ = {i: maker.scene(i) for i in indices}

    def render(i):
        maker.renderer.render(scenes_[i], camera=0, spp=spec.spp, denoise=spec.denoise,
                              seed=seeding.derive(spec.seed, i).render)

    render(indices[0])
    barrier.wait()
    t0, c0 = time.perf_counter(), time.process_time()
    for i in indices[1:]:
        render(i)
    queue.put((len(indices) - 1, time.perf_counter() - t0, time.process_time() - c0))


def bare_parallel(spec, n: int, workers: int, threads: int) -> tuple[float, float]:
    """(frames/s, process CPU s per frame summed over the processes) of the bare render of samples
    0..n-1 in `workers` spawned processes x `threads`, started together after each one's warm-up frame
    (the engine's steady state, without its data path)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(workers), ctx.Queue()
    procs = [ctx.Process(target=_bare_worker, args=(spec, threads, list(range(k, n, workers)), barrier, queue))
             for k in range(workers)]
    for proc in procs:
        proc.start()
    done = [queue.get() for _ in procs]
    for proc in procs:
        proc.join()
    frames = sum(f for f, _, _ in done)
    return frames / max(s for _, s, _ in done), sum(c for _, _, c in done) / frames


def cpu_with_children() -> float:
    """CPU seconds of this process and its live children (the engine's workers), all threads."""
    import psutil

    me = psutil.Process()
    total = sum(me.cpu_times()[:2])
    for c in me.children(recursive=True):
        try:
            total += sum(c.cpu_times()[:2])
        except psutil.Error:  # exited between the listing and the read
            pass
    return total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="one scene, with the detailed table")
    ap.add_argument("--scenes", default="warehouse_black,warehouse,indoor_room,street",
                    help="scenes of the one-row-per-scene summary (used when --scene is not given)")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)  # internal: print the row as JSON
    ap.add_argument("--n", type=int, default=6, help="frames of the bare-vs-pipeline comparison (>= 3)")
    ap.add_argument("--pool-n", type=int, default=12,
                    help="frames of each local-engine run (its workers warm up on the first ones)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--skip-cli", action="store_true", help="skip the 1- vs 2-worker datagen render runs")
    ap.add_argument("--soak", type=int, default=0,
                    help="also render this many 64x48 samples in one worker-like process and report RSS growth")
    args = ap.parse_args()
    if args.scene is None:
        return summary(args)

    import psutil

    from datagen import seeding
    from datagen.sample import SampleMaker, SampleSpec
    from datagen.service import RenderRequest, available_cores, default_sensors, load_defaults, render
    from datagen.writer import ShardWriter

    defaults = load_defaults()
    cores = available_cores()
    cfg = {"width": args.width, "height": args.height}
    sensors = default_sensors(args.scene, defaults)
    spec = SampleSpec(scene=args.scene, seed=0, config=cfg, sensors=tuple(sensors), spp=int(defaults["spp"]),
                      denoise=bool(defaults["denoise"]))
    sensors = spec.sensor_models()  # {name: model}: the writer's schema includes each model's aux columns
    maker = SampleMaker(spec, threads=cores)  # its Renderer sets Dr.Jit's thread count
    scenes_ = [maker.scene(i) for i in range(args.n)]
    seeds = [seeding.derive(0, i) for i in range(args.n)]
    # warm-up: compile kernels once (every worker pays this once per process, not per frame)
    maker.renderer.render(scenes_[0], camera=0, spp=spec.spp, denoise=spec.denoise, seed=seeds[0].render)

    bare_s = 0.0
    from datagen.sample import build_row

    stages: dict[str, float] = {}

    stages_cpu: dict[str, float] = {}

    def timed(name, fn):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        stages[name] = stages.get(name, 0.0) + time.perf_counter() - t
        stages_cpu[name] = stages_cpu.get(name, 0.0) + time.process_time() - c
        return out

    tmp = Path(tempfile.mkdtemp(prefix="bench-datagen-"))
    try:
        # warm-up of the writer too: pyarrow's first row groups in a process pay its allocator and codec
        # set-up (~100 ms/row once); a long run pays that once, so it is not part of the per-frame cost
        row0 = maker.make(0)
        w0 = ShardWriter(tmp / "warmup.parquet", sensors, 0, args.n, args.n)
        for i in range(args.n):
            w0.add(dict(row0, index=i))
        w0.commit()
        pipe_s = 0.0
        w = ShardWriter(tmp / "part-00000.parquet", sensors, 0, args.n, int(defaults["row_group_size"]))
        w3 = ShardWriter(tmp / "before.parquet", sensors, 0, args.n, int(defaults["row_group_size"]), version=3)
        cpu = {"bare": 0.0, "pipeline": 0.0}
        write3 = "Parquet write, schema 3 as before (not in the pipeline)"
        # Bare and pipeline runs of frame i are interleaved so both see the same machine load; the
        # pipeline is exactly SampleMaker.make + the shard writer, timed stage by stage.
        def bare(i):
            t, c = time.perf_counter(), time.process_time()
            maker.renderer.render(scenes_[i], camera=0, spp=spec.spp, denoise=spec.denoise, seed=seeds[i].render)
            cpu["bare"] += time.process_time() - c
            return time.perf_counter() - t

        def pipeline(i):
            t, c = time.perf_counter(), time.process_time()
            sd = seeds[i]
            sc = timed("scene generation", lambda: maker.scene(i))
            fr = timed("render (Mitsuba + G-buffer + OIDN)", lambda: maker.renderer.render(
                sc, camera=0, spp=spec.spp, denoise=spec.denoise, seed=sd.render))
            raws = {name: timed(f"sensor {name}", lambda s=s, name=name: s(fr, sd.sensor_rng(name)))
                    for name, s in maker.sensors.items()}
            row = timed("row encoding (PNG, bytes, JSON)", lambda: build_row(spec, i, sc, fr, raws, maker.sensors_json,
                                                                                 maker.models))
            timed("Parquet write (zstd, fsync, sha256)", lambda: w.add(row))
            cpu["pipeline"] += time.process_time() - c
            elapsed = time.perf_counter() - t
            timed(write3, lambda: w3.add(row))
            return elapsed

        pair_ratios = []  # pipeline / bare time of each frame: its median shrugs off one frame's hiccup
        for i in range(args.n):  # alternate which goes first, so caches and load favour neither
            if i % 2 == 0:
                b = bare(i)
                p = pipeline(i)
            else:
                p = pipeline(i)
                b = bare(i)
            bare_s += b
            pipe_s += p
            pair_ratios.append(p / b)
        t0, c0 = time.perf_counter(), time.process_time()
        info = timed("Parquet write (zstd, fsync, sha256)", w.commit)
        pipe_s += time.perf_counter() - t0
        cpu["pipeline"] += time.process_time() - c0
        info3 = timed(write3, w3.commit)
        rss_self = psutil.Process().memory_info().rss

        cli, steady, cpu_steady = {}, {}, {}
        if not args.skip_cli:
            from datagen.engine_local import render_samples
            from datagen.worker_pool import warm_rate

            for workers in (1, 2):
                # the local engine + shard writer, as `datagen render` runs them (spawned workers)
                t0 = time.perf_counter()
                pn = args.pool_n
                w = ShardWriter(tmp / f"pool{workers}.parquet", sensors, 0, pn, int(defaults["row_group_size"]))
                st: dict = {}
                snaps = []  # CPU of this process + the workers after each row is written
                for row in render_samples(spec, list(range(pn)), workers=workers,
                                          threads=max(1, cores // workers), stats=st):
                    w.add(row)
                    snaps.append(cpu_with_children())
                w.commit()
                cli[workers] = time.perf_counter() - t0
                # steady state: after every worker delivered its first frame (start-up + kernel compile)
                steady[workers] = warm_rate(st["completed_at"], workers) or 0.0
                # CPU between the row that ends each worker's first frame and the row `workers` before
                # the last: at both ends the workers have about the same work in flight (the last rows
                # have none), so the difference is the CPU of the rows in between
                a, b = max(1, min(workers, pn - 1)) - 1, pn - 1 - workers
                a, b = (a, b) if b > a else (a, pn - 1)
                cpu_steady[workers] = (snaps[b] - snaps[a]) / (b - a)
            bare2, cpu_bare2 = bare_parallel(spec, args.pool_n, 2, max(1, cores // 2))
            out = tmp / "cli"
            t0 = time.perf_counter()
            with open(os.devnull, "w") as devnull:
                render(RenderRequest(scene=args.scene, n=args.pool_n, out=str(out), config=cfg, workers=1,
                                     threads=cores, shard_size=args.pool_n, progress=False), out_stream=devnull)
            cli["cli"] = time.perf_counter() - t0
        peak_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        peak_child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    n = args.n
    bare_fps, pipe_fps = n / bare_s, n / pipe_s
    print(f"\ndatagen benchmark: {args.scene} {args.width}x{args.height}, spp {spec.spp}, denoise {spec.denoise}, "
          f"sensors {','.join(sensors)}, {n} frames, {cores} cores (shared machine: compare within this table)")
    print(f"{'measure':<56} {'value':>12}")
    print("-" * 69)
    print(f"{'bare render_frame (warm, ' + str(cores) + ' threads)':<56} {bare_fps:>9.3f} f/s")
    print(f"{'pipeline in one process (gen+render+sensors+encode+write)':<56} {pipe_fps:>9.3f} f/s")
    print(f"{'pipeline / bare time ratio (target <= 1.10)':<56} {bare_fps / pipe_fps:>12.3f}")
    print(f"{'overhead over bare render':<56} {100 * (bare_fps / pipe_fps - 1):>11.1f} %")
    print(f"{'  median of the per-frame pipeline / bare ratios':<56} {statistics.median(pair_ratios):>12.3f}")
    print(f"{'CPU s/frame: bare render (all threads)':<56} {cpu['bare'] / n:>10.3f} s")
    print(f"{'CPU s/frame: pipeline in one process':<56} {cpu['pipeline'] / n:>10.3f} s")
    print(f"{'CPU overhead in one process (pipeline / bare - 1)':<56} "
          f"{100 * (cpu['pipeline'] / cpu['bare'] - 1):>11.1f} %")
    # the same pipeline with the schema-3 write stage instead (both writes are timed on these rows)
    write_gain = stages_cpu[write3] - stages_cpu["Parquet write (zstd, fsync, sha256)"]
    print(f"{'  with the schema-3 write stage (before), same frames':<56} "
          f"{100 * ((cpu['pipeline'] + write_gain) / cpu['bare'] - 1):>11.1f} %")
    print(f"{'bytes per sample, schema 4 (this datagen)':<56} {info.bytes / n / 1024:>8.0f} KiB")
    print(f"{'bytes per sample, schema 3 (before), same rows':<56} {info3.bytes / n / 1024:>8.0f} KiB")
    render_s = stages["render (Mitsuba + G-buffer + OIDN)"]
    render_c = stages_cpu["render (Mitsuba + G-buffer + OIDN)"]
    print(f"{'  pipeline stages, wall s/frame (% of its render) | CPU s/frame (% of its render CPU)':<56}")
    for name, s in stages.items():
        c = stages_cpu[name]
        print(f"{'    ' + name:<56} {s / n:>7.3f} s ({100 * s / render_s:>5.1f} %) | {c / n:>7.3f} s "
              f"({100 * c / render_c:>5.1f} %)")
    if cli:
        c2 = max(1, cores // 2)
        pn = args.pool_n
        print(f"{'local engine 1 worker x ' + str(cores) + ' threads, incl. start-up':<56} {pn / cli[1]:>9.3f} f/s")
        print(f"{'local engine 1 worker x ' + str(cores) + ' threads, steady state':<56} {steady[1]:>9.3f} f/s")
        print(f"{'local engine 2 workers x ' + str(c2) + ' threads, incl. start-up':<56} {pn / cli[2]:>9.3f} f/s")
        print(f"{'local engine 2 workers x ' + str(c2) + ' threads, steady state':<56} {steady[2]:>9.3f} f/s")
        print(f"{'2-worker / 1-worker throughput (steady state)':<56} {steady[2] / steady[1]:>12.3f}")
        print(f"{'steady 1-worker pipeline / bare time ratio':<56} {bare_fps / steady[1]:>12.3f}")
        print(f"{'bare render_frame, 2 processes x ' + str(c2) + ' threads, warm':<56} {bare2:>9.3f} f/s")
        print(f"{'steady 2-worker pipeline / bare 2-process time ratio':<56} {bare2 / steady[2]:>12.3f}")
        print(f"{'CPU s/frame: bare render, 2 processes (steady)':<56} {cpu_bare2:>10.3f} s")
        print(f"{'CPU s/frame: local engine 1 worker + parent (steady)':<56} {cpu_steady[1]:>10.3f} s")
        print(f"{'CPU s/frame: local engine 2 workers + parent (steady)':<56} {cpu_steady[2]:>10.3f} s")
        print(f"{'x2 CPU overhead: 2-worker run / bare 2-process - 1':<56} "
              f"{100 * (cpu_steady[2] / cpu_bare2 - 1):>11.1f} %")
        print(f"{'  with the schema-3 write stage (before), same frames':<56} "
              f"{100 * ((cpu_steady[2] + write_gain / n) / cpu_bare2 - 1):>11.1f} %")
        print(f"{'  (the default run; target <= 10 %)':<56}")
        print(f"{'datagen render end to end (manifest, locks, 1 worker)':<56} {pn / cli['cli']:>9.3f} f/s")
    print(f"{'RSS this process after pipeline':<56} {rss_self / 2**20:>8.0f} MiB")
    print(f"{'peak RSS this process':<56} {peak_self:>8.0f} MiB")
    if cli:
        print(f"{'peak RSS largest worker':<56} {peak_child:>8.0f} MiB")
    if args.json:
        print(json.dumps({"scene": args.scene, "bare_fps": bare_fps, "pipe_fps": pipe_fps,
                          "overhead": 100 * (bare_fps / pipe_fps - 1), "kib": info.bytes / n / 1024,
                          "overhead_median": 100 * (statistics.median(pair_ratios) - 1),
                          "cli_fps": args.pool_n / cli["cli"] if cli else None,
                          "overhead_x2": 100 * (bare2 / steady[2] - 1) if cli else None,
                          "cpu_bare": cpu["bare"] / n, "cpu_pipe": cpu["pipeline"] / n,
                          "cpu_overhead_x2": 100 * (cpu_steady[2] / cpu_bare2 - 1) if cli else None,
                          "cpu_overhead_x2_before": (100 * ((cpu_steady[2] + write_gain / n) / cpu_bare2 - 1)
                                                     if cli else None),
                          "cpu_overhead": 100 * (cpu["pipeline"] / cpu["bare"] - 1),
                          "cpu_overhead_before": 100 * ((cpu["pipeline"] + write_gain) / cpu["bare"] - 1),
                          "kib_before": info3.bytes / n / 1024,
                          "write_ms": 1000 * stages["Parquet write (zstd, fsync, sha256)"] / n,
                          "write_ms_before": 1000 * stages[write3] / n,
                          "write_cpu_ms": 1000 * stages_cpu["Parquet write (zstd, fsync, sha256)"] / n,
                          "write_cpu_ms_before": 1000 * stages_cpu[write3] / n,
                          "stages_cpu": {k: v / n for k, v in stages_cpu.items()},
                          "rss": max(peak_self, peak_child if cli else 0.0)}))
    if args.soak:
        soak = SampleMaker(SampleSpec(scene=args.scene, seed=1, config={"width": 64, "height": 48},
                                      sensors=tuple(sensors), spp=1, denoise=False), renderer=maker.renderer)
        proc = psutil.Process()
        marks = []
        for i in range(args.soak):
            soak.make(i)
            if i in (args.soak // 10, args.soak - 1):
                marks.append(proc.memory_info().rss / 2**20)
        print(f"{'soak: RSS after 10 % / 100 % of ' + str(args.soak) + ' samples (64x48)':<56} "
              f"{marks[0]:>5.0f} / {marks[-1]:.0f} MiB")
    return 0


def summary(args) -> int:
    """One row per scene, each measured by this script in its own process (`--scene NAME --json`)."""
    print(f"datagen benchmark, one row per scene: {args.width}x{args.height}, default sensors, {args.n} frames "
          f"(bare vs pipeline interleaved), load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("(before = the same frames' rows written in the schema-3 layout, timed in the same run; the CPU overheads "
          "'before' swap that write stage's CPU in for this one's)")
    print(f"{'scene':<16}{'bare f/s':>9}{'pipeline f/s':>13}{'overhead %':>11}{'median %':>9}"
          f"{'KiB before/after':>17}{'write CPU ms before/after':>26}{'CPU s/f bare/pipe':>18}"
          f"{'CPU overhead % before/after':>28}{'datagen f/s':>12}{'x2 overhead %':>14}"
          f"{'x2 CPU overhead % before/after':>31}{'peak RSS MiB':>13}")
    for name in args.scenes.split(","):
        cmd = [sys.executable, __file__, "--scene", name, "--json", "--n", str(args.n), "--pool-n", str(args.pool_n),
               "--width", str(args.width), "--height", str(args.height)] + (["--skip-cli"] if args.skip_cli else [])
        proc = subprocess.run(cmd, capture_output=True, text=True)
        lines = [x for x in proc.stdout.splitlines() if x.startswith("{")]
        if proc.returncode != 0 or not lines:
            why = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"
            print(f"{name:<16} failed: {why}")
            continue
        r = json.loads(lines[-1])
        cli = f"{r['cli_fps']:>12.3f}" if r["cli_fps"] is not None else f"{'-':>12}"
        x2 = f"{r['overhead_x2']:>14.1f}" if r["overhead_x2"] is not None else f"{'-':>14}"
        c2 = (f"{r['cpu_overhead_x2_before']:.1f} / {r['cpu_overhead_x2']:.1f}"
              if r["cpu_overhead_x2"] is not None else "-")
        kib = f"{r['kib_before']:.0f} / {r['kib']:.0f}"
        wr = f"{r['write_cpu_ms_before']:.0f} / {r['write_cpu_ms']:.0f}"
        cp = f"{r['cpu_bare']:.2f} / {r['cpu_pipe']:.2f}"
        c1 = f"{r['cpu_overhead_before']:.1f} / {r['cpu_overhead']:.1f}"
        print(f"{name:<16}{r['bare_fps']:>9.3f}{r['pipe_fps']:>13.3f}{r['overhead']:>11.1f}{r['overhead_median']:>9.1f}"
              f"{kib:>17}{wr:>26}{cp:>18}{c1:>28}{cli}{x2}{c2:>31}"
              f"{r['rss']:>13.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
