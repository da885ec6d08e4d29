"""`trainer predict`: dense metric depth from RGB + raw depth with an Any2Full checkpoint.

  trainer predict --rgb rgb.png --depth raw_depth.npy --checkpoint Any2Full_vitl.pth.tar --out out/
  trainer predict --rgb-dir rgb/ --depth-dir depth/ --checkpoint ours.safetensors --depth-scale 1000 --out out/
  trainer predict --input folder:captures/ --checkpoint ours.safetensors --out out/
  trainer predict --input rosbag:cell_bag/ --checkpoint ours.safetensors --out out/ --out-bag cell_completed

Per input pair it writes `<name>.npy` (float32 (H, W) metric depth, metres: by default the raw depth where the
sensor returned and the model's shape aligned to those returns in the holes, `--complete keep-raw`,
`trainer.model.completion`; `--complete global` gives the paper's output, the model's depth under one global
least-squares fit), `<name>.png` (colourised depth
with a metric scale bar, `datagen.viz`) and, with `--intrinsics fx,fy,cx,cy`, `<name>.ply` (camera-frame point
cloud coloured by the RGB). Directory mode pairs files by stem (RGB .png/.jpg/.jpeg; depth .npy/.png/.exr).
`--input KIND:PATH` completes every frame of a dataset reader that ships a sparse input (a capture folder,
README "Bring your own data"; kitti_dc, void, eth3d): its raw depth, reprojected into the RGB camera where the
folder says so, and its K (so a PLY is written for every frame); outputs are named by frame (a bag's frames
by their RGB header stamp, SEC.NANOSEC). `--out-bag OUT` with a `rosbag:` input also writes the completed
depth as a new bag of the input's storage (`trainer.export.bag_out`, docs/rosbag.md).
Checkpoints: official Any2Full `.pth`/`.pth.tar` (plain or under "state_dict", optional `module.` prefix) or
ours (`.safetensors`); the encoder is inferred from the weights unless `--encoder` is given. A `.onnx` file from
`trainer export --format onnx` runs through onnxruntime on CPU (`trainer.export.onnx_graph.OnnxModel`): its depth
range, input size and mode are fixed in the graph, so the model options below do not apply to it.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_MEGAPIXELS = 50.0  # a 24-bit 8K frame is 33 MP; far larger input is a mistake or a decompression bomb


def check_image_size(path: Path, max_megapixels: float) -> None:
    """Refuse an image whose header declares more than `max_megapixels` before it is decoded (the
    header is read lazily by Pillow; a file it cannot parse is left to the decoder's own error)."""
    from PIL import Image

    from trainer.errors import CLIError

    try:
        with Image.open(path) as im:
            w, h = im.size
    except (OSError, ValueError, Image.DecompressionBombError):
        return
    if w * h > max_megapixels * 1e6:
        raise CLIError(f"{path}: {w}x{h} is {w * h / 1e6:.1f} megapixels, above the limit of {max_megapixels:g} "
                       "(--max-megapixels)")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("predict", help="metric depth from RGB + raw depth with an Any2Full checkpoint",
                              description=__doc__.splitlines()[0])
    src = p.add_argument_group("inputs (one pair or two directories)")
    src.add_argument("--rgb", type=Path, help="RGB image (8/16-bit PNG or JPEG)")
    src.add_argument("--depth", type=Path, help="raw depth (.npy metres, 16-bit .png with --depth-scale, .exr)")
    src.add_argument("--rgb-dir", type=Path, help="directory of RGB images, paired with --depth-dir by file stem")
    src.add_argument("--depth-dir", type=Path, help="directory of raw depth files")
    src.add_argument("--input", default=None,
                     help="KIND:PATH of a dataset with its own raw depth, e.g. folder:captures/ (a capture folder) or "
                          "rosbag:BAG (a rosbag2 folder or ROS 1 .bag; options after '?', docs/rosbag.md)")
    bag = p.add_argument_group("a rosbag: input (shortcuts for the address options, and the output bag)")
    bag.add_argument("--rgb-topic", default=None, help="colour image topic (the address's rgb=)")
    bag.add_argument("--depth-topic", default=None, help="depth image topic (depth=)")
    bag.add_argument("--tol-ms", type=float, default=None, help="RGB / depth stamp tolerance, ms (tol_ms=, default 20)")
    bag.add_argument("--raw-to-rgb", default=None, help="file holding the 4x4 T_rgb_raw, over /tf_static (raw_to_rgb=)")
    bag.add_argument("--out-bag", type=Path, default=None,
                     help="also write the completed depth as a bag: <depth topic>/completed (32FC1, m) and its "
                          "camera_info, same storage as the input, written atomically")
    bag.add_argument("--copy-inputs", action="store_true",
                     help="copy every input topic into --out-bag too, so it replays in one piece")
    bag.add_argument("--out-bag-version", type=int, choices=(8, 9), default=8,
                     help="rosbag2 metadata version: 8 replays on Humble, Iron, Jazzy and later (default), 9 on "
                          "Jazzy and later")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="Any2Full .pth / .pth.tar, our .safetensors, a run or checkpoint folder, or a .onnx export "
                        "(run by onnxruntime) (default: the newest run under runs/)")
    p.add_argument("--encoder", choices=("vitt", "vits", "vitb", "vitl"), default=None,
                   help="encoder (default: inferred from the checkpoint)")
    p.add_argument("--mode", choices=("reference", "fixed"), default=None,
                   help="model behaviour (default: reference for official weights, the stored one for ours)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="raw depth units per metre (required for PNG depth, e.g. 1000 for mm, 256 for KITTI)")
    p.add_argument("--nonfinite-as-missing", action="store_true", help="treat NaN/inf raw depth as missing")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels: also write a PLY point cloud")
    p.add_argument("--min-depth", type=float, default=None, help="output clamp, metres (default 1e-6)")
    p.add_argument("--max-depth", type=float, default=None, help="output clamp, metres (default 1e3)")
    p.add_argument("--input-size", type=int, default=None, help="model short side before ceil to 14 (default 518)")
    p.add_argument("--name", default=None, help="output name for a single pair (default: the RGB file stem)")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--seed", type=int, default=0, help="seed of the reference alignment's 1e-10 jitter")
    p.add_argument("--complete", choices=("keep-raw", "global"), default="keep-raw",
                   help="keep-raw (default): the raw depth where the sensor returned, the holes filled with the "
                        "model's shape aligned to the returns around them (docs/completion.md); global: the "
                        "paper's output, the model's depth under one global least-squares fit")
    p.add_argument("--keep-all-returns", action="store_true",
                   help="with --complete keep-raw: keep every raw return (default: drop flying pixels at depth "
                        "edges, isolated returns and returns next to a hole that read over 3 %% farther than the "
                        "model around them, and fill them like holes)")
    p.add_argument("--max-megapixels", type=float, default=MAX_MEGAPIXELS,
                   help=f"refuse larger images before decoding them (default {MAX_MEGAPIXELS:g})")
    p.add_argument("--out", type=Path, required=True, help="output directory")


def _pairs(args) -> list[tuple[str, Path, Path]]:
    from trainer.data.depth_io import DEPTH_SUFFIXES
    from trainer.errors import CLIError

    single = args.rgb is not None or args.depth is not None
    multi = args.rgb_dir is not None or args.depth_dir is not None
    if args.input is not None:
        if single or multi:
            raise CLIError("--input replaces --rgb/--depth and --rgb-dir/--depth-dir; give one of them")
        return []
    if single == multi:
        raise CLIError("give either --rgb and --depth, --rgb-dir and --depth-dir, or --input KIND:PATH")
    if single:
        if args.rgb is None or args.depth is None:
            raise CLIError("--rgb and --depth go together")
        return [(args.name or args.rgb.stem, args.rgb, args.depth)]
    if args.rgb_dir is None or args.depth_dir is None:
        raise CLIError("--rgb-dir and --depth-dir go together")
    for d in (args.rgb_dir, args.depth_dir):
        if not d.is_dir():
            raise CLIError(f"{d}: not a directory")
    depth_by_stem: dict[str, Path] = {}
    for f in sorted(args.depth_dir.iterdir()):
        if f.suffix.lower() in DEPTH_SUFFIXES:
            if f.stem in depth_by_stem:
                raise CLIError(f"{args.depth_dir}: two depth files for stem {f.stem!r}")
            depth_by_stem[f.stem] = f
    pairs, unmatched, rgb_by_stem = [], [], {}
    for f in sorted(args.rgb_dir.iterdir()):
        if f.suffix.lower() in RGB_SUFFIXES:
            if f.stem in rgb_by_stem:  # a.png and a.jpg would both write a.npy / a.png / a.ply
                raise CLIError(f"{args.rgb_dir}: two RGB files for stem {f.stem!r} ({rgb_by_stem[f.stem].name}, "
                               f"{f.name}); their outputs would overwrite each other: rename or remove one")
            rgb_by_stem[f.stem] = f
            if f.stem in depth_by_stem:
                pairs.append((f.stem, f, depth_by_stem[f.stem]))
            else:
                unmatched.append(f.name)
    if not pairs:
        raise CLIError(f"no RGB/depth pairs with matching stems in {args.rgb_dir} and {args.depth_dir}")
    if unmatched:
        print(f"trainer predict: warning: {len(unmatched)} RGB file(s) without depth skipped: "
              f"{', '.join(unmatched[:5])}{' ...' if len(unmatched) > 5 else ''}")
    return pairs


def _bag_address(args) -> str:
    """`--input rosbag:...` with the topic flags folded into its address query."""
    from trainer.errors import CLIError

    opts = {"rgb": args.rgb_topic, "depth": args.depth_topic, "tol_ms": args.tol_ms, "raw_to_rgb": args.raw_to_rgb}
    given = {k: v for k, v in opts.items() if v is not None}
    spec = args.input
    if not given and args.out_bag is None and not args.copy_inputs:
        return spec
    if spec is None or not spec.startswith("rosbag:"):
        flags = [f"--{k.replace('_', '-')}" for k in ("rgb_topic", "depth_topic", "tol_ms", "raw_to_rgb", "out_bag")
                 if getattr(args, k) is not None] + ["--copy-inputs"] * args.copy_inputs
        raise CLIError(f"{', '.join(flags)}: for --input rosbag:PATH only")
    if args.copy_inputs and args.out_bag is None:
        raise CLIError("--copy-inputs copies the input topics into --out-bag: give --out-bag OUT")
    sep = "&" if "?" in spec else "?"
    return spec + (sep + "&".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in given.items())
                   if given else "")


