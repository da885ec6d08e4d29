"""`trainer eval`: the paper's depth-pattern protocols on shards, a Hypersim tree, a real benchmark or captures.

    trainer eval --checkpoint PATH --data [KIND:]PATH [--patterns LIST] [--out DIR] [--split all|train|val|test]
    trainer eval        # the newest run under runs/ on its own held-out split; writes <run>/eval/eval.{json,md}

`--data` is a shard folder or Hypersim tree (detected), or `KIND:PATH` with a reader of
`trainer.data.readers` (kitti_dc, nyu, ibims, void, diode, eth3d, vkitti2, tartanair, folder, rosbag; see
docs/benchmarks.md). On a benchmark the default patterns are its columns of the paper's Table 1
(Hole, Range and its sparse protocol: Random N, LiDAR 64/16/4 L, SfM, or "native", the benchmark's own
sparse input), and the default split is the benchmark's evaluation set.

For every sample and pattern the raw input is drawn with a generator seeded by (seed, sample id,
pattern) (`trainer.data.raw_input.eval_rng`), so two runs evaluate identical inputs. Each pattern is
scored for the model (Any2Full: prompted relative disparity + its own least-squares alignment) and
for the "MDE + least squares" baseline (the same frozen DA-v2 without prompts, aligned globally in
disparity to the same raw input, `trainer.metrics.align_least_squares`). Metrics are AbsREL and RMSE
(metres) on all valid ground-truth pixels, averaged over samples, as in the paper's Table 1; the
table is printed as Markdown and written with every metric as JSON.

On shards whose rows describe their scene (warehouse packages), a second table scores each package
(`trainer.package_metrics`): coverage, median error, deltas, the top face's tilt and offset, and the
share that is grasp-ready, per class (black / other) and per material, for the model, the MDE + LS
baseline and the raw input filled by OpenCV's inpainting. Captures without ground truth are scored
with `--holdout FRACTION` (`trainer.holdout`): part of the sensor's own depth is hidden and scored.

Patterns (comma-separated; parentheses may hold commas): sensors presets applied on the fly
("holes", "range_20_80", "random_500", "sfm_orb", ...), baked shard columns ("raw_lidar_hdl64",
"column:raw_mixed_ds77c") or sensors grammar strings. Default: Hole, Range, Sparse-Random (500),
Sparse-SfM plus every raw_* column the shards carry (Sparse-LiDAR 64/16/4 L, Mixed, ToF, ...).
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from scenes.atomic import atomic_write_text
from trainer.config import ConfigError
from trainer.data.errors import DataError
from trainer.data.raw_input import RawInput, eval_rng
from trainer.errors import CLIError
from trainer.runtime import to_model_inputs
from trainer.train_state import ResumeError

IMAGE_SPACE_PATTERNS = ["holes", "range_20_80", "random_500", "sfm_orb"]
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
METHODS = {"model": "Any2Full", "baseline": "MDE + LS"}


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a checkpoint under the paper's depth patterns")
    p.add_argument("--checkpoint", default=None,
                   help="a fit run folder, one of its checkpoint folders, or a model weights file "
                        "(default: the newest run under runs/)")
    p.add_argument("--data", default=None,
                   help="a shard folder/file, a Hypersim-layout tree, or KIND:PATH (kitti_dc, nyu, ibims, void, "
                        "diode, eth3d, vkitti2, tartanair, folder, rosbag) (default: the run's held-out split)")
    p.add_argument("--patterns", default=None, help="comma-separated patterns (default: the paper's set)")
    p.add_argument("--out", default=None, help="folder for eval.json and eval.md")
    p.add_argument("--split", default=None, choices=["all", "train", "val", "test"],
                   help="default: the benchmark's evaluation set for KIND:PATH, else all")
    p.add_argument("--val-fraction", type=float, default=None,
                   help="held-out fraction for --split train/val on shards (default: the run's config)")
    p.add_argument("--max-samples", type=int, default=None)
    p.add_argument("--seed", type=int, default=0, help="seed of the per-sample raw-input patterns")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--input-size", type=int, default=None,
                   help="model input size for weights files (default: the file's metadata, else 518)")
    p.add_argument("--no-baseline", action="store_true")
    p.add_argument("--holdout", type=float, default=None, metavar="FRACTION",
                   help="captures without gt/: hide this fraction of each frame's raw returns in blocks, complete "
                        "from the rest and score on the hidden pixels (native input only)")
    p.add_argument("--no-packages", action="store_true", help="skip the per-package report on warehouse shards")
    p.add_argument("--grasp-normal-deg", type=float, default=5.0,
                   help="grasp-ready: largest top-face normal error in degrees (default 5)")
    p.add_argument("--grasp-offset-mm", type=float, default=5.0,
                   help="grasp-ready: largest top-face centroid error in mm (default 5)")


def split_patterns(text: str) -> list[str]:
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        depth += ch == "("
        depth -= ch == ")"
        cur += ch
    out.append(cur.strip())
    return [p for p in out if p]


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


def open_eval_data(path: str | Path, split: str | None, val_fraction: float, patterns: list[str] | None,
                   holdout: float | None = None, seed: int = 0, packages: bool = True):
    """(dataset, patterns): a ShardDataset, HypersimDataset or dataset reader, and the pattern list
    (defaults resolved). split None: the benchmark's evaluation set, or "all". holdout: score a reader
    without ground truth on a hidden fraction of its own raw depth (`trainer.holdout`). packages: also
    read what the per-package report needs from shards (labels, normals, scene_json)."""
    from trainer.data.build import check_reader_columns, configure_shards
    from trainer.data.hypersim import HypersimDataset
    from trainer.data.readers import READERS, open_reader, split_source
    from trainer.data.shards import OPTIONAL_COLUMNS, ShardDataset

    kind, path = split_source(str(path))
    if kind in READERS:
        ds = open_reader(kind, path, split, val_fraction)
        if holdout is not None:
            from trainer.holdout import HoldoutDataset

            if "raw_native" not in ds.available_raw:
                raise DataError(f"{path}: --holdout scores the sensor's own depth, and this {kind} data has none")
            if patterns and patterns != ["native"]:
                raise DataError(f"{path}: --holdout takes only the native input (the other patterns are drawn "
                                f"from ground truth), got --patterns {','.join(patterns)}")
            try:
                return HoldoutDataset(ds, holdout, seed), ["native"]
            except ValueError as e:
                raise DataError(f"{path}: {e}") from None
        if not getattr(ds, "has_gt", True):  # the reader knows whether its frames carry ground truth
            raise DataError(f"{path}: no ground truth ({getattr(ds, 'missing_gt', 'no gt/ folder')}), so there is "
                            "nothing to score: use "
                            f"--holdout 0.2 to score on hidden raw pixels, or trainer predict --input "
                            f"{kind}:{path} to complete the frames")
        pats = patterns or ds.default_patterns()
        check_reader_columns(ds, path, kind, [RawInput(x) for x in pats])
        return ds, pats
    if holdout is not None:
        raise DataError(f"{path}: --holdout is for captures without ground truth (KIND:PATH readers such as "
                        "folder:); shards and Hypersim trees have dense ground truth")
    split = split or "all"
    p = Path(path)
    is_hypersim = kind == "hypersim" or (kind is None and p.is_dir()
                                         and any(c.is_dir() and c.name.startswith("ai_") for c in p.iterdir()))
    if is_hypersim:
        ds = HypersimDataset(p, split=split, val_fraction=val_fraction)
        pats = patterns or list(IMAGE_SPACE_PATTERNS)
        return ds, pats
    if split == "test":
        raise DataError(f"{path}: shards have no test partition; use --split all (a dedicated test render) or val")
    ds = ShardDataset(p, split=split, val_fraction=val_fraction)
    pats = patterns or (list(IMAGE_SPACE_PATTERNS) + sorted(ds.available_raw or []))
    ds = configure_shards(ds, str(path), [RawInput(x) for x in pats])
    if packages and "scene_json" in ds.optional_columns:
        ds.keep_labels({c for c in ds.columns if c in OPTIONAL_COLUMNS} | {"instance", "normal", "scene_json"})
    return ds, pats


@torch.no_grad()
def evaluate(model, datasets: list, patterns: list[str], device: torch.device, seed: int = 0,
             max_samples: int | None = None, baseline: bool = True, use_amp: bool = False,
             progress: bool = False, labels: dict[str, str] | None = None, packages=None) -> dict:
    """Score `model` (and the MDE + LS baseline) on every sample x pattern. Samples whose raw input has
    fewer than 2 valid points are skipped (no least-squares fit exists) and counted. packages: a
    `trainer.package_metrics.PackageReport` to fill for samples that describe their packages (its
    summary lands under "packages"), or None."""
    from scenes.geometry import pixel_rays
    from trainer.metrics import METRIC_KEYS, align_least_squares, depth_metrics
    from trainer.package_metrics import inpaint_raw, package_masks, packages_of

    was_training = model.training
    model.eval()
    inputs = {p: RawInput(p) for p in patterns}
    per = {p: {"model": defaultdict(list), "baseline": defaultdict(list)} for p in patterns}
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
            names, raws = [], []
            for p, ri in inputs.items():
                if ri.column is not None and ri.column not in s.raw:
                    unavailable[p] += 1
                    continue
                raw = ri(s, eval_rng(seed, s.key, p))
                if np.count_nonzero(raw > 0) < 2:
                    skipped[p] += 1
                    continue
                names.append(p)
                raws.append(raw)
            if bar is not None:
                bar.update(1)
            if not names:
                continue
            b = len(names)
            batch = {"rgb": torch.from_numpy(np.ascontiguousarray(s.rgb))[None].expand(b, -1, -1, -1),
                     "depth": torch.from_numpy(s.depth)[None, None].expand(b, -1, -1, -1),
                     "raw": torch.from_numpy(np.stack(raws))[:, None]}
            rgb, gt, raw_t = to_model_inputs(batch, device)
            gen.manual_seed(seed)
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp and device.type == "cuda"):
                out = model(rgb, raw_t, generator=gen)
                rel = model.forward_relative(rgb[:1]) if baseline else None
            m = depth_metrics(out["pred"].float(), gt, reduction="none")
            for i, p in enumerate(names):
                for k in METRIC_KEYS:
                    per[p]["model"][k].append(m[k][i])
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
                pred_np = out["pred"].float()[:, 0].cpu().numpy()
                base_np = base[:, 0].cpu().numpy() if base is not None else None
                for i, p in enumerate(names):
                    preds = {"model": pred_np[i], "inpaint": inpaint_raw(raws[i])}
                    if base_np is not None:
                        preds["baseline"] = base_np[i]
                    packages.add(p, s, raws[i], preds, rays, pkgs, masks)
    if bar is not None:
        bar.close()
    if was_training:
        model.train()
    methods = ["model"] + (["baseline"] if baseline else [])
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
        res["packages"] = packages.summary(patterns, ["model"] + (["baseline"] if baseline else []) + ["inpaint"],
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
    return "\n".join(lines + ([""] + notes if notes else []))


def run(args) -> int:
    from trainer.resolve import CheckpointNotFound, load_model
    from trainer.runtime import Dist

    try:
        device = Dist(args.device).device
        model, desc, (run_dir, rc) = load_model(args.checkpoint, device, args.input_size)
        if args.checkpoint is None:
            print(f"trainer eval: no --checkpoint given: the newest run, {desc}", flush=True)
        val_fraction = args.val_fraction
        if val_fraction is None:
            frac = (rc.get("data") or {}).get("val_fraction") if isinstance(rc.get("data"), dict) else None
            val_fraction = float(frac) if isinstance(frac, int | float) else 0.0
        split, datas = args.split, [args.data] if args.data else []
        if not datas:
            srcs = (rc.get("data") or {}).get("sources") or []
            datas = [s["path"] for s in srcs if isinstance(s, dict) and s.get("kind", "shards") == "shards"]
            if not datas:
                raise DataError("no --data given and the checkpoint has no training run (config.yaml) whose "
                                "shard sources could be evaluated; pass --data DIR")
            split = "val" if args.split in (None, "all") else args.split
            print(f"trainer eval: no --data given: the run's held-out split ({split}, fraction {val_fraction:g}) "
                  f"of {', '.join(datas)}", flush=True)
        pats = split_patterns(args.patterns) if args.patterns else None
        sets = []
        for d in datas:
            ds, pats = open_eval_data(d, split, val_fraction, pats, holdout=args.holdout, seed=args.seed,
                                      packages=not args.no_packages)
            if len(ds) == 0:
                raise DataError(f"{d}: no samples in split {getattr(ds, 'split', None) or split or 'all'!r}")
            sets.append(ds)
        # a benchmark's own split and pattern labels (trainer.data.readers); shards / Hypersim: as asked
        split = getattr(sets[0], "split", None) or split or "all"
        builtin = {"ShardDataset": "shards", "HypersimDataset": "hypersim"}
        kind = getattr(sets[0], "kind", "") or builtin.get(type(sets[0]).__name__, "")
        report = None
        if not args.no_packages and any(type(s).__name__ == "ShardDataset" for s in sets):
            from trainer.package_metrics import PackageReport, Thresholds

            report = PackageReport(Thresholds(args.grasp_normal_deg, args.grasp_offset_mm))
        res = evaluate(model, sets, pats, device, seed=args.seed, max_samples=args.max_samples,
                       baseline=not args.no_baseline, progress=True, labels=getattr(sets[0], "pattern_labels", None),
                       packages=report)
        protocol = sets[0].protocol(sets[0][0].width) if hasattr(sets[0], "protocol") else None
    except (ConfigError, DataError, ResumeError, CheckpointNotFound) as e:
        raise CLIError(str(e)) from None
    data_desc = ", ".join(str(d) for d in datas)
    res.update({"checkpoint": desc, "data": data_desc, "split": split, "kind": kind})
    table = markdown_table(res)
    if protocol:
        res["protocol"] = protocol
        table = f"Protocol: {protocol}.\n\n{table}"
    if "packages" in res:
        from trainer.package_metrics import markdown_table as package_table

        table += "\n\n" + package_table(res["packages"])
    print(f"\n{desc} on {data_desc} ({split}, {res['n_samples']} samples)\n")
    print(table)
    out = Path(args.out) if args.out else (run_dir / "eval" if args.checkpoint is None and run_dir else None)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "eval.json", json.dumps(res, indent=1, allow_nan=True))
        atomic_write_text(out / "eval.md", table + "\n")
        print(f"\nwrote {out / 'eval.json'} and {out / 'eval.md'}")
    return 0
