"""Input preparation for Depth Anything v2 / Any2Full: ImageNet normalization, the resize rules,
sparse-depth resampling, depth <-> disparity and the per-sample disparity standardization.

Sources (see `docs/depth_models.md`):
- ImageNet statistics and the DA-v2 "lower_bound" resize: Depth-Anything-V2 `util/transform.py` (sec. 1.4).
- The Any2Full resize (`resize_to_multiple`, mode 'resize'), disparity conversion and `get_depth_bias_scale`
  standardization: Any2Full `model/ours/any2full.py` (sec. 2.2).

Units: depth in metres (0 = no measurement), disparity in 1/m. Tensors are (B, C, H, W) float32.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PATCH = 14  # DINOv2 patch size: every model input side is a multiple of it.


def normalize_rgb(rgb01: torch.Tensor) -> torch.Tensor:
    """RGB in [0, 1], (B, 3, H, W) or (3, H, W) -> ImageNet-normalized float32 of the same shape."""
    x = torch.as_tensor(rgb01, dtype=torch.float32)
    if x.ndim not in (3, 4) or x.shape[-3] != 3:
        raise ValueError(f"normalize_rgb: expected (B, 3, H, W) or (3, H, W), got {tuple(x.shape)}")
    shape = (3, 1, 1)
    mean = torch.tensor(IMAGENET_MEAN, dtype=x.dtype, device=x.device).view(shape)
    std = torch.tensor(IMAGENET_STD, dtype=x.dtype, device=x.device).view(shape)
    return (x - mean) / std


def any2full_size(height: int, width: int, input_size: int = 518, multiple: int = PATCH) -> tuple[int, int]:
    """The Any2Full model resolution for an (H, W) input: scale = max(S/H, S/W), each side becomes
    ceil(side * scale / 14) * 14 (S = input_size, 518 in the release). 480x640 -> 518x700,
    352x1216 -> 518x1792.

    Computed in exact integer arithmetic: the float expression `ceil(side * (S / short) / 14)` can land one
    ulp above an integer and jump a whole patch (it does for S=126 at H=54); the integer form is the rule
    the release intends and equals the float one wherever that one is not off by an ulp (all sizes at S=518).
    """
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got {height}x{width}")
    short = min(height, width)
    # side * S / short / multiple, rounded up, without floating point.
    out_h = -(-height * input_size // (short * multiple)) * multiple
    out_w = -(-width * input_size // (short * multiple)) * multiple
    return int(out_h), int(out_w)


def dav2_size(height: int, width: int, input_size: int = 518, multiple: int = PATCH) -> tuple[int, int]:
    """DA-v2's own reference rule (`Resize(keep_aspect_ratio, ensure_multiple_of=14, 'lower_bound')`):
    scale so both sides >= S, round each side to the nearest multiple of 14, round up if that falls below S.
    Documented for comparison; Any2Full (and this model) uses `any2full_size`."""
    scale = max(input_size / height, input_size / width)

    def fit(x: float) -> int:
        y = round(x / multiple) * multiple
        if y < input_size:
            y = math.ceil(x / multiple) * multiple
        return int(y)

    return fit(height * scale), fit(width * scale)


def resize_rgb(rgb: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bicubic resize with align_corners=True, as the Any2Full release does (torch, not cv2)."""
    if tuple(rgb.shape[-2:]) == tuple(size):
        return rgb
    return F.interpolate(rgb, size=size, mode="bicubic", align_corners=True)


def resize_depth_nearest(depth: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Nearest-neighbour resize (reference mode). Downsampling drops points, upsampling duplicates them."""
    if tuple(depth.shape[-2:]) == tuple(size):
        return depth
    return F.interpolate(depth, size=size, mode="nearest")


def resize_depth_scatter(depth: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Sparse-aware resize ("fixed" mode): every valid pixel (d > 0) is placed at the target pixel that
    contains its scaled centre, floor((r + 0.5) * H'/H), floor((c + 0.5) * W'/W). No point is dropped; when
    several land in one target pixel (downsampling) the nearest surface wins (z-buffer, minimum depth), so
    foreground/background mixtures never create depths that were not measured. Upsampling places each
    point once and leaves the new pixels empty (sparsity is preserved, not densified)."""
    b, c, h, w = depth.shape
    oh, ow = size
    if (h, w) == (oh, ow):
        return depth
    # floor((r + 0.5) * oh / h) in exact integer arithmetic.
    rows = ((2 * torch.arange(h, device=depth.device) + 1) * oh) // (2 * h)
    cols = ((2 * torch.arange(w, device=depth.device) + 1) * ow) // (2 * w)
    target = (rows[:, None] * ow + cols[None, :]).reshape(-1)  # (h*w,) flat index in the output grid
    flat = depth.reshape(b * c, h * w)
    big = torch.finfo(depth.dtype).max
    vals = torch.where(flat > 0, flat, torch.full_like(flat, big))
    out = torch.full((b * c, oh * ow), big, dtype=depth.dtype, device=depth.device)
    out.scatter_reduce_(1, target.expand(b * c, -1), vals, reduce="amin", include_self=True)
    out = torch.where(out < big, out, torch.zeros_like(out))
    return out.reshape(b, c, oh, ow)


def resize_back(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear, align_corners=True: how the release maps predictions back to the input size."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


def depth_to_disparity(depth: torch.Tensor) -> torch.Tensor:
    """1 / (d + 1e-8) where d > 0, else 0 (negatives clamped to 0 first). The release uses the same
    function in both directions; the 1e-8 is its constant."""
    d = depth.clamp(min=0)
    return torch.where(d > 0, 1.0 / (d + 1e-8), torch.zeros_like(d))


def disparity_stats(disp: torch.Tensor, valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample mean and unbiased std of the valid disparities (default: the non-zero ones), (B,1,1,1),
    detached, as `get_depth_bias_scale`: std falls back to 1 when it is NaN, zero or there is one point;
    with no point mean = 0, std = 1."""
    b = disp.shape[0]
    flat = disp.detach().reshape(b, -1)
    m = (flat != 0) if valid is None else valid.reshape(b, -1).bool()
    n = m.sum(dim=1).to(flat.dtype)
    safe_n = n.clamp(min=1)
    mean = torch.where(m, flat, torch.zeros_like(flat)).sum(1) / safe_n
    var = torch.where(m, (flat - mean[:, None]) ** 2, torch.zeros_like(flat)).sum(1) / (n - 1).clamp(min=1)
    std = var.sqrt()
    bad = (n < 2) | ~torch.isfinite(std) | (std == 0)
    std = torch.where(bad, torch.ones_like(std), std)
    mean = torch.where(n > 0, mean, torch.zeros_like(mean))
    return mean.view(b, 1, 1, 1), std.view(b, 1, 1, 1)


def standardize_disparity(disp: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """(disp - mean) / std with `disparity_stats`; applied to every pixel, so invalid pixels hold
    -mean/std (the release relies on that: they are the per-sample minimum)."""
    mean, std = disparity_stats(disp, valid)
    return (disp - mean) / std
