"""Any2Full training losses on normalized disparity (paper Supp. "Loss Definition").

Notation: for each sample, disparity g = 1/z on the valid ground-truth pixels Omega (z > 0, finite) and
the model's relative disparity p; both are standardized over Omega, x~ = (x - mean_Omega(x)) / std_Omega(x)
(unbiased std; the prediction's statistics keep their gradient, so the terms are invariant to any positive
scale and any shift of p). Omega_s = sparse-input pixels (sparse > 0) inside Omega.

  L_ssi    = 1/|Omega| sum_Omega |p~ - g~|
  L_gm     = 1/|Omega| sum (|dx p~ - dx g~| + |dy p~ - dy g~|)   over neighbour pairs with both pixels in Omega
  L_anchor = 1/|Omega_s| sum_Omega_s |p^ - s^|  with p^, s^ the prediction and the *sparse input's* disparity
             standardized over Omega_s (the SSI loss restricted to the anchors: consistency with what the
             sensor measured); a sample with fewer than 2 anchors contributes nothing
  L_rssim  = 1/|Omega| sum_Omega (1 - SSIM_3x3(g~, p~)), SSIM with mask-weighted 3x3 local statistics and
             the standard constants C1 = 0.01^2, C2 = 0.03^2 (Wang et al. 2004, L = 1)
  L        = 0.5 L_ssi + 0.5 L_gm + 0.5 L_anchor + 0.5 L_rssim  (lambda_1..4 = 0.5, paper)

Each term is averaged over the samples of the batch that have at least one valid pixel (two anchors for
L_anchor). Inputs: (B, 1, H, W) tensors; depth in metres, 0 = invalid.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

STD_FLOOR = 1e-6  # standardization guard: a constant map normalizes to 0 instead of dividing by 0
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def valid_depth(depth: torch.Tensor) -> torch.Tensor:
    """Pixels with a usable depth: finite and > 0."""
    return torch.isfinite(depth) & (depth > 0)


def inverse_depth(depth: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """1/z on `valid`, 0 elsewhere (no inf, no NaN, safe to differentiate through `where`)."""
    safe = torch.where(valid, depth, torch.ones_like(depth))
    return torch.where(valid, 1.0 / safe, torch.zeros_like(depth))


def standardize(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-sample (x - mean) / std over `mask` (unbiased std, floored at 1e-6); 0 outside the mask.
    Gradients flow through the statistics."""
    b = x.shape[0]
    m = mask.to(x.dtype)
    x = torch.where(mask, x, torch.zeros_like(x))  # values outside the mask (even inf) never enter
    n = m.flatten(1).sum(1).view(b, 1, 1, 1)
    mean = x.flatten(1).sum(1).view(b, 1, 1, 1) / n.clamp(min=1)
    sq = torch.where(mask, (x - mean) ** 2, torch.zeros_like(x))
    var = sq.flatten(1).sum(1).view(b, 1, 1, 1) / (n - 1).clamp(min=1)
    std = var.clamp(min=0).sqrt().clamp(min=STD_FLOOR)
    return torch.where(mask, (x - mean) / std, torch.zeros_like(x))


