"""The `datagen` console script: render, validate, preview, export.

    datagen render --scene NAME --n N --out DIR [--config FILE] [--sensors a,b] [--seed S] [--workers W]
                   [--threads T] [--shard-size K] [--row-group-size R] [--spp P] [--no-denoise]
                   [--resume | --overwrite] [--shard-index I --num-shards M] [--engine local|ray]
                   [--ray-address ADDR] [--sample-timeout SECONDS] [--device auto|cpu|cuda]
                   [--layout shared|render-process]
    datagen validate DIR
    datagen preview DIR --n 16 --out sheet.png          (a dataset)
    datagen preview --scene NAME --seed S --out F.png    (one scene, rendered now)
    datagen export DIR --format png16|exr --out FOLDER

Exit codes and messages (one line on stderr, no traceback unless --debug):
    2    a user error (`datagen <command>: error: ...`): bad argument, config or output folder;
    1    a fault during the run (disk full, read-only or vanished folder, the dataset replaced by
         another run, a sample that failed all its attempts): the line names the path, the cause and
         the command that continues; finished shards stay valid; validate found problems;
    130 / 143  stopped by Ctrl-C / SIGTERM: finished shards are kept, the line says how to resume.
"""

from __future__ import annotations

import argparse
import signal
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
    p.add_argument("--row-group-size", type=int, help="rows per Parquet row group (default 1, configs/datagen.yaml)")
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
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None,
                   help="where to render: cuda (Mitsuba cuda_ad_rgb), cpu (llvm_ad_rgb) or auto (cuda when a GPU is "
                        "visible and cuda_ad_rgb starts); default: the device recorded in DIR's manifest, else auto")
    p.add_argument("--layout", choices=("shared", "render-process"), default="shared",
                   help="local engine: shared (each worker renders and runs the sensors; default) or render-process "
                        "(one render process feeds the CPU workers that run sensors, encoding and the write)")
    p.add_argument("--sample-timeout", type=float, default=None, metavar="SECONDS",
                   help="per-sample deadline: a sample running longer is killed and retried once "
                        "(default: 20x the median sample time, at least 300 s; 900 s for the first samples; "
                        "a worker's first sample always gets at least 300 s for the kernel compile)")


class _Stop:
    """SIGTERM/SIGINT handler: the first signal raises InterruptedRun in the main thread (so every
    `finally` runs: workers stopped, temporaries removed, locks released); later ones are ignored
    while that clean-up runs."""

    def __init__(self):
        self.fired = False
        self.old = {}

    def __call__(self, signum, frame):
        from datagen.errors import InterruptedRun

        if self.fired:
            return
        self.fired = True
        name = signal.Signals(signum).name
        raise InterruptedRun(f"stopped by {name}", signum)

    def __enter__(self):
        for sig in (signal.SIGTERM, signal.SIGINT):
            self.old[sig] = signal.signal(sig, self)
        return self

    def __exit__(self, *exc):
        for sig, h in self.old.items():
            signal.signal(sig, h)


def _run_render(args) -> int:
    from datagen.errors import InterruptedRun, resume_command
    from datagen.sample import SampleError
    from datagen.service import DatagenError, RenderRequest, load_scene_config, render

    argv = ["datagen", *(args.raw_argv if args.raw_argv is not None else sys.argv[1:])]
    try:
        config = load_scene_config(args.config)
        out = args.out if args.out is not None else str(Path("data") / args.scene)
        req = RenderRequest(scene=args.scene, n=args.n, out=out, config=config, config_path=args.config,
                            sensors=args.sensors, seed=args.seed, workers=args.workers, threads=args.threads,
                            shard_size=args.shard_size, row_group_size=args.row_group_size, spp=args.spp,
                            denoise=args.denoise, resume=args.resume, overwrite=args.overwrite,
                            shard_index=args.shard_index, num_shards=args.num_shards, engine=args.engine,
                            ray_address=args.ray_address, progress=args.progress,
                            sample_timeout=args.sample_timeout, argv=argv, device=args.device, layout=args.layout)
        with _Stop():
            summary = render(req)
    except InterruptedRun as e:
        print(f"datagen render: {e}", file=sys.stderr)
        return 128 + e.signum
    except DatagenError as e:
        from datagen.errors import FaultError, StaleRunError

        if isinstance(e, FaultError | StaleRunError):
            print(f"datagen render: error: {e}", file=sys.stderr)
            return 1
        raise CLIError(str(e)) from None
    except SampleError as e:
        print(f"datagen render: error: {e}; finished shards are kept; fix the cause, then continue with: "
              f"{resume_command(argv)}", file=sys.stderr)
        return 1
    return 0 if summary.complete or summary.shards_busy or args.num_shards > 1 else 1


def _add_validate(sub) -> None:
    p = sub.add_parser("validate", help="check every shard of a dataset directory")
    p.add_argument("dir")


def _run_validate(args) -> int:
    from datagen import schema
    from datagen.validate import validate_dataset

    problems = validate_dataset(args.dir)
    for p in problems:
        print(p)
    if problems:
        bad = sorted({p.file for p in problems if p.file.startswith("part-")})
        hint = (f"; datagen render ... --out {args.dir} --resume re-renders the {len(bad)} damaged or missing "
                "shard(s) and keeps the rest") if bad else ""
        print(f"datagen validate: {len(problems)} problem(s) in {args.dir}{hint}", file=sys.stderr)
        return 1
    from datagen import manifest

    m = manifest.read(args.dir)
    rows = sum(e["rows"] for e in m["shards"].values())
    version = m.get("schema_version")
    older = "" if version == schema.SCHEMA_VERSION else f" (this datagen writes schema {schema.SCHEMA_VERSION})"
    print(f"datagen validate: {args.dir} OK ({len(m['shards'])} shards, {rows} samples, schema version "
          f"{version}{older})")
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
    from datagen.errors import describe_os_error
    from datagen.export import ExportError, export_dataset

    if not (Path(args.dir) / "shards").is_dir():
        raise CLIError(f"{args.dir}: not a dataset directory (no shards/)")
    if args.n is not None and args.n < 1:
        raise CLIError(f"--n must be >= 1, got {args.n}")
    try:
        res = export_dataset(args.dir, args.format, args.out, limit=args.n)
    except (ExportError, ValueError) as e:
        raise CLIError(str(e)) from None
    except OSError as e:
        raise CLIError(f"{describe_os_error(e)}; files exported so far are complete") from None
    note = f", {res['clipped_pixels']} depth pixels beyond 65.535 m written as 0" if res["clipped_pixels"] else ""
    print(f"datagen export: {res['samples']} samples (schema version {res['schema_version']}) to "
          f"{res['folder']}{note}")
    return 0


COMMANDS = {"render": (_add_render, _run_render), "validate": (_add_validate, _run_validate),
            "preview": (_add_preview, _run_preview), "export": (_add_export, _run_export)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="datagen", description="Synthetic RGB-D data service (Parquet shards)")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of an unexpected error")
    sub = parser.add_subparsers(dest="command", required=True)
    for add, _ in COMMANDS.values():
        add(sub)
    for p in sub.choices.values():
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the Python traceback of an unexpected error")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.raw_argv = list(argv) if argv is not None else None
    try:
        return COMMANDS[args.command][1](args)
    except CLIError as e:
        print(f"datagen {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"datagen {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if args.debug:
            raise
        from datagen.errors import describe_os_error

        what = describe_os_error(e) if isinstance(e, OSError) else f"{type(e).__name__}: {' '.join(str(e).split())}"
        print(f"datagen {args.command}: error: {what} (run again with --debug for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
