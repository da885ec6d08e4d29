"""Scoring a model on datasets under depth patterns: the loop `trainer eval` and training's
validation share, the paper's Table 1 metrics per pattern, and the per-package report's wiring.

For every sample and pattern the raw input is drawn with a generator seeded by (seed, sample id,
pattern) (`trainer.data.raw_input.eval_rng`), so two runs score identical inputs. Each pattern is
scored for the model (Any2Full: prompted relative disparity + its own least-squares alignment) and
for the "MDE + least squares" baseline (the same frozen DA-v2 without prompts, aligned globally in
disparity to the same raw input, `trainer.scoring.metrics.align_least_squares`). Metrics are AbsREL
and RMSE (metres) on all valid ground-truth pixels, averaged over samples, as in the paper's Table 1.
"""

from __future__ import annotations

import re
from collections import defaultdict

import numpy as np
import torch

from trainer.data.raw_input import RawInput, eval_rng
from trainer.run.runtime import to_model_inputs

LABELS = {
    "holes": "Hole",
    "range_20_80": "Range",
    "random_500": "Sparse-Random (500)",
    "sfm_orb": "Sparse-SfM",
    "raw_lidar_hdl64": "Sparse-LiDAR 64L",
    "raw_lidar_hdl64_16": "Sparse-LiDAR 16L",
    "raw_lidar_hdl64_4": "Sparse-LiDAR 4L",
    "raw_mixed_ds77c": "Mixed",
    "raw_tof_ds77c": "ToF DS77C",
    "raw_tof_kinect_nfov": "ToF Kinect NFOV",
    "raw_tof_femto": "ToF Femto",
    "raw_tof_o3r": "ToF O3R",
    "raw_tof_any": "ToF any",
    "raw_lidar_any": "Sparse-LiDAR any",
    "mixed_ds77c": "Mixed",
    "paper": "Train recipe",
    "native": "Native",
    "raw_native": "Native",
}
METHODS = {"model": "Any2Full", "completed": "Any2Full completed", "baseline": "MDE + LS"}
METHOD_NOTES = {"model": "the paper's output, one global least-squares fit",
                "completed": "the raw depth where the sensor returned, the model's shape in the holes "
                             "(trainer.model.completion, docs/completion.md)"}


_RANDOM_N = re.compile(r"^random\(\s*([0-9.]+\s*%?)\s*\)$")


def label(pattern: str, labels: dict[str, str] | None = None) -> str:
    """Table label of a pattern: the data's own labels first (a benchmark's "native"), then LABELS."""
    if labels and pattern in labels:
        return labels[pattern]
    key = pattern.split(":", 1)[1] if pattern.startswith("column:") else pattern
    if key in LABELS:
        return LABELS[key]
    m = _RANDOM_N.match(key)
    return f"Sparse-Random ({m.group(1).replace(' ', '')})" if m else pattern


def writable(a: np.ndarray) -> np.ndarray:
    """`a` itself when torch may share it (writable, C-contiguous), else a copy of its own."""
    return a if a.flags.writeable and a.flags.c_contiguous else np.array(a, order="C")


def sample_batch(s, raws: list[np.ndarray]) -> dict:
    """One sample scored under len(raws) raw inputs: a batch of that many rows, as `to_model_inputs` takes it.

    What is shared and what is copied: the schema-4 shard loader's maps (`s.depth`, `s.raw[...]`, the other
    map columns) are read-only zero-copy views of the cached Arrow row group (trainer.data.shards), so a
    tensor must not share them (torch warns, and a write through it would change the cache). The gt depth
    is copied here once per sample, where it is a read-only view (`writable`), and expanded to the rows
    without another copy; the raw inputs are copied by np.stack (a column pattern returns the view itself);
    the rgb is decoded per row (QOI / PNG / a reader's own array), writable, and shared as it is."""
    b = len(raws)
    return {"rgb": torch.from_numpy(writable(s.rgb))[None].expand(b, -1, -1, -1),
            "depth": torch.from_numpy(writable(s.depth))[None, None].expand(b, -1, -1, -1),
            "raw": torch.from_numpy(np.stack(raws))[:, None]}


