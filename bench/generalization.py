"""Generalization to a ToF camera not seen in training. Prints one table.

One warehouse_black dataset is rendered with every camera baked on every row
(tof_ds77c, mixed_ds77c, tof_any, tof_o3r, tof_femto, tof_kinect_nfov), at the tiny CPU recipe's
224x168 (configs/train/tiny_cpu_render.yaml), and split by sample id (held-out fraction
--val-fraction). Three SAPEs train on the training split with the same steps, seed and recipe
(configs/train/tiny_cpu.yaml), differing only in their raw input:
  (a) paper                       the paper's image-space recipe;
  (b) ds77c + paper               0.25 column(raw_tof_ds77c) + 0.25 column(raw_mixed_ds77c) + 0.5 paper;
  (c) tof_any + paper             0.5 column(raw_tof_any) + 0.5 paper.
Each is scored by `trainer eval` on the held-out split's baked columns (never an on-the-fly
approximation): seen cameras tof_ds77c and Hole, unseen tof_o3r, tof_femto, tof_kinect_nfov. Columns:
AbsREL, and the black packages' grasp-ready share; the black packages' raw coverage is the camera's
own and printed once per camera.

    python bench/generalization.py [--data DIR] [--n 200] [--steps 400] [--val-fraction 0.2] [--out DIR]

--data reuses a dataset rendered with those sensors (its shards/ folder's parent); the wall time of
each stage is printed, and other processes on the machine slow it (the table's figures do not depend
on speed: every stage is seeded).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SENSORS = ["tof_ds77c", "mixed_ds77c", "tof_any", "tof_o3r", "tof_femto", "tof_kinect_nfov"]
RECIPES = {
    "(a) paper": "paper",
    "(b) ds77c + paper": "0.25*column(raw_tof_ds77c) + 0.25*column(raw_mixed_ds77c) + 0.5*paper",
    "(c) tof_any + paper": "0.5*column(raw_tof_any) + 0.5*paper",
}
CAMERAS = [("column:raw_tof_ds77c", "DS77C (seen)"), ("holes", "Hole (seen)"),
           ("column:raw_tof_o3r", "O3R (unseen)"), ("column:raw_tof_femto", "Femto (unseen)"),
           ("column:raw_tof_kinect_nfov", "Kinect NFOV (unseen)")]


def run(*args: str, cwd: Path) -> float:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(args[:2])} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}")
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a rendered dataset folder (with shards/) to reuse")
    ap.add_argument("--n", type=int, default=200, help="frames to render when --data is not given")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--val-fraction", type=float, default=0.2)
    ap.add_argument("--max-samples", type=int, default=None, help="held-out frames scored (default: all)")
    ap.add_argument("--out", default="out/generalization")
    ap.add_argument("--reuse", action="store_true", help="keep runs and evals already in --out (reprint the table)")
    a = ap.parse_args()
    out = (ROOT / a.out).resolve() if not Path(a.out).is_absolute() else Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    walls = {}
    data = Path(a.data).resolve() if a.data else out / "data" / "warehouse_black"
    if not (data / "shards").is_dir():
        walls["render"] = run("datagen.cli", "render", "--scene", "warehouse_black", "--n", str(a.n), "--out",
                              str(data), "--config", str(ROOT / "configs/train/tiny_cpu_render.yaml"),
                              "--sensors", ",".join(SENSORS), "--seed", "0", "--no-progress", cwd=ROOT)
    import pyarrow.parquet as pq

    n_frames = sum(pq.ParquetFile(f).metadata.num_rows for f in (data / "shards").glob("part-*.parquet"))
    results = {}
    for name, recipe in RECIPES.items():
        tag = name.split()[0].strip("()")
        run_dir = out / f"run_{tag}"
        ev = out / f"eval_{tag}"
        if a.reuse and (ev / "eval.json").is_file():
            results[name] = json.loads((ev / "eval.json").read_text())
            continue
        walls[f"fit {name}"] = run(
            "trainer", "fit", "--config", str(ROOT / "configs/train/tiny_cpu.yaml"), "--overwrite",
            "--set", f"data.discover={data.parent}", "--set", f"data.raw_input={recipe}",
            "--set", f"data.val_fraction={a.val_fraction}", "--set", f"optim.steps={a.steps}",
            "--set", f"out_dir={run_dir}", "--set", "val.every=0", "--set", "log.tensorboard=false",
            "--set", "log.progress=false", "--set", "log.image_every=0", "--set", "checkpoint.every=100000",
            cwd=ROOT)
        args = ["trainer", "eval", "--checkpoint", str(run_dir), "--data", str(data / "shards"), "--split", "val",
                "--val-fraction", str(a.val_fraction), "--patterns", ",".join(p for p, _ in CAMERAS), "--out", str(ev)]
        if a.max_samples:
            args += ["--max-samples", str(a.max_samples)]
        walls[f"eval {name}"] = run(*args, cwd=ROOT)
        results[name] = json.loads((ev / "eval.json").read_text())

    def black(res, p, key, meth="model"):
        cls = res["packages"]["patterns"].get(p, {}).get("classes", {}).get("black")
        if cls is None:
            return float("nan")
        return cls["coverage"] if key == "coverage" else cls["methods"][meth][key]

    first = next(iter(results.values()))
    n_val = first["n_samples"]
    print(f"\nGeneralization to unseen ToF cameras: warehouse_black, {n_frames} frames at 224x168 "
          f"({n_frames - n_val} train / {n_val} held out), {a.steps} steps each, tiny vitt SAPE, seed 0\n")
    head = ["Model"] + [f"{lab} {k}" for _, lab in CAMERAS for k in ("AbsREL", "black median mm", "black grasp-ready")]
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|")
    for name, res in results.items():
        cells = [name]
        for p, _ in CAMERAS:
            cells += [f"{res['results'][p]['model']['absrel']:.4f}", f"{black(res, p, 'median_abs_mm'):.1f}",
                      f"{black(res, p, 'grasp_ready'):.1%}"]
        print("| " + " | ".join(cells) + " |")
    for meth, label in (("baseline", "MDE + LS"), ("inpaint", "raw + inpaint")):
        cells = [label]
        for p, _ in CAMERAS:
            ab = first["results"][p].get(meth, {}).get("absrel", float("nan")) if meth == "baseline" else float("nan")
            cells += ["–" if ab != ab else f"{ab:.4f}", f"{black(first, p, 'median_abs_mm', meth):.1f}",
                      f"{black(first, p, 'grasp_ready', meth):.1%}"]
        print("| " + " | ".join(cells) + " |")
    cov = ["black coverage (camera)"] + [x for p, _ in CAMERAS for x in (f"{black(first, p, 'coverage'):.1%}", "", "")]
    print("| " + " | ".join(cov) + " |")
    n_black = {lab: first["packages"]["patterns"].get(p, {}).get("classes", {}).get("black", {}).get("n", 0)
               for p, lab in CAMERAS}
    print(f"\nblack packages scored per camera: {n_black}")
    print("wall time: " + ", ".join(f"{k} {v:.0f} s" for k, v in walls.items()))
    (out / "generalization.json").write_text(json.dumps({"results": results, "walls": walls,
                                                         "frames": n_frames, "steps": a.steps}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
