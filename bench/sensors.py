"""Sensor-model benchmark and LiDAR calibration.

Prints (1) milliseconds per 640x480 frame for every model (median and best wall time over
--repeat calls, process CPU time per call, and best / target for the issue's targets: <= 20 ms
for image-space models and the ToF fast path, <= 250 ms for a 64-line LiDAR sweep through
Mitsuba's RayCaster), and (2) the HDL-64E projected density under a KITTI-like rig (1216x352,
fx 721.5) next to the real KITTI DC sample's 4.26 %, with the 16- and 4-line subsets.

Geometry: an exact analytic scene (tests/analytic_raycaster.py: warehouse cell for ToF / image
models, street with facades and parked cars for LiDAR). When `datagen.mitsuba.raycaster.MitsubaRayCaster`
and `scenes.generate` are importable, the same models also run on rendered `street` /
`warehouse_black` scenes through Mitsuba (first call, which compiles the kernels, is reported
apart). The machine is shared: compare rows of one run (the reference row is one 640x480
float32 Gaussian draw), not absolute numbers across runs.

    python bench/sensors.py [--repeat 10] [--no-mitsuba]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from analytic_raycaster import make_frame, street_scene, warehouse_scene  # noqa: E402

import sensors  # noqa: E402

IMAGE_TARGET_MS = 20.0
LIDAR_TARGET_MS = 250.0


def timeit(fn, repeat: int) -> tuple[float, float, float, float]:
    """(first-call wall ms, median wall ms, best wall ms, mean CPU ms) over `repeat` calls after
    the first. The best wall time is the least disturbed by other processes on a shared machine."""
    t0 = time.perf_counter()
    fn(0)
    first = (time.perf_counter() - t0) * 1e3
    walls = []
    c0 = time.process_time()
    for i in range(repeat):
        t = time.perf_counter()
        fn(i + 1)
        walls.append((time.perf_counter() - t) * 1e3)
    cpu = (time.process_time() - c0) * 1e3 / repeat
    return first, statistics.median(walls), min(walls), cpu


def row(label, path, timing, target, extra=""):
    first, wall, best, cpu = timing
    ratio = best / target if target else float("nan")
    tgt = f"{target:7.0f}" if target else f"{'-':>7}"
    rat = f"{ratio:7.2f}" if target else f"{'-':>7}"
    print(f"{label:<22} {path:<34} {wall:9.1f} {best:9.1f} {cpu:9.1f} {first:9.1f} {tgt} {rat}  {extra}")


def header(title):
    print(f"\n{title}")
    print(f"{'model':<22} {'path':<34} {'median':>9} {'best':>9} {'cpu ms':>9} {'1st ms':>9} {'target':>7} "
          f"{'best/tgt':>7}")
    print("-" * 114)


def run_sensor(sensor, frame):
    return lambda i: sensor(frame, np.random.default_rng(i))


def bench_analytic(repeat: int) -> None:
    objs, K, T = warehouse_scene(640, 480)
    f = make_frame(objs, K, 640, 480, T)
    header("640x480 frame, analytic warehouse cell (ToF + image-space models)")
    rng = np.random.default_rng(0)
    row("reference", "one 640x480 float32 N(0,1) draw",
        timeit(lambda i: rng.standard_normal((480, 640), dtype=np.float32), repeat), IMAGE_TARGET_MS)
    for name in ("range_20_80", "random_500", "random_omnidc", "holes", "sfm_orb", "sfm_void150", "outliers_omnidc"):
        s = sensors.get(name)
        d = s(f, np.random.default_rng(0))
        row(name, "image space", timeit(run_sensor(s, f), repeat), IMAGE_TARGET_MS, f"density {d.density:.4f}")
    noise = sensors.make("noise", sigma_m=0.002, sigma_rel=0.005)
    row("noise", "image space (sigma 2 mm + 0.5 %)", timeit(run_sensor(noise, f), repeat), IMAGE_TARGET_MS)
    for name, kw, path in [
        ("tof_ds77c", {}, "fast path (G-buffer)"),
        ("tof_ds77c", {"multipath_bias_m": 0.0}, "fast path, multipath off"),
        ("tof_ds77c", {"offset_m": (0.03, 0.0, 0.0)}, "cast+reproject (analytic caster)"),
        ("tof_ds77c", {"specular": True, "halo_fraction": 0.05, "filters": ("low_amplitude", "saturation", "range",
                                                                          "reflectivity", "flying", "isolated",
                                                                          "halo")},
         "fast path, specular + every step"),
        ("mixed_ds77c", {}, "cast+reproject (analytic caster)"),
        ("tof_kinect_nfov", {}, "cast+reproject (analytic caster)"),
        ("tof_femto", {}, "cast+reproject (analytic caster)"),
        ("tof_o3r", {}, "cast+reproject (analytic caster)"),
    ]:
        s = sensors.get(name, **kw)
        d = s(f, np.random.default_rng(0))
        target = IMAGE_TARGET_MS if "fast" in path else 0.0
        row(name, path, timeit(run_sensor(s, f), max(3, repeat // 3) if not target else repeat), target,
            f"density {d.density:.4f}")


def lidar_rows(frame, path: str, repeat: int, target: float) -> None:
    for name in ("lidar_hdl64", "lidar_hdl64_16", "lidar_hdl64_4", "lidar_hdl32", "lidar_vlp16"):
        s = sensors.get(name)
        d = s(frame, np.random.default_rng(0))
        row(name, path, timeit(run_sensor(s, frame), repeat), target if name == "lidar_hdl64" else 0.0,
            f"density {d.density:.4f}, {len(d.extras['points'])} returns")


def bench_lidar_analytic(repeat: int) -> None:
    objs, K, T = street_scene(640, 480, 500.0)
    f = make_frame(objs, K, 640, 480, T)
    header("640x480 frame, analytic street (LiDAR; numpy analytic caster, not Mitsuba)")
    lidar_rows(f, "analytic caster", max(3, repeat // 2), 0.0)


def kitti_density() -> float | None:
    for root in (REPO.parent / "shared", Path("/work/shared")):
        p = root / "data" / "real_samples" / "kittidc_64l_1" / "raw_depth.npy"
        if p.is_file():
            d = np.load(p)
            return float((d > 0).mean())
    return None


def calibration(frames: list[tuple[str, object]]) -> None:
    real = kitti_density()
    print("\nLiDAR calibration: projected density at 1216x352 (fx 721.5), KITTI DC real 64-line sample:",
          f"{real:.4%}" if real is not None else "not found")
    print(f"{'scene':<40} {'64 lines':>10} {'16 lines':>10} {'4 lines':>10} {'64L/real':>9}")
    for label, f in frames:
        dens = [sensors.get(n)(f, np.random.default_rng(0)).density
                for n in ("lidar_hdl64", "lidar_hdl64_16", "lidar_hdl64_4")]
        ratio = dens[0] / real if real else float("nan")
        print(f"{label:<40} {dens[0]:>10.4%} {dens[1]:>10.4%} {dens[2]:>10.4%} {ratio:>9.2f}")


def trimesh_frames(repeat: int) -> list[tuple[str, object]]:
    """The project's own `street` / `warehouse_black` generators through `scenes.raycast.TrimeshRayCaster`
    (Embree, no renderer): the real scene rigs, independent of Mitsuba."""
    try:
        import scenes
        from scenes.raycast import TrimeshRayCaster

        street_k = TrimeshRayCaster(scenes.generate("street", seed=0)).frame(0)
        street_640 = TrimeshRayCaster(scenes.generate("street", seed=0, width=640, height=480)).frame(0)
        wh = TrimeshRayCaster(scenes.generate("warehouse_black", seed=0)).frame(0)
    except Exception as e:  # another team's package; report and carry on
        print(f"\nTrimeshRayCaster rows skipped: {type(e).__name__}: {e}")
        return []
    header("640x480 frame through scenes.raycast.TrimeshRayCaster (Embree), scene generators' rigs")
    lidar_rows(street_640, "Trimesh, scenes 'street' rig", max(3, repeat // 2), 0.0)
    # the fast path with roughness from the scene's materials (the specular term's real cost)
    for kw, path in (({"use_rig": False}, "fast path, Trimesh G-buffer"),
                     ({"use_rig": False, "specular": True}, "fast path, specular (scene roughness)")):
        s = sensors.get("tof_ds77c", **kw)
        d = s(wh, np.random.default_rng(0))
        row("tof_ds77c", path, timeit(run_sensor(s, wh), repeat), IMAGE_TARGET_MS, f"density {d.density:.4f}")
    for name in ("tof_ds77c", "mixed_ds77c", "tof_kinect_nfov", "tof_femto", "tof_o3r"):
        s = sensors.get(name)
        d = s(wh, np.random.default_rng(0))
        dark = (wh.nir_reflectance < 0.1) & (wh.depth > 0)
        row(name, "Trimesh, 'warehouse_black' rig", timeit(run_sensor(s, wh), 3), 0.0,
            f"density {d.density:.4f}, returns on NIR<0.1: {(d.depth[dark] > 0).mean():.3f}")
    return [("scenes 'street' seed 0 (Trimesh, rig)", street_k)]


def mitsuba_frames(repeat: int) -> list[tuple[str, object]]:
    """Rendered street (1216x352 and 640x480) and warehouse_black frames; [] when unavailable."""
    try:
        import scenes
        from datagen.mitsuba.renderer import Renderer
    except Exception as e:  # the renderer is another team's package; report and carry on
        print(f"\nMitsuba rows skipped: {type(e).__name__}: {e}")
        return []
    r = Renderer()
    out = []
    try:
        street_k = r.render(scenes.generate("street", seed=0), spp=1, denoise=False)
        street_640 = r.render(scenes.generate("street", seed=0, width=640, height=480), spp=1, denoise=False)
        wh = r.render(scenes.generate("warehouse_black", seed=0), spp=1, denoise=False)
    except Exception as e:
        print(f"\nMitsuba rows skipped: {type(e).__name__}: {e}")
        return []
    header(f"640x480 frame through datagen.mitsuba.raycaster.MitsubaRayCaster ({r.variant}); 1st call compiles")
    lidar_rows(street_640, "Mitsuba, scenes 'street' rig", repeat, LIDAR_TARGET_MS)
    for name in ("tof_ds77c", "mixed_ds77c", "tof_kinect_nfov"):
        s = sensors.get(name)
        d = s(wh, np.random.default_rng(0))
        row(name, "Mitsuba, 'warehouse_black' rig", timeit(run_sensor(s, wh), max(3, repeat // 2)), 0.0,
            f"density {d.density:.4f}")
    out.append(("scenes 'street' seed 0 (Mitsuba, rig)", street_k))
    return out


def contact_sheet(path: str) -> None:
    """RGB, ground truth and every preset's raw depth on the `warehouse_black` and `street`
    generators (TrimeshRayCaster frames: the RGB is albedo shading, not a render)."""
    import scenes
    from datagen import viz
    from scenes.raycast import TrimeshRayCaster

    rows = []
    for scene, names in (("warehouse_black", ["tof_ds77c", "mixed_ds77c", "tof_kinect_nfov", "holes", "range_20_80",
                                              "sfm_orb", "random_500"]),
                         ("street", ["lidar_hdl64", "lidar_hdl64_16", "lidar_hdl64_4", "lidar_hdl32", "lidar_vlp16"])):
        f = TrimeshRayCaster(scenes.generate(scene, seed=0)).frame(0)
        raws = {n: sensors.get(n)(f, np.random.default_rng(0)).depth for n in names}
        lo, hi = viz.depth_range(f.depth)
        tiles = [viz.label_tile(f.rgb, f"{scene}: albedo shading"),
                 viz.label_tile(viz.with_scale_bar(viz.colorize_depth(f.depth, lo, hi), lo, hi), "ground truth")]
        for n, d in raws.items():
            tiles.append(viz.label_tile(viz.with_scale_bar(viz.colorize_depth(d, lo, hi), lo, hi),
                                        f"{n} ({(d > 0).mean():.1%})"))
        per_row = 3 if scene == "street" else 4
        rows += [tiles[i:i + per_row] for i in range(0, len(tiles), per_row)]
    viz.write_png(path, viz.grid(rows))
    print(f"contact sheet written to {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--no-mitsuba", action="store_true", help="skip the rows that need the renderer")
    ap.add_argument("--sheet", metavar="PNG", help="only write a contact sheet of every preset and exit")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    if args.sheet:
        contact_sheet(args.sheet)
        return 0
    bench_analytic(args.repeat)
    bench_lidar_analytic(args.repeat)
    frames = []
    objs, K, T = street_scene(1216, 352, 721.5)
    frames.append(("analytic street (facades, 18 parked cars)", make_frame(objs, K, 1216, 352, T)))
    objs, K, T = street_scene(1216, 352, 721.5, seed=1)
    frames.append(("analytic street, seed 1", make_frame(objs, K, 1216, 352, T)))
    frames += trimesh_frames(args.repeat)
    if not args.no_mitsuba:
        frames += mitsuba_frames(args.repeat)
    calibration(frames)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
