"""Where `trainer eval`'s time goes: the real scoring loop (`trainer.scoring.score.evaluate`) on N frames
of a shard folder, with every stage it calls timed in place (wall and process CPU seconds), and the
projection to the main job's 512 held-out frames.

    python bench/eval_speed.py --data /work/data/warehouse_black/shards --n 16            # default patterns
    python bench/eval_speed.py --data DIR --n 16 --patterns holes,raw_tof_ds77c --input-size 126
    python bench/eval_speed.py --data DIR --n 16 --checkpoint runs/tiny_cpu/model.safetensors

Stages: decoding a row (`ds[i]`), drawing each pattern's raw input (`RawInput.__call__`), the model's
forward (prompted, batched over the patterns) and the bare DA-v2 forward of the MDE + LS baseline, the
baseline's least-squares alignment, the image metrics, the OpenCV inpainting of each pattern's raw input
(`package_metrics.inpaint_raw`) and the per-package figures (`PackageReport.add`, masks included).
Without --checkpoint the model is a random "vitt" Any2Full at --input-size (default 126, the CPU recipe's):
the forward's cost depends on the size, not on the weights. Results: docs/eval_speed.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

WALL, CPU = defaultdict(float), defaultdict(float)
CALLS = defaultdict(int)


@contextmanager
def timed(stage: str):
    w, c = time.perf_counter(), time.process_time()
    try:
        yield
    finally:
        WALL[stage] += time.perf_counter() - w
        CPU[stage] += time.process_time() - c
        CALLS[stage] += 1


def wrap(owner, name: str, stage_of):
    """Replace owner.name by a timed call; stage_of(args) names the stage (e.g. per pattern)."""
    fn = getattr(owner, name)

    def timed_fn(*a, **k):
        with timed(stage_of(a, k)):
            return fn(*a, **k)

    setattr(owner, name, timed_fn)
    return fn


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a shard folder")
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--split", default="all")
    ap.add_argument("--patterns", default=None, help="default: trainer eval's on these shards")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--input-size", type=int, default=126)
    ap.add_argument("--frames", type=int, default=512, help="project to this many frames")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch threads (default: torch's own); 1 measures each stage's work without the "
                         "idle spinning of a second thread on a busy machine")
    ap.add_argument("--json", default=None, help="also write the table as JSON here")
    args = ap.parse_args(argv)

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)

    from trainer.data import raw_input
    from trainer.evaluation import protocol
    from trainer.evaluation.protocol import open_eval_data, split_patterns
    from trainer.scoring import metrics, package_metrics, score
    from trainer.scoring.package_metrics import PackageReport

    pats = split_patterns(args.patterns) if args.patterns else None
    ds, pats = open_eval_data(args.data, args.split, 0.0, pats)
    n = min(args.n, len(ds))
    if args.checkpoint:
        from trainer.run.resolve import load_model

        model, desc, _ = load_model(args.checkpoint, torch.device("cpu"), None)
    else:
        from trainer.model.any2full import Any2Full

        torch.manual_seed(0)
        model, desc = Any2Full("vitt", mode="fixed", input_size=args.input_size).eval(), \
            f"random vitt @ {args.input_size}"
    note_fn = getattr(protocol, "default_patterns_note", None)
    note = note_fn(ds, pats) if note_fn and not args.patterns else None

    class Timed:
        def __init__(self, d):
            self.d = d

        def __len__(self):
            return n

        def __getitem__(self, i):
            with timed("decode"):
                return self.d[i]

    wrap(raw_input.RawInput, "__call__", lambda a, k: f"pattern {a[0].spec}")
    wrap(model, "forward", lambda a, k: "model forward")
    wrap(model, "forward_relative", lambda a, k: "baseline forward")
    wrap(metrics, "align_least_squares", lambda a, k: "baseline align")
    wrap(metrics, "depth_metrics", lambda a, k: "image metrics")
    wrap(package_metrics, "inpaint_raw", lambda a, k: "inpaint")
    wrap(PackageReport, "add", lambda a, k: "package metrics")
    threads = torch.get_num_threads()
    w0, c0 = time.perf_counter(), time.process_time()
    with torch.no_grad():
        res = score.evaluate(model, [Timed(ds)], pats, torch.device("cpu"), packages=PackageReport())
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    WALL["other"], CPU["other"] = wall - sum(WALL.values()), cpu - sum(CPU.values())
    print(f"{desc}; {n} frames {ds[0].width}x{ds[0].height}; patterns {','.join(pats)}; torch threads {threads}")
    if note:
        print(note)
    print("\n| stage | wall s / frame | CPU s / frame | share of CPU |\n|---|---:|---:|---:|")
    for st in sorted(CPU, key=lambda s: -CPU[s]):
        print(f"| {st} | {WALL[st] / n:.3f} | {CPU[st] / n:.3f} | {CPU[st] / cpu:.0%} |")
    print(f"| **total** | **{wall / n:.3f}** | **{cpu / n:.3f}** | |")
    print(f"\nprojected {args.frames} frames: {wall / n * args.frames / 60:.1f} min wall here, "
          f"{cpu / n * args.frames / 60:.1f} min of CPU ({res['n_samples']} scored)")
    if args.json:
        Path(args.json).write_text(json.dumps({"frames": n, "patterns": pats, "wall_s": wall, "cpu_s": cpu,
                                               "stages": {s: {"wall_s": WALL[s], "cpu_s": CPU[s]} for s in CPU}},
                                              indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
