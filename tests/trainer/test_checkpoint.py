"""Checkpoint loading: official layouts (random weights saved the way the releases are), our safetensors,
weights-only safety, and key/shape mismatch errors."""

from __future__ import annotations

import collections

import pytest
import torch

from trainer.model.any2full import Any2Full, DepthAnythingV2, is_sape_key
from trainer.model.checkpoint import (
    CheckpointError,
    infer_encoder,
    load_any2full,
    load_checkpoint,
    load_dav2,
    model_from_checkpoint,
    read_metadata,
    save_checkpoint,
)
from trainer.model.preprocess import normalize_rgb

SIZE = 42


def inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = normalize_rgb(torch.rand(2, 3, 40, 50, generator=g))
    depth = (torch.rand(2, 1, 40, 50, generator=g) * 3 + 1) * (torch.rand(2, 1, 40, 50, generator=g) < 0.1)
    return rgb, depth


def random_model(seed, **kw):
    torch.manual_seed(seed)
    m = Any2Full("vitt", input_size=SIZE, **kw)
    with torch.no_grad():  # make every tensor distinctive (LayerNorms, LayerScale start at constants)
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    return m


def same_state(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.mark.parametrize("layout", ["plain_pth", "pth_tar_module", "pth_tar_plain_keys"])
def test_official_any2full_layouts_load_and_reproduce_outputs(tmp_path, layout):
    src = random_model(1)
    sd = src.state_dict()
    if layout == "plain_pth":
        path = tmp_path / "Any2Full_vitt.pth"
        torch.save(sd, path)
    elif layout == "pth_tar_module":
        path = tmp_path / "Any2Full_vitt.pth.tar"
        torch.save({"state_dict": collections.OrderedDict(("module." + k, v) for k, v in sd.items()), "epoch": 9},
                   path)
    else:
        path = tmp_path / "Any2Full_vitt.pth.tar"
        torch.save({"state_dict": sd}, path)
    dst = random_model(2)
    assert not same_state(src, dst)
    load_any2full(dst, path)
    assert same_state(src, dst)
    rgb, depth = inputs()
    a = src(rgb, depth, generator=torch.Generator().manual_seed(3))
    b = dst(rgb, depth, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a["pred"], b["pred"]) and torch.equal(a["disparity"], b["disparity"])


def test_official_dav2_checkpoint_fills_backbone_and_head_only(tmp_path):
    torch.manual_seed(5)
    bare = DepthAnythingV2("vitt", input_size=SIZE)
    path = tmp_path / "depth_anything_v2_vitt.pth"
    torch.save(bare.state_dict(), path)
    model = random_model(6, mode="fixed")
    sape_before = {k: v.clone() for k, v in model.state_dict().items() if is_sape_key(k) and "prompt_depth_qk" not in k}
    load_dav2(model, path)
    sd = model.state_dict()
    assert all(torch.equal(sd[k], v) for k, v in bare.state_dict().items())
    assert all(torch.equal(sd[k], v) for k, v in sape_before.items())
    # fixed mode: prompt Q/K copied from the *loaded* qkv
    for i in model.pretrained.prompt_layers:
        qkv = sd[f"pretrained.blocks.{i}.attn.qkv.weight"]
        assert torch.equal(sd[f"pretrained.blocks.{i}.attn.prompt_depth_qk.weight"], qkv[: 2 * qkv.shape[1]])
    rgb, _ = inputs()
    assert torch.allclose(model.forward_relative(rgb), bare(rgb), atol=1e-6)


def test_reference_mode_keeps_construction_time_qk(tmp_path):
    torch.manual_seed(5)
    bare = DepthAnythingV2("vitt")
    path = tmp_path / "dav2.pth"
    torch.save(bare.state_dict(), path)
    model = Any2Full("vitt", mode="reference")
    qk = model.pretrained.blocks[1].attn.prompt_depth_qk.weight.clone()
    load_dav2(model, path)
    assert torch.equal(model.pretrained.blocks[1].attn.prompt_depth_qk.weight, qk)


def test_safetensors_round_trip_with_metadata(tmp_path):
    src = random_model(1, mode="fixed", max_depth=80.0)
    path = save_checkpoint(src, tmp_path / "ckpt" / "sape.safetensors", metadata={"step": 12})
    assert not list(path.parent.glob("*.tmp"))
    meta = read_metadata(path)
    assert meta["encoder"] == "vitt" and meta["mode"] == "fixed" and meta["step"] == "12"
    dst = random_model(2, mode="fixed", max_depth=80.0)
    assert load_checkpoint(dst, path)["max_depth"] == "80.0"
    assert same_state(src, dst)
    rebuilt = model_from_checkpoint(path)
    assert rebuilt.mode == "fixed" and rebuilt.max_depth == 80.0 and rebuilt.input_size == SIZE
    assert rebuilt.parameter_counts() == src.parameter_counts() and same_state(src, rebuilt)
    assert all(p.device.type == "cpu" for p in rebuilt.parameters())
    rgb, depth = inputs()
    assert torch.equal(src(rgb, depth)["pred"], rebuilt(rgb, depth)["pred"])


def test_mismatches_are_listed(tmp_path):
    sd = random_model(1).state_dict()
    sd.pop("pretrained.blocks.2.attn.prompt_depth_qk.bias")
    sd["pretrained.extra.weight"] = torch.zeros(3)
    sd["depth_head.projects.0.bias"] = torch.zeros(5)
    path = tmp_path / "bad.pth"
    torch.save(sd, path)
    with pytest.raises(CheckpointError) as e:
        load_any2full(random_model(2), path)
    msg = str(e.value)
    assert "bad.pth" in msg and "pretrained.blocks.2.attn.prompt_depth_qk.bias" in msg
    assert "pretrained.extra.weight" in msg and "depth_head.projects.0.bias (5,)" in msg
    # an Any2Full file is not a DA-v2 file: the 86-key superset is rejected by load_dav2
    full = tmp_path / "full.pth"
    torch.save(random_model(1).state_dict(), full)
    with pytest.raises(CheckpointError, match="unexpected"):
        load_dav2(random_model(2), full)


class NotAWeight:
    def __init__(self):
        self.x = 1


def test_pickled_code_is_refused(tmp_path):
    path = tmp_path / "evil.pth"
    torch.save({"state_dict": random_model(1).state_dict(), "obj": NotAWeight()}, path)
    with pytest.raises(CheckpointError, match="weights-only"):
        load_any2full(random_model(2), path)
    with pytest.raises(CheckpointError, match="not found"):
        load_any2full(random_model(2), tmp_path / "missing.pth")


def test_encoder_is_inferred_and_checked(tmp_path):
    path = tmp_path / "m.pth"
    torch.save(random_model(1).state_dict(), path)
    assert infer_encoder(torch.load(path, weights_only=True)) == "vitt"
    with pytest.raises(CheckpointError, match="vits"):
        model_from_checkpoint(path, encoder="vits")
