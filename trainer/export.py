"""`trainer export`: a trained model out of this repository, in the official layout or as one ONNX graph.

  trainer export --format official                  # the newest run -> <run>/Any2Full_<encoder>_custom.pth
  trainer export --checkpoint runs/x/model.safetensors --format official --out Any2Full_vits_custom.pth
  trainer export --checkpoint runs/x --format onnx --out any2full.onnx --height 480 --width 640

--checkpoint takes what `trainer eval` takes (`trainer.resolve`): nothing (the newest run under runs/), a fit run
folder, one checkpoint folder, our `.safetensors` model file, or an official Any2Full `.pth` / `.pth.tar`.

official: every tensor of the model under the release's key names (those of `trainer.model.Any2Full`, checked
against the release's manifest by tests/trainer/test_model.py; 325 keys for ViT-S) as a plain state_dict written with
`torch.save`: the official `run_any2full.py` loads it with `strict=True` (it also accepts a plain dict) and so
does `trainer.checkpoint`. The file is reloaded through `trainer.checkpoint.model_from_checkpoint` and compared
tensor by tensor (bit-exact or the export fails).
The official runtime is this repository's "reference" mode, while models are trained in "fixed" mode; the
two differ in the validity rule (x > min + 1e-6 vs depth > 0), the depth resize (nearest vs scatter) and the
alignment solver (jittered float32 pinverse vs float64 normal equations). The prompt Q/K copy does not differ
once weights are loaded: the release clones Q/K at construction and the strict load then overwrites them with
the exported (trained) values. The export measures that gap on held-out samples (`--data`, else the
validation split of the data named in the checkpoint's config) and prints AbsREL of the reference-mode output
against the fixed-mode output, and of each against ground truth.

onnx: `trainer.onnx_graph` (preprocessing, network and alignment in one graph, fixed H x W); the export runs
onnxruntime on a random input and prints its largest relative difference to torch.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import torch

from trainer.errors import CLIError

FORMATS = ("official", "onnx")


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
def write_official(model, path: Path) -> Path:
    """The model's full state_dict (release key names, float32, CPU) as a plain `torch.save` dict; atomic."""
    if path.suffix not in (".pth", ".tar", ".ckpt"):
        raise CLIError(f"{path}: the official layout is a .pth (or .pth.tar) file")
    sd = collections.OrderedDict(
        (k, v.detach().to("cpu", torch.float32 if v.is_floating_point() else v.dtype).contiguous().clone())
        for k, v in model.state_dict().items())
    from scenes.atomic import atomic_path

    with atomic_path(path) as tmp:
        torch.save(sd, tmp)
    return path


def reload_official(model, path: Path):
    """The exported file through the project's official-weights loader, as the official runtime runs it
    (reference mode, same depth range and input size); raises if any tensor differs from `model`'s."""
    from trainer.checkpoint import model_from_checkpoint

    ref = model_from_checkpoint(path, mode="reference", min_depth=model.min_depth, max_depth=model.max_depth,
                                input_size=model.input_size)
    a, b = model.state_dict(), ref.state_dict()
    bad = [k for k in a if k not in b or not torch.equal(a[k].float().cpu(), b[k])]
    if bad or len(a) != len(b):
        raise CLIError(f"{path}: reloaded weights differ from the model in {len(bad)} tensor(s): {bad[:5]}")
    return ref.eval()


# ---- held-out data for the gap --------------------------------------------------------------------------
def gap_data(args, cfg: dict | None):
    """(dataset, pattern, description) for the gap measurement, or (None, None, reason)."""
    from trainer.data.errors import DataError
    from trainer.evaluate import open_eval_data

    data_cfg = (cfg or {}).get("data") if isinstance((cfg or {}).get("data"), dict) else {}
    frac = args.val_fraction if args.val_fraction is not None else data_cfg.get("val_fraction")
    pattern = args.pattern or next(iter(((cfg or {}).get("val") or {}).get("patterns") or []), None) or "paper"
    path = args.data
    if path is None:
        sources = data_cfg.get("sources") or []
        if not sources:
            return None, None, "no --data and no data named in the checkpoint's config"
        path = sources[0]["path"]
        if not Path(path).exists():
            return None, None, f"the config's data {path} is not here (give --data)"
    split = args.split or ("val" if frac else "all")
    try:
        ds, pats = open_eval_data(path, split, float(frac or 0.0), [pattern])
    except (DataError, ValueError) as e:
        raise CLIError(str(e)) from None
    if len(ds) == 0:
        raise CLIError(f"{path}: no samples in split {split!r}")
    return ds, pats[0], f"{path} ({split}, pattern {pattern})"


@torch.no_grad()
def measure_gap(fixed, reference, ds, pattern: str, max_samples: int, seed: int = 0) -> dict:
    """Per-sample AbsREL of the reference-mode output vs the fixed-mode output (over all pixels), and of
    each vs ground truth (valid pixels), averaged over the samples with at least 2 raw points."""
    from trainer.data.raw_input import RawInput, eval_rng
    from trainer.metrics import depth_metrics
    from trainer.runtime import to_model_inputs

    ri = RawInput(pattern)
    rows = {"ref_vs_fixed": [], "fixed_vs_gt": [], "ref_vs_gt": [], "ref_vs_fixed_max": []}
    skipped = 0
    gen = torch.Generator()
    for g in range(min(len(ds), max_samples)):
        s = ds[g]
        raw = ri(s, eval_rng(seed, s.key, pattern))
        if np.count_nonzero(raw > 0) < 2:
            skipped += 1
            continue
        batch = {"rgb": torch.from_numpy(np.ascontiguousarray(s.rgb))[None],
                 "depth": torch.from_numpy(s.depth)[None, None], "raw": torch.from_numpy(raw)[None, None]}
        rgb, gt, raw_t = to_model_inputs(batch, torch.device("cpu"))
        pf = fixed(rgb, raw_t, generator=gen.manual_seed(seed))["pred"]
        pr = reference(rgb, raw_t, generator=gen.manual_seed(seed))["pred"]
        rel = ((pr - pf).abs() / pf).double()
        rows["ref_vs_fixed"].append(float(rel.mean()))
        rows["ref_vs_fixed_max"].append(float(rel.max()))
        rows["fixed_vs_gt"].append(depth_metrics(pf, gt)["absrel"])
        rows["ref_vs_gt"].append(depth_metrics(pr, gt)["absrel"])
    out = {k: float(np.nanmean(v)) if v else float("nan") for k, v in rows.items()}
    out["ref_vs_fixed_max"] = max(rows["ref_vs_fixed_max"], default=float("nan"))
    out.update(n=len(rows["ref_vs_fixed"]), skipped=skipped)
    return out


def gap_table(gap: dict, source_mode: str) -> str:
    return "\n".join([
        f"| AbsREL over {gap['n']} held-out sample(s) | value |", "|---|---:|",
        f"| reference-mode (official runtime) vs {source_mode}-mode output | {gap['ref_vs_fixed']:.5f} |",
        f"| worst pixel, reference vs {source_mode} (relative) | {gap['ref_vs_fixed_max']:.5f} |",
        f"| {source_mode}-mode vs ground truth | {gap['fixed_vs_gt']:.5f} |",
        f"| reference-mode vs ground truth | {gap['ref_vs_gt']:.5f} |",
    ])


# ---- CLI ------------------------------------------------------------------------------------------------
def run(args) -> int:
    from trainer.data.errors import DataError
    from trainer.onnx_graph import OnnxExportError, export_onnx
    from trainer.resolve import CheckpointNotFound, load_model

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
          f"reloaded bit-exactly through trainer.checkpoint")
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
