"""The `datagen` console script: render, validate, preview, export.

    datagen render --scene NAME --n N --out DIR [--config FILE] [--sensors a,b] [--seed S] [--workers W]
                   [--threads T] [--shard-size K] [--row-group-size R] [--spp P] [--no-denoise]
                   [--resume | --overwrite] [--shard-index I --num-shards M] [--engine local|ray]
                   [--ray-address ADDR]
    datagen validate DIR
    datagen preview DIR --n 16 --out sheet.png          (a dataset)
    datagen preview --scene NAME --seed S --out F.png    (one scene, rendered now)
    datagen export DIR --format png16|exr --out FOLDER

User errors print one line `datagen <command>: error: ...` and exit 2; a sample that fails twice
exits 1 (finished shards stay valid, `--resume` continues); validate exits 1 when it finds problems.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


class CLIError(Exception):
    pass


def _sensor_list(s: str) -> list[str]:
    names = [x.strip() for x in s.split(",") if x.strip()]
    if not names:
        raise argparse.ArgumentTypeError("empty sensor list")
    return names


def _add_render(sub) -> None:
    p = sub.add_parser("render", help="render a sharded Parquet dataset")
    p.add_argument("--scene", required=True, help="scene generator name (configs/scenes/<name>.yaml)")
    p.add_argument("--n", type=int, required=True, help="number of samples")
    p.add_argument("--out", default=None,
                   help="dataset directory (DIR/shards, DIR/manifest.json); default data/<scene> in the current folder")
    p.add_argument("--config", help="YAML of scene-config overrides merged over the scene defaults")
    p.add_argument("--sensors", type=_sensor_list, help="comma-separated sensor presets (default: per scene)")
    p.add_argument("--seed", type=int, help="global seed S (default from configs/datagen.yaml)")
    p.add_argument("--workers", type=int, help="worker processes / Ray CPUs (default: cores)")
    p.add_argument("--threads", type=int, help="Dr.Jit threads per worker (default: cores // workers)")
    p.add_argument("--shard-size", type=int, help="samples per shard (default 256)")
    p.add_argument("--row-group-size", type=int, help="rows per Parquet row group (default 16)")
    p.add_argument("--spp", type=int, help="RGB samples per pixel (default 4)")
    p.add_argument("--no-denoise", dest="denoise", action="store_false", default=None, help="skip OIDN")
    p.add_argument("--resume", action="store_true", help="keep complete, valid shards; redo the rest")
    p.add_argument("--overwrite", action="store_true", help="replace the dataset in DIR")
    p.add_argument("--shard-index", type=int, default=0, help="this task's slice: shards j with j %% M == I")
    p.add_argument("--num-shards", type=int, default=1, help="number of slices M (e.g. a Slurm array size)")
    p.add_argument("--engine", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--progress", dest="progress", action="store_true", default=None, help="force the progress bar")
    p.add_argument("--no-progress", dest="progress", action="store_false")


def _run_render(args) -> int:
    from datagen.sample import SampleError
    from datagen.service import DatagenError, RenderRequest, load_scene_config, render

    try:
        config = load_scene_config(args.config)
        out = args.out if args.out is not None else str(Path("data") / args.scene)
        req = RenderRequest(scene=args.scene, n=args.n, out=out, config=config, config_path=args.config,
                            sensors=args.sensors, seed=args.seed, workers=args.workers, threads=args.threads,
                            shard_size=args.shard_size, row_group_size=args.row_group_size, spp=args.spp,
                            denoise=args.denoise, resume=args.resume, overwrite=args.overwrite,
                            shard_index=args.shard_index, num_shards=args.num_shards, engine=args.engine,
                            ray_address=args.ray_address, progress=args.progress,
                            argv=["datagen", *sys.argv[1:]])
        summary = render(req)
    except DatagenError as e:
        raise CLIError(str(e)) from None
    except SampleError as e:
        print(f"datagen render: {e}\n  finished shards are kept; fix the cause and rerun with --resume",
              file=sys.stderr)
        return 1
    return 0 if summary.complete or summary.shards_busy or args.num_shards > 1 else 1


def _add_validate(sub) -> None:
    p = sub.add_parser("validate", help="check every shard of a dataset directory")
    p.add_argument("dir")


def _run_validate(args) -> int:
    from datagen.validate import validate_dataset

    problems = validate_dataset(args.dir)
    for p in problems:
        print(p)
    if problems:
        print(f"datagen validate: {len(problems)} problem(s) in {args.dir}", file=sys.stderr)
        return 1
    from datagen import manifest

    m = manifest.read(args.dir)
    rows = sum(e["rows"] for e in m["shards"].values())
    print(f"datagen validate: {args.dir} OK ({len(m['shards'])} shards, {rows} samples)")
    return 0


def _add_preview(sub) -> None:
    p = sub.add_parser("preview", help="contact sheet of a dataset (DIR) or of one scene (--scene)")
    p.add_argument("dir", nargs="?", help="dataset directory")
    p.add_argument("--n", type=int, default=16, help="samples in the sheet (dataset mode)")
    p.add_argument("--scene", help="scene name: render one frame instead of reading a dataset")
    p.add_argument("--seed", type=int, default=0, help="scene seed (scene mode)")
    p.add_argument("--spp", type=int, default=4, help="samples per pixel (scene mode)")
    p.add_argument("--config", help="YAML of scene-config overrides (scene mode)")
    p.add_argument("--out", required=True, help="output PNG")


def _run_preview(args) -> int:
    if (args.dir is None) == (args.scene is None):
        raise CLIError("give either a dataset DIR or --scene NAME")
    if args.scene is not None:
        import scenes

        if args.spp < 1:
            raise CLIError(f"--spp must be >= 1, got {args.spp}")
        if args.scene not in scenes.names():
            raise CLIError(f"unknown scene {args.scene!r}; valid scenes: {', '.join(sorted(scenes.names()))}")
        from datagen.scene_preview import scene_sheet
        from datagen.service import DatagenError, load_scene_config

        try:
            overrides = load_scene_config(args.config)
            path = scene_sheet(args.scene, args.seed, args.out, spp=args.spp, **overrides)
        except (DatagenError, ValueError) as e:
            raise CLIError(str(e)) from None
    else:
        from datagen.dataset_preview import dataset_sheet

        if args.n < 1:
            raise CLIError(f"--n must be >= 1, got {args.n}")
        if not (Path(args.dir) / "shards").is_dir():
            raise CLIError(f"{args.dir}: not a dataset directory (no shards/)")
        try:
            path = dataset_sheet(args.dir, args.n, args.out)
        except ValueError as e:
            raise CLIError(str(e)) from None
    print(f"datagen preview: wrote {path}")
    return 0


def _add_export(sub) -> None:
    p = sub.add_parser("export", help="per-sample PNG/EXR/JSON files of a dataset")
    p.add_argument("dir")
    p.add_argument("--format", choices=("png16", "exr"), required=True)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--n", type=int, help="export only the first N samples")


def _run_export(args) -> int:
    from datagen.export import export_dataset

    if not (Path(args.dir) / "shards").is_dir():
        raise CLIError(f"{args.dir}: not a dataset directory (no shards/)")
    try:
        res = export_dataset(args.dir, args.format, args.out, limit=args.n)
    except ValueError as e:
        raise CLIError(str(e)) from None
    note = f", {res['clipped_pixels']} depth pixels beyond 65.535 m written as 0" if res["clipped_pixels"] else ""
    print(f"datagen export: {res['samples']} samples to {res['folder']}{note}")
    return 0


COMMANDS = {"render": (_add_render, _run_render), "validate": (_add_validate, _run_validate),
            "preview": (_add_preview, _run_preview), "export": (_add_export, _run_export)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="datagen", description="Synthetic RGB-D data service (Parquet shards)")
    sub = parser.add_subparsers(dest="command", required=True)
    for add, _ in COMMANDS.values():
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command][1](args)
    except CLIError as e:
        print(f"datagen {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
