"""Any2Full forward latency vs the bare Depth Anything v2 forward (same backbone weights, same input).

A 480x640 RGB + sparse depth input is resized by the model rule to 518x700 (37x50 = 1,850 tokens); both
models run the whole call (resize in, network, resize out; Any2Full also the sparse embedding, SAPE and
least-squares alignment). Repeats are interleaved (DA, A2F, DA, A2F, ...) so machine-load drift hits both,
and the median and best (least disturbed) wall times and the median process CPU time are reported.
Weights are random (no download possible); latency does not depend on values, except the in-patch fill,
so two depth patterns are timed: sparse random points and a dense map with holes.
Each pattern's latency ratio is printed next to its own FLOP ratio (torch.utils.flop_counter on that input: the
first prompt block attends only to patches holding depth, so a dense input costs more FLOPs than a sparse one);
target (issue 15): latency ratio <= 1.05 x the FLOP ratio.
Also printed: FLOPs of one forward of each, FLOP ratios for ViT-S/B/L (meta
device), the parameter counts, and the Any2Full graph exported to ONNX (`trainer.export.onnx_graph`, preprocessing and
alignment included) under onnxruntime vs the eager torch model on the same uint8 input, interleaved
(`--no-onnx` skips the export, which takes a minute or more for ViT-S).

  python bench/model.py [--encoder vits] [--repeats 5] [--threads 2] [--height 480 --width 640] [--no-onnx]
Target (DESIGN.md): Any2Full <= 1.10x DA-v2; the paper reports 1.02x for ViT-L.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trainer.model.any2full import Any2Full, DepthAnythingV2, is_sape_key, parameter_table  # noqa: E402
from trainer.model.preprocess import any2full_size, normalize_rgb  # noqa: E402


def depth_patterns(h: int, w: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    base = torch.rand(1, 1, h, w, generator=g) * 4 + 0.5
    sparse = torch.zeros(1, 1, h, w)
    idx = torch.randperm(h * w, generator=g)[:500]
    sparse.view(-1)[idx] = base.view(-1)[idx]
    holes = base.clone()
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    for cy, cx, r in ((h // 3, w // 4, h // 6), (2 * h // 3, 3 * w // 4, h // 5), (h // 2, w // 2, h // 10)):
        holes[0, 0][(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] = 0
    return {"500 random points": sparse, "dense with holes": holes}


def flops(fn) -> float:
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    # The math backend decomposes attention into counted matmuls (the fused CPU kernel is not counted).
    with sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def encoder_flops(encoder: str, mh: int, mw: int) -> tuple[float, float]:
    """FLOPs of DA-v2 and of the SAPE parts at an (mh, mw) model grid, counted on the meta device (no memory):
    the three prompt steps (first one unmasked: an upper bound), Local Enrichment, fusion and the patch
    embedding matmuls (the fill and pooling are a few element-wise ops and not counted)."""
    from trainer.model.sape import GRIDS, ScalePromptFusion

    gh, gw = mh // 14, mw // 14
    with torch.device("meta"):
        m = Any2Full(encoder)
        c = m.pretrained.embed_dim
        n = gh * gw
        x, t, f = torch.empty(1, 3, mh, mw), torch.empty(1, n + 1, c), torch.empty(1, n, c)
        base = flops(lambda: m.depth_head(m.pretrained.forward_features(x), gh, gw))
        blk = m.pretrained.blocks[m.pretrained.prompt_layers[0]]
        sape = len(m.pretrained.prompt_layers) * flops(lambda: blk.prompt_step(t, t, None))
        sape += flops(lambda: m.pretrained.prompt_depth_embedding.enrich(t, t))
        sape += flops(lambda: ScalePromptFusion.apply(m.pretrained_prompt_depth_fusion,
                                                      m.pretrained_prompt_depth_scale, [(f, None)] * 4, [f] * 3))
        sape += sum(2 * n * c * 2 * g * g for g in GRIDS)
    return base, sape


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--encoder", default="vits", choices=("vitt", "vits", "vitb", "vitl"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-onnx", action="store_true", help="skip the onnxruntime vs torch row")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    torch.manual_seed(0)
    a2f = Any2Full(args.encoder).eval().to(dev)
    bare = DepthAnythingV2(args.encoder).eval().to(dev)
    bare.load_state_dict({k: v for k, v in a2f.state_dict().items() if not is_sape_key(k)})
    h, w = args.height, args.width
    rgb = normalize_rgb(torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(1))).to(dev)
    mh, mw = any2full_size(h, w)
    import os

    print(f"# {args.encoder}, input {h}x{w} -> model {mh}x{mw} ({mh // 14 * mw // 14} tokens), "
          f"{args.threads} torch threads (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}), "
          f"device {dev}, {args.repeats} interleaved repeats; random weights")

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    rows = []
    with torch.inference_mode():
        for name, depth in depth_patterns(h, w).items():
            depth = depth.to(dev)
            gen = torch.Generator(device=dev).manual_seed(0)
            bare(rgb), a2f(rgb, depth, generator=gen)  # warm-up (allocator, kernels)
            t_bare, t_a2f, c_bare, c_a2f = [], [], [], []
            for _ in range(args.repeats):
                sync()
                t0, c0 = time.perf_counter(), time.process_time()
                bare(rgb)
                sync()
                t1, c1 = time.perf_counter(), time.process_time()
                a2f(rgb, depth, generator=gen)
                sync()
                t2, c2 = time.perf_counter(), time.process_time()
                t_bare.append(t1 - t0)
                t_a2f.append(t2 - t1)
                c_bare.append(c1 - c0)
                c_a2f.append(c2 - c1)
            rows.append((name, t_bare, t_a2f, c_bare, c_a2f))
        f_bare = flops(lambda: bare(rgb))
        f_a2f = {name: flops(lambda d=depth: a2f(rgb, d.to(dev), generator=gen))
                 for name, depth in depth_patterns(h, w).items()}

    med, best = statistics.median, min
    print(f"{'depth input':18} {'statistic':13} {'DA-v2 [ms]':>11} {'Any2Full [ms]':>14} {'ratio':>7} "
          f"{'FLOP ratio':>10} {'target':>7}")
    for name, tb, ta, cb, ca in rows:
        fr = f_a2f[name] / f_bare
        for label, xb, xa in (("wall median", med(tb), med(ta)), ("wall best", best(tb), best(ta)),
                              ("CPU median", med(cb), med(ca))):
            print(f"{name:18} {label:13} {xb * 1e3:>11.1f} {xa * 1e3:>14.1f} {xa / xb:>7.3f} {fr:>10.3f} "
                  f"{'<=' + format(1.05 * fr, '.3f'):>7}")
    for name, fa in f_a2f.items():
        print(f"{'FLOPs, ' + name:32} {f_bare / 1e9:>10.1f}G {fa / 1e9:>13.1f}G {fa / f_bare:>7.3f}")
    print()
    print(f"# FLOPs at the {mh}x{mw} model grid per encoder (meta device; SAPE with the first block unmasked)")
    print(f"{'encoder':8} {'DA-v2':>10} {'SAPE':>10} {'ratio':>7}")
    for enc in ("vits", "vitb", "vitl"):
        base, sape = encoder_flops(enc, mh, mw)
        print(f"{enc:8} {base / 1e9:>9.1f}G {sape / 1e9:>9.1f}G {(base + sape) / base:>7.3f}")
    print()
    print(parameter_table())
    if not args.no_onnx and dev.type == "cpu":
        onnx_row(a2f, h, w, args.repeats, args.threads)
    return 0


def onnx_row(a2f, h: int, w: int, repeats: int, threads: int) -> None:
    import tempfile

    from trainer.export.onnx_graph import export_onnx, time_onnx_vs_torch

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        meta = export_onnx(a2f, Path(d) / "a2f.onnx", h, w)
        t_export = time.perf_counter() - t0
        t = time_onnx_vs_torch(a2f, Path(d) / "a2f.onnx", h, w, repeats=repeats, threads=threads)
    med = statistics.median
    print()
    print(f"# ONNX: {h}x{w} uint8 RGB + 5 % sparse depth -> metric depth, whole graph (preprocessing, network, "
          f"alignment); export {t_export:.0f} s, max rel diff to torch {meta['check_max_rel']:.1e}; "
          f"{repeats} interleaved repeats")
    print(f"{'runtime':22} {'wall median [ms]':>17} {'wall best [ms]':>15} {'ratio':>7}")
    for name in ("torch", "onnxruntime"):
        print(f"{name:22} {med(t[name]) * 1e3:>17.1f} {min(t[name]) * 1e3:>15.1f} "
              f"{med(t[name]) / med(t['torch']):>7.3f}")


if __name__ == "__main__":
    sys.exit(main())
