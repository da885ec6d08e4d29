"""`trainer export`: the official layout (random weights, bit-exact reload, the fixed-vs-reference gap on
held-out shards) and the ONNX graph (onnxruntime vs torch, `trainer predict --checkpoint model.onnx`)."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
import torch
import yaml
from shard_fixtures import write_shards

from trainer.cli import main
from trainer.export.onnx_graph import OnnxModel, example_inputs, export_onnx, max_relative_error, torch_reference
from trainer.model.any2full import Any2Full
from trainer.model.checkpoint import load_any2full, model_from_checkpoint, save_checkpoint

SIZE = 42


def random_model(encoder="vitt", seed=1, **kw):
    torch.manual_seed(seed)
    m = Any2Full(encoder, **kw)
    with torch.no_grad():  # every tensor distinctive (LayerNorms / LayerScale start at constants)
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    return m.eval()


def manifest_keys(shared_dir, name):
    return [line.split("\t")[0] for line in (shared_dir / "reference" / name).read_text().splitlines() if line.strip()]


def test_official_export_of_random_vits_reloads_bit_exactly(shared_dir, tmp_path, capsys):
    src = random_model("vits", mode="fixed")
    ckpt = save_checkpoint(src, tmp_path / "model.safetensors")
    out = tmp_path / "Any2Full_vits_custom.pth"
    assert main(["export", "--checkpoint", str(ckpt), "--format", "official", "--out", str(out), "--no-gap"]) == 0
    assert "325 tensors" in capsys.readouterr().out
    assert not list(tmp_path.glob("*.tmp*"))
    sd = torch.load(out, map_location="cpu", weights_only=True)  # plain dict of tensors, as released
    assert list(sd) == manifest_keys(shared_dir, "any2full_vits_keys.txt")
    ref = src.state_dict()
    assert all(torch.equal(sd[k], ref[k]) and sd[k].dtype == torch.float32 for k in ref)
    # the official loading path: construct (reference mode), strict load of every key
    with torch.device("meta"):
        official = Any2Full("vits", mode="reference")
    official.load_state_dict(sd, strict=True, assign=True)
    assert all(torch.equal(official.state_dict()[k], ref[k]) for k in ref)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A tiny fixed-mode 'run': model.safetensors with the config.yaml `trainer fit` writes beside it."""
    root = tmp_path_factory.mktemp("run")
    shards = write_shards(root / "render", n=12, per_shard=6, row_group=3)
    model = random_model("vitt", mode="fixed", input_size=SIZE)
    run = root / "runs" / "tiny"
    save_checkpoint(model, run / "model.safetensors")
    cfg = {"model": {"encoder": "vitt", "mode": "fixed", "input_size": SIZE},
           "data": {"sources": [{"path": str(shards), "kind": "shards"}], "val_fraction": 0.5},
           "val": {"patterns": ["random_500"]}}
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    return run, shards, model