def _dataset_frames(spec: str):
    """(frames, reader) of `--input KIND:PATH`: frames yields (name, rgb float (H, W, 3), raw, K, where, index)."""
    from trainer.data.errors import DataError
    from trainer.data.readers import READERS, open_reader, split_source
    from trainer.data.readers.base import NATIVE
    from trainer.errors import CLIError

    kind, path = split_source(spec)
    if kind not in READERS:
        raise CLIError(f"--input {spec!r}: expected KIND:PATH with KIND one of {', '.join(READERS)}")
    try:
        ds = open_reader(kind, path, "all")
    except DataError as e:
        raise CLIError(str(e)) from None
    if NATIVE not in ds.available_raw:
        raise CLIError(f"--input {spec}: {kind} data ships no raw depth input to complete")

    def frames():
        for i in range(len(ds)):
            try:
                s = ds[i]
            except DataError as e:
                raise CLIError(str(e)) from None
            name = s.key.split("/")[-1] if kind in ("folder", "rosbag") else s.key.replace("/", "_")
            where = ds.items[i].files.get("raw", f"{ds.bag} frame {name}" if kind == "rosbag" else path)
            yield name, s.rgb.astype(np.float32) / 255.0, s.raw[NATIVE], s.K, where, i

    return frames(), ds


