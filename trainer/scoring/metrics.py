"""Depth-completion metrics on metric depth, the global least-squares alignment, and the
"MDE + least squares" baseline that the paper reports as "Depth Anything".

Over the valid ground-truth pixels Omega of each sample (gt > 0 and finite; or an explicit mask):
  absrel = mean |p - g| / g                     (paper Supp. "Evaluation Metrics")
  rmse   = sqrt(mean (p - g)^2)  [m]            (paper)
  mae    = mean |p - g|          [m]
  irmse  = sqrt(mean (1000/p - 1000/g)^2) [1/km]  (KITTI depth-completion convention)
  d125   = fraction with max(p/g, g/p) < 1.25
  d105   = fraction with max(p/g, g/p) < 1.05   (OMNI-DC's robust-DC thresholds include 1.05)
Per-sample values are averaged over the samples (the usual per-image protocol); a prediction <= 0 counts
as an infinite ratio (fails every delta) and contributes its true error to absrel / rmse / mae.
"""

from __future__ import annotations

import numpy as np
import torch

from trainer.model.alignment import align_to_metric

METRIC_KEYS = ("absrel", "rmse", "mae", "irmse", "d125", "d105")


def _as_batch(x) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).detach().double()
    if t.ndim == 2:
        t = t[None, None]
    elif t.ndim == 3:
        t = t[:, None]
    if t.ndim != 4 or t.shape[1] != 1:
        raise ValueError(f"depth maps must be (H, W), (B, H, W) or (B, 1, H, W), got {tuple(t.shape)}")
    return t


def depth_metrics(pred, gt, valid=None, reduction: str = "mean") -> dict:
    """Metrics of predicted vs ground-truth metric depth (metres). reduction 'mean' -> floats averaged over
    samples with valid ground truth; 'none' -> per-sample lists (NaN for samples without valid pixels)."""
    p, g = _as_batch(pred), _as_batch(gt)
    if p.shape != g.shape:
        raise ValueError(f"pred/gt size mismatch: {tuple(p.shape)} vs {tuple(g.shape)}")
    m = torch.isfinite(g) & (g > 0)
    if valid is not None:
        m = m & _as_batch(valid).bool()
    if reduction not in ("mean", "none"):
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
    per = {k: [] for k in METRIC_KEYS}
    for i in range(p.shape[0]):
        mi = m[i]
        if not bool(mi.any()):
            for k in METRIC_KEYS:
                per[k].append(float("nan"))
            continue
        pi, gi = p[i][mi], g[i][mi]
        err = pi - gi
        pos = pi > 0
        safe_p = torch.where(pos, pi, torch.ones_like(pi))
        ratio = torch.where(pos, torch.maximum(safe_p / gi, gi / safe_p), torch.full_like(pi, float("inf")))
        inv_err = torch.where(pos, 1000.0 / safe_p, torch.full_like(pi, float("inf"))) - 1000.0 / gi
        per["absrel"].append(float((err.abs() / gi).mean()))
        per["rmse"].append(float(err.pow(2).mean().sqrt()))
        per["mae"].append(float(err.abs().mean()))
        per["irmse"].append(float(inv_err.pow(2).mean().sqrt()))
        per["d125"].append(float((ratio < 1.25).double().mean()))
        per["d105"].append(float((ratio < 1.05).double().mean()))
    if reduction == "none":
        return per
    present = [i for i, v in enumerate(per["rmse"]) if v == v]
    if not present:
        raise ValueError("depth_metrics: no valid ground-truth pixel in any sample")
    return {k: float(np.mean([per[k][i] for i in present])) for k in METRIC_KEYS}


def align_least_squares(rel_disparity: torch.Tensor, sparse_depth: torch.Tensor, min_depth: float = 1e-6,
                        max_depth: float = 1e3) -> torch.Tensor:
    """One global scale/shift per image in disparity (deterministic float64 fit, see `trainer.model.alignment`)
    from the relative disparity (B,1,H,W) and sparse metric depth on the same grid -> metric depth (B,1,H,W),
    clamped to [min_depth, max_depth]. Degenerate inputs (one point, constant values) give finite results."""
    if rel_disparity.shape != sparse_depth.shape:
        raise ValueError(f"rel_disparity/sparse_depth size mismatch: {tuple(rel_disparity.shape)} vs "
                         f"{tuple(sparse_depth.shape)}")
    depth, _, _ = align_to_metric(rel_disparity, sparse_depth, min_depth, max_depth, solver="fixed")
    return depth


@torch.no_grad()
def mde_ls_baseline(model, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """The "MDE + least squares" baseline: bare DA-v2 relative disparity of `model` (an Any2Full; its
    `forward_relative`) aligned globally to the sparse depth at the input resolution, clamped to the model's
    depth range. rgb (B,3,H,W) ImageNet-normalized, depth (B,1,H,W) metric, 0 = missing."""
    from trainer.model.any2full import validate_inputs

    validate_inputs(rgb, depth)
    rel = model.forward_relative(rgb)
    return align_least_squares(rel, depth.to(rel.dtype), model.min_depth, model.max_depth)
