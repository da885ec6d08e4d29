"""Global scale-and-shift fit in disparity space: relative disparity -> metric depth.

Physical model: the network predicts disparity (1/z) up to an unknown affine map. With the sparse metric
points z_j (disparity t_j = 1/z_j) and predictions a_j at the same pixels, one (s, b) per image minimises
sum_j (s * a_j + b - t_j)^2 (closed form, MiDaS / Ranftl et al. 2020); then depth = 1 / max(s * a + b, 1/max)
clamped to [min_depth, max_depth] (the release's clamping, `docs/depth_models.md` §2.7).

Two solvers:
- "reference": the release's `torch.pinverse` of [a, 1] in float32 after adding 1e-10 * U(0, 1) jitter to
  the prediction map; the jitter's random numbers come from the `generator` passed in (or torch's global
  RNG), so a seeded generator reproduces outputs bit-exactly.
- "fixed": float64 normal equations, no jitter (deterministic). Degenerate cases fall back explicitly:
  one point, or predictions with no spread at the points -> scale-only fit s = sum(a t) / sum(a^2), b = 0
  (keeps depth ratios of the prediction); if that is undefined too (all a = 0) -> s = 0, b = mean(t)
  (a flat plane at the points' mean disparity). Constant sparse depth with varying predictions gives the
  least-squares answer s ~ 0, b = 1/z: a flat map at that depth. Never NaN.

Points are pixels whose sparse disparity exceeds 1e-5 (the release's threshold, i.e. depth < 1e5 m).
"""

from __future__ import annotations

import torch

from trainer.model.preprocess import depth_to_disparity

POINT_EPS = 1e-5  # sparse disparity threshold for a fitting point (release constant)
JITTER = 1e-10  # release: pred + 1e-10 * rand before pinverse


class AlignmentError(ValueError):
    """No usable sparse point for the scale/shift fit."""


def fit_scale_shift(pred: torch.Tensor, target: torch.Tensor, points: torch.Tensor, solver: str = "fixed",
                    generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sample (s, b) with s * pred + b ~ target on `points`.

    pred, target: (B, 1, H, W) disparities; points: (B, 1, H, W) bool. Returns (s, b) as (B,) tensors and the
    prediction actually used (jittered for "reference"). Raises AlignmentError naming the sample that has
    no point."""
    if solver not in ("reference", "fixed"):
        raise ValueError(f"solver must be 'reference' or 'fixed', got {solver!r}")
    if torch.compiler.is_exporting():
        s, b = fit_scale_shift_masked(pred, target, points)
        return s, b, pred
    if solver == "reference":
        noise = torch.rand(pred.shape, generator=generator, dtype=pred.dtype,
                           device=generator.device if generator is not None else pred.device)
        pred = pred + JITTER * noise.to(pred.device)
    scales, shifts = [], []
    for i in range(pred.shape[0]):
        m = points[i].reshape(-1)
        n = int(m.sum())
        if n == 0:
            raise AlignmentError(f"sample {i}: no sparse depth point left for the scale/shift fit")
        a = pred[i].reshape(-1)[m]
        t = target[i].reshape(-1)[m]
        if solver == "reference":
            design = torch.stack([a, torch.ones_like(a)], dim=1)  # (n, 2)
            sol = torch.linalg.pinv(design) @ t[:, None]
            s, b = sol[0, 0], sol[1, 0]
        else:
            s, b = _normal_equations(a.double(), t.double())
            s, b = s.to(pred.dtype), b.to(pred.dtype)
        scales.append(s)
        shifts.append(b)
    return torch.stack(scales), torch.stack(shifts), pred


def fit_scale_shift_masked(pred: torch.Tensor, target: torch.Tensor, points: torch.Tensor
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """The "fixed" solver as masked float64 sums over the whole batch: no boolean indexing, no per-sample
    loop, no exception, so it traces into a static graph (ONNX export uses it for both modes; for
    "reference" it replaces the 1e-10-jittered float32 pinverse by the same least-squares solution in
    float64). Degenerate cases fall back as in `_normal_equations`; a sample with no point gets
    s = b = 0, i.e. max_depth everywhere (a graph cannot raise)."""
    a = pred.detach().double().flatten(1)
    t = target.detach().double().flatten(1)
    m = points.flatten(1).to(a.dtype)
    n = m.sum(1)
    safe_n = n.clamp(min=1)
    ma, mt = (a * m).sum(1) / safe_n, (t * m).sum(1) / safe_n
    da = (a - ma[:, None]) * m
    var = (da * da).sum(1)
    cov = (da * (t - mt[:, None])).sum(1)
    aa, at = (a * a * m).sum(1), (a * t * m).sum(1)
    spread = (n >= 2) & (var > 1e-12 * aa.clamp(min=1e-300))
    s_lin = cov / torch.where(spread, var, torch.ones_like(var))
    has_a = aa > 0
    zero = torch.zeros_like(aa)
    s = torch.where(spread, s_lin, torch.where(has_a, at / torch.where(has_a, aa, torch.ones_like(aa)), zero))
    b = torch.where(spread, mt - s_lin * ma, torch.where(has_a, zero, mt))
    return s.to(pred.dtype), b.to(pred.dtype)


def _normal_equations(a: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    n = a.numel()
    a, t = a.detach(), t.detach()  # the fit is a closed-form target, not part of the training graph
    ma, mt = a.mean(), t.mean()
    var = ((a - ma) ** 2).sum()
    # Relative spread test: float64 leaves ~1e-16 relative noise; 1e-12 marks "no spread".
    if n >= 2 and var > 1e-12 * max(float((a * a).sum()), 1e-300):
        s = ((a - ma) * (t - mt)).sum() / var
        return s, mt - s * ma
    aa = (a * a).sum()
    if aa > 0:
        return (a * t).sum() / aa, torch.zeros((), dtype=a.dtype)
    return torch.zeros((), dtype=a.dtype), mt


def disparity_to_metric(disp: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """depth = 1 / max(disp, 1/max_depth), then clamped to [min_depth, max_depth] (release rule)."""
    return (1.0 / disp.clamp(min=1.0 / max_depth)).clamp(min_depth, max_depth)


def align_to_metric(rel_disparity: torch.Tensor, sparse_depth: torch.Tensor, min_depth: float = 1e-6,
                    max_depth: float = 1e3, solver: str = "fixed", generator: torch.Generator | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Relative disparity (B, 1, H, W) + sparse metric depth on the same grid -> (metric depth, s, b).

    Always computed in float32 or better, outside any autocast region (a bf16 solve would keep ~3 digits of
    the scale)."""
    rel = rel_disparity.float() if rel_disparity.dtype in (torch.float16, torch.bfloat16) else rel_disparity
    with torch.autocast(device_type=rel.device.type, enabled=False):
        target = depth_to_disparity(sparse_depth.to(rel.dtype))
        points = target > POINT_EPS
        s, b, used = fit_scale_shift(rel, target, points, solver=solver, generator=generator)
        disp = s.view(-1, 1, 1, 1) * used + b.view(-1, 1, 1, 1)
        return disparity_to_metric(disp, min_depth, max_depth), s, b
