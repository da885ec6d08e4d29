"""Any2Full's Scale-Aware Prompt Encoder (SAPE) parts outside the ViT blocks: the sparse-depth patch
embedding, Local Enrichment and the Scale Prompt Fusion MLPs.

Behaviour and names follow the official inference code as `docs/depth_models.md`
sec. 2.3, 2.4 and 2.6 describes it, and the paper (Sec. 3.2; Supp. "Sparse Depth Embedding"). Input is
the standardized sparse disparity map (B, 1, H, W) (`trainer.model.preprocess.standardize_disparity`), H and W
multiples of 14. Written for this project; not a copy of the upstream code.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from trainer.model.pos_embed import interpolate_pos_embed

PATCH = 14
GRIDS = (14, 7, 3)  # multi-grid pooled sizes inside each 14x14 patch (3 = 14 // 4), as released
POOL_EPS = 1e-5  # masked average pooling denominator guard (release constant)
VALID_EPS = 1e-6  # reference validity rule: x > min(x) + 1e-6


def film_mlp(in_dim: int, dim: int) -> nn.Sequential:
    """Linear(in, C) - GELU - Linear(C, C); the Linear layers sit at indices 0 and 2 (release key names)."""
    return nn.Sequential(nn.Linear(in_dim, dim), nn.GELU(), nn.Linear(dim, dim))


def _adaptive_pool(x: torch.Tensor, g: int) -> torch.Tensor:
    """adaptive_avg_pool2d of (P, 1, s, s) maps to g x g. Identity when g == s; the maps are pooled as the
    channels of one image, which is the same arithmetic but far faster on CPU than P images of 1 channel."""
    if x.shape[-1] == g and x.shape[-2] == g:
        return x
    p = x.shape[0]
    return F.adaptive_avg_pool2d(x.reshape(1, p, x.shape[-2], x.shape[-1]), g).reshape(p, 1, g, g)


def _box3(x: torch.Tensor) -> torch.Tensor:
    """3x3 box sum with zero padding, (P, 1, g, g), by shifted slices (cheap for many tiny maps)."""
    h, w = x.shape[-2:]
    p = F.pad(x, (1, 1, 1, 1))
    rows = p[..., 0:h, :] + p[..., 1:h + 1, :] + p[..., 2:h + 2, :]
    return rows[..., 0:w] + rows[..., 1:w + 1] + rows[..., 2:w + 2]


@torch.no_grad()
def fill_within_patches(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Nearest-value fill of empty cells inside each (g x g) map, (P, 1, g, g), never across maps.

    Repeated 3x3 dilation: each newly reached empty cell takes the mean of its already-valid 3x3
    neighbours; stops when nothing grows (every reachable cell filled). A map without any valid cell stays
    as it is (0 after masked pooling). This is the release's `efficient_nearest_fill`.

    Under graph export (`torch.compiler.is_exporting()`) the same arithmetic runs without data-dependent
    indexing or early exit (`fill_within_patches_static`)."""
    if torch.compiler.is_exporting():
        return fill_within_patches_static(values, valid)
    partial, hi, lo = _valid_span(values, valid)
    # Fast path, same result: if all valid cells of a map hold one value (e.g. a single sparse point in the
    # patch), every filled cell is a mean of copies of it, so the whole map takes that value.
    const = partial & (hi == lo)
    out = torch.where((const[:, None, None, None] & ~valid), hi.view(-1, 1, 1, 1), values)
    todo = (partial & ~const).nonzero().squeeze(1)
    if todo.numel() == 0:
        return out
    d, m = out[todo], valid[todo]
    for _ in range(values.shape[-1]):  # g - 1 dilations reach every cell of a g x g map
        mf = m.to(d.dtype)
        s, c = _box3(d * mf), _box3(mf)
        new = ~m & (c > 0.5)
        if not bool(new.any()):
            break
        d = torch.where(new, s / c.clamp(min=1), d)
        m = m | new
    out[todo] = d
    return out