def test_official_export_gives_reference_outputs_and_prints_the_gap(trained_run, tmp_path, capsys):
    run, shards, model = trained_run
    out = tmp_path / "Any2Full_vitt_custom.pth"
    assert main(["export", "--checkpoint", str(run / "model.safetensors"), "--format", "official",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "reloaded bit-exactly" in text and "(val, pattern random_500)" in text
    gap = float(re.search(r"reference-mode \(official runtime\) vs fixed-mode output \| ([0-9.]+)", text).group(1))
    n = int(re.search(r"AbsREL over (\d+) held-out", text).group(1))
    assert n >= 1
    # fixed and reference differ (validity rule, resize, solver) but both fit the same points: small, non-zero
    assert 0 < gap < 1
    # the exported file runs as the official runtime does: equal to reference mode on the source weights
    reloaded = model_from_checkpoint(out, input_size=SIZE)
    assert reloaded.mode == "reference"
    ref = Any2Full("vitt", mode="reference", input_size=SIZE)
    load_any2full(ref, out)
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(1, 3, 40, 52, generator=g)
    depth = (torch.rand(1, 1, 40, 52, generator=g) * 4 + 0.5) * (torch.rand(1, 1, 40, 52, generator=g) < 0.1)
    a = reloaded(rgb, depth, generator=torch.Generator().manual_seed(3))["pred"]
    b = ref(rgb, depth, generator=torch.Generator().manual_seed(3))["pred"]
    assert torch.equal(a, b)
    # an explicit --data with all samples, and a bad output name
    assert main(["export", "--checkpoint", str(run / "model.safetensors"), "--format", "official", "--out",
                 str(out), "--data", str(shards), "--split", "all", "--max-samples", "2"]) == 0
    assert "AbsREL over 2 held-out" in capsys.readouterr().out
    assert main(["export", "--checkpoint", str(run / "model.safetensors"), "--format", "official",
                 "--out", str(tmp_path / "x.onnx")]) == 2
    assert "x.onnx" in capsys.readouterr().err


def test_official_export_on_default_paths(trained_run, monkeypatch, capsys):
    run, _, model = trained_run
    monkeypatch.chdir(run.parent.parent)  # the folder holding runs/
    assert main(["export", "--format", "official", "--max-samples", "1"]) == 0
    text = capsys.readouterr().out
    assert "the newest run" in text and "AbsREL over 1 held-out" in text
    sd = torch.load(run / "Any2Full_vitt_custom.pth", map_location="cpu", weights_only=True)
    assert all(torch.equal(sd[k], v) for k, v in model.state_dict().items())


@pytest.mark.slow
def test_onnx_export_matches_torch_and_runs_in_predict(trained_run, tmp_path, capsys):
    run, _, model = trained_run
    h, w = 30, 44
    onnx_path = tmp_path / "any2full.onnx"
    assert main(["export", "--checkpoint", str(run / "model.safetensors"), "--format", "onnx", "--out",
                 str(onnx_path), "--height", str(h), "--width", str(w)]) == 0
    assert "max relative difference" in capsys.readouterr().out
    sess = OnnxModel(onnx_path)
    assert (sess.height, sess.width) == (h, w) and sess.metadata["mode"] == "fixed"
    for seed, density in ((1, 0.05), (2, 0.6)):  # sparse points, and a dense map with holes
        rgb, depth = example_inputs(h, w, seed=seed, density=density)
        got = sess.run(rgb, depth)[0]
        want = torch_reference(model, rgb, depth)
        assert got.shape == (1, h, w) and max_relative_error(got, want) < 1e-4
    # trainer predict through onnxruntime == trainer predict through torch (same files): the model's output to
    # float precision (--complete global), the completed depth to 1e-3, since the fill's edge weights, a steep
    # function of the model's log-depth steps (trainer.model.completion.EDGE_REL), amplify the two runtimes'
    # ~1e-5 differences about tenfold
    rgb, depth = example_inputs(h, w, seed=3)
    cv2.imwrite(str(tmp_path / "f.png"), cv2.cvtColor(rgb[0], cv2.COLOR_RGB2BGR))
    np.save(tmp_path / "f.npy", depth[0])
    base = ["predict", "--rgb", str(tmp_path / "f.png"), "--depth", str(tmp_path / "f.npy")]
    for extra, tol in (([], 1e-3), (["--complete", "global"], 1e-4)):
        o, t = tmp_path / f"o{len(extra)}", tmp_path / f"t{len(extra)}"
        assert main(base + extra + ["--checkpoint", str(onnx_path), "--out", str(o)]) == 0
        assert main(base + extra + ["--checkpoint", str(run / "model.safetensors"), "--out", str(t)]) == 0
        assert max_relative_error(np.load(o / "f.npy"), np.load(t / "f.npy")) < tol
    # wrong input size: one clear line naming the file and both sizes
    cv2.imwrite(str(tmp_path / "g.png"), np.zeros((h + 2, w, 3), np.uint8))
    np.save(tmp_path / "g.npy", np.ones((h + 2, w), np.float32))
    capsys.readouterr()
    assert main(["predict", "--rgb", str(tmp_path / "g.png"), "--depth", str(tmp_path / "g.npy"),
                 "--checkpoint", str(onnx_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "any2full.onnx" in err and f"{h}x{w}" in err and f"{h + 2}x{w}" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_onnx_export_reference_mode_matches_torch(tmp_path):
    model = random_model("vitt", seed=4, mode="reference", input_size=SIZE)
    meta = export_onnx(model, tmp_path / "ref.onnx", 36, 36)
    assert meta["check_max_rel"] < 1e-4
    rgb, depth = example_inputs(36, 36, seed=5, density=0.1)
    got = OnnxModel(tmp_path / "ref.onnx").run(rgb, depth)[0]
    assert max_relative_error(got, torch_reference(model, rgb, depth)) < 1e-4