def _file_frames(pairs, args):
    from trainer.data.depth_io import read_depth, read_rgb

    for name, rgb_path, depth_path in pairs:
        check_image_size(rgb_path, args.max_megapixels)
        check_image_size(depth_path, args.max_megapixels)
        rgb = read_rgb(rgb_path)
        raw = read_depth(depth_path, args.depth_scale, args.nonfinite_as_missing)
        if raw.shape != rgb.shape[:2]:
            raise ValueError(f"{depth_path}: depth is {raw.shape[0]}x{raw.shape[1]} but {rgb_path} is "
                             f"{rgb.shape[0]}x{rgb.shape[1]}")
        yield name, rgb, raw, None, depth_path, None


def run(args) -> int:
    import torch

    from trainer.commands.paths import check_checkpoint, check_files, check_source
    from trainer.data.depth_io import parse_intrinsics
    from trainer.errors import CLIError
    from trainer.run.resolve import CheckpointNotFound, load_model

    pairs = _pairs(args)
    spec = _bag_address(args)
    if args.out_bag is not None:
        from trainer.export.bag_out import check_out_bag

        check_out_bag(args.out_bag)  # before the bag is scanned or a model loaded
    if spec is not None:  # every path argument, too, before the bag is scanned or a model loaded
        check_source(spec, "--input")
    check_files(rgb=args.rgb, depth=args.depth)
    check_checkpoint(args.checkpoint)
    frames, ds = _dataset_frames(spec) if spec is not None else (_file_frames(pairs, args), None)
    if args.out_bag is not None:
        check_out_bag(args.out_bag, ds.storage)
    overrides = {k: v for k, v in (("min_depth", args.min_depth), ("max_depth", args.max_depth),
                                   ("input_size", args.input_size)) if v is not None}
    model = onnx_model = None
    try:
        intr = parse_intrinsics(args.intrinsics) if args.intrinsics else None
        device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
        if args.checkpoint is not None and args.checkpoint.suffix == ".onnx":
            from trainer.export.onnx_graph import OnnxModel

            given = [f"--{k.replace('_', '-')}" for k in overrides] + ["--encoder"] * bool(args.encoder) \
                + ["--mode"] * bool(args.mode) + ["--device"] * bool(args.device)
            if given:
                raise CLIError(f"{args.checkpoint}: {', '.join(given)} do not apply to an ONNX graph (fixed at export)")
            onnx_model = OnnxModel(args.checkpoint)
        else:
            model, desc, _ = load_model(args.checkpoint, device, encoder=args.encoder, mode=args.mode, **overrides)
    except (ValueError, CheckpointNotFound) as e:
        raise CLIError(str(e)) from e
    if args.checkpoint is None:
        print(f"trainer predict: no --checkpoint given: the newest run, {desc}", flush=True)
    if args.out.exists() and not args.out.is_dir():
        raise CLIError(f"--out {args.out}: exists and is not a directory")
    if args.out_bag is not None:
        from trainer.export.bag_out import CompletedBag

        out_bag = CompletedBag(args.out_bag, ds, args.copy_inputs, args.out_bag_version)
    else:
        out_bag = contextlib.nullcontext()
    with out_bag:  # a failure on any frame leaves no bag (the per-frame files written so far stay)
        _complete(frames, args, model, onnx_model, device, intr, out_bag)
    if args.out_bag is not None:
        print(out_bag.describe())
    return 0


