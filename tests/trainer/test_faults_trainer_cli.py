"""Bad input to the trainer CLI, one row per input: exit code 2, one line naming the file and the
problem, no traceback, and nothing written to --out."""

from __future__ import annotations

import os
import pickle

import cv2
import numpy as np
import pytest
import torch
import yaml

from trainer.cli import main
from trainer.model.any2full import Any2Full

H, W = 30, 44


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("w")
    torch.save(Any2Full("vitt", input_size=42).state_dict(), d / "Any2Full_vitt.pth")
    return d / "Any2Full_vitt.pth"


def _rgb(path, h=H, w=W):
    cv2.imwrite(str(path), np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8))
    return path


def _npy(path, a):
    np.save(path, a)
    return path


def _sparse(h=H, w=W):
    d = np.zeros((h, w), np.float32)
    d[::5, ::5] = 2.0
    return d


def _truncated(src, dst, keep=0.5):
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * keep)])
    return dst


def _exr(path):
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"Z": _sparse()}).write(str(path))
    return path


def _pickled(path):
    path.write_bytes(pickle.dumps({"depth": _sparse()}))
    return path


def _object_npy(path):
    np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return path


def _loop(path):
    os.symlink(path.name + ".b", str(path) + ".a")
    os.symlink(path.name + ".a", str(path) + ".b")
    return path.with_name(path.name + ".a")


def depth_case(tmp, name):
    """(rgb path, depth path, extra args) for one bad depth input."""
    rgb = _rgb(tmp / "rgb.png")
    nan = _sparse()
    nan[0, 0] = np.nan
    inf = _sparse()
    inf[1, 1] = np.inf
    neg = _sparse()
    neg[2, 2] = -1.0
    cases = {  # built lazily: several rows write the same file name
        "nan": (lambda: _npy(tmp / "d.npy", nan), [], "NaN"),
        "inf": (lambda: _npy(tmp / "d.npy", inf), [], "inf"),
        "negative": (lambda: _npy(tmp / "d.npy", neg), [], "negative"),
        "empty": (lambda: _npy(tmp / "d.npy", np.zeros((H, W), np.float32)), [], "no valid depth"),
        "mismatched": (lambda: _npy(tmp / "d.npy", _sparse(H + 2, W)), [], "depth is 32x44"),
        "wrong_dtype": (lambda: _npy(tmp / "d.npy", _sparse().astype(np.complex64)), [], "dtype"),
        "truncated_npy": (lambda: _truncated(_npy(tmp / "full.npy", _sparse()), tmp / "d.npy"), [], "d.npy"),
        "truncated_png": (lambda: _truncated(_depth_png(tmp / "full.png"), tmp / "d.png"),
                          ["--depth-scale", "1000"], "d.png"),
        "truncated_exr": (lambda: _truncated(_exr(tmp / "full.exr"), tmp / "d.exr"), [], "d.exr"),
        "pickle": (lambda: _pickled(tmp / "d.npy"), [], "d.npy"),
        "object_npy": (lambda: _object_npy(tmp / "d.npy"), [], "d.npy"),
        "png_without_scale": (lambda: _depth_png(tmp / "d.png"), [], "--depth-scale"),
        "symlink_loop": (lambda: _loop(tmp / "d.npy"), [], "d.npy"),
        "missing": (lambda: tmp / "nope.npy", [], "nope.npy"),
    }
    make, extra, needle = cases[name]
    return rgb, make(), extra, needle


def _depth_png(path):
    cv2.imwrite(str(path), (_sparse() * 1000).astype(np.uint16))
    return path


DEPTH_ROWS = ["nan", "inf", "negative", "empty", "mismatched", "wrong_dtype", "truncated_npy", "truncated_png",
              "truncated_exr", "pickle", "object_npy", "png_without_scale", "symlink_loop", "missing"]


def run_cli(argv, capsys) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


@pytest.mark.parametrize("name", DEPTH_ROWS)
def test_predict_rejects_bad_depth(name, weights, tmp_path, capsys):
    rgb, depth, extra, needle = depth_case(tmp_path, name)
    out = tmp_path / "out"
    rc, err = run_cli(["predict", "--rgb", str(rgb), "--depth", str(depth), "--checkpoint", str(weights),
                       "--input-size", "42", "--out", str(out), *extra], capsys)
    assert rc == 2, err
    assert "Traceback" not in err and len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_predict_rejects_bad_images_and_outputs(weights, tmp_path, capsys):
    depth = _npy(tmp_path / "d.npy", _sparse())
    rows = []
    big = _rgb(tmp_path / "big.png", 3000, 2000)  # 6 MP, against a 5 MP limit
    rows.append((["--rgb", str(big), "--depth", str(depth), "--max-megapixels", "5"], "above the limit of 5"))
    trunc = _truncated(_rgb(tmp_path / "full.png"), tmp_path / "t.png", 0.3)
    rows.append((["--rgb", str(trunc), "--depth", str(depth)], "t.png"))
    rgb_dir, depth_dir = tmp_path / "rgb", tmp_path / "depth"
    rgb_dir.mkdir()
    depth_dir.mkdir()
    _rgb(rgb_dir / "a.png")
    _rgb(rgb_dir / "a.jpg")
    _npy(depth_dir / "a.npy", _sparse())
    rows.append((["--rgb-dir", str(rgb_dir), "--depth-dir", str(depth_dir)], "two RGB files for stem 'a'"))
    for args, needle in rows:
        out = tmp_path / "out"
        rc, err = run_cli(["predict", *args, "--checkpoint", str(weights), "--input-size", "42", "--out", str(out)],
                          capsys)
        assert rc == 2 and needle in err and len(err.splitlines()) == 1, (args, err)
        assert not out.exists()
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, err = run_cli(["predict", "--rgb", str(_rgb(tmp_path / "r.png")), "--depth", str(depth),
                       "--checkpoint", str(weights), "--input-size", "42", "--out", str(afile)], capsys)
    assert rc == 2 and "afile" in err and afile.read_text() == "x", err


@pytest.mark.parametrize("text, needle", [
    ("seed: !!python/object/apply:os.system ['echo pwned']\n", "not valid YAML"),
    ("optim: {lr: .nan}\n", "optim.lr"),
    ("optim: {min_lr_ratio: -0.5}\n", "optim.min_lr_ratio"),
    ("optim: {clip_grad_norm: .inf}\n", "optim.clip_grad_norm"),
    ("loss: {ssi: -1.0}\n", "loss.ssi"),
    ("seed: -3\n", "seed"),
    ("- just a list\n", "top level must be a mapping"),
])
def test_fit_rejects_bad_configs(text, needle, tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    base = {"out_dir": str(tmp_path / "run"), "data": {"sources": [{"path": str(tmp_path)}], "crop": [14, 14]}}
    doc = yaml.safe_load(text) if "!!python" not in text else None
    if isinstance(doc, dict):
        for k, v in doc.items():
            base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
        cfg.write_text(yaml.safe_dump(base))
    else:
        cfg.write_text(text)
    rc, err = run_cli(["fit", "--config", str(cfg)], capsys)
    assert rc == 2 and needle in err and "Traceback" not in err, err
    assert not (tmp_path / "run").exists()
