"""Render benchmark: warehouse_black at 640x480, per-frame time split, frames/s and denoised PSNR.

    .venv/bin/python bench/render.py [--scene warehouse_black] [--frames 6] [--spp 4] [--ref-spp 512]

Frame i is `scenes.generate(scene, seed=i)` rendered with `Renderer.render(spp, denoise=True,
seed=i)`. The first frame builds and compiles the pooled Mitsuba scene (reported separately as
"cold"); frames/s counts the warm frames (scene generation included). PSNR is measured on the
8-bit sRGB output of one warm frame against the same frame path-traced at --ref-spp samples (box
filter, no denoiser; rendered in passes of <= 8.4 M paths), side by side with the undenoised image
and OIDN's "high" quality. Targets (issue 2): >= 1 frame/s on 2 cores at >= 30 dB.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two uint8 images (peak 255)."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="warehouse_black")
    ap.add_argument("--frames", type=int, default=6, help="frames to time (the first one is the cold start)")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--ref-spp", type=int, default=512)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--psnr-frame", type=int, default=1, help="which frame gets the PSNR reference")
    args = ap.parse_args(argv)
    if args.frames < 2:
        ap.error("--frames must be >= 2 (one cold frame plus warm ones)")

    import scenes
    from datagen.mitsuba.renderer import Renderer

    r = Renderer(threads=args.threads)
    rows = []
    frames = {}
    for i in range(args.frames):
        t0, c0 = time.perf_counter(), time.process_time()
        scene = scenes.generate(args.scene, i, width=args.width, height=args.height)
        t_gen = time.perf_counter() - t0
        f = r.render(scene, spp=args.spp, denoise=True, seed=i)
        tm = dict(r.last_timings)
        tm["generate"] = t_gen
        tm["frame"] = time.perf_counter() - t0
        tm["cpu"] = time.process_time() - c0  # CPU seconds of all this process's threads
        rows.append(tm)
        if i == args.psnr_frame:
            frames[i] = (scene, f)

    print(f"# render benchmark: {args.scene} {args.width}x{args.height}, spp {args.spp} + OIDN {r.denoise_quality}, "
          f"variant {r.variant}, {args.frames} frames")
    cols = ("generate", "scene_build", "gbuffer", "path_trace", "denoise", "frame", "cpu")
    print(f"{'frame':>6} " + " ".join(f"{c:>11}" for c in cols) + "  new structure")
    for i, tm in enumerate(rows):
        print(f"{i:>6} " + " ".join(f"{tm[c]:>10.3f}s" for c in cols) + f"  {bool(tm['structure_built'])}")
    warm = rows[1:]
    med = {c: statistics.median(t[c] for t in warm) for c in cols}
    print(f"{'median':>6} " + " ".join(f"{med[c]:>10.3f}s" for c in cols) + "  (warm frames)")
    fps = len(warm) / sum(t["frame"] for t in warm)
    rebuilt = sum(bool(t["structure_built"]) for t in warm)
    print(f"warm frames/s: {fps:.2f} (target >= 1.0: {'PASS' if fps >= 1.0 else 'FAIL'}); "
          f"cold first frame {rows[0]['frame']:.2f} s; warm frames that loaded a new structure: {rebuilt}")
    cpu = statistics.median(t["cpu"] for t in warm)
    load = os.getloadavg()[0]
    print(f"machine load average {load:.1f} on {os.cpu_count()} cores; median CPU per warm frame {cpu:.3f} s -> "
          f"frames/s if this process had the cores to itself: {1 / cpu:.2f} (1 core) .. {2 / cpu:.2f} (2 cores)")

    scene, f = frames[args.psnr_frame]
    seed = args.psnr_frame
    t0 = time.perf_counter()
    ref = r.render(scene, spp=args.ref_spp, denoise=False, seed=10_000 + seed)
    t_ref = time.perf_counter() - t0
    noisy = r.render(scene, spp=args.spp, denoise=False, seed=seed)
    r.denoise_quality = "high"
    high = r.render(scene, spp=args.spp, denoise=True, seed=seed)
    t_high = r.last_timings["denoise"]
    r.denoise_quality = "fast"
    p_fast, p_noisy, p_high = psnr(f.rgb, ref.rgb), psnr(noisy.rgb, ref.rgb), psnr(high.rgb, ref.rgb)
    print(f"\n# PSNR vs {args.ref_spp} spp reference of frame {args.psnr_frame} "
          f"(sRGB 8-bit; reference took {t_ref:.1f} s)")
    print(f"{'image':<28}{'PSNR dB':>9}{'denoise s':>11}{'vs default':>12}")
    print(f"{f'spp {args.spp} noisy':<28}{p_noisy:>9.2f}{0.0:>11.3f}{p_noisy - p_fast:>+12.2f}")
    print(f"{f'spp {args.spp} + OIDN fast (default)':<28}{p_fast:>9.2f}{rows[args.psnr_frame]['denoise']:>11.3f}"
          f"{0.0:>+12.2f}")
    print(f"{f'spp {args.spp} + OIDN high':<28}{p_high:>9.2f}{t_high:>11.3f}{p_high - p_fast:>+12.2f}")
    print(f"PSNR target >= 30 dB: {'PASS' if p_fast >= 30.0 else 'FAIL'}")
    depth_same = np.array_equal(ref.depth, f.depth) and np.array_equal(ref.instance, f.instance)
    print(f"G-buffer identical across spp/seed (exact, sample-free): {depth_same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
