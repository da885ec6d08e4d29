"""`trainer predict --input rosbag:` against `folder:` on the same frames (frames per second, this CPU).

Renders a few warehouse_black frames (`datagen render`, 1 spp), builds N RGB-D frames from them with a
depth camera beside the RGB camera (tests/bag_fixtures.py: the rendered ToF returns seen by a camera of
--depth-width, on /tf_static), and writes them four ways: a capture folder (rgb/*.png, raw/*.npy,
intrinsics.json with raw_camera), a rosbag2 SQLite3 bag, a rosbag2 MCAP bag (compressed PNG colour,
compressedDepth) and a ROS 1 bag. Each is completed by `trainer predict` in this process with a random
`vitt` model (as the tests: the network's cost does not depend on its weights), interleaved over
--repeats rounds after one untimed warm-up, so machine-load drift hits all; rosbag inputs also with
--out-bag. Printed per input:
the median wall and process CPU time of the whole command (bag scan, model load and the per-frame
.npy / .png / .ply writes included) with frames/s, and the reader alone (open + every frame decoded and
reprojected), median of the rounds. CPU time is the steadier figure on a machine shared with other jobs.

  python bench/rosbag_predict.py [--frames 24] [--width 320 --height 240] [--depth-width 112] [--repeats 3]
                                 [--threads 1]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import bag_fixtures as bf  # noqa: E402


def render(out: Path, width: int, height: int) -> Path:
    import subprocess

    cfg = out.parent / "render.yaml"
    cfg.write_text(f"width: {width}\nheight: {height}\n")
    subprocess.run([sys.executable, "-m", "datagen.cli", "render", "--scene", "warehouse_black", "--n", "4",
                    "--config", str(cfg), "--spp", "1", "--no-denoise", "--out", str(out), "--no-progress"],
                   check=True, capture_output=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--depth-width", type=int, default=112, help="depth camera width (height: 3/4 of it)")
    ap.add_argument("--input-size", type=int, default=42, help="model input size (the tests' tiny model)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: steadier on a shared machine)")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)

    from trainer.cli import main as trainer
    from trainer.data.readers import open_reader
    from trainer.model.any2full import Any2Full

    tmp = Path(tempfile.mkdtemp(prefix="rosbag_bench_"))
    try:
        t0 = time.perf_counter()
        frames = bf.rendered_frames(render(tmp / "render", args.width, args.height),
                                    depth_size=(args.depth_width, args.depth_width * 3 // 4))
        jitter = (3.0,) * args.frames  # every frame pairs
        inputs = {"folder": None}
        bags = {"sqlite3": {}, "mcap": {"rgb": "compressed", "depth": "compressedDepth"}, "ros1": {}}
        for storage, opts in bags.items():
            path = tmp / ("in.bag" if storage == "ros1" else f"in_{storage}")
            info = bf.write_bag(path, storage, frames, jitter_ms=jitter, **opts)
            inputs[storage] = f"rosbag:{path}"
        inputs["folder"] = f"folder:{bf.write_equivalent_folder(tmp / 'captures', frames, info)}"
        torch.manual_seed(0)
        weights = tmp / "Any2Full_vitt.pth"
        torch.save(Any2Full("vitt", input_size=args.input_size).state_dict(), weights)
        print(f"set-up {time.perf_counter() - t0:.1f} s: {args.frames} frames, RGB {args.width}x{args.height}, "
              f"depth camera {args.depth_width}x{args.depth_width * 3 // 4}, vitt input {args.input_size}, "
              f"torch threads {torch.get_num_threads()}")

        runs = [(name, spec, False) for name, spec in inputs.items()]
        runs += [(name, spec, True) for name, spec in inputs.items() if name != "folder"]
        with contextlib.redirect_stdout(io.StringIO()):  # warm-up: torch's first calls are slow
            trainer(["predict", "--input", inputs["folder"], "--checkpoint", str(weights), "--input-size",
                     str(args.input_size), "--device", "cpu", "--out", str(tmp / "warm")])
        walls: dict[tuple, list[float]] = {}
        cpus: dict[tuple, list[float]] = {}
        reads: dict[str, list[float]] = {}
        for r in range(args.repeats):
            for name, spec, out_bag in runs:
                out = tmp / f"pred_{name}_{r}_{int(out_bag)}"
                argv = ["predict", "--input", spec, "--checkpoint", str(weights), "--input-size",
                        str(args.input_size), "--device", "cpu", "--out", str(out)]
                if out_bag:
                    argv += ["--out-bag", str(tmp / (f"out_{name}_{r}" + (".bag" if name == "ros1" else "")))]
                t, c = time.perf_counter(), time.process_time()
                with contextlib.redirect_stdout(io.StringIO()):
                    rc = trainer(argv)
                walls.setdefault((name, out_bag), []).append(time.perf_counter() - t)
                cpus.setdefault((name, out_bag), []).append(time.process_time() - c)
                assert rc == 0, f"{name}: trainer predict failed"
                if not out_bag:
                    t = time.perf_counter()
                    with contextlib.redirect_stdout(io.StringIO()):
                        ds = open_reader(spec.split(":", 1)[0], spec.split(":", 1)[1])
                        for i in range(len(ds)):
                            ds[i]
                    reads.setdefault(name, []).append(time.perf_counter() - t)

        med = {k: (statistics.median(walls[k]), statistics.median(cpus[k])) for k in walls}
        base_w, base_c = med[("folder", False)]
        print("\n| input | --out-bag | wall (s) | frames/s | CPU (s) | frames per CPU-s | vs folder (CPU) "
              "| reader alone (frames/s) |")
        print("|---|---|---:|---:|---:|---:|---:|---:|")
        for name, _, out_bag in runs:
            w, c = med[(name, out_bag)]
            rd = f"{args.frames / statistics.median(reads[name]):.0f}" if not out_bag else ""
            print(f"| {name} | {'yes' if out_bag else ''} | {w:.2f} | {args.frames / w:.2f} | {c:.2f} | "
                  f"{args.frames / c:.2f} | {base_c / c:.2f}x | {rd} |")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
