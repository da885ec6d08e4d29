"""Completion candidates side by side (issue 32 sec. 1, docs/completion.md): per method, the CPU time per frame
on one core beyond the model's forward, image-wide AbsREL, and the per-package figures (hole median error,
top-face tilt and offset, grasp-ready) for black and other packages, on one run's frames.

    python bench/completion.py --data data/warehouse_black/shards --checkpoint runs/tiny_cpu [--split val]
    python bench/completion.py --synthetic            # timing only, a 640x480 frame with 30 % holes

Every method completes the same model output (the model's forward once per frame, the paper's global fit,
`Any2Full.forward`'s "pred") under the same raw input (`--column`, default the baked raw_tof_ds77c). Times are
process CPU time (time.process_time) with OpenCV on one thread, so other jobs on the machine inflate them less
than wall time; the model's forward is not counted.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository before bench/ (bench/datagen.py)

# (row label, method, keep rule): "default" is `DEFAULT_RULE`, "plain" the rule without the model test
# (`KeepRule()`), None keeps every return, a dict the model test's settings.
ROWS = [
    ("global (paper)", "global", "default"),
    ("poisson_edge, default rule: the default", "poisson_edge", "default"),
    ("poisson_edge, plain rule (no model test)", "poisson_edge", "plain"),
    ("poisson_edge, keep all returns", "poisson_edge", None),
    ("poisson (uniform weights), default rule", "poisson", "default"),
    ("poisson, model test 1.5 % far", "poisson", dict(model_rel=0.015, model_side="far")),
    ("poisson, model test 3 % both", "poisson", dict(model_rel=0.03, model_side="both")),
    ("poisson_depth (metres offset)", "poisson_depth", "default"),
    ("local_ls (scale+shift per hole)", "local_ls", "default"),
]


def rule(keep):
    from trainer.model.keep_rule import DEFAULT_RULE, KeepRule

    if keep is None:
        return None
    if keep == "default":
        return DEFAULT_RULE
    return KeepRule() if keep == "plain" else KeepRule(**keep)


def _cpu_ms(fn, *a, repeats: int = 1, **k):
    t0 = time.process_time()
    for _ in range(repeats):
        out = fn(*a, **k)
    return out, (time.process_time() - t0) / repeats * 1000.0


def synthetic(repeats: int) -> None:
    from trainer.model.completion import complete_depth

    rng = np.random.default_rng(0)
    h, w = 480, 640
    y, x = np.mgrid[:h, :w]
    gt = (2.0 - 0.0003 * y).astype(np.float32)
    hole = np.zeros((h, w), bool)
    for _ in range(14):  # package-sized black tops
        y0, x0 = rng.integers(0, h - 100), rng.integers(0, w - 120)
        gt[y0:y0 + 90, x0:x0 + 110] -= 0.3
        hole[y0 + 5:y0 + 85, x0 + 5:x0 + 105] = True
    hole |= rng.random((h, w)) < 0.03
    raw = np.where(hole, 0, gt + rng.normal(0, 0.002, (h, w))).astype(np.float32)
    model = (1.04 * gt + 0.03).astype(np.float32)
    print(f"synthetic 640x480, {hole.mean():.1%} holes, CPU ms per frame (mean of {repeats}):")
    for name, meth, keep in ROWS:
        complete_depth(model, raw, meth, keep=rule(keep))  # warm-up: the first call's allocations and imports
        _, ms = _cpu_ms(complete_depth, model, raw, meth, keep=rule(keep), repeats=repeats)
        print(f"  {name:42s} {ms:7.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data/warehouse_black/shards")
    ap.add_argument("--checkpoint", default=None, help="a run, checkpoint folder or weights (default: newest run)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--val-fraction", type=float, default=None, help="default: the run's config")
    ap.add_argument("--column", default="raw_tof_ds77c")
    ap.add_argument("--max-samples", type=int, default=None)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)  # one core, as the target says
    if args.synthetic:
        synthetic(args.repeats)
        return 0
    import torch

    from bench.eval_frames import eval_frames
    from scenes.geometry import pixel_rays
    from trainer.model.completion import DEFAULT_RULE, complete_depth, keep_mask
    from trainer.run.resolve import load_model
    from trainer.run.runtime import to_model_inputs
    from trainer.scoring.package_metrics import PackageReport, inpaint_raw, package_masks, packages_of
    from trainer.scoring.score import sample_batch

    model, desc, (_, rc) = load_model(args.checkpoint, torch.device("cpu"), None)
    vf = args.val_fraction
    if vf is None:
        vf = float(((rc.get("data") or {}) if isinstance(rc.get("data"), dict) else {}).get("val_fraction") or 0.1)
    pattern = f"column:{args.column}"
    n, frames = eval_frames(args.data, args.split, vf, pattern, args.max_samples)
    report = PackageReport()
    ms = {r[0]: [] for r in ROWS + [("raw + inpaint", None, None)]}
    absrel = {r[0]: [] for r in ROWS + [("raw + inpaint", None, None)]}
    dropped, returns = 0, 0
    print(f"{desc} on {args.data} ({args.split}, {n} frames), raw input {args.column}", flush=True)
    for g, s, raw in frames:
        x, _, raw_t = to_model_inputs(sample_batch(s, [raw]), torch.device("cpu"))
        with torch.no_grad():
            pred = model(x, raw_t, generator=torch.Generator().manual_seed(0))
        pred = pred["pred"][0, 0].float().numpy()
        preds = {}
        for name, meth, keep in ROWS:
            out, t = _cpu_ms(complete_depth, pred, raw, meth, keep=rule(keep),
                             min_depth=model.min_depth, max_depth=model.max_depth)
            preds[name] = out
            ms[name].append(t)
        preds["raw + inpaint"], t = _cpu_ms(inpaint_raw, raw)
        ms["raw + inpaint"].append(t)
        kept = keep_mask(raw, DEFAULT_RULE, np.clip(pred, model.min_depth, model.max_depth))
        dropped += int((raw > 0).sum() - kept.sum())
        returns += int((raw > 0).sum())
        gt = s.depth
        v = gt > 0
        for name, p in preds.items():
            absrel[name].append(float(np.mean(np.abs(p[v] - gt[v]) / gt[v])))
        pkgs = packages_of(s.scene)
        if pkgs and s.instance is not None and s.normal is not None:
            report.add(pattern, s, raw, preds, pixel_rays(s.K, s.width, s.height), pkgs, package_masks(s, pkgs))
        print(f"  frame {g + 1}/{n}", end="\r", flush=True)
    names = [r[0] for r in ROWS] + ["raw + inpaint"]
    summ = report.summary([pattern], names, {pattern: args.column})["patterns"].get(pattern)
    print(f"\n{returns} returns, {dropped} ({dropped / max(returns, 1):.2%}) dropped by the keep rule")
    cols = ["hole_median_abs_mm", "median_abs_mm", "top_normal_deg", "top_offset_mm", "grasp_ready"]
    head = ["method", "CPU ms/frame", "AbsREL"] + [f"{c} {k}" for c in ("black", "other") for k in
                                                    ("hole med mm", "med mm", "tilt °", "offset mm", "grasp-ready")]
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|")
    for name in names:
        cells = [name, f"{np.mean(ms[name]):.1f}", f"{np.mean(absrel[name]):.4f}"]
        for c in ("black", "other"):
            row = (summ or {}).get("classes", {}).get(c)
            if row is None:
                cells += ["–"] * len(cols)
                continue
            f = row["methods"][name]
            cells += [f"{f[k]:.1%}" if k == "grasp_ready" else (f"{f[k]:.2f}" if k == "top_normal_deg" else
                                                               f"{f[k]:.1f}") for k in cols]
        print("| " + " | ".join(cells) + " |")
    if summ:
        print(f"packages: black {summ['classes'].get('black', {}).get('n', 0)}, "
              f"other {summ['classes'].get('other', {}).get('n', 0)}; coverage black "
              f"{summ['classes'].get('black', {}).get('coverage', float('nan')):.1%}, other "
              f"{summ['classes'].get('other', {}).get('coverage', float('nan')):.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
