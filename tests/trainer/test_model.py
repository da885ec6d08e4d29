"""Any2Full model: key names/shapes vs the reference manifests, parameter counts, freezing, forward behaviour,
reference vs fixed mode, input validation. Uses the tiny `vitt` encoder at small input sizes for speed."""

from __future__ import annotations

import pytest
import torch

from trainer.model.any2full import Any2Full, DepthAnythingV2, count_parameters, is_sape_key, parameter_table
from trainer.model.dinov2 import ENCODERS, interpolate_pos_embed
from trainer.model.preprocess import any2full_size, normalize_rgb, resize_depth_nearest, resize_depth_scatter
from trainer.model.sape import fill_within_patches

SIZE = 42  # vitt model short side (3 patches) keeps forwards in the millisecond range


def manifest(shared_dir, name):
    rows = []
    for line in (shared_dir / "reference" / name).read_text().splitlines():
        if line.strip():
            key, shape = line.split("\t")
            rows.append((key, shape.strip()))
    return rows


def keys_shapes(module):
    return [(k, str(tuple(v.shape))) for k, v in module.state_dict().items()]


def sparse_batch(b=2, h=40, w=52, density=0.2, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = normalize_rgb(torch.rand(b, 3, h, w, generator=g))
    depth = (torch.rand(b, 1, h, w, generator=g) * 4 + 0.5) * (torch.rand(b, 1, h, w, generator=g) < density)
    return rgb, depth


@pytest.fixture(scope="module")
def vits_model():
    torch.manual_seed(0)
    return Any2Full("vits")


# ---- keys and counts -------------------------------------------------------------------------------------
def test_vits_keys_and_shapes_equal_any2full_manifest(vits_model, shared_dir):
    assert keys_shapes(vits_model) == manifest(shared_dir, "any2full_vits_keys.txt")


def test_dav2_part_and_bare_model_equal_dav2_manifest(vits_model, shared_dir):
    ref = manifest(shared_dir, "dav2_vits_keys.txt")
    assert [(k, s) for k, s in keys_shapes(vits_model) if not is_sape_key(k)] == ref
    with torch.device("meta"):
        bare = DepthAnythingV2("vits")
    assert keys_shapes(bare) == ref


def test_vitb_and_vitl_follow_the_pattern(shared_dir):
    vits = manifest(shared_dir, "any2full_vits_keys.txt")
    with torch.device("meta"):
        vitb = Any2Full("vitb")
        vitl = Any2Full("vitl")
    # vitb has the same depth and taps as vits: identical key names, widths 768 instead of 384.
    assert [k for k, _ in keys_shapes(vitb)] == [k for k, _ in vits]
    sd = vitb.state_dict()
    assert tuple(sd["pretrained.pos_embed"].shape) == (1, 1370, 768)
    assert tuple(sd["pretrained.blocks.8.attn.prompt_depth_qk.weight"].shape) == (1536, 768)
    assert tuple(sd["depth_head.projects.3.weight"].shape) == (768, 768, 1, 1)
    lk = vitl.state_dict()
    prompt_blocks = sorted({int(k.split(".")[2]) for k in lk if k.startswith("pretrained.blocks.") and is_sape_key(k)})
    assert prompt_blocks == [11, 17, 23]
    assert len(lk) == len(vits) + 12 * 14  # 12 more plain blocks, 14 tensors each
    assert tuple(lk["pretrained_prompt_depth_fusion.2.0.weight"].shape) == (1024, 2048)
    assert tuple(lk["depth_head.scratch.layer1_rn.weight"].shape) == (256, 256, 3, 3)


def test_parameter_counts_match_manifest_and_paper(vits_model):
    c = vits_model.parameter_counts()
    assert c["dav2"] == 24_785_089 and c["sape"] == 8_722_944 and c["total"] == 33_508_033
    assert c["trainable"] == c["sape"] - 2 * 384  # reference mode: prompt_detph_norm frozen as released
    assert round(count_parameters("vitb")["sape"] / 1e6, 1) == 34.3  # paper: +34.2 M
    assert round(count_parameters("vitl")["sape"] / 1e6, 1) == 60.6  # paper: +60.6 M
    table = parameter_table(("vits",))
    assert "8,722,944" in table and "24,785,089" in table


@pytest.mark.parametrize("mode", ["reference", "fixed"])
def test_only_sape_is_trainable(mode):
    m = Any2Full("vitt", mode=mode)
    trainable = {n for n, p in m.named_parameters() if p.requires_grad}
    sape = {n for n, _ in m.named_parameters() if is_sape_key(n)}
    norm = {"pretrained.prompt_detph_norm.weight", "pretrained.prompt_detph_norm.bias"}
    assert trainable == (sape - norm if mode == "reference" else sape)
    assert sum(p.numel() for p in m.trainable_parameters()) == m.parameter_counts()["trainable"]


# ---- building blocks ------------------------------------------------------------------------------------
def test_resize_rule_examples():
    assert any2full_size(480, 640) == (518, 700)
    assert any2full_size(352, 1216) == (518, 1792)
    assert any2full_size(518, 518) == (518, 518)
    assert any2full_size(54, 80, input_size=126) == (126, 196)  # float ceil would give 140 here
    from trainer.model.preprocess import dav2_size

    assert dav2_size(480, 640) == (518, 686)  # DA-v2's own rule rounds instead of ceiling
    for h, w in [(100, 333), (1080, 1920), (37, 29)]:
        oh, ow = any2full_size(h, w, 196)
        assert oh % 14 == 0 and ow % 14 == 0 and min(oh, ow) == 196


def test_scatter_resize_keeps_every_point_nearest_drops_some():
    g = torch.Generator().manual_seed(1)
    d = (torch.rand(1, 1, 60, 80, generator=g) + 1) * (torch.rand(1, 1, 60, 80, generator=g) < 0.05)
    up = resize_depth_scatter(d, (70, 98))
    assert int((up > 0).sum()) == int((d > 0).sum())
    assert torch.equal(up[up > 0].sort().values, d[d > 0].sort().values)
    down = resize_depth_scatter(d, (28, 42))
    assert set(down[down > 0].tolist()) <= set(d[d > 0].tolist())  # only measured values, z-buffer min
    sparse = torch.zeros(1, 1, 60, 80)
    sparse[0, 0, 1::4, 1::4] = 2.0
    kept_nearest = int((resize_depth_nearest(sparse, (28, 42)) > 0).sum())
    assert kept_nearest < int((resize_depth_scatter(sparse, (28, 42)) > 0).sum())


def test_in_patch_fill_spreads_values_but_never_across_patches():
    vals = torch.zeros(2, 1, 7, 7)
    valid = torch.zeros(2, 1, 7, 7, dtype=torch.bool)
    vals[0, 0, 3, 3], valid[0, 0, 3, 3] = 2.5, True
    out = fill_within_patches(vals, valid)
    assert torch.allclose(out[0], torch.full((1, 7, 7), 2.5))
    assert torch.equal(out[1], torch.zeros(1, 7, 7))  # an empty patch stays empty


def test_pos_embed_interpolation():
    pe = torch.randn(1, 1370, 8)
    assert interpolate_pos_embed(pe, 37, 37) is pe
    out = interpolate_pos_embed(pe, 37, 50)
    assert out.shape == (1, 1 + 37 * 50, 8) and torch.equal(out[:, 0], pe[:, 0])


def test_first_prompt_block_ignores_invalid_patches():
    m = Any2Full("vitt")
    blk = m.pretrained.blocks[1]
    assert blk.has_prompt and not m.pretrained.blocks[0].has_prompt
    x = torch.randn(1, 7, 64)
    p = torch.randn(1, 7, 64)
    valid = torch.tensor([True, True, False, True, False, False, True]).view(1, 7, 1)
    p2 = p.clone()
    bad = ~valid[0, :, 0]
    p2[0, bad] = torch.randn(int(bad.sum()), 64) * 3  # change the prompt only where there is no depth
    a = blk.attn.prompt_forward(x, p, valid)
    b = blk.attn.prompt_forward(x, p2, valid)
    assert torch.allclose(a, b, atol=1e-6)
    assert not torch.allclose(blk.attn.prompt_forward(x, p, None), blk.attn.prompt_forward(x, p2, None))


def test_dropping_invalid_keys_equals_the_additive_mask():
    import torch.nn.functional as F

    from trainer.model.dinov2 import _masked_keys

    torch.manual_seed(0)
    q, k, v = torch.randn(3, 3, 2, 40, 8)
    valid = torch.rand(3, 40) < 0.3
    valid[:, 0] = True  # CLS
    valid[2] = True  # a fully valid sample in the same batch
    mask = torch.zeros(3, 1, 1, 40).masked_fill(~valid[:, None, None, :], float("-inf"))
    k2, v2, m2 = _masked_keys(k, v, valid)
    assert k2.shape[2] == 40 and m2 is not None
    assert torch.allclose(F.scaled_dot_product_attention(q, k2, v2, attn_mask=m2),
                          F.scaled_dot_product_attention(q, k, v, attn_mask=mask), atol=1e-6)
    k1, _, m1 = _masked_keys(k[:1], v[:1], valid[:1])
    assert m1 is None and k1.shape[2] == int(valid[0].sum())


# ---- forward --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["reference", "fixed"])
def test_forward_shapes_range_and_batch(mode):
    torch.manual_seed(0)
    m = Any2Full("vitt", mode=mode, input_size=SIZE, min_depth=0.1, max_depth=20.0)
    rgb, depth = sparse_batch(b=3)
    out = m(rgb, depth, generator=torch.Generator().manual_seed(0))
    assert out["pred"].shape == (3, 1, 40, 52) and out["disparity"].shape == (3, 1, 40, 52)
    assert out["model_size"] == any2full_size(40, 52, SIZE)
    assert torch.isfinite(out["pred"]).all() and out["pred"].min() >= 0.1 and out["pred"].max() <= 20.0
    single = m(rgb[1:2], depth[1:2], generator=torch.Generator().manual_seed(0))
    assert torch.allclose(single["disparity"], out["disparity"][1:2], atol=1e-5)  # samples are independent


def test_sparse_depth_changes_the_relative_prediction():
    torch.manual_seed(0)
    m = Any2Full("vitt", mode="fixed", input_size=SIZE)
    rgb, depth = sparse_batch(b=1)
    d2 = depth.clone()
    d2[..., :, : d2.shape[-1] // 2] *= 3.0  # different inter-point ratios -> different scale prompt
    a, b = m(rgb, depth)["disparity"], m(rgb, d2)["disparity"]
    assert not torch.allclose(a, b)


def test_zero_fusion_reduces_to_bare_dav2():
    """With the fusion MLPs' output layers zeroed, f' = f and Any2Full's relative output is DA-v2's."""
    torch.manual_seed(0)
    m = Any2Full("vitt", input_size=SIZE)
    with torch.no_grad():
        for seq in list(m.pretrained_prompt_depth_fusion) + list(m.pretrained_prompt_depth_scale):
            seq[2].weight.zero_()
            seq[2].bias.zero_()
    rgb, depth = sparse_batch(b=2)
    assert torch.allclose(m(rgb, depth)["disparity"], m.forward_relative(rgb), atol=1e-6)
    bare = DepthAnythingV2("vitt", input_size=SIZE)
    bare.load_state_dict({k: v for k, v in m.state_dict().items() if not is_sape_key(k)})
    assert torch.allclose(bare(rgb), m.forward_relative(rgb), atol=1e-6)


def test_reference_jitter_is_reproducible_with_a_generator():
    torch.manual_seed(0)
    m = Any2Full("vitt", input_size=SIZE)
    rgb, depth = sparse_batch(b=1)
    a = m(rgb, depth, generator=torch.Generator().manual_seed(7))["pred"]
    b = m(rgb, depth, generator=torch.Generator().manual_seed(7))["pred"]
    assert torch.equal(a, b)


def test_reference_validity_quirk_vs_fixed_mask():
    from trainer.model.preprocess import depth_to_disparity, standardize_disparity
    from trainer.model.sape import reference_validity

    dense = torch.linspace(1.0, 5.0, 14 * 28).reshape(1, 1, 14, 28)
    x = standardize_disparity(depth_to_disparity(dense))
    valid = reference_validity(x)
    assert not valid.all() and not valid.view(-1)[-1]  # the farthest pixel is declared invalid
    assert valid.sum() == dense.numel() - 1


def test_fixed_mode_is_deterministic_without_generator():
    torch.manual_seed(0)
    m = Any2Full("vitt", mode="fixed", input_size=SIZE)
    rgb, depth = sparse_batch(b=2)
    assert torch.equal(m(rgb, depth)["pred"], m(rgb, depth)["pred"])


# ---- inputs ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad, message", [
    ("empty", "no valid point"),
    ("nan", "NaN"),
    ("inf", "inf"),
    ("negative", "negative"),
    ("size", "size mismatch"),
    ("channels", "(B, 1, H, W)"),
])
def test_bad_inputs_raise_one_clear_error(bad, message):
    m = Any2Full("vitt", input_size=SIZE)
    rgb, depth = sparse_batch(b=2)
    if bad == "empty":
        depth[1] = 0
    elif bad == "nan":
        depth[0, 0, 3, 3] = float("nan")
    elif bad == "inf":
        depth[0, 0, 3, 3] = float("inf")
    elif bad == "negative":
        depth[0, 0, 3, 3] = -1.0
    elif bad == "size":
        depth = depth[..., :-2]
    elif bad == "channels":
        depth = depth.repeat(1, 2, 1, 1)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        m(rgb, depth)


