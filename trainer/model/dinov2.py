"""DINOv2 ViT encoder as Depth Anything v2 uses it, with Any2Full's prompt blocks (Global Propagation).

Structure and parameter names follow the DINOv2 / DA-v2 / Any2Full releases so their checkpoints load
strictly (`docs/depth_models.md` §1.2, 2.4-2.5, 2.8):
patch 14, `pos_embed` for a 518-pixel (37x37) grid plus CLS, LayerScale, no register tokens, flat
`blocks.i`, final `norm`; bicubic position-embedding interpolation with DINOv2's 0.1 offset.

Any2Full adds, inside this module (prefix `pretrained.`):
- `prompt_depth_embedding` (`trainer.model.sape.SparseDepthEmbed`; both resize position embeddings with
  `trainer.model.pos_embed`),
- in the blocks at `tap_layers[1:]`: `attn.prompt_depth_{norm,bias,proj,qk}` and
  `prompt_depth_{mlp,norm2,ls2}` (`PromptAttention` / the prompt half of `Block`),
- `prompt_detph_norm` (sic; the release's spelling, kept so released checkpoints load strictly).

Written for this project from the published description; not a copy of the upstream code.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from trainer.model.pos_embed import interpolate_pos_embed
from trainer.model.sape import SparseDepthEmbed

# Encoder configurations (DA-v2 sec. 1.1). "vitt" is ours: a tiny encoder with the same module
# structure and names for CPU tests and the tiny training config; no official checkpoint exists for it.
ENCODERS: dict[str, dict] = {
    "vitt": dict(embed_dim=64, depth=4, num_heads=2, tap_layers=(0, 1, 2, 3), features=32,
                 out_channels=(16, 32, 64, 64)),
    "vits": dict(embed_dim=384, depth=12, num_heads=6, tap_layers=(2, 5, 8, 11), features=64,
                 out_channels=(48, 96, 192, 384)),
    "vitb": dict(embed_dim=768, depth=12, num_heads=12, tap_layers=(2, 5, 8, 11), features=128,
                 out_channels=(96, 192, 384, 768)),
    "vitl": dict(embed_dim=1024, depth=24, num_heads=16, tap_layers=(4, 11, 17, 23), features=256,
                 out_channels=(256, 512, 1024, 1024)),
}

PATCH = 14
IMG_SIZE = 518  # DINOv2 training resolution: pos_embed covers a 37x37 grid
# DINOv2 LayerNorm epsilon. The prompt LayerNorms use it too: an assumption (the reference notes do not
# give their epsilon); with unit-scale tokens 1e-6 vs PyTorch's default 1e-5 changes outputs by ~1e-6.
LN_EPS = 1e-6


class PatchEmbed(nn.Module):
    """14x14 non-overlapping patches -> C-dim tokens (Conv2d kernel = stride = 14)."""

    def __init__(self, embed_dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=PATCH, stride=PATCH)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class LayerScale(nn.Module):
    """Per-channel residual scale `gamma` (DINOv2 init 1.0)."""

    def __init__(self, dim: int, init_values: float = 1.0):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init_values)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    """Linear(C, 4C) - GELU - Linear(4C, C)."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


