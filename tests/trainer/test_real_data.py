"""Real data end to end with a tiny random `vitt` Any2Full saved in the official layout:
`trainer eval` on a capture folder with gt/ (identical JSON twice) and on a KITTI DC tree (the paper's Table 1
columns: native 64L, 16L, 4L, Hole, Range, model and MDE + LS side by side), `trainer predict --input
folder:` on the four real captures of shared/data/real_samples (linked into the folder format, arrays
untouched), and `trainer import` -> `datagen validate` -> `trainer fit` on the imported shards."""

from __future__ import annotations

import json

import numpy as np
import pytest
import reader_fixtures as fx
import torch

from trainer.cli import main
from trainer.model.any2full import Any2Full

SIZE = "42"

# per-frame K of the real captures (OpenCV convention, as intrinsics.json expects): iBims-1's and VOID's
# typical calibrations and the KITTI DC crop's; the test only needs plausible cameras for the PLY output
REAL_K = {
    "ibims_hole_60": [[559.62, 0, 361.87], [0, 558.14, 241.95], [0, 0, 1]],
    "ibims_range_40": [[559.62, 0, 361.87], [0, 558.14, 241.95], [0, 0, 1]],
    "kittidc_64l_1": [[721.5377, 0, 596.5593], [0, 721.5377, 149.854], [0, 0, 1]],
    "void_150_1": [[514.638, 0, 315.267], [0, 518.858, 247.358], [0, 0, 1]],
}


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    model = Any2Full("vitt", input_size=int(SIZE))
    p = tmp_path_factory.mktemp("ckpt") / "Any2Full_vitt.pth"
    torch.save(model.state_dict(), p)  # the official release's plain state-dict layout
    return p


def test_eval_capture_folder_with_gt_twice_identical(weights, tmp_path, capsys):
    cap = fx.write_capture(tmp_path / "cap", n=3)["path"]
    argv = ["eval", "--checkpoint", str(weights), "--input-size", SIZE, "--data", f"folder:{cap}"]
    assert main(argv + ["--out", str(tmp_path / "e1")]) == 0
    assert main(argv + ["--out", str(tmp_path / "e2")]) == 0
    j1, j2 = ((tmp_path / e / "eval.json").read_text() for e in ("e1", "e2"))
    r1 = json.loads(j1)
    assert json.loads(j1)["results"] == json.loads(j2)["results"]
    assert r1["patterns"] == ["native", "holes", "range_20_80", "random_500"] and r1["n_samples"] == 3
    assert r1["kind"] == "folder"
    for p in r1["patterns"]:
        assert r1["results"][p]["n"] == 3
        for meth in ("model", "baseline"):
            assert 0 < r1["results"][p][meth]["absrel"] < 10 and r1["results"][p][meth]["rmse"] > 0
    out = capsys.readouterr().out
    assert "| Any2Full |" in out and "| MDE + LS |" in out and "Native (raw/) AbsREL" in out
    # without gt/ there is nothing to score: one clear error
    shutil_rm(cap / "gt")
    assert main(argv) == 2
    assert "no gt/ folder" in capsys.readouterr().err


def shutil_rm(p):
    import shutil

    shutil.rmtree(p)


def test_eval_kitti_dc_prints_table1_columns(weights, tmp_path, capsys):
    t = fx.write_kitti_dc(tmp_path)
    argv = ["eval", "--checkpoint", str(weights), "--input-size", SIZE, "--data", f"kitti_dc:{t['path']}",
            "--max-samples", "1", "--out", str(tmp_path / "e")]
    assert main(argv) == 0
    r = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert r["patterns"] == ["holes", "range_20_80", "native", "raw_lidar_hdl64_16", "raw_lidar_hdl64_4"]
    assert [r["results"][p]["label"] for p in r["patterns"]] == [
        "Hole", "Range", "Sparse-LiDAR 64L (velodyne_raw)", "Sparse-LiDAR 16L", "Sparse-LiDAR 4L"]
    assert all(r["results"][p]["n"] == 1 for p in r["patterns"])
    md = (tmp_path / "e" / "eval.md").read_text()
    assert md.splitlines()[0].startswith("| Method | Hole AbsREL | Hole RMSE | Range AbsREL")
    assert capsys.readouterr().out.count("| MDE + LS |") == 1
    # a pattern the benchmark does not ship is refused up front
    assert main(argv[:-2] + ["--patterns", "raw_tof_ds77c"]) == 2
    assert "has no raw column 'raw_tof_ds77c'" in capsys.readouterr().err


def test_predict_on_the_four_real_captures(weights, shared_dir, tmp_path, capsys):
    real = shared_dir / "data" / "real_samples"
    cap = tmp_path / "real"
    for d in ("rgb", "raw"):
        (cap / d).mkdir(parents=True)
    for name in REAL_K:
        (cap / "rgb" / f"{name}.png").symlink_to(real / name / "rgb.png")
        (cap / "raw" / f"{name}.npy").symlink_to(real / name / "raw_depth.npy")
    (cap / "intrinsics.json").write_text(json.dumps({"frames": {n: {"K": k} for n, k in REAL_K.items()}}))
    out = tmp_path / "out"
    assert main(["predict", "--input", f"folder:{cap}", "--checkpoint", str(weights), "--input-size", SIZE,
                 "--out", str(out)]) == 0, capsys.readouterr().err
    log = capsys.readouterr().out
    for name in REAL_K:
        raw = np.load(real / name / "raw_depth.npy")[0, 0]
        pred = np.load(out / f"{name}.npy")
        assert pred.shape == raw.shape and np.isfinite(pred).all() and pred.min() > 0
        assert (out / f"{name}.png").is_file() and (out / f"{name}.ply").is_file()
        assert f"{name}: {raw.shape[0]}x{raw.shape[1]}, {int((raw > 0).sum())} input points" in log
    assert "void_150_1: 480x640, 225 input points" in log and "kittidc_64l_1: 352x1216, 18250 input points" in log


