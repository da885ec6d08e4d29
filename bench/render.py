"""Render benchmark, one row per scene: cold first frame, warm frames/s on new seeds, PSNR vs a reference.

    .venv/bin/python bench/render.py [--scenes warehouse_black,warehouse,indoor_room,street] [--frames 5]
                                     [--spp 4] [--ref-spp 512] [--no-merge]

What `datagen render` does, per scene: sample i is scene `seeding.derive(0, i).scene` rendered with
`Renderer.render(spp, denoise=True, seed=seeding.derive(0, i).render)`, so every frame is a new
layout (a new seed), and the pool may have to load a new Mitsuba structure. Each scene runs in a
fresh process (the per-process Mitsuba scene pool starts empty; the on-disk kernel cache is whatever
this machine has, reported as "cache"):

- cold: seconds of the first `render` call (Mitsuba scene build + kernel compile + first frame);
- warm f/s: frames 1..N-1 (scene generation included) per second; "rebuilt" counts warm frames that
  had to load a new structure;
- ms/frame split of the warm frames: scene_build, gbuffer, path_trace, denoise (medians);
- PSNR: frame 1's 8-bit sRGB output against the same frame path-traced at --ref-spp (no denoiser),
  skipped with --ref-spp 0. A reference carries its own Monte Carlo noise, which bounds this PSNR
  whatever the image: an indoor room lit through a window is far from converged at 512 spp. So the
  references are rendered without Russian roulette (`Renderer.render(roulette=False)`: the same
  expected image, ~1.5x less variance per sample indoors, ~1.1x the time; `--ref-roulette` keeps
  it, as the 4-spp frame does), and a second, independent reference is rendered too, and the table
  also prints
  - "ref/ref": PSNR between the two references (their noise: MSE = 2 var_ref);
  - "vs truth": the image's PSNR against the noise-free image, estimated without bias as
    MSE(image, ref_1) - MSE(ref_1, ref_2) / 2 (the reference noise is independent of the image's);
    skipped with --single-ref;
- shapes: live Mitsuba shapes in the pool after the last frame.

`--no-merge` renders with one Mitsuba shape per object (`Renderer(merge=False)`), for side-by-side
runs. Targets (issue 15): warm >= 1.4 frames/s, cold <= 5 s, PSNR >= 30 dB, at 640x480 on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SCENES = ("warehouse_black", "warehouse", "indoor_room", "street")
STAGES = ("scene_build", "gbuffer", "path_trace", "denoise")


def mse_u8(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two uint8 images (peak 255)."""
    mse = mse_u8(a, b)
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


def one_scene(args) -> dict:
    """Measure one scene in this (fresh) process; returns the row as a dict."""
    import scenes
    from datagen import seeding
    from datagen.mitsuba.renderer import Renderer

    kw = {} if args.merge else {"merge": False}
    t_start = time.perf_counter()
    r = Renderer(threads=args.threads, **kw)
    rows, keep = [], None
    for i in range(args.frames):
        seeds = seeding.derive(0, i)
        t0 = time.perf_counter()
        scene = scenes.generate(args.one, seeds.scene, width=args.width, height=args.height)
        f = r.render(scene, spp=args.spp, denoise=True, seed=seeds.render)
        tm = dict(r.last_timings)
        tm["frame"] = time.perf_counter() - t0
        if i == 0:
            tm["since_start"] = time.perf_counter() - t_start
        rows.append(tm)
        if i == min(1, args.frames - 1):
            keep = (scene, f, seeds.render)
    warm = rows[1:]
    out = {"scene": args.one, "cold": rows[0]["frame"], "cold_since_start": rows[0]["since_start"],
           "warm_fps": len(warm) / sum(t["frame"] for t in warm),
           "rebuilt": sum(bool(t["structure_built"]) for t in warm),
           "shapes": sum(len(loaded.mi_scene.shapes()) for loaded in r.pool._loaded.values()),
           **{s: 1000 * statistics.median(t[s] for t in warm) for s in STAGES}}
    if args.ref_spp > 0:
        scene, f, seed = keep
        ref = r.render(scene, spp=args.ref_spp, denoise=False, seed=10_000 + seed, roulette=args.ref_roulette)
        out["psnr"] = psnr(f.rgb, ref.rgb)
        if not args.single_ref:
            ref2 = r.render(scene, spp=args.ref_spp, denoise=False, seed=20_000 + seed, roulette=args.ref_roulette)
            out["psnr_refs"] = psnr(ref.rgb, ref2.rgb)
            mse = mse_u8(f.rgb, ref.rgb) - mse_u8(ref.rgb, ref2.rgb) / 2.0
            out["psnr_truth"] = float("inf") if mse <= 0 else 10.0 * np.log10(255.0 ** 2 / mse)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--frames", type=int, default=5, help="frames per scene (the first one is the cold start)")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--ref-spp", type=int, default=512, help="PSNR reference spp (0: skip PSNR)")
    ap.add_argument("--ref-roulette", action="store_true",
                    help="references with Russian roulette, like the frame (noisier per sample)")
    ap.add_argument("--single-ref", action="store_true", help="one reference only (no ref/ref, no vs-truth estimate)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--no-merge", dest="merge", action="store_false", help="one Mitsuba shape per object")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure this scene in this process
    args = ap.parse_args(argv)
    if args.frames < 2:
        ap.error("--frames must be >= 2 (one cold frame plus warm ones)")
    if args.one:
        print(json.dumps(one_scene(args)))
        return 0

    cache = os.environ.get("DRJIT_CACHE_DIR") or str(Path.home() / ".drjit")
    refs = (f"references {args.ref_spp} spp {'with' if args.ref_roulette else 'without'} Russian roulette"
            if args.ref_spp > 0 else "no PSNR references")
    print(f"# render benchmark: {args.width}x{args.height}, spp {args.spp} + OIDN, {args.frames} frames per scene "
          f"(new seed each), merge {'on' if args.merge else 'off'}, {refs}, kernel cache {cache}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    head = (f"{'scene':<16}{'cold s':>8}{'warm f/s':>10}{'rebuilt':>8}{'shapes':>8}"
            + "".join(f"{s + ' ms':>15}" for s in STAGES) + f"{'PSNR dB':>9}{'ref/ref':>9}{'vs truth':>9}")
    print(head)
    for name in args.scenes.split(","):
        cmd = [sys.executable, __file__, "--one", name, "--frames", str(args.frames), "--spp", str(args.spp),
               "--ref-spp", str(args.ref_spp), "--width", str(args.width), "--height", str(args.height)]
        cmd += (["--single-ref"] if args.single_ref else []) + (["--ref-roulette"] if args.ref_roulette else [])
        cmd += (["--threads", str(args.threads)] if args.threads else []) + ([] if args.merge else ["--no-merge"])
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            why = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"
            print(f"{name:<16} failed: {why}")
            continue
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        p = "".join(f"{row[k]:>9.2f}" if k in row else f"{'-':>9}" for k in ("psnr", "psnr_refs", "psnr_truth"))
        print(f"{name:<16}{row['cold']:>8.2f}{row['warm_fps']:>10.2f}{row['rebuilt']:>8}{row['shapes']:>8}"
              + "".join(f"{row[s]:>15.0f}" for s in STAGES) + p, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
