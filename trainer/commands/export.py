"""`trainer export`: a trained model in the official layout or as one ONNX graph
(`trainer.export.official`, `trainer.export.onnx_graph`; the formats and the gap they measure are
described there).

  trainer export --format official                  # the newest run -> <run>/Any2Full_<encoder>_custom.pth
  trainer export --checkpoint runs/x/model.safetensors --format official --out Any2Full_vits_custom.pth
  trainer export --checkpoint runs/x --format onnx --out any2full.onnx --height 480 --width 640
"""

from __future__ import annotations

from pathlib import Path

import torch

from trainer.errors import CLIError
from trainer.export.official import FORMATS, gap_data, gap_table, measure_gap, reload_official, write_official


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="write a model in the official Any2Full layout or as an ONNX graph",
                       description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default=None,
                   help="fit run folder, checkpoint folder, our .safetensors or an official .pth/.pth.tar "
                        "(default: the newest run under runs/)")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--out", type=Path, default=None,
                   help="output file, .pth for official, .onnx for onnx (default: Any2Full_<encoder>_custom.pth / "
                        "any2full_<encoder>_<H>x<W>.onnx in the run folder, else the current folder)")
    p.add_argument("--input-size", type=int, default=None,
                   help="model input size for weights files (default: the file's metadata, else 518)")
    g = p.add_argument_group("official: fixed-vs-reference gap measurement")
    g.add_argument("--data", default=None,
                   help="held-out shards (or Hypersim tree); default: the checkpoint's config's data, val split")
    g.add_argument("--split", default=None, choices=["all", "train", "val"],
                   help="split of --data (default: val when a held-out fraction is known, else all)")
    g.add_argument("--val-fraction", type=float, default=None,
                   help="held-out fraction (default: the checkpoint's config)")
    g.add_argument("--pattern", default=None,
                   help="raw-input pattern (default: the config's first validation pattern, else 'paper')")
    g.add_argument("--max-samples", type=int, default=16)
    g.add_argument("--seed", type=int, default=0, help="seed of the per-sample raw-input patterns")
    g.add_argument("--no-gap", action="store_true", help="skip the gap measurement")
    o = p.add_argument_group("onnx")
    o.add_argument("--height", type=int, default=480, help="input height the graph is exported for")
    o.add_argument("--width", type=int, default=640, help="input width the graph is exported for")


# ---- official layout ------------------------------------------------------------------------------------


def run(args) -> int:
    from trainer.data.errors import DataError
    from trainer.export.onnx_graph import OnnxExportError, export_onnx
    from trainer.run.resolve import CheckpointNotFound, load_model

    try:
        model, desc, (run_dir, cfg) = load_model(args.checkpoint, torch.device("cpu"), args.input_size)
    except (CheckpointNotFound, ValueError) as e:
        raise CLIError(str(e)) from None
    if args.checkpoint is None:
        print(f"trainer export: no --checkpoint given: the newest run, {desc}", flush=True)
    model = model.float().eval()
    if args.out is None:
        name = (f"Any2Full_{model.encoder}_custom.pth" if args.format == "official"
                else f"any2full_{model.encoder}_{args.height}x{args.width}.onnx")
        args.out = (run_dir or Path(".")) / name
    if args.format == "onnx":
        if args.height < 1 or args.width < 1:
            raise CLIError(f"--height/--width must be positive, got {args.height}x{args.width}")
        try:
            meta = export_onnx(model, args.out, args.height, args.width, source=desc)
        except OnnxExportError as e:
            raise CLIError(str(e)) from None
        print(f"wrote {args.out}: {meta['encoder']} {meta['mode']}-mode graph for {args.height}x{args.width} "
              f"uint8 RGB + float32 depth (model grid {meta['model_size']}), opset {meta['opset']}, "
              f"{args.out.stat().st_size / 1e6:.1f} MB")
        print(f"onnxruntime vs torch on a random input: max relative difference {meta['check_max_rel']:.2e}")
        return 0

    write_official(model, args.out)
    ref = reload_official(model, args.out)
    n = len(model.state_dict())
    print(f"wrote {args.out}: {n} tensors in the official Any2Full layout ({model.encoder}); "
          f"reloaded bit-exactly through trainer.model.checkpoint")
    if model.encoder not in ("vits", "vitb", "vitl"):
        print(f"note: the official code knows vits/vitb/vitl only; {model.encoder!r} loads here, not there")
    if args.no_gap:
        return 0
    try:
        ds, pattern, where = gap_data(args, cfg)
    except DataError as e:
        raise CLIError(str(e)) from None
    if ds is None:
        print(f"gap not measured: {where}")
        return 0
    gap = measure_gap(model, ref, ds, pattern, args.max_samples, args.seed)
    print(f"\nfixed-vs-reference gap on {where} ({desc} was {model.mode}-mode):\n")
    print(gap_table(gap, model.mode))
    if gap["skipped"]:
        print(f"\n{gap['skipped']} sample(s) skipped: fewer than 2 raw-depth points")
    return 0
