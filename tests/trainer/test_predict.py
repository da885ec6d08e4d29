"""`trainer predict` end to end with a tiny random `vitt` model saved in the official layouts and ours,
on the real-sample format (rgb.png + (1,1,H,W) raw_depth.npy), 16-bit PNG depth and EXR depth."""

from __future__ import annotations

import collections

import cv2
import numpy as np
import pytest
import torch

from trainer.cli import main
from trainer.data.depth_io import DepthFileError, read_depth, read_ply
from trainer.model.any2full import Any2Full
from trainer.model.checkpoint import save_checkpoint

SIZE = "42"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    torch.manual_seed(0)
    model = Any2Full("vitt", input_size=int(SIZE))
    d = tmp_path_factory.mktemp("ckpt")
    sd = model.state_dict()
    torch.save(sd, d / "Any2Full_vitt.pth")
    torch.save({"state_dict": collections.OrderedDict(("module." + k, v) for k, v in sd.items())},
               d / "Any2Full_vitt.pth.tar")
    save_checkpoint(model, d / "ours.safetensors")
    return d


def synthetic_pair(folder, stem, h=30, w=44, fmt="png16", seed=0):
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    cv2.imwrite(str(folder / f"{stem}.png"), rgb)
    depth = (rng.uniform(0.5, 4.0, (h, w)) * (rng.random((h, w)) < 0.2)).astype(np.float32)
    return rgb, depth


def test_predict_on_real_sample_format(tiny, shared_dir, tmp_path, capsys):
    sample = shared_dir / "data" / "real_samples" / "void_150_1"
    out = tmp_path / "out"
    rc = main(["predict", "--rgb", str(sample / "rgb.png"), "--depth", str(sample / "raw_depth.npy"),
               "--checkpoint", str(tiny / "Any2Full_vitt.pth"), "--input-size", SIZE,
               "--intrinsics", "500,500,320,240", "--name", "void", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    depth = np.load(out / "void.npy")
    assert depth.shape == (480, 640) and depth.dtype == np.float32 and np.isfinite(depth).all()
    assert depth.min() >= 1e-6 and depth.max() <= 1e3
    png = cv2.imread(str(out / "void.png"))
    assert png.shape[1] == 640 and png.shape[0] > 480  # colourised depth + scale bar
    pts, cols = read_ply(out / "void.ply")
    assert len(pts) == int((depth > 0).sum()) and cols.shape == pts.shape
    # pixel (0, 0) centre sits at (0.5, 0.5): x = (0.5 - cx) z / fx
    assert np.isclose(pts[0, 0], (0.5 - 320) * depth[0, 0] / 500, rtol=1e-5)
    assert np.isclose(pts[0, 2], depth[0, 0])
    assert "void: 480x640, 225 input points" in capsys.readouterr().out


def test_predict_png16_with_scale_and_module_prefixed_tar(tiny, tmp_path, capsys):
    rgb, depth = synthetic_pair(tmp_path / "in", "frame")
    cv2.imwrite(str(tmp_path / "in" / "frame_depth.png"), np.round(depth * 1000).astype(np.uint16))
    args = ["predict", "--rgb", str(tmp_path / "in" / "frame.png"), "--depth", str(tmp_path / "in" / "frame_depth.png"),
            "--checkpoint", str(tiny / "Any2Full_vitt.pth.tar"), "--input-size", SIZE, "--out", str(tmp_path / "out")]
    assert main(args) == 2
    assert "--depth-scale" in capsys.readouterr().err
    assert main(args + ["--depth-scale", "1000"]) == 0
    pred = np.load(tmp_path / "out" / "frame.npy")
    assert pred.shape == depth.shape and np.isfinite(pred).all()
    assert not (tmp_path / "out" / "frame.ply").exists()


def test_predict_directory_mode_with_exr_and_safetensors(tiny, tmp_path, capsys):
    import OpenEXR

    for i, stem in enumerate(("a", "b")):
        _, depth = synthetic_pair(tmp_path / "rgb", stem, seed=i)
        (tmp_path / "depth").mkdir(exist_ok=True)
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        OpenEXR.File(header, {"Z": depth}).write(str(tmp_path / "depth" / f"{stem}.exr"))
    synthetic_pair(tmp_path / "rgb", "c_without_depth")
    rc = main(["predict", "--rgb-dir", str(tmp_path / "rgb"), "--depth-dir", str(tmp_path / "depth"),
               "--checkpoint", str(tiny / "ours.safetensors"), "--out", str(tmp_path / "out")])
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "out").glob("*.npy")) == ["a.npy", "b.npy"]
    assert "1 RGB file(s) without depth skipped" in capsys.readouterr().out


def test_predict_bad_inputs_exit_2_with_one_line(tiny, tmp_path, capsys):
    _, depth = synthetic_pair(tmp_path, "x")
    np.save(tmp_path / "small.npy", depth[:-2])
    bad = depth.copy()
    bad[3, 3] = np.nan
    np.save(tmp_path / "nan.npy", bad[None, None])
    np.save(tmp_path / "empty.npy", np.zeros_like(depth))
    base = ["predict", "--rgb", str(tmp_path / "x.png"), "--checkpoint", str(tiny / "Any2Full_vitt.pth"),
            "--input-size", SIZE, "--out", str(tmp_path / "out")]
    for name, expect in (("small.npy", "but"), ("nan.npy", "NaN"), ("empty.npy", "no valid depth")):
        assert main(base + ["--depth", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err.strip()
        assert expect in err and name in err and len(err.splitlines()) == 1
    assert main(base + ["--depth", str(tmp_path / "nan.npy"), "--nonfinite-as-missing"]) == 0
    assert main(base + ["--depth", str(tmp_path / "small.npy"), "--encoder", "vits"]) == 2
    assert "vits" in capsys.readouterr().err


def test_read_depth_formats_and_errors(tmp_path):
    d = np.array([[0.0, 1.5], [2.25, 0.0]], np.float32)
    np.save(tmp_path / "d.npy", d[None, None])
    assert np.array_equal(read_depth(tmp_path / "d.npy"), d)
    np.save(tmp_path / "neg.npy", -d)
    with pytest.raises(DepthFileError, match="negative"):
        read_depth(tmp_path / "neg.npy")
    np.save(tmp_path / "rgbish.npy", np.zeros((2, 3, 4), np.float32))
    with pytest.raises(DepthFileError, match="shape"):
        read_depth(tmp_path / "rgbish.npy")
    with pytest.raises(DepthFileError, match="unsupported depth format"):
        read_depth(tmp_path / "d.tiff") if (tmp_path / "d.tiff").write_bytes(b"x") else None