def _heads(x: torch.Tensor, num_heads: int) -> torch.Tensor:
    b, n, c = x.shape
    return x.reshape(b, n, num_heads, c // num_heads).transpose(1, 2)


def _merge(x: torch.Tensor) -> torch.Tensor:
    b, h, n, d = x.shape
    return x.transpose(1, 2).reshape(b, n, h * d)


class Attention(nn.Module):
    """Multi-head self-attention (softmax(QK^T / sqrt(d)) V) of the MDE stream; with `prompt=True` it also
    holds Any2Full's PromptAttention: Q, K from the (detached) MDE tokens through `prompt_depth_qk`,
    V from the scale-prompt stream through `prompt_depth_norm` -> `prompt_depth_bias`, output through
    `prompt_depth_proj`, optional additive -inf key mask for invalid depth patches."""

    def __init__(self, dim: int, num_heads: int, prompt: bool = False):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)
        self.has_prompt = prompt
        if prompt:
            self.prompt_depth_norm = nn.LayerNorm(dim, eps=LN_EPS)
            self.prompt_depth_bias = nn.Linear(dim, dim)
            self.prompt_depth_proj = nn.Linear(dim, dim)
            self.prompt_depth_qk = nn.Linear(dim, dim * 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])
        return self.proj(_merge(out))

    def copy_prompt_qk_from_qkv(self) -> None:
        """Initialise `prompt_depth_qk` with the Q and K rows of `qkv` (the first 2C outputs)."""
        c = self.qkv.in_features
        with torch.no_grad():
            self.prompt_depth_qk.weight.copy_(self.qkv.weight[: 2 * c])
            self.prompt_depth_qk.bias.copy_(self.qkv.bias[: 2 * c])

    def prompt_forward(self, x_normed: torch.Tensor, prompt: torch.Tensor,
                       key_valid: torch.Tensor | None) -> torch.Tensor:
        """x_normed: norm1(MDE tokens) (B, N, C); prompt: (B, N, C); key_valid: (B, N, 1) bool or None."""
        b, n, c = prompt.shape
        qk = self.prompt_depth_qk(x_normed.detach()).reshape(b, n, 2, self.num_heads, c // self.num_heads)
        q, k = qk.permute(2, 0, 3, 1, 4)
        v = _heads(self.prompt_depth_bias(self.prompt_depth_norm(prompt)), self.num_heads)
        mask = None
        if key_valid is not None and torch.compiler.is_exporting():
            # Graph export: the release's additive -inf mask over all keys (same attention; no
            # data-dependent key count).
            invalid = ~key_valid.reshape(b, 1, 1, n).bool()
            mask = torch.zeros(b, 1, 1, n, dtype=q.dtype, device=q.device).masked_fill(invalid, float("-inf"))
        elif key_valid is not None:
            k, v, mask = _masked_keys(k, v, key_valid.reshape(b, n).bool())
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.prompt_depth_proj(_merge(out))


def _masked_keys(k: torch.Tensor, v: torch.Tensor, valid: torch.Tensor):
    """Key masking for the first prompt block: attention restricted to patches holding valid depth.

    Equivalent to the release's additive -inf mask over all N keys (exp(-inf) = 0), but the invalid keys are
    dropped before the attention, so sparse inputs pay only for their valid patches. Samples of a batch keep
    their own key sets, padded to the largest count with a -inf mask. CLS is always valid, so no query row is
    ever fully masked."""
    b, h, n, d = k.shape
    counts = valid.sum(1)
    kmax = int(counts.max())
    if kmax == n and bool((counts == n).all()):
        return k, v, None
    # Stable sort puts each sample's valid keys first, in token order.
    order = torch.sort((~valid).to(torch.uint8), dim=1, stable=True).indices[:, :kmax]
    idx = order[:, None, :, None].expand(b, h, kmax, d)
    k, v = k.gather(2, idx), v.gather(2, idx)
    if bool((counts == kmax).all()):
        return k, v, None
    pad = torch.arange(kmax, device=k.device)[None, :] >= counts[:, None]
    mask = torch.zeros(b, 1, 1, kmax, dtype=k.dtype, device=k.device).masked_fill(pad[:, None, None, :], float("-inf"))
    return k, v, mask


class Block(nn.Module):
    """Pre-norm ViT block x <- x + ls1(attn(norm1(x))); x <- x + ls2(mlp(norm2(x))).

    With `prompt=True` (Any2Full Global Propagation) it also advances the scale-prompt stream p using the
    MDE tokens x entering the block:  p <- p + PromptAttn(norm1(x), p)  (no LayerScale on this residual),
    p <- p + prompt_depth_ls2(prompt_depth_mlp(prompt_depth_norm2(p))).  The MDE stream is unchanged."""

    def __init__(self, dim: int, num_heads: int, prompt: bool = False):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=LN_EPS)
        self.attn = Attention(dim, num_heads, prompt=prompt)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=LN_EPS)
        self.mlp = Mlp(dim, 4 * dim)
        self.ls2 = LayerScale(dim)
        self.has_prompt = prompt
        if prompt:
            self.prompt_depth_mlp = Mlp(dim, 4 * dim)
            self.prompt_depth_norm2 = nn.LayerNorm(dim, eps=LN_EPS)
            self.prompt_depth_ls2 = LayerScale(dim)

    def forward(self, x: torch.Tensor, x_normed: torch.Tensor | None = None) -> torch.Tensor:
        """x_normed: norm1(x) when the caller already has it (a prompt block's Global Propagation step reads it
        too: computing it once is the same arithmetic)."""
        x = x + self.ls1(self.attn(self.norm1(x) if x_normed is None else x_normed))
        return x + self.ls2(self.mlp(self.norm2(x)))

    def prompt_step(self, x_in: torch.Tensor, prompt: torch.Tensor, key_valid: torch.Tensor | None,
                    x_normed: torch.Tensor | None = None) -> torch.Tensor:
        """One Global Propagation step guided by the MDE tokens `x_in` entering this block (x_normed: norm1(x_in)
        if already computed; it is detached before use)."""
        normed = self.norm1(x_in) if x_normed is None else x_normed
        prompt = prompt + self.attn.prompt_forward(normed, prompt, key_valid)
        return prompt + self.prompt_depth_ls2(self.prompt_depth_mlp(self.prompt_depth_norm2(prompt)))


