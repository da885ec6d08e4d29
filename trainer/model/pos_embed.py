"""Position-embedding resizing shared by the ViT encoder (`trainer.model.dinov2`) and the SAPE's sparse-depth
patch embedding (`trainer.model.sape`): both carry a CLS + square-grid embedding trained at 518 pixels and
resize it to the input's patch grid by DINOv2's rule.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def interpolate_pos_embed(pos_embed: torch.Tensor, grid_h: int, grid_w: int, offset: float = 0.1) -> torch.Tensor:
    """Resize a (1, 1 + M*M, C) CLS + square-grid position embedding to (1, 1 + gh*gw, C).

    DINOv2's rule: bicubic (no antialias) with scale_factor ((gh + 0.1)/M, (gw + 0.1)/M); the 0.1 offset
    makes the floor of the output size land on (gh, gw) despite float rounding. Returned unchanged if the
    grid already matches (DINOv2 skips only for square inputs of the native size; identical result)."""
    n = pos_embed.shape[1] - 1
    m = int(math.isqrt(n))
    if m * m != n:
        raise ValueError(f"position embedding with {n} patch entries is not a square grid")
    if grid_h == m and grid_w == m:
        return pos_embed
    dtype = pos_embed.dtype
    pe = pos_embed.float()
    cls_pe, grid_pe = pe[:, :1], pe[:, 1:]
    dim = pe.shape[-1]
    grid_pe = grid_pe.reshape(1, m, m, dim).permute(0, 3, 1, 2)
    grid_pe = F.interpolate(grid_pe, scale_factor=((grid_h + offset) / m, (grid_w + offset) / m),
                            mode="bicubic", antialias=False)
    if tuple(grid_pe.shape[-2:]) != (grid_h, grid_w):
        raise RuntimeError(f"position embedding resized to {tuple(grid_pe.shape[-2:])}, wanted {(grid_h, grid_w)}")
    grid_pe = grid_pe.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, dim)
    return torch.cat([cls_pe, grid_pe], dim=1).to(dtype)
