"""Any2Full (Depth Anything v2 + Scale-Aware Prompt Encoder) and the bare Depth Anything v2 model.

Any2Full (paper Sec. 3; behaviour of the official inference code per `docs/depth_models.md`
sec. 2) turns an RGB image and raw metric depth (0 = missing) into dense metric depth:

1. resize to the model grid: scale = max(S/H, S/W), sides ceil(. / 14) * 14 (S = `input_size`, 518 released);
   RGB bicubic (align_corners=True); depth nearest ("reference") or scatter, which drops no point ("fixed");
2. sparse disparity 1/z, standardized per sample by its mean / unbiased std (detached);
3. DINOv2 encoder; the SAPE runs beside it: sparse-depth patch embedding, Local Enrichment with the MDE
   tokens entering the first prompt block, three Global Propagation blocks at tap_layers[1:] (first masked);
4. Scale Prompt Fusion on taps 1..3, DPT head -> relative disparity (ReLU);
5. least-squares scale/shift in disparity against the sparse points, inversion, clamp to [min, max] depth,
   bilinear (align_corners=True) back to the input size.

Modes:
- "reference": faithful to the release (so released weights give the published predictions): validity by
  `x > min + 1e-6` on the standardized map, nearest resize of depth, `prompt_depth_qk` copied from `qkv`
  at construction (before any weights load), `prompt_detph_norm` frozen (the release's name filter),
  pinverse alignment with 1e-10 jitter drawn from the `generator` passed to `forward` (or the global RNG).
- "fixed" (for training new SAPEs): explicit validity mask (depth > 0), scatter resize, `prompt_depth_qk`
  re-copied from the *loaded* `qkv` by `trainer.model.checkpoint.load_dav2` (`copy_prompt_qk_from_backbone`),
  `prompt_detph_norm` trainable (it is the prompt stream's final norm; freezing it at its init was an
  accident of the release's name filter), float64 normal-equation alignment without jitter (deterministic).

Units: depth in metres; disparity in 1/m (relative disparity: arbitrary affine units).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from trainer.model.alignment import align_to_metric
from trainer.model.dinov2 import ENCODERS, PATCH, DinoVisionTransformer
from trainer.model.dpt import DPTHead
from trainer.model.preprocess import (
    any2full_size,
    depth_to_disparity,
    resize_back,
    resize_depth_nearest,
    resize_depth_scatter,
    resize_rgb,
    standardize_disparity,
)
from trainer.model.sape import ScalePromptFusion, film_mlp

MODES = ("reference", "fixed")
SAPE_MARKERS = ("prompt_depth", "prompt_detph")  # every SAPE parameter name contains one of these


def is_sape_key(name: str) -> bool:
    """True for Any2Full's prompt-encoder parameters (the 86 keys a DA-v2 checkpoint lacks)."""
    return any(m in name for m in SAPE_MARKERS)


def _encoder_config(encoder: str) -> dict:
    if encoder not in ENCODERS:
        raise ValueError(f"unknown encoder {encoder!r}; choose one of {sorted(ENCODERS)}")
    return ENCODERS[encoder]


def validate_inputs(rgb: torch.Tensor, depth: torch.Tensor | None = None) -> None:
    """One clear ValueError for bad model input: shapes, NaN / inf / negative depth, no valid point."""
    if not isinstance(rgb, torch.Tensor) or rgb.ndim != 4 or rgb.shape[1] != 3:
        raise ValueError(f"rgb must be a (B, 3, H, W) tensor, got {tuple(getattr(rgb, 'shape', ()))}")
    if rgb.shape[-2] < 1 or rgb.shape[-1] < 1:
        raise ValueError(f"rgb has an empty image size {tuple(rgb.shape[-2:])}")
    if not torch.isfinite(rgb).all():
        raise ValueError("rgb contains NaN or inf")
    if depth is None:
        return
    if not isinstance(depth, torch.Tensor) or depth.ndim != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must be a (B, 1, H, W) tensor, got {tuple(getattr(depth, 'shape', ()))}")
    if depth.shape[0] != rgb.shape[0] or depth.shape[-2:] != rgb.shape[-2:]:
        raise ValueError(f"rgb/depth size mismatch: rgb {tuple(rgb.shape)} vs depth {tuple(depth.shape)}")
    # One pass: per-sample min and max. NaN propagates into both, +inf shows in the max and -inf in the
    # min; with no negative value, a sample without a point (> 0) has max 0.
    lo, hi = torch.aminmax(depth.detach().flatten(1), dim=1)
    if torch.isnan(hi).any():
        raise ValueError("depth contains NaN (use 0 for 'no measurement')")
    if torch.isinf(hi).any() or torch.isinf(lo).any():
        raise ValueError("depth contains inf (use 0 for 'no measurement')")
    if (lo < 0).any():
        raise ValueError(f"depth contains negative values (min {float(lo.min()):.4g} m; 0 = no measurement)")
    empty = (hi <= 0).nonzero().flatten().tolist()
    if empty:
        raise ValueError(f"depth has no valid point (all zero) in batch sample(s) {empty}")