def test_import_then_fit_on_the_imported_shards(tmp_path, capsys):
    from datagen.validate import validate_dataset
    from trainer.data.shards import ShardDataset

    cap = fx.write_capture(tmp_path / "cap", n=5, h=42, w=56)
    out = tmp_path / "imported"
    argv = ["import", f"folder:{cap['path']}", "--out", str(out), "--shard-size", "2", "--row-group", "1"]
    assert main(argv) == 0, capsys.readouterr().err
    assert "imported 5 frame(s)" in capsys.readouterr().out
    assert validate_dataset(out) == []
    ds = ShardDataset(out, split="all", raw_columns=["raw_native"])
    assert len(ds) == 5
    s = ds[4]
    want = cap["frames"]["frame_004"]
    np.testing.assert_array_equal(s.depth, want["gt"])
    np.testing.assert_array_equal(s.raw["raw_native"], want["raw"])
    np.testing.assert_array_equal(s.rgb, want["rgb"])
    # a rerun keeps every valid shard; a damaged one is rewritten
    shard = out / "shards" / "part-00001.parquet"
    shard.write_bytes(shard.read_bytes()[:-10])
    assert main(argv) == 0
    assert "1 shard(s) written, 2 kept" in capsys.readouterr().out and validate_dataset(out) == []
    cfg = {
        "out_dir": str(tmp_path / "run"), "seed": 0, "device": "cpu", "amp": "none", "deterministic": True,
        "model": {"encoder": "vitt", "mode": "fixed", "input_size": 42},
        "data": {"sources": [f"shards:{out}"], "crop": [42, 56], "raw_input": "native", "val_fraction": 0.0,
                 "shuffle_buffer": 4, "num_workers": 0},
        "optim": {"lr": 1e-3, "steps": 3, "warmup_steps": 1, "batch_size": 2},
        "checkpoint": {"every": 3, "keep_last": 1},
        "log": {"every": 1, "image_every": 0, "tensorboard": False, "progress": False},
        "val": {"every": 0, "max_samples": 0},
    }
    import yaml

    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["fit", "--config", str(tmp_path / "c.yaml")]) == 0, capsys.readouterr().err
    assert (tmp_path / "run" / "model.safetensors").is_file()
    # no gt/: import asks for --depth-from raw
    shutil_rm(cap["path"] / "gt")
    assert main(["import", f"folder:{cap['path']}", "--out", str(tmp_path / "i2")]) == 2
    assert "--depth-from raw" in capsys.readouterr().err
    assert main(["import", f"folder:{cap['path']}", "--out", str(tmp_path / "i2"), "--depth-from", "raw"]) == 0


def _readme_section(title: str) -> str:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    start = text.index(f"## {title}")
    end = text.find("\n## ", start + 3)
    return text[start:end if end > 0 else None]


def test_readme_bring_your_own_data_runs_as_written(tmp_path, monkeypatch, capsys):
    """The README's intrinsics.json example and its three commands, verbatim, on a capture folder."""
    import re
    import shlex

    import cv2

    from trainer.model.checkpoint import save_checkpoint

    sec = _readme_section("Bring your own data")
    meta = json.loads(re.search(r"```json\n(.*?)```", sec, re.S).group(1))
    commands = [ln for ln in re.search(r"```bash\n(.*?)```", sec, re.S).group(1).splitlines() if ln.strip()]
    assert [c.split()[1] for c in commands] == ["predict", "eval", "import"]
    monkeypatch.chdir(tmp_path)
    cap = tmp_path / "captures"
    for d in ("rgb", "raw", "gt"):
        (cap / d).mkdir(parents=True)
    y = np.arange(480, dtype=np.float32)[:, None] + 0.5
    gt = np.repeat(4.0 / (1.0 + 0.6 * y / 480), 640, axis=1).astype(np.float32)
    rgb = (np.clip(2.0 / gt, 0.2, 1.0)[..., None] * np.array([200, 180, 150])).astype(np.uint8)
    for name in ("NAME", "other"):  # "NAME" is the frame the README's per-frame K names
        cv2.imwrite(str(cap / "rgb" / f"{name}.png"), rgb)
        np.save(cap / "gt" / f"{name}.npy", gt)
        raw = np.zeros((240, 320), np.float32)
        raw[::4, ::4] = 3.0  # the raw camera's own 320x240 grid (raw_camera in the example)
        np.save(cap / "raw" / f"{name}.npy", raw)
    (cap / "intrinsics.json").write_text(json.dumps(meta))
    torch.manual_seed(0)
    save_checkpoint(Any2Full("vitt", input_size=int(SIZE)), tmp_path / "runs" / "tiny_cpu" / "model.safetensors")
    for cmd in commands:
        argv = shlex.split(cmd.split("#")[0])[1:]
        assert main(argv) == 0, (cmd, capsys.readouterr().err)
    assert (tmp_path / "pred" / "NAME.npy").is_file() and (tmp_path / "pred" / "other.ply").is_file()
    res = json.loads((tmp_path / "runs" / "eval_captures" / "eval.json").read_text())
    assert res["n_samples"] == 2 and res["results"]["native"]["n"] == 2
    from datagen.validate import validate_dataset

    assert validate_dataset(tmp_path / "data" / "captures") == []
