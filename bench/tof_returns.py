"""ToF acceptance table: share of pixels with a return, by NIR class and distance band, per preset.

Reads a rendered dataset (`datagen render --scene warehouse_black ...`), and for each sample:
- "stored" rows: the raw depth columns the dataset holds (`raw_<preset>`, made by the code that
  rendered it, i.e. "before" when the dataset was rendered on an older checkout);
- "now" rows: the presets re-run by this checkout's sensor models on the sample's scene, rebuilt
  from its `scene_json` and ray cast with `scenes.raycast.TrimeshRayCaster` (the same exact
  G-buffer the renderer produces: depth, camera-frame normals, NIR, instance; the ToF's own rays
  for a ToF with a baseline), with the sample's seed. Materials serialized before their entry had
  an NIR roughness get this checkout's (`scenes.materials.with_nir_roughness`, a function of the
  stored visible roughness), so an older dataset measures the current material table.

Classes are by the ground-truth NIR reflectance of camera 0's pixel, bands by its ground-truth
planar depth; the last row splits metals off the cardboard-like class (metallic >= 0.5: steel and
aluminium have NIR 0.3-0.8 and return only near the mirror direction, so with the specular term on
they are not what "cardboard-like" means). A pixel "has a return" when the preset's raw depth is > 0
there. For the "now" rows, floor pixels (semantic 1) with a return are also given by image ring
(radius from the image centre over the half-diagonal: centre < 0.5, middle 0.5-0.8, corner >= 0.8),
the illumination falloff toward the corners.

    python bench/tof_returns.py DATASET_DIR [--presets tof_ds77c,...] [--limit N] [--stored-only]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CLASSES = (("black, rho < 0.045", 0.0, 0.045), ("dark, 0.045-0.1", 0.045, 0.1),
           ("mid, 0.1-0.5", 0.1, 0.5), ("cardboard-like, 0.5-0.95", 0.5, 0.95),
           ("cardboard-like, non-metal", 0.5, 0.95))
NON_METAL = len(CLASSES) - 1  # the row that leaves out metallic pixels
RINGS = (("centre", 0.0, 0.5), ("middle", 0.5, 0.8), ("corner", 0.8, 2.0))
BANDS = ((0.0, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 2.5), (2.5, 3.0), (1.0, 2.5))


class Tally:
    def __init__(self):
        self.hit = np.zeros((len(CLASSES), len(BANDS)), np.int64)
        self.all = np.zeros((len(CLASSES), len(BANDS)), np.int64)
        self.floor_hit = np.zeros(len(RINGS), np.int64)
        self.floor_all = np.zeros(len(RINGS), np.int64)

    def add(self, raw: np.ndarray, depth: np.ndarray, nir: np.ndarray, metal: np.ndarray | None = None,
            floor: np.ndarray | None = None) -> None:
        ret = raw > 0
        for i, (_, lo, hi) in enumerate(CLASSES):
            if i == NON_METAL and metal is None:
                continue
            c = (nir >= lo) & (nir < hi) & (depth > 0)
            if i == NON_METAL:
                c &= metal < 0.5
            for j, (zlo, zhi) in enumerate(BANDS):
                m = c & (depth >= zlo) & (depth < zhi)
                self.all[i, j] += int(m.sum())
                self.hit[i, j] += int((m & ret).sum())
        if floor is not None:
            h, w = depth.shape
            yy, xx = np.mgrid[0:h, 0:w]
            r = np.hypot((xx + 0.5 - w / 2) / (w / 2), (yy + 0.5 - h / 2) / (h / 2)) / np.sqrt(2)
            for k, (_, lo, hi) in enumerate(RINGS):
                m = floor & (depth > 0) & (r >= lo) & (r < hi)
                self.floor_all[k] += int(m.sum())
                self.floor_hit[k] += int((m & ret).sum())

    def print(self, title: str) -> None:
        print(f"\n{title}")
        heads = [f"z<{hi:g}" if lo == 0 else f"{lo:g}-{hi:g} m" for lo, hi in BANDS]
        print(f"| surface (by NIR reflectance) | {' | '.join(heads)} |")
        print("|---" * (len(BANDS) + 1) + "|")
        for i, (name, _, _) in enumerate(CLASSES):
            cells = []
            for j in range(len(BANDS)):
                n = self.all[i, j]
                cells.append(f"{100.0 * self.hit[i, j] / n:.1f} %" if n else "-")
            print(f"| {name} | {' | '.join(cells)} |")
        counts = [f"{CLASSES[i][0].split(',')[0]}: " + ", ".join(str(int(n)) for n in self.all[i])
                  for i in range(len(CLASSES))]
        print("pixels per cell: " + "; ".join(counts))
        if self.floor_all.any():
            share = " / ".join(f"{100.0 * h / max(n, 1):.1f} %" for h, n in zip(self.floor_hit, self.floor_all))
            print(f"floor pixels with a return, {' / '.join(r[0] for r in RINGS)} ring: {share} "
                  f"(pixels {', '.join(str(int(n)) for n in self.floor_all)})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--presets", default="tof_ds77c,mixed_ds77c,tof_kinect_nfov,tof_o3r,tof_femto")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--stored-only", action="store_true", help="only tabulate the dataset's own raw columns")
    args = ap.parse_args(argv)

    import sensors
    from datagen import schema
    from scenes.materials import with_nir_roughness
    from scenes.raycast import TrimeshRayCaster
    from scenes.scene import Scene
    from sensors.tof_radiometry import frame_materials

    presets = [p for p in args.presets.split(",") if p]
    stored: dict[str, Tally] = {}
    now: dict[str, Tally] = {p: Tally() for p in presets if p in sensors.names()} if not args.stored_only else {}
    t_run = {p: 0.0 for p in now}
    n = 0
    for row in schema.iter_dataset_rows(args.dataset, limit=args.limit):
        s = schema.decode_row(row)
        depth, nir = s["depth"], s["nir"]
        metal_col = s.get("metallic")  # shards with the material columns give the metal split of stored columns too
        for p in presets:
            if p in s["raw"]:
                stored.setdefault(p, Tally()).add(s["raw"][p], depth, nir, metal_col, s["semantic"] == 1)
        if now:
            scene = Scene.from_json(row["scene_json"])
            for shape in scene.shapes:
                shape.material = with_nir_roughness(shape.material)
            f = TrimeshRayCaster(scene).frame(0)
            metal = frame_materials(f)[1]
            metal = np.zeros(f.depth.shape, np.float32) if metal is None else metal
            for p, tally in now.items():
                t0 = time.perf_counter()
                raw = sensors.get(p)(f, np.random.default_rng(int(row["seed"])))
                t_run[p] += time.perf_counter() - t0
                tally.add(raw.depth, f.depth, f.nir_reflectance, metal, f.semantic == 1)
        n += 1
    h, w = depth.shape
    print(f"{n} samples of {args.dataset} at {w}x{h}")
    for p, t in stored.items():
        t.print(f"stored column raw_{p} (the code that rendered the dataset)")
    for p, t in now.items():
        t.print(f"{p} re-run by this checkout (TrimeshRayCaster frames; {1e3 * t_run[p] / max(n, 1):.1f} ms/frame)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