@torch.no_grad()
def evaluate(model, datasets: list, patterns: list[str], device: torch.device, seed: int = 0,
             max_samples: int | None = None, baseline: bool = True, use_amp: bool = False,
             progress: bool = False, labels: dict[str, str] | None = None, packages=None,
             complete: bool = False) -> dict:
    """Score `model` (and the MDE + LS baseline) on every sample x pattern. Samples whose raw input has
    fewer than 2 valid points are skipped (no least-squares fit exists) and counted. packages: a
    `trainer.scoring.package_metrics.PackageReport` to fill for samples that describe their packages (its
    summary lands under "packages"), or None. complete: also score "completed", the model's depth completed
    around the raw input (`trainer.model.completion.complete_depth`, its defaults), beside "model" (the
    paper's global fit)."""
    from scenes.geometry import pixel_rays
    from trainer.scoring.metrics import METRIC_KEYS, align_least_squares, depth_metrics
    from trainer.scoring.package_metrics import inpaint_raw, package_masks, packages_of

    was_training = model.training
    model.eval()
    inputs = {p: RawInput(p) for p in patterns}
    per = {p: {"model": defaultdict(list), "completed": defaultdict(list), "baseline": defaultdict(list)}
           for p in patterns}
    skipped = dict.fromkeys(patterns, 0)
    unavailable = dict.fromkeys(patterns, 0)
    n_samples = 0
    gen = torch.Generator(device="cpu")
    total = sum(len(d) if max_samples is None else min(len(d), max_samples) for d in datasets)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="eval", unit="sample", dynamic_ncols=True)
    for ds in datasets:
        n = len(ds) if max_samples is None else min(len(ds), max_samples)
        for g in range(n):
            s = ds[g]
            n_samples += 1
            names, raws, no_raw = [], [], []
            for p, ri in inputs.items():
                if ri.column is not None and ri.column not in s.raw:
                    unavailable[p] += 1
                    continue
                raw = ri(s, eval_rng(seed, s.key, p))
                if np.count_nonzero(raw > 0) < 2:
                    skipped[p] += 1
                    no_raw.append(p)
                    continue
                names.append(p)
                raws.append(raw)
            if bar is not None:
                bar.update(1)
            if packages is not None and no_raw:
                packages.skip_sample(no_raw, s)  # its packages, counted as skipped under those patterns
            if not names:
                continue
            b = len(names)
            batch = sample_batch(s, raws)
            rgb, gt, raw_t = to_model_inputs(batch, device)
            gen.manual_seed(seed)
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp and device.type == "cuda"):
                out = model(rgb, raw_t, generator=gen)
                rel = model.forward_relative(rgb[:1]) if baseline else None
            m = depth_metrics(out["pred"].float(), gt, reduction="none")
            for i, p in enumerate(names):
                for k in METRIC_KEYS:
                    per[p]["model"][k].append(m[k][i])
            pred_np = out["pred"].float()[:, 0].cpu().numpy()
            comp_np = None
            if complete:
                from trainer.model.completion import complete_depth

                comp_np = np.stack([complete_depth(pred_np[i], raws[i], min_depth=model.min_depth,
                                                   max_depth=model.max_depth) for i in range(b)])
                mc = depth_metrics(torch.from_numpy(comp_np)[:, None].to(gt.device), gt, reduction="none")
                for i, p in enumerate(names):
                    for k in METRIC_KEYS:
                        per[p]["completed"][k].append(mc[k][i])
            base = None
            if baseline:
                base = align_least_squares(rel.float().expand(b, -1, -1, -1), raw_t, model.min_depth, model.max_depth)
                mb = depth_metrics(base, gt, reduction="none")
                for i, p in enumerate(names):
                    for k in METRIC_KEYS:
                        per[p]["baseline"][k].append(mb[k][i])
            pkgs = packages_of(s.scene) if packages is not None and s.scene is not None else None
            if packages is not None and s.scene is not None and pkgs is None:
                packages.unlabelled += 1
            if pkgs and s.instance is not None and s.normal is not None:
                packages.samples += 1
                rays = pixel_rays(s.K, s.width, s.height)
                masks = package_masks(s, pkgs)  # the sample's, shared by every pattern
                base_np = base[:, 0].cpu().numpy() if base is not None else None
                for i, p in enumerate(names):
                    preds = {"model": pred_np[i], "inpaint": inpaint_raw(raws[i])}
                    if comp_np is not None:
                        preds["completed"] = comp_np[i]
                    if base_np is not None:
                        preds["baseline"] = base_np[i]
                    packages.add(p, s, raws[i], preds, rays, pkgs, masks)
    if bar is not None:
        bar.close()
    if was_training:
        model.train()
    methods = ["model"] + (["completed"] if complete else []) + (["baseline"] if baseline else [])
    results = {}
    for p in patterns:
        r = {"label": label(p, labels), "n": len(per[p]["model"]["absrel"]), "skipped": skipped[p],
             "unavailable": unavailable[p]}
        for meth in methods:
            vals = per[p][meth]
            r[meth] = {k: _nanmean(vals[k]) for k in METRIC_KEYS}
        results[p] = r
    scored = [p for p in patterns if results[p]["n"] > 0]
    average = {meth: {k: _nanmean([results[p][meth][k] for p in scored]) for k in METRIC_KEYS} for meth in methods}
    res = {"patterns": patterns, "results": results, "average": average, "n_samples": n_samples, "seed": seed}
    if packages is not None:
        res["packages"] = packages.summary(patterns, methods + ["inpaint"],
                                           {p: results[p]["label"] for p in patterns})
    return res


def _nanmean(v) -> float:
    a = np.asarray([x for x in v if x is not None], np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def markdown_table(res: dict) -> str:
    """Paper-style table: methods as rows, (AbsREL, RMSE) per pattern and their average."""
    pats = [p for p in res["patterns"] if res["results"][p]["n"] > 0]
    methods = [m for m in METHODS if m in res["average"]]
    head = ["Method"] + [f"{res['results'][p]['label']} {k}" for p in pats for k in ("AbsREL", "RMSE")] \
        + ["Avg AbsREL", "Avg RMSE"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for meth in methods:
        cells = [METHODS[meth]]
        for p in pats:
            r = res["results"][p][meth]
            cells += [f"{r['absrel']:.4f}", f"{r['rmse']:.4f}"]
        a = res["average"][meth]
        cells += [f"**{a['absrel']:.4f}**", f"**{a['rmse']:.4f}**"]
        lines.append("| " + " | ".join(cells) + " |")
    notes = [f"{res['results'][p]['label']}: {res['results'][p]['skipped']} sample(s) without 2 valid points"
             for p in res["patterns"] if res["results"][p]["skipped"]]
    missing = [res["results"][p]["label"] for p in res["patterns"] if res["results"][p]["n"] == 0]
    if missing:
        notes.append("not available in this data: " + ", ".join(missing))
    if "completed" in methods:
        notes.append("; ".join(f"{METHODS[m]}: {METHOD_NOTES[m]}" for m in ("model", "completed")))
    return "\n".join(lines + ([""] + notes if notes else []))