class DepthAnythingV2(nn.Module):
    """Bare DA-v2 relative-disparity model (`pretrained.*` + `depth_head.*`, keys as the released .pth)."""

    def __init__(self, encoder: str = "vits", input_size: int = 518):
        super().__init__()
        cfg = _encoder_config(encoder)
        self.encoder = encoder
        self.input_size = int(input_size)
        self.pretrained = DinoVisionTransformer(cfg["embed_dim"], cfg["depth"], cfg["num_heads"], cfg["tap_layers"])
        self.depth_head = DPTHead(cfg["embed_dim"], cfg["features"], cfg["out_channels"])

    def forward_net(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, 14gh, 14gw) normalized RGB -> relative disparity (B, 1, 14gh, 14gw)."""
        gh, gw = x.shape[-2] // PATCH, x.shape[-1] // PATCH
        return F.relu(self.depth_head(self.pretrained.forward_features(x), gh, gw))

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) ImageNet-normalized RGB -> relative disparity (B, 1, H, W) (Any2Full's resize rule)."""
        validate_inputs(rgb)
        size = any2full_size(rgb.shape[-2], rgb.shape[-1], self.input_size)
        return resize_back(self.forward_net(resize_rgb(rgb, size)), tuple(rgb.shape[-2:]))


class Any2Full(nn.Module):
    """DA-v2 + SAPE; `state_dict()` keys match the release (`any2full_vits_keys.txt` for vits).

    forward(rgb, depth, generator=None) -> dict with
      pred (B,1,H,W) metric depth [m]; disparity (B,1,H,W) relative disparity before alignment (resized to the
      input size); scale, shift (B,) the disparity fit; model_size (h, w) the grid the network ran at.
    """

    def __init__(self, encoder: str = "vits", mode: str = "reference", min_depth: float = 1e-6,
                 max_depth: float = 1e3, input_size: int = 518):
        super().__init__()
        cfg = _encoder_config(encoder)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not (0 < min_depth < max_depth):
            raise ValueError(f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}")
        if input_size < PATCH:
            raise ValueError(f"input_size must be >= {PATCH}, got {input_size}")
        self.encoder, self.mode = encoder, mode
        self.min_depth, self.max_depth, self.input_size = float(min_depth), float(max_depth), int(input_size)
        c = cfg["embed_dim"]
        n_prompt = len(cfg["tap_layers"]) - 1
        self.pretrained = DinoVisionTransformer(c, cfg["depth"], cfg["num_heads"], cfg["tap_layers"], any2full=True)
        self.pretrained_prompt_depth_fusion = nn.ModuleList([film_mlp(2 * c, c) for _ in range(n_prompt)])
        self.pretrained_prompt_depth_scale = nn.ModuleList([film_mlp(c, c) for _ in range(n_prompt)])
        self.depth_head = DPTHead(c, cfg["features"], cfg["out_channels"])
        # The release clones Q/K from qkv at construction (i.e. from random init); reference mode keeps that.
        self.copy_prompt_qk_from_backbone()
        self.freeze_backbone()

    # ---- parameters -------------------------------------------------------------------------------------
    def copy_prompt_qk_from_backbone(self) -> None:
        """Set every prompt block's `prompt_depth_qk` to the Q/K rows of that block's `qkv`. Call after loading
        DA-v2 weights (the "fixed" behaviour; `load_dav2` does it in fixed mode)."""
        for blk in self.pretrained.blocks:
            if blk.has_prompt:
                blk.attn.copy_prompt_qk_from_qkv()

    def freeze_backbone(self) -> None:
        """Freeze DA-v2 (encoder + DPT head); train only the SAPE. Reference mode freezes `prompt_detph_norm`
        as the release's name filter does; fixed mode trains it."""
        for name, p in self.named_parameters():
            trainable = "prompt_depth" in name or (self.mode == "fixed" and "prompt_detph" in name)
            p.requires_grad_(trainable)

    def unfreeze_backbone(self) -> None:
        """Train DA-v2 (encoder + DPT head) with the SAPE: a backbone with no pretrained weights (the tiny
        CPU recipe, `model.train_backbone`). Reference mode still freezes `prompt_detph_norm`."""
        for name, p in self.named_parameters():
            p.requires_grad_(self.mode == "fixed" or "prompt_detph" not in name)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def parameter_counts(self) -> dict[str, int]:
        """{'dav2': DA-v2 part, 'sape': prompt encoder (all 86 SAPE tensors), 'total', 'trainable'}."""
        counts = {"dav2": 0, "sape": 0, "total": 0, "trainable": 0}
        for name, p in self.named_parameters():
            n = p.numel()
            counts["sape" if is_sape_key(name) else "dav2"] += n
            counts["total"] += n
            counts["trainable"] += n if p.requires_grad else 0
        return counts

    # ---- forward ----------------------------------------------------------------------------------------
    def _backbone_trainable(self) -> bool:
        return any(p.requires_grad for n, p in self.pretrained.named_parameters() if not is_sape_key(n))

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, generator: torch.Generator | None = None) -> dict:
        """rgb (B,3,H,W) ImageNet-normalized float32; depth (B,1,H,W) metric, 0 = missing.

        generator: RNG for the reference-mode alignment jitter (seed it for bit-exact repeats).
        Under graph export (`trainer.export.onnx_graph`) the input checks are skipped (they are data-dependent; the
        graph's wrapper sanitizes depth) and the alignment takes its mask-based closed form."""
        if not torch.compiler.is_exporting():
            validate_inputs(rgb, depth)
        in_size = tuple(rgb.shape[-2:])
        size = any2full_size(*in_size, self.input_size)
        x = resize_rgb(rgb, size)
        if self.mode == "reference":
            d = resize_depth_nearest(depth.to(x.dtype), size)
            valid = None
        else:
            d = resize_depth_scatter(depth.to(x.dtype), size)
            valid = d > 0
        prompt_map = standardize_disparity(depth_to_disparity(d))
        taps, prompts = self.pretrained.forward_with_prompt(x, prompt_map, valid, mde_grad=self._backbone_trainable())
        fused = ScalePromptFusion.apply(self.pretrained_prompt_depth_fusion, self.pretrained_prompt_depth_scale,
                                        taps, prompts)
        rel = F.relu(self.depth_head(fused, size[0] // PATCH, size[1] // PATCH))
        solver = "reference" if self.mode == "reference" else "fixed"
        metric, s, b = align_to_metric(rel, d, self.min_depth, self.max_depth, solver=solver, generator=generator)
        return {
            "pred": resize_back(metric, in_size),
            "disparity": resize_back(rel, in_size),
            "scale": s,
            "shift": b,
            "model_size": size,
        }

    @torch.no_grad()
    def predict(self, rgb: torch.Tensor, depth: torch.Tensor, generator: torch.Generator | None = None) -> dict:
        return self.forward(rgb, depth, generator=generator)

    def forward_relative(self, rgb: torch.Tensor) -> torch.Tensor:
        """Bare DA-v2 relative disparity (B,1,H,W): the frozen backbone + head without any prompt."""
        validate_inputs(rgb)
        in_size = tuple(rgb.shape[-2:])
        size = any2full_size(*in_size, self.input_size)
        x = resize_rgb(rgb, size)
        with torch.set_grad_enabled(torch.is_grad_enabled() and self._backbone_trainable()):
            rel = F.relu(self.depth_head(self.pretrained.forward_features(x), size[0] // PATCH, size[1] // PATCH))
        return resize_back(rel, in_size)


def count_parameters(encoder: str) -> dict[str, int]:
    """Parameter counts of Any2Full for `encoder`, built on the meta device (no memory, no weights)."""
    with torch.device("meta"):
        model = Any2Full(encoder)
    return model.parameter_counts()


# Paper's SAPE overheads (Sec. 4, efficiency table), for comparison with what the model actually holds.
PAPER_SAPE_PARAMS_M = {"vits": 8.9, "vitb": 34.2, "vitl": 60.6}


def parameter_table(encoders: tuple[str, ...] = ("vits", "vitb", "vitl")) -> str:
    """A printable table of DA-v2 / SAPE / total parameters per encoder, next to the paper's SAPE numbers."""
    lines = [f"{'encoder':8} {'DA-v2':>14} {'SAPE':>12} {'total':>14} {'SAPE paper':>11}"]
    for enc in encoders:
        c = count_parameters(enc)
        paper = PAPER_SAPE_PARAMS_M.get(enc)
        lines.append(f"{enc:8} {c['dav2']:>14,} {c['sape']:>12,} {c['total']:>14,} "
                     f"{(f'{paper:.1f} M' if paper else '-'):>11}")
    return "\n".join(lines)
