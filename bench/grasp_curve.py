"""Grasp-ready against training steps and against input size (issue 32: what holds black packages back).

    python bench/grasp_curve.py --checkpoints ckpts/step_00000400 ckpts/step_00000800 ... [--max-samples 128]
    python bench/grasp_curve.py --ceiling 126,224,308,392,518 [--max-samples 128]
    python bench/grasp_curve.py --raw-error

On one run's held-out frames (`--data`, default the newest run's datagen data; `--split val`) under one raw
input (`--pattern`, default the baked raw_tof_ds77c column), black and other packages' figures, aggregated as
`trainer eval` does (`trainer.scoring.package_metrics.PackageReport`):

- `--checkpoints`: per checkpoint folder, the model with the paper's global alignment and the model with
  completion (`complete_depth`, default keep rule), beside raw + inpaint. The steps curve.
- `--raw-error`: how far the camera's kept returns on the top faces are from the ground truth, by distance
  to the top face's outline (pixels): what completion keeps where it keeps the measurement.
- `--ceiling`: what a model at input size S could reach at best: the ground truth area-averaged to S pixels on
  the short side and bilinearly upsampled back (a model exact at its own resolution), alone and completed with
  the plain keep rule (`KeepRule()`, no model test), with the default rule and with the model-agreement test
  at `--rule-rel` / `--rule-side` / `--rule-noise` / `--rule-near-hole`. No model runs; the input-size curve.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository before bench/


def ground_truth_at(gt: np.ndarray, size: int) -> np.ndarray:
    """`gt` (H, W) metres seen at `size` pixels on the short side and brought back to (H, W): area average
    down, bilinear up; invalid pixels (0) take the frame's median first."""
    import cv2

    h, w = gt.shape
    valid = gt > 0
    filled = np.where(valid, gt, np.median(gt[valid]) if valid.any() else 1.0).astype(np.float32)
    s = size / min(h, w)
    small = cv2.resize(filled, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def frames(data: str, split: str, val_fraction: float, pattern: str, limit: int | None):
    """(sample, raw) of the split's labelled frames (a scene and an instance map) with at least 2 raw points,
    as eval draws the raw input."""
    from bench.eval_frames import eval_frames

    for _, s, raw in eval_frames(data, split, val_fraction, pattern, limit)[1]:
        if s.scene is not None and s.instance is not None:
            yield s, raw


def score(data, split, vf, pattern, limit, predict) -> dict:
    """The package summary of `predict(sample, raw) -> {method: (H, W) prediction}` over the frames."""
    from scenes.geometry import pixel_rays
    from trainer.scoring.package_metrics import PackageReport, package_masks, packages_of

    report, methods = PackageReport(), None
    for s, raw in frames(data, split, vf, pattern, limit):
        preds = predict(s, raw)
        methods = methods or list(preds)
        pkgs = packages_of(s.scene)
        if pkgs:
            report.add(pattern, s, raw, preds, pixel_rays(s.K, s.width, s.height), pkgs, package_masks(s, pkgs))
    if methods is None:
        raise SystemExit(f"grasp_curve: no labelled frame with raw input in {data} ({split})")
    return report.summary([pattern], methods, {})["patterns"][pattern]["classes"]


RING_BINS = ((0.0, 1.5, "outline (d <= 1)"), (1.5, 3.5, "d 2-3"), (3.5, 6.5, "d 4-6"), (6.5, np.inf, "d > 6"))


def raw_error(data, split, vf, pattern, limit) -> None:
    """Per class and distance bin: the kept returns on top faces, the percentiles of |raw - gt| and the mean
    of raw - gt (mm; > 0: the return reads farther than the surface)."""
    import cv2

    from trainer.model.keep_rule import keep_mask
    from trainer.scoring.package_metrics import package_masks, packages_of, top_face

    err = {(c, b[2]): [] for c in ("black", "other") for b in RING_BINS}
    for s, raw in frames(data, split, vf, pattern, limit):
        pkgs = packages_of(s.scene)
        if not pkgs:
            continue
        kept = keep_mask(raw)
        for pkg, pixels in zip(pkgs, package_masks(s, pkgs), strict=True):
            top = top_face(pixels & (s.depth > 0), s.normal)
            d = cv2.distanceTransform(top.astype(np.uint8), cv2.DIST_L2, 3)
            for lo, hi, name in RING_BINS:
                sel = top & kept & (d > lo) & (d <= hi)
                err[(pkg.cls, name)].append((raw[sel] - s.depth[sel]) * 1000.0)
    print(f"Kept returns on top faces against the ground truth, {pattern}, by distance d (px) to the outline")
    print("| class | where | returns | median abs mm | p90 abs mm | p99 abs mm | mean mm |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for (cls, name), parts in err.items():
        e = np.concatenate(parts) if parts else np.zeros(0)
        if e.size == 0:
            continue
        q = np.percentile(np.abs(e), (50, 90, 99))
        print(f"| {cls} | {name} | {e.size} | {q[0]:.1f} | {q[1]:.1f} | {q[2]:.1f} | {e.mean():+.1f} |")


def row(label: str, classes: dict, method: str) -> str:
    cells = [label]
    for cls in ("black", "other"):
        f = (classes.get(cls) or {}).get("methods", {}).get(method)
        cells += ["–"] * 4 if not f else [f"{f['hole_median_abs_mm']:.1f}", f"{f['top_normal_deg']:.1f}",
                                          f"{f['top_offset_mm']:.1f}", f"{f['grasp_ready']:.1%}"]
    return "| " + " | ".join(cells) + " |"


HEAD = ("| {} | black hole median mm | black tilt ° | black offset mm | black grasp-ready | other hole median mm "
        "| other tilt ° | other offset mm | other grasp-ready |\n|---|" + "---:|" * 8)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoints", nargs="*", default=[], help="checkpoint folders (or runs / weights files)")
    ap.add_argument("--ceiling", default=None, help="comma-separated input sizes for the ground-truth ceiling")
    ap.add_argument("--data", default="data/warehouse_black/shards")
    ap.add_argument("--split", default="val")
    ap.add_argument("--val-fraction", type=float, default=0.1)
    ap.add_argument("--pattern", default="column:raw_tof_ds77c")
    ap.add_argument("--max-samples", type=int, default=128)
    ap.add_argument("--raw-error", action="store_true",
                    help="the raw returns' error on top faces by distance to the edge")
    ap.add_argument("--rule-rel", type=float, default=0.015, help="--ceiling: the model-agreement test's model_rel")
    ap.add_argument("--rule-side", default="far", choices=("far", "both"))
    ap.add_argument("--rule-noise", type=float, default=None, help="--ceiling: the test's noise_rel (default off)")
    ap.add_argument("--rule-near-hole", type=int, default=1,
                    help="--ceiling: the test's model_near_hole, pixels (0: test every return)")
    args = ap.parse_args()
    import cv2

    from trainer.model.completion import complete_depth
    from trainer.model.keep_rule import DEFAULT_RULE, KeepRule
    from trainer.scoring.package_metrics import inpaint_raw

    cv2.setNumThreads(1)
    common = (args.data, args.split, args.val_fraction, args.pattern, args.max_samples)
    if args.raw_error:
        raw_error(*common)
    if args.ceiling:
        agree = KeepRule(model_rel=args.rule_rel, model_side=args.rule_side, noise_rel=args.rule_noise,
                         model_near_hole=args.rule_near_hole or None)
        print(f"Ceiling: the ground truth at input size S, {args.max_samples} frames at most, {args.pattern}")
        print(HEAD.format("S, method"))
        for size in (int(v) for v in args.ceiling.split(",")):
            def pred(s, raw, size=size):
                m = ground_truth_at(s.depth, size)
                return {"alone": m, "plain": complete_depth(m, raw, keep=KeepRule()),
                        "completed": complete_depth(m, raw, keep=DEFAULT_RULE),
                        "agree": complete_depth(m, raw, keep=agree)}
            t0 = time.time()
            cl = score(*common, pred)
            print(row(f"{size}, alone", cl, "alone"))
            print(row(f"{size}, completed (plain rule)", cl, "plain"))
            print(row(f"{size}, completed (default rule)", cl, "completed"))
            noise = "" if args.rule_noise is None else f" noise_rel {args.rule_noise:g}"
            where = f"within {agree.model_near_hole} px of a hole" if agree.model_near_hole else "every return"
            print(row(f"{size}, completed (model_rel {args.rule_rel:g} {args.rule_side}{noise}, {where})", cl,
                      "agree"))
            print(f"<!-- {time.time() - t0:.0f} s -->", flush=True)
    if args.checkpoints:
        import torch

        from trainer.run.resolve import load_model
        from trainer.run.runtime import to_model_inputs
        from trainer.scoring.score import sample_batch

        print(f"Steps: {args.max_samples} frames at most, {args.pattern}")
        print(HEAD.format("checkpoint, method"))
        inpaint_done = False
        for ck in args.checkpoints:
            model, desc, _ = load_model(ck, torch.device("cpu"), None)

            def pred(s, raw, model=model, with_inpaint=not inpaint_done):
                x, _, raw_t = to_model_inputs(sample_batch(s, [raw]), torch.device("cpu"))
                with torch.no_grad():
                    out = model(x, raw_t, generator=torch.Generator().manual_seed(0))["pred"][0, 0].float().numpy()
                preds = {"global": out, "completed": complete_depth(out, raw, min_depth=model.min_depth,
                                                                    max_depth=model.max_depth)}
                if with_inpaint:
                    preds["inpaint"] = inpaint_raw(raw)
                return preds
            cl = score(*common, pred)
            name = Path(ck).name
            if not inpaint_done:
                print(row("raw + inpaint", cl, "inpaint"))
                inpaint_done = True
            print(row(f"{name}, global", cl, "global"))
            print(row(f"{name}, completed", cl, "completed"), flush=True)
    if not (args.ceiling or args.checkpoints or args.raw_error):
        ap.error("give --checkpoints, --ceiling or --raw-error")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