@pytest.mark.parametrize("mode", ["reference", "fixed"])
@pytest.mark.parametrize("case", ["single_point", "constant_depth"])
def test_degenerate_depth_gives_finite_documented_result(mode, case):
    torch.manual_seed(0)
    m = Any2Full("vitt", mode=mode, input_size=SIZE, min_depth=0.01, max_depth=100.0)
    rgb, depth = sparse_batch(b=1, h=42, w=56)
    if case == "single_point":
        depth = torch.zeros_like(depth)
        depth[0, 0, 20, 30] = 2.0
    else:
        depth = (depth > 0) * 3.0
    out = m(rgb, depth, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(out["pred"]).all() and torch.isfinite(out["disparity"]).all()
    if mode == "fixed":
        # single point: scale-only fit through it; constant depth: the least-squares plane at that depth
        target = 2.0 if case == "single_point" else 3.0
        pts = depth > 0
        assert torch.allclose(out["pred"][pts], torch.full_like(out["pred"][pts], target), rtol=1e-3)


def test_encoders_listed():
    assert set(ENCODERS) == {"vitt", "vits", "vitb", "vitl"}
    with pytest.raises(ValueError, match="unknown encoder"):
        Any2Full("vitg")
    with pytest.raises(ValueError, match="mode"):
        Any2Full("vitt", mode="other")


def test_autocast_keeps_the_alignment_in_float32():
    torch.manual_seed(0)
    m = Any2Full("vitt", input_size=SIZE)
    rgb, depth = sparse_batch(b=1)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = m(rgb, depth, generator=torch.Generator().manual_seed(0))
    assert out["pred"].dtype == torch.float32 and torch.isfinite(out["pred"]).all()
