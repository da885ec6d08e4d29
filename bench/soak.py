"""Soak: render N frames through the production path (datagen.engine: claim, local engine, writer,
publish) and sample RSS and open file descriptors of the parent and of each worker every K frames.

    python bench/soak.py [--n 1000] [--every 50] [--width 64 --height 48] [--workers 2] [--spp 1]

Prints one table (frame, parent RSS / fds, workers' RSS / fds) and the least-squares slope per
1,000 frames after warm-up (the first 20 % of samples are dropped). Target: flat, under 50 MB per
1,000 frames. Worker recycling (max_samples_per_worker) restarts workers, so their RSS is summed
over the live ones at each sample point; a leak shows as a rising parent series or a saw-tooth
that climbs between recycles.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _snapshot() -> dict:
    import psutil

    me = psutil.Process()
    workers = [c for c in me.children() if "spawn_main" in " ".join(c.cmdline())]
    w_rss = w_fds = 0
    for w in workers:
        try:
            w_rss += w.memory_info().rss
            w_fds += w.num_fds()
        except psutil.NoSuchProcess:
            continue
    return {"rss": me.memory_info().rss / 2**20, "fds": me.num_fds(), "w_rss": w_rss / 2**20, "w_fds": w_fds,
            "workers": len(workers)}


def _slope(xs: list[int], ys: list[float]) -> float:
    import numpy as np

    if len(xs) < 3:
        return float("nan")
    return float(np.polyfit(np.asarray(xs, float), np.asarray(ys, float), 1)[0]) * 1000.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--every", type=int, default=50)
    ap.add_argument("--scene", default="warehouse_black")
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=48)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--denoise", action="store_true")
    ap.add_argument("--shard-size", type=int, default=50)
    args = ap.parse_args(argv)

    from datagen import engines as engine
    from datagen.out_dir import prepare_dir as _prepare_dir
    from datagen.service import RenderRequest, plan

    tmp = Path(tempfile.mkdtemp(prefix="soak-"))
    try:
        req = RenderRequest(scene=args.scene, n=args.n, out=str(tmp / "ds"), config={"width": args.width,
                            "height": args.height}, workers=args.workers, threads=1, spp=args.spp,
                            denoise=args.denoise, shard_size=args.shard_size, progress=False)
        p = plan(req)
        _prepare_dir(p, sys.stderr)
        points: list[tuple[int, dict]] = []
        frames = 0
        t0 = time.perf_counter()

        def on_samples(k: int) -> None:
            nonlocal frames
            frames += k
            if frames % args.every == 0:
                points.append((frames, _snapshot()))

        events = engine.RunEvents(on_samples=on_samples)
        engine.run("local", p.job(), list(range(p.total_shards)), events)
        seconds = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"\nsoak: {args.scene} {args.width}x{args.height}, spp {args.spp}, denoise {args.denoise}, "
          f"{args.n} frames, {args.workers} workers, {seconds:.0f} s ({args.n / seconds:.2f} frames/s), "
          f"{events.stats.get('workers_recycled', 0)} recycles (shared machine)")
    print(f"{'frame':>6} {'parent MiB':>11} {'parent fds':>11} {'workers':>8} {'workers MiB':>12} {'workers fds':>12}")
    for f, s in points:
        print(f"{f:>6} {s['rss']:>11.0f} {s['fds']:>11} {s['workers']:>8} {s['w_rss']:>12.0f} {s['w_fds']:>12}")
    warm = points[len(points) // 5:]
    xs = [f for f, _ in warm]
    print("slope per 1,000 frames after warm-up (target: < 50 MB, flat fds)")
    for key, unit in (("rss", "MB parent"), ("fds", "fds parent"), ("w_rss", "MB workers"), ("w_fds", "fds workers")):
        print(f"  {_slope(xs, [s[key] for _, s in warm]):+9.1f} {unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
