"""ToF dropout with and without sunlight, on freshly rendered indoor_room frames (Mitsuba, ambient pass).

For --n rooms (seeds 0..n-1, the same room twice: `lights.sun_probability` 0 and 1, so the only difference
is the sun through the window and the window's sky as an environment), each preset runs with the ambient
pass the renderer makes for it. Per preset and condition: the dropout (camera-0 pixels seeing a surface
without a ToF return), the same on the sunlit pixels (those whose 940 nm ambient irradiance E / pi at
camera 0's grid exceeds --sunlit in the sunlit room, i.e. in the sun's direct beam; the same pixels of the
room without sun), the reason bits of the sunlit pixels that only the ambient light removed, and the
on-the-fly dropout: the same frames without the pass (what `trainer.data.raw_input` runs from a shard,
which has no ambient image). Also the pass's cost per frame beside the RGB render's.

    python bench/tof_ambient.py [--n 16] [--width 320 --height 240] [--presets tof_ds77c,...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--spp", type=int, default=2)
    ap.add_argument("--presets", default="tof_ds77c,tof_kinect_nfov,tof_o3r")
    ap.add_argument("--sunlit", type=float, default=0.02, help="E / pi threshold, W/(m^2 sr nm) at 940 nm")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)

    import scenes
    import sensors
    from datagen import seeding
    from datagen.mitsuba.renderer import Renderer
    from scenes.frame import SensorPass
    from sensors.tof_filters import BIT_NAMES

    r = Renderer(threads=args.threads)
    presets = [p for p in args.presets.split(",") if p]
    tally = {}  # (preset, sun) -> counters
    cost = {"render": [], "pass": []}
    sunlit_px = surf_px = 0
    for i in range(args.n):
        seeds = seeding.derive(0, i)
        lit = None
        for sun in (1.0, 0.0):  # the sunlit pixels come from the sunlit room; the same pixels of the other
            sc = scenes.generate("indoor_room", seed=seeds.scene, width=args.width, height=args.height,
                                 lights={"sun_probability": sun})
            t0 = time.perf_counter()
            f = r.render(sc, spp=args.spp, denoise=False, seed=seeds.render)
            cost["render"].append(time.perf_counter() - t0)
            surf = f.depth > 0
            if lit is None:
                probe = SensorPass.make("ambient", f.K, f.width, f.height, f.T_world_cam, f.distortion,
                                        wavelength_nm=940.0, spp=1)
                lit = surf & (r.render_passes(f, [probe], seed=seeds.render)[probe] > args.sunlit)
                sunlit_px += int(lit.sum())
                surf_px += int(surf.sum())
            for name in presets:
                s = sensors.get(name)
                t0 = time.perf_counter()
                f.passes = r.render_passes(f, s.passes(f), seed=seeds.render)
                cost["pass"].append(time.perf_counter() - t0)
                raw = s(f, seeds.sensor_rng(name))
                saved, f.passes = f.passes, {}
                fly = s(f, seeds.sensor_rng(name))
                f.passes = saved
                t = tally.setdefault((name, sun), {"surf": 0, "drop": 0, "lit": 0, "lit_drop": 0, "fly_drop": 0,
                                                   "fly_lit_drop": 0, "bits": {}})
                gone = surf & (raw.depth == 0)
                t["surf"] += int(surf.sum())
                t["drop"] += int(gone.sum())
                t["fly_drop"] += int((surf & (fly.depth == 0)).sum())
                t["lit"] += int(lit.sum())
                t["lit_drop"] += int((lit & gone).sum())
                t["fly_lit_drop"] += int((lit & (fly.depth == 0)).sum())
                reasons = raw.extras["invalid_reasons"][lit & gone & (fly.depth > 0)]  # lost to the ambient light
                for bit, label in BIT_NAMES.items():
                    if bit > 1:
                        t["bits"][label] = t["bits"].get(label, 0) + int(np.count_nonzero(reasons & bit))
    print(f"indoor_room, {args.n} rooms at {args.width}x{args.height}, each without and with a sun through the "
          f"window; sunlit = E / pi > {args.sunlit} W/(m^2 sr nm) at 940 nm: {100 * sunlit_px / max(surf_px, 1):.1f} "
          "% of the surface pixels of the sunlit rooms")
    print("| preset | sun | dropout, all surface pixels | dropout, sunlit pixels | on the fly (no ambient): all / "
          "sunlit | bit of the sunlit pixels the ambient light removed |")
    print("|---|---|---:|---:|---:|---|")
    for (name, sun), t in tally.items():
        lit = f"{100 * t['lit_drop'] / t['lit']:.1f} %" if t["lit"] else "-"
        fly_lit = f"{100 * t['fly_lit_drop'] / t['lit']:.1f} %" if t["lit"] else "-"
        extra = max(sum(t["bits"].values()), 1)
        bits = ", ".join(f"{k} {100 * v / extra:.0f} %" for k, v in sorted(t["bits"].items(), key=lambda kv: -kv[1])
                         if v) or "-"
        print(f"| {name} | {'yes' if sun else 'no'} | {100 * t['drop'] / t['surf']:.1f} % | {lit} | "
              f"{100 * t['fly_drop'] / t['surf']:.1f} % / {fly_lit} | {bits if sun else ''} |")
    print(f"cost per frame (median): RGB render {1e3 * np.median(cost['render']):.0f} ms (spp {args.spp}, no "
          f"denoise), one ToF's ambient pass {1e3 * np.median(cost['pass']):.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
