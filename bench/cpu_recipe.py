"""What one training step of a tiny CPU encoder costs, for choosing the CPU recipe (docs/cpu_recipe.md).

Per candidate (width, depth, input size), one Adam step of forward + backward of the whole Any2Full
(`model.train_backbone: true`, or the frozen backbone for the `frozen` row) on a synthetic batch of 4 at
the recipe's crop: the median process CPU time of the steps after the first, on one thread. CPU time,
not wall time, so that a machine shared with other jobs still gives comparable figures; the ratio to the
frozen 126-pixel row (the old recipe, measured at 0.22 s/step on 2 cores with its data loading) projects
each candidate's wall time per step on 2 idle cores. Candidates other than the shipped `vitt` are built
by replacing the `vitt` entry of `trainer.model.dinov2.ENCODERS` in this process only (same module layout
and key names, other width and depth).

    python bench/cpu_recipe.py [--steps 4] [--only NAME,...]
"""

from __future__ import annotations

import argparse
import time

import torch

BASE_S = 0.22  # s/step of the old recipe (frozen vitt, 126 px, batch 4) on 2 cores, data included (issue 32)
VITT = dict(embed_dim=64, depth=4, num_heads=2, tap_layers=(0, 1, 2, 3), features=32, out_channels=(16, 32, 64, 64))


def enc(width: int, depth: int, features: int) -> dict:
    taps = (0, 1, 2, 3) if depth == 4 else tuple(round(i * (depth - 1) / 3) for i in range(4))
    return dict(embed_dim=width, depth=depth, num_heads=2, tap_layers=taps, features=features,
                out_channels=(width // 4, width // 2, width, width))


CANDIDATES = {  # name: (encoder entry, input size, frozen backbone)
    "frozen w64d4@126": (VITT, 126, True),
    "w64d4@126": (VITT, 126, False),
    "w64d4@182": (VITT, 182, False),
    "w64d4@224": (VITT, 224, False),
    "w64d4@252": (VITT, 252, False),
    "w64d6@224": (enc(64, 6, 32), 224, False),
    "w96d4@224": (enc(96, 4, 48), 224, False),
    "w128d4@252": (enc(128, 4, 48), 252, False),
}


def step_cpu_s(entry: dict, size: int, frozen: bool, steps: int) -> tuple[float, int]:
    from trainer.model import dinov2
    from trainer.model.any2full import Any2Full

    saved = dinov2.ENCODERS["vitt"]
    dinov2.ENCODERS["vitt"] = entry
    try:
        torch.manual_seed(0)
        m = Any2Full("vitt", mode="fixed", input_size=size)
    finally:
        dinov2.ENCODERS["vitt"] = saved
    if not frozen:
        m.unfreeze_backbone()
    m.train()
    opt = torch.optim.Adam(m.trainable_parameters(), 1e-4)
    h, w = size, size * 4 // 3 // 14 * 14
    rgb = torch.randn(4, 3, h, w)
    gt = torch.rand(4, 1, h, w) * 3 + 0.5
    raw = gt * (torch.rand_like(gt) < 0.05)
    times = []
    for _ in range(steps):
        c0 = time.process_time()
        out = m(rgb, raw)
        loss = (out["disparity"] - 1 / gt).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.process_time() - c0)
    rest = sorted(times[1:])
    return rest[len(rest) // 2], sum(p.numel() for p in m.parameters())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--only", default="", help="comma-separated candidate names")
    args = ap.parse_args()
    torch.set_num_threads(1)
    names = [n for n in CANDIDATES if not args.only or n in args.only.split(",")]
    base = None
    print("| candidate | params | CPU s/step (1 thread) | x old recipe | projected s/step, 2 idle cores "
          "| steps in 45 min |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in names:
        entry, size, frozen = CANDIDATES[name]
        cpu, n = step_cpu_s(entry, size, frozen, max(2, args.steps))
        base = base or (cpu if name.startswith("frozen") else None)
        ratio = cpu / base if base else float("nan")
        proj = BASE_S * ratio
        fits = int(2700 / proj) if base else "-"
        print(f"| {name} | {n / 1e6:.2f} M | {cpu:.3f} | {ratio:.1f} | {proj:.2f} | {fits} |", flush=True)


if __name__ == "__main__":
    main()