def _valid_span(values: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per map: (partly valid, the largest valid value, the smallest valid value)."""
    vf = valid.flatten(1)
    flat = values.flatten(1)
    inf = torch.tensor(float("inf"), dtype=values.dtype, device=values.device)
    return vf.any(1) & ~vf.all(1), torch.where(vf, flat, -inf).amax(1), torch.where(vf, flat, inf).amin(1)


def fill_within_patches_static(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """`fill_within_patches` with shapes fixed at trace time (ONNX export): every map takes all g dilations
    (the eager loop's bound; once nothing grows, a dilation changes nothing) and the one-value fast path is a
    select. Same result as the eager function."""
    partial, hi, lo = _valid_span(values, valid)
    const = (partial & (hi == lo))[:, None, None, None] & ~valid
    d, m = values, valid
    for _ in range(values.shape[-1]):
        mf = m.to(d.dtype)
        s, c = _box3(d * mf), _box3(mf)
        new = ~m & (c > 0.5)
        d = torch.where(new, s / c.clamp(min=1), d)
        m = m | new
    return torch.where(const, hi.view(-1, 1, 1, 1), d)


class DepthPatchEmbed(nn.Module):
    """Sparse-depth patch embedding: per 14x14 patch and per grid g in (14, 7, 3), masked average pooling
    pool(x*m) / (pool(m) + 1e-5) to g x g, in-patch fill of empty cells, and a Conv2d with kernel = stride = g
    on [depth_g, pooled mask_g]; the three embeddings are summed (the release sums; the paper says
    averaged). Patch validity = the patch holds at least one valid pixel."""

    def __init__(self, embed_dim: int):
        super().__init__()
        self.depth_heatmap_encoder = nn.ModuleList(
            [nn.Conv2d(2, embed_dim, kernel_size=g, stride=g) for g in GRIDS])

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: standardized disparity (B, 1, H, W); valid: (B, 1, H, W) bool. Returns tokens (B, N, C) in
        row-major patch order (as the RGB patch embedding) and patch validity (B, N, 1) bool."""
        b, _, h, w = x.shape
        gh, gw = h // PATCH, w // PATCH

        def patches(t: torch.Tensor) -> torch.Tensor:
            t = t.reshape(b, 1, gh, PATCH, gw, PATCH).permute(0, 2, 4, 1, 3, 5)
            return t.reshape(b * gh * gw, 1, PATCH, PATCH)

        xp, mp = patches(x), patches(valid.to(x.dtype))
        emb = 0
        pooled_mask = mp
        xm = xp * mp
        for g, conv in zip(GRIDS, self.depth_heatmap_encoder):
            pooled_mask, pooled_sum = _adaptive_pool(mp, g), _adaptive_pool(xm, g)
            pooled = pooled_sum / (pooled_mask + POOL_EPS)
            pooled = fill_within_patches(pooled, pooled_mask > 0)
            # kernel = stride = g on a g x g input is one dot product per patch: run it as a matmul.
            inp = torch.cat([pooled, pooled_mask], dim=1).flatten(1)
            emb = emb + F.linear(inp, conv.weight.flatten(1), conv.bias)
        tokens = emb.reshape(b, gh * gw, -1)
        patch_valid = (pooled_mask.flatten(1) > 0).any(1).reshape(b, gh * gw, 1)
        return tokens, patch_valid


def reference_validity(x: torch.Tensor) -> torch.Tensor:
    """The release's validity rule on the standardized map: x > per-sample min + 1e-6. Correct for sparse
    input (invalid pixels hold the minimum, -mean/std) but marks the farthest pixels of a dense input as
    invalid; the "fixed" mode passes the real mask instead."""
    mn = x.flatten(1).amin(1).view(-1, 1, 1, 1)
    return x > mn + VALID_EPS


class SparseDepthEmbed(nn.Module):
    """Depth tokens + Local Enrichment (`pretrained.prompt_depth_embedding`).

    tokens = [mean(E); E] + pos, with E the patch embedding and `pos_embed` (1, 257, C) (a 16x16 grid + CLS)
    resized bicubically to the token grid exactly like DINOv2's. Local Enrichment (FiLM):
        v = r * (S([r, e]) + 1) + Bi([r, e]),   S = rgbd_proj_s, Bi = rgbd_proj_b,
    with r the detached MDE tokens entering the first prompt block (CLS included) and e the depth tokens."""

    def __init__(self, embed_dim: int):
        super().__init__()
        self.pos_embed = nn.Parameter(torch.zeros(1, 16 * 16 + 1, embed_dim))
        self.patch_embed = DepthPatchEmbed(embed_dim)
        self.rgbd_proj_s = film_mlp(2 * embed_dim, embed_dim)
        self.rgbd_proj_b = film_mlp(2 * embed_dim, embed_dim)
        nn.init.trunc_normal_(self.pos_embed, std=0.02)

    def embed(self, x: torch.Tensor, valid: torch.Tensor | None, grid_h: int, grid_w: int):
        """Returns depth tokens (B, 1 + N, C) and key validity (B, 1 + N, 1) bool (CLS always valid)."""
        if valid is None:
            valid = reference_validity(x)
        tokens, patch_valid = self.patch_embed(x, valid)
        cls = tokens.mean(dim=1, keepdim=True)
        pos = interpolate_pos_embed(self.pos_embed, grid_h, grid_w).to(tokens.dtype)
        tokens = torch.cat([cls, tokens], dim=1) + pos
        ones = torch.ones_like(patch_valid[:, :1])
        return tokens, torch.cat([ones, patch_valid], dim=1)

    def enrich(self, mde_tokens: torch.Tensor, depth_tokens: torch.Tensor) -> torch.Tensor:
        r = mde_tokens.detach()
        re = torch.cat([r, depth_tokens], dim=-1)
        return r * (self.rgbd_proj_s(re) + 1) + self.rgbd_proj_b(re)


class ScalePromptFusion(nn.Module):
    """Scale Prompt Fusion on taps 1..3, in token space before the DPT head (tap 0 passes through):
        f' = (Sc_k(p) + 1) * f + Fu_k([f, p]),  k = i - 1,
    Sc_k = `pretrained_prompt_depth_scale[k]` (C->C->C), Fu_k = `pretrained_prompt_depth_fusion[k]` (2C->C->C).
    The two ModuleLists are owned by the Any2Full model (top-level keys); this is the function over them."""

    @staticmethod
    def apply(fusion: nn.ModuleList, scale: nn.ModuleList, taps: list, prompts: list) -> list:
        out = [taps[0]]
        for k, ((f, cls), p) in enumerate(zip(taps[1:], prompts)):
            out.append(((scale[k](p) + 1) * f + fusion[k](torch.cat([f, p], dim=-1)), cls))
        return out
