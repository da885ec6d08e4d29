"""A trained model out of this repository, in the official layout (the `trainer export` command:
`trainer.commands.export`).

  trainer export --format official                  # the newest run -> <run>/Any2Full_<encoder>_custom.pth
  trainer export --checkpoint runs/x/model.safetensors --format official --out Any2Full_vits_custom.pth
  trainer export --checkpoint runs/x --format onnx --out any2full.onnx --height 480 --width 640

--checkpoint takes what `trainer eval` takes (`trainer.run.resolve`): nothing (the newest run under runs/), a fit run
folder, one checkpoint folder, our `.safetensors` model file, or an official Any2Full `.pth` / `.pth.tar`.

official: every tensor of the model under the release's key names (those of `trainer.model.any2full.Any2Full`, checked
against the release's manifest by tests/trainer/test_model.py; 325 keys for ViT-S) as a plain state_dict written with
`torch.save`: the official `run_any2full.py` loads it with `strict=True` (it also accepts a plain dict) and so
does `trainer.model.checkpoint`. The file is reloaded through `trainer.model.checkpoint.model_from_checkpoint`
and compared tensor by tensor (bit-exact or the export fails).
The official runtime is this repository's "reference" mode, while models are trained in "fixed" mode; the
two differ in the validity rule (x > min + 1e-6 vs depth > 0), the depth resize (nearest vs scatter) and the
alignment solver (jittered float32 pinverse vs float64 normal equations). The prompt Q/K copy does not differ
once weights are loaded: the release clones Q/K at construction and the strict load then overwrites them with
the exported (trained) values. The export measures that gap on held-out samples (`--data`, else the
validation split of the data named in the checkpoint's config) and prints AbsREL of the reference-mode output
against the fixed-mode output, and of each against ground truth.

onnx: `trainer.export.onnx_graph` (preprocessing, network and alignment in one graph, fixed H x W); the export runs
onnxruntime on a random input and prints its largest relative difference to torch.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import torch

from trainer.errors import CLIError

FORMATS = ("official", "onnx")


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
    from trainer.model.checkpoint import model_from_checkpoint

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
    from trainer.evaluation.protocol import open_eval_data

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
    from trainer.run.runtime import to_model_inputs
    from trainer.scoring.metrics import depth_metrics
    from trainer.scoring.score import sample_batch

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
        batch = sample_batch(s, [raw])  # copies the loader's read-only views where torch would share them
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