def _batch_mean(per_sample: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """Mean over the samples that have support; 0 (with a graph) when none has."""
    w = present.to(per_sample.dtype)
    return (per_sample * w).sum() / w.sum().clamp(min=1)


def _check(pred: torch.Tensor, *others: torch.Tensor) -> None:
    for t in (pred, *others):
        if t.ndim != 4 or t.shape[1] != 1:
            raise ValueError(f"loss inputs must be (B, 1, H, W), got {tuple(t.shape)}")
        if t.shape != pred.shape:
            raise ValueError(f"loss input size mismatch: {tuple(pred.shape)} vs {tuple(t.shape)}")


class _DenseDisparityLoss(nn.Module):
    """A loss over all valid ground-truth pixels in standardized disparity: `forward(pred_disparity,
    gt_depth)` converts the metric ground truth to disparity, standardizes both over the valid mask
    and hands them to the subclass's `term(pred_n, gt_n, mask)`."""

    def term(self, pred_n: torch.Tensor, gt_n: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, pred_disparity: torch.Tensor, gt_depth: torch.Tensor) -> torch.Tensor:
        _check(pred_disparity, gt_depth)
        mask = valid_depth(gt_depth)
        return self.term(standardize(pred_disparity, mask), standardize(inverse_depth(gt_depth, mask), mask), mask)


class SSIL1Loss(_DenseDisparityLoss):
    """L_ssi = 1/|Omega| sum_Omega |p~ - g~| (scale-and-shift-invariant L1 on standardized disparity)."""

    def term(self, pred_n: torch.Tensor, gt_n: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        m = mask.to(pred_n.dtype)
        n = m.flatten(1).sum(1)
        per = ((pred_n - gt_n).abs() * m).flatten(1).sum(1) / n.clamp(min=1)
        return _batch_mean(per, n > 0)


class GradientMatchingLoss(_DenseDisparityLoss):
    """L_gm = 1/|Omega| sum (|dx p~ - dx g~| + |dy p~ - dy g~|), forward differences whose two pixels are
    both valid; `scales` > 1 adds the MiDaS multi-scale variant (every 2^k-th pixel), averaged."""

    def __init__(self, scales: int = 1):
        super().__init__()
        if scales < 1:
            raise ValueError(f"scales must be >= 1, got {scales}")
        self.scales = scales

    def _single(self, pred_n, gt_n, mask):
        r = (pred_n - gt_n) * mask.to(pred_n.dtype)
        m = mask.to(pred_n.dtype)
        mx = m[..., :, 1:] * m[..., :, :-1]
        my = m[..., 1:, :] * m[..., :-1, :]
        gx = ((r[..., :, 1:] - r[..., :, :-1]).abs() * mx).flatten(1).sum(1)
        gy = ((r[..., 1:, :] - r[..., :-1, :]).abs() * my).flatten(1).sum(1)
        n = m.flatten(1).sum(1)
        return (gx + gy) / n.clamp(min=1), n > 0

    def term(self, pred_n: torch.Tensor, gt_n: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        total = 0
        for k in range(self.scales):
            step = 2**k
            per, present = self._single(pred_n[..., ::step, ::step], gt_n[..., ::step, ::step],
                                        mask[..., ::step, ::step])
            total = total + _batch_mean(per, present)
        return total / self.scales


class AnchorL1Loss(nn.Module):
    """L_anchor = 1/|Omega_s| sum_Omega_s |p^ - s^|, prediction and sparse-input disparity both standardized
    over the anchors Omega_s (sparse > 0, and inside the valid ground truth when `gt_depth` is given)."""

    def forward(self, pred_disparity: torch.Tensor, sparse_depth: torch.Tensor,
                gt_depth: torch.Tensor | None = None) -> torch.Tensor:
        _check(pred_disparity, sparse_depth)
        anchors = valid_depth(sparse_depth)
        if gt_depth is not None:
            _check(pred_disparity, gt_depth)
            anchors = anchors & valid_depth(gt_depth)
        m = anchors.to(pred_disparity.dtype)
        n = m.flatten(1).sum(1)
        p = standardize(pred_disparity, anchors)
        s = standardize(inverse_depth(sparse_depth, anchors), anchors)
        per = ((p - s).abs() * m).flatten(1).sum(1) / n.clamp(min=1)
        return _batch_mean(per, n >= 2)


class RelativeSSIMLoss(_DenseDisparityLoss):
    """L_rssim = 1/|Omega| sum_Omega (1 - SSIM(g~, p~)) in 3x3 windows; local means/variances/covariance use only
    the valid pixels of each window (mask-weighted), so invalid ground truth never enters the statistics."""

    def __init__(self, window: int = 3):
        super().__init__()
        if window % 2 != 1:
            raise ValueError(f"SSIM window must be odd, got {window}")
        self.window = window

    def _local(self, x: torch.Tensor, w: torch.Tensor, wsum: torch.Tensor) -> torch.Tensor:
        k, pad = self.window, self.window // 2
        return F.avg_pool2d(x * w, k, stride=1, padding=pad, count_include_pad=True) / wsum

    def term(self, pred_n: torch.Tensor, gt_n: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        w = mask.to(pred_n.dtype)
        k, pad = self.window, self.window // 2
        wsum = F.avg_pool2d(w, k, stride=1, padding=pad, count_include_pad=True).clamp(min=1e-12)
        mu_p, mu_g = self._local(pred_n, w, wsum), self._local(gt_n, w, wsum)
        var_p = (self._local(pred_n * pred_n, w, wsum) - mu_p * mu_p).clamp(min=0)
        var_g = (self._local(gt_n * gt_n, w, wsum) - mu_g * mu_g).clamp(min=0)
        cov = self._local(pred_n * gt_n, w, wsum) - mu_p * mu_g
        ssim = ((2 * mu_p * mu_g + SSIM_C1) * (2 * cov + SSIM_C2)) / (
            (mu_p * mu_p + mu_g * mu_g + SSIM_C1) * (var_p + var_g + SSIM_C2))
        n = w.flatten(1).sum(1)
        # SSIM <= 1; the clamp only removes rounding below zero.
        per = ((1 - ssim).clamp(min=0) * w).flatten(1).sum(1) / n.clamp(min=1)
        return _batch_mean(per, n > 0)


class Any2FullLoss(nn.Module):
    """Weighted sum lambda_1 L_ssi + lambda_2 L_gm + lambda_3 L_anchor + lambda_4 L_rssim (paper: all 0.5).

    forward(pred_disparity, gt_depth, sparse_depth) -> (total, {"ssi", "gm", "anchor", "rssim", "total"});
    pred_disparity is the model's `disparity` output (relative, any affine units); gt_depth / sparse_depth are
    metric (0 = invalid). The dict holds detached values for logging."""

    def __init__(self, weights: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 0.5), gm_scales: int = 1):
        super().__init__()
        if len(weights) != 4 or any(w < 0 for w in weights):
            raise ValueError(f"weights must be four non-negative numbers, got {weights}")
        self.weights = tuple(float(w) for w in weights)
        self.ssi = SSIL1Loss()
        self.gm = GradientMatchingLoss(scales=gm_scales)
        self.anchor = AnchorL1Loss()
        self.rssim = RelativeSSIMLoss()

    def forward(self, pred_disparity: torch.Tensor, gt_depth: torch.Tensor, sparse_depth: torch.Tensor):
        _check(pred_disparity, gt_depth, sparse_depth)
        mask = valid_depth(gt_depth)
        if not bool(mask.any()):
            raise ValueError("loss: no valid ground-truth pixel in the batch")
        pred_n = standardize(pred_disparity, mask)
        gt_n = standardize(inverse_depth(gt_depth, mask), mask)
        terms = {
            "ssi": self.ssi.term(pred_n, gt_n, mask),
            "gm": self.gm.term(pred_n, gt_n, mask),
            "anchor": self.anchor(pred_disparity, sparse_depth, gt_depth),
            "rssim": self.rssim.term(pred_n, gt_n, mask),
        }
        total = sum(w * terms[k] for w, k in zip(self.weights, ("ssi", "gm", "anchor", "rssim")))
        logs = {k: v.detach() for k, v in terms.items()}
        logs["total"] = total.detach()
        return total, logs