def _keep_raw(pred, raw, args, model) -> tuple[np.ndarray, str]:
    """`--complete keep-raw`: the model's depth completed around the kept raw returns, and what was done."""
    from trainer.model.completion import DEFAULT_METHOD, DEFAULT_RULE, complete_depth, keep_mask

    rule = None if args.keep_all_returns else DEFAULT_RULE
    t0 = time.perf_counter()
    # the rule once, here, so its count is the completion's: the kept returns alone go in, kept as they are
    kept_mask = keep_mask(raw, rule, np.clip(pred, model.min_depth, model.max_depth))
    out = complete_depth(pred, np.where(kept_mask, raw, 0.0).astype(np.float32), DEFAULT_METHOD, keep=None,
                         min_depth=model.min_depth, max_depth=model.max_depth)
    dt = time.perf_counter() - t0
    kept = int(kept_mask.sum())
    dropped = int((raw > 0).sum()) - kept
    return out, (f"completed: kept {kept} returns" + (f", dropped {dropped} (the keep rule)" if rule else "")
                 + f", filled {out.size - kept} pixels ({DEFAULT_METHOD}, {dt * 1000:.0f} ms)")


def _complete(frames, args, model, onnx_model, device, intr, out_bag) -> None:
    import torch

    from datagen import viz
    from trainer.data.depth_io import backproject, write_npy, write_ply
    from trainer.errors import CLIError
    from trainer.model.preprocess import normalize_rgb

    while True:  # the output folder is made by the first write, so a bad first input leaves nothing behind
        try:
            item = next(frames, None)
            if item is None:
                break
            name, rgb, raw, K, depth_path, index = item
            if not (raw > 0).any():
                raise ValueError(f"{depth_path}: no valid depth point (all zero)")
            t0 = time.perf_counter()
            if onnx_model is not None:
                pred = onnx_model.predict(rgb, raw)
            else:
                x = normalize_rgb(torch.from_numpy(rgb).permute(2, 0, 1))[None].to(device)
                d = torch.from_numpy(raw)[None, None].to(device)
                gen = torch.Generator(device=device).manual_seed(args.seed)
                with torch.no_grad():
                    pred = model(x, d, generator=gen)["pred"][0, 0].float().cpu().numpy()
            dt = time.perf_counter() - t0
            done = None
            if args.complete == "keep-raw":
                pred, done = _keep_raw(pred, raw, args, model if model is not None else onnx_model)
        except ValueError as e:
            raise CLIError(str(e)) from e
        write_npy(args.out / f"{name}.npy", pred.astype(np.float32))
        if index is not None and args.out_bag is not None:
            out_bag.add(index, pred.astype(np.float32))
        lo, hi = viz.depth_range(pred, raw)
        viz.write_png(args.out / f"{name}.png", viz.with_scale_bar(viz.colorize_depth(pred, lo, hi), lo, hi))
        msg = f"{name}: {pred.shape[0]}x{pred.shape[1]}, {int((raw > 0).sum())} input points, " \
              f"depth {pred.min():.3f}-{pred.max():.3f} m, {dt:.2f} s"
        msg += ", global least-squares fit" if done is None else f", {done}"
        frame_intr = intr if K is None else (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        if frame_intr is not None:
            pts, idx = backproject(pred, frame_intr)
            cols = (rgb.reshape(-1, 3)[idx] * 255 + 0.5).astype(np.uint8)
            write_ply(args.out / f"{name}.ply", pts, cols)
            msg += f", {len(pts)} points"
        print(msg)