class DinoVisionTransformer(nn.Module):
    """DINOv2 ViT (patch 14, img 518, LayerScale 1.0, no registers). With `any2full=True` it also owns the
    Any2Full prompt encoder parts named as in the release."""

    def __init__(self, embed_dim: int, depth: int, num_heads: int, tap_layers: tuple[int, ...],
                 any2full: bool = False):
        super().__init__()
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.tap_layers = tuple(tap_layers)
        self.prompt_layers = tuple(tap_layers[1:]) if any2full else ()
        # Parameter registration order mirrors the release so state_dict() lists keys in manifest order.
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, (IMG_SIZE // PATCH) ** 2 + 1, embed_dim))
        self.mask_token = nn.Parameter(torch.zeros(1, embed_dim))  # unused at inference; kept for loading
        self.patch_embed = PatchEmbed(embed_dim)
        self.blocks = nn.ModuleList(
            [Block(embed_dim, num_heads, prompt=i in self.prompt_layers) for i in range(depth)])
        self.norm = nn.LayerNorm(embed_dim, eps=LN_EPS)
        if any2full:
            self.prompt_depth_embedding = SparseDepthEmbed(embed_dim)
            self.prompt_detph_norm = nn.LayerNorm(embed_dim, eps=LN_EPS)  # sic: release spelling
        self._init_weights()

    def _init_weights(self) -> None:
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def tokens(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) with H, W multiples of 14 -> (B, 1 + N, C) CLS + patch tokens + position embedding."""
        b, _, h, w = x.shape
        t = self.patch_embed(x)
        t = torch.cat([self.cls_token.expand(b, -1, -1).to(t.dtype), t], dim=1)
        return t + interpolate_pos_embed(self.pos_embed, h // PATCH, w // PATCH)

    def forward_features(self, x: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """`get_intermediate_layers(x, taps, return_class_token=True, norm=True)`: for each tap,
        (normed patch tokens (B, N, C), normed CLS (B, C))."""
        t = self.tokens(x)
        out = []
        for i, blk in enumerate(self.blocks):
            t = blk(t)
            if i in self.tap_layers:
                n = self.norm(t)
                out.append((n[:, 1:], n[:, 0]))
        return out

    def forward_with_prompt(self, x: torch.Tensor, prompt_map: torch.Tensor, valid: torch.Tensor | None,
                            mde_grad: bool = False):
        """MDE stream through all blocks plus the scale-prompt stream through the prompt blocks.

        prompt_map: standardized sparse disparity (B, 1, H, W); valid: explicit validity (B, 1, H, W) bool or
        None for the release's `x > min + 1e-6` rule. mde_grad: track gradients through the MDE stream
        (False when the backbone is frozen: its tokens enter the SAPE detached anyway, so this saves memory).
        Returns (taps, prompts): taps as in `forward_features`; prompts = prompt_detph_norm(p) without CLS for
        taps 1..3 (B, N, C)."""
        emb = self.prompt_depth_embedding
        depth_tokens, key_valid = emb.embed(prompt_map, valid, x.shape[-2] // PATCH, x.shape[-1] // PATCH)
        taps, prompts = [], []
        p = None
        with torch.set_grad_enabled(mde_grad and torch.is_grad_enabled()):
            t = self.tokens(x)
        for i, blk in enumerate(self.blocks):
            normed = None
            if blk.has_prompt:
                x_in = t.detach()
                # norm1 of the tokens entering the block, once for both streams (the prompt stream detaches it)
                with torch.set_grad_enabled(mde_grad and torch.is_grad_enabled()):
                    normed = blk.norm1(t)
                if p is None:
                    # Local Enrichment with the MDE tokens entering the first prompt block; only this
                    # first Global Propagation block is masked to valid patches.
                    p = emb.enrich(x_in, depth_tokens)
                    p = blk.prompt_step(x_in, p, key_valid, normed)
                else:
                    p = blk.prompt_step(x_in, p, None, normed)
            with torch.set_grad_enabled(mde_grad and torch.is_grad_enabled()):
                t = blk(t, normed)
                if i in self.tap_layers:
                    n = self.norm(t)
                    taps.append((n[:, 1:], n[:, 0]))
            if blk.has_prompt:
                prompts.append(self.prompt_detph_norm(p)[:, 1:])
        return taps, prompts
