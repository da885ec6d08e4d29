"""`trainer eval`: score a checkpoint under the paper's depth patterns (`trainer.evaluation.protocol`
says what data, split and patterns; `trainer.scoring` scores them).

    trainer eval --checkpoint PATH --data [KIND:]PATH [--patterns LIST] [--out DIR] [--split all|train|val|test]
    trainer eval        # the newest run under runs/ on its own held-out split; writes <run>/eval/eval.{json,md}

The table is printed as Markdown and written with every metric as JSON.
"""

from __future__ import annotations

import json
from pathlib import Path

from scenes.atomic import atomic_write_text
from trainer.data.errors import DataError
from trainer.errors import CLIError
from trainer.evaluation.protocol import open_eval_data, split_patterns
from trainer.run.config import ConfigError
from trainer.run.state import ResumeError
from trainer.scoring.score import evaluate, markdown_table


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


def run(args) -> int:
    from trainer.commands.paths import check_checkpoint, check_source
    from trainer.run.resolve import CheckpointNotFound, load_model
    from trainer.run.runtime import Dist

    if args.data:  # every path argument before the model is loaded or data read
        check_source(args.data, "--data")
    check_checkpoint(args.checkpoint)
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
            from trainer.scoring.package_metrics import PackageReport, Thresholds

            report = PackageReport(Thresholds(args.grasp_normal_deg, args.grasp_offset_mm))
        res = evaluate(model, sets, pats, device, seed=args.seed, max_samples=args.max_samples,
                       baseline=not args.no_baseline, progress=True, labels=getattr(sets[0], "pattern_labels", None),
                       packages=report, complete=True)  # "completed" beside "model" (the global fit)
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
        from trainer.scoring.package_metrics import markdown_table as package_table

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
