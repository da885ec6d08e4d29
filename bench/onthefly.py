"""How close a sensor run on the fly from a shard's stored G-buffer comes to the column baked at render
time, and what it costs. Prints one table.

At training time a preset that is not baked runs on `trainer.data.raw_input.sample_frame`: camera 0's
depth, normals, NIR, roughness / metallic and rig, with `scenes.gbuffer_raycast.GBufferRayCaster`
standing in for the scene (a ToF with its own pose or grid sees only what camera 0 saw). The baked
column was measured at render time with the scene's full geometry. Per preset with a baked column,
over the frames of the dataset: the IoU of the two valid masks, the median |on the fly - baked| over
pixels valid in both (mm), the share of baked-valid pixels the on-the-fly run also returns, and the
on-the-fly CPU time per frame (one thread; the noise draw uses the row's own seed, and presets with
`noise_draws: pixel` draw each ToF pixel's noise from its position, so only the geometry differs, not the
noise; with "compact" draws one more edge pixel shifts every later draw, and the two runs' noise is
independent).

    python bench/onthefly.py DATASET [--presets tof_ds77c,mixed_ds77c,tof_any] [--n 12]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", help="a rendered dataset folder (its shards/) or a shard folder")
    ap.add_argument("--presets", default=None, help="presets to compare (default: every baked ToF / Mixed column)")
    ap.add_argument("--n", type=int, default=12, help="frames")
    a = ap.parse_args()
    import cv2

    from datagen import seeding
    from trainer.data.malloc import keep_freed_memory
    from trainer.data.raw_input import RawInput, sample_seed_index
    from trainer.data.shards import OPTIONAL_COLUMNS, ShardDataset

    cv2.setNumThreads(1)
    keep_freed_memory()
    path = Path(a.dataset)
    shards = path / "shards" if (path / "shards").is_dir() else path
    probe = ShardDataset(shards, split="all", labels=False)
    baked = sorted(c[4:] for c in probe.available_raw or [] if c.startswith("raw_tof") or c.startswith("raw_mixed"))
    presets = a.presets.split(",") if a.presets else baked
    n = min(a.n, len(probe))
    labels = [c for c in OPTIONAL_COLUMNS if c in probe.optional_columns and c != "scene_json"]
    rows = []
    for preset in presets:
        ds = ShardDataset(shards, split="all", raw_columns=[f"raw_{preset}"], labels=labels)
        ri = RawInput(preset)
        ious, meds, kept, secs = [], [], [], []
        for g in range(n):
            s = ds[g]
            ref = s.raw.pop(f"raw_{preset}")  # hidden from the raw input: it must run on the fly
            seed, index = sample_seed_index(s.key)
            rng = seeding.derive(seed, index).sensor_rng(preset)  # the render's own noise stream
            c = time.process_time()
            otf = ri(s, rng)
            secs.append(time.process_time() - c)
            a_, b_ = ref > 0, otf > 0
            union = np.count_nonzero(a_ | b_)
            ious.append(np.count_nonzero(a_ & b_) / union if union else 1.0)
            both = a_ & b_
            meds.append(float(np.median(np.abs(otf[both] - ref[both]))) * 1000 if both.any() else float("nan"))
            kept.append(np.count_nonzero(both) / max(1, np.count_nonzero(a_)))
        rows.append((preset, np.mean(ious), np.nanmedian(meds), np.mean(kept), 1000 * np.median(secs)))
    h, w = probe[0].height, probe[0].width
    print(f"\n## On the fly vs baked, {n} frames of {shards} ({w}x{h}), one thread\n")
    print("| preset | valid-mask IoU | median abs diff, mm (valid in both) | baked-valid also valid | "
          "CPU ms / frame |")
    print("|---|---:|---:|---:|---:|")
    for preset, iou, med, k, ms in rows:
        print(f"| {preset} | {iou:.3f} | {med:.1f} | {k:.1%} | {ms:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
