"""Dataset readers on fixtures written in each dataset's exact published layout (tests/reader_fixtures.py):
decoded metres equal what was written, K is right, the crop and range rules apply, and a partial tree gives
one clear error naming the missing file pattern."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import reader_fixtures as fx

from trainer.data.errors import DataError
from trainer.data.readers import KINDS, READERS, open_reader, split_source
from trainer.data.readers.base import NATIVE
from trainer.run.config import config_from_dict


def test_registry_and_kind_path_addressing():
    assert split_source("kitti_dc:/data/kitti/val_selection_cropped") == ("kitti_dc",
                                                                         "/data/kitti/val_selection_cropped")
    assert split_source("/plain/shards") == (None, "/plain/shards")
    assert split_source("C:stuff") == (None, "C:stuff")  # an unknown prefix is part of the path
    with pytest.raises(DataError, match="no path"):
        split_source("nyu:")
    from typing import get_args, get_type_hints

    from trainer.run.config import SourceConfig

    assert set(get_args(get_type_hints(SourceConfig)["kind"])) == set(KINDS)
    cfg = config_from_dict({"data": {"sources": ["vkitti2:/v", {"path": "tartanair:/t", "weight": 0.5},
                                                 {"path": "/h", "kind": "hypersim"}, "/s"]}})
    assert [(s.kind, s.path, s.weight) for s in cfg.data.sources] == [
        ("vkitti2", "/v", 1.0), ("tartanair", "/t", 0.5), ("hypersim", "/h", 1.0), ("shards", "/s", 1.0)]


def test_kitti_dc(tmp_path):
    t = fx.write_kitti_dc(tmp_path)
    ds = open_reader("kitti_dc", tmp_path / "depth_selection")  # the folder holding val_selection_cropped/ works
    assert len(ds) == 2 and ds.default_patterns() == ["holes", "range_20_80", "native", "raw_lidar_hdl64_16",
                                                      "raw_lidar_hdl64_4"]
    s = ds[0]
    want = t["frames"][("2011_09_26_drive_0002", 5, 2)]
    assert s.key == "kitti_dc/2011_09_26_drive_0002/0000000005/image_02"
    assert s.depth.shape == (352, 1216) and s.depth.dtype == np.float32
    inside = want["gt"] <= 100.0
    np.testing.assert_array_equal(s.depth[inside], want["gt"][inside])  # value / 256 exactly
    assert (s.depth[~inside] == 0).all() and (~inside).any()  # the 100 m cap
    np.testing.assert_array_equal(s.raw[NATIVE], want["velodyne"])
    np.testing.assert_array_equal(s.rgb, want["rgb"])
    np.testing.assert_allclose(s.K, want["K"] + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    # 16 / 4 lines: subsets of the 64-line input, fewer points each time
    n64, n16, n4 = (np.count_nonzero(s.raw[c]) for c in (NATIVE, "raw_lidar_hdl64_16", "raw_lidar_hdl64_4"))
    assert n64 > n16 > n4 > 0
    sub = s.raw["raw_lidar_hdl64_16"] > 0
    np.testing.assert_array_equal(s.raw["raw_lidar_hdl64_16"][sub], s.raw[NATIVE][sub])
    # a partial tree: one velodyne_raw file gone
    next((t["path"] / "velodyne_raw").iterdir()).unlink()
    with pytest.raises(DataError, match=r"velodyne_raw.*missing \(1 frame"):
        open_reader("kitti_dc", t["path"])


def test_kitti_refuses_8bit_depth(tmp_path):
    t = fx.write_kitti_dc(tmp_path)
    f = next((t["path"] / "groundtruth_depth").iterdir())
    cv2.imwrite(str(f), np.ones((352, 1216), np.uint8))
    with pytest.raises(DataError, match="16-bit PNG"):
        [open_reader("kitti_dc", t["path"])[i] for i in range(2)]


def test_nyu_h5(tmp_path):
    t = fx.write_nyu_h5(tmp_path)
    ds = open_reader("nyu", t["path"])  # default: the official test split
    assert ds.split == "test" and len(ds) == 2
    assert len(open_reader("nyu", t["path"], "train")) == 1 and len(open_reader("nyu", t["path"], "all")) == 3
    s = ds[0]
    want = next(iter(t["frames"].values()))
    assert s.rgb.shape == (228, 304, 3) and s.depth.shape == (228, 304)
    full = cv2.resize(want["depth"], (320, 240), interpolation=cv2.INTER_LINEAR)[6:234, 8:312]
    ok = full <= 10.0
    np.testing.assert_allclose(s.depth[ok], full[ok], rtol=1e-6)
    assert (s.depth[~ok] == 0).all() and (~ok).any()
    np.testing.assert_allclose(s.K, [[518.8579 / 2, 0, (325.5824 + 0.5) / 2 - 8],
                                     [0, 519.4696 / 2, (253.7362 + 0.5) / 2 - 6], [0, 0, 1]])
    shutil.rmtree(t["path"] / "val")
    with pytest.raises(DataError, match=r"val/official: no \*\.h5"):
        open_reader("nyu", t["path"])


def test_ibims(tmp_path):
    t = fx.write_ibims(tmp_path)
    ds = open_reader("ibims", t["path"])
    assert len(ds) == 2 and ds.default_patterns() == ["holes", "range_20_80", "random(1000)"]
    s = ds[0]
    want = t["frames"]["corridor_01"]
    usable = (want["mask_invalid"] > 0) & (want["mask_transp"] > 0) & (want["depth"] <= 50.0)
    np.testing.assert_array_equal(s.depth[usable], want["depth"][usable])
    assert (s.depth[~usable] == 0).all()
    assert (s.depth[:20] == 0).all() and (s.depth[:, :30] == 0).all()  # masks are "1 = usable"
    np.testing.assert_allclose(s.K, [[559.62, 0, 361.37], [0, 558.14, 241.45], [0, 0, 1]])
    np.testing.assert_array_equal(s.rgb, want["rgb"])
    (t["path"] / "ibims1_core_mat" / "kitchen_02.mat").unlink()
    with pytest.raises(DataError, match=r"kitchen_02\.mat: missing \(1 of 2 images"):
        open_reader("ibims", t["path"])


def test_void(tmp_path):
    t = fx.write_void(tmp_path)
    ds = open_reader("void", t["path"])
    assert ds.split == "test" and len(ds) == 2
    assert ds.default_patterns() == ["holes", "range_20_80", "native"]
    s = ds[0]
    want = t["frames"][("classroom0", "1552098057.8059")]
    ok = (want["gt"] >= 0.2) & (want["gt"] <= 5.0)
    np.testing.assert_array_equal(s.depth[ok], want["gt"][ok])
    assert (s.depth[~ok] == 0).all() and (~ok & (want["gt"] > 0)).any()
    np.testing.assert_array_equal(s.raw[NATIVE], want["sparse"])
    assert np.count_nonzero(s.raw[NATIVE]) == 150  # the 3 unmarked values are dropped
    np.testing.assert_allclose(s.K, want["K"] + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    assert len(open_reader("void", t["path"], "all")) == 2
    (t["path"] / "data" / "office1" / "K.txt").unlink()
    with pytest.raises(DataError, match=r"office1/K\.txt: missing"):
        open_reader("void", t["path"])


def test_diode(tmp_path):
    from trainer.data.readers.diode import edge_filter

    t = fx.write_diode(tmp_path)
    ds = open_reader("diode", t["path"])
    assert len(ds) == 2 and ds.default_patterns()[-1] == "random(0.1%)"
    for s in (ds[0], ds[1]):
        domain = s.key.split("/")[1]
        want = next(v for (d, _), v in t["frames"].items() if d == domain)
        d = np.where((want["mask"] > 0) & (want["depth"] >= 0.1), want["depth"], 0).astype(np.float32)
        d = edge_filter(d, 0.05 if domain == "indoors" else 0.15)[9:759, 12:1012]
        expect = cv2.resize(d, (640, 480), interpolation=cv2.INTER_NEAREST_EXACT)
        expect = np.where((expect > 0.1) & (expect <= 350), expect, 0)
        assert s.depth.shape == (480, 640) and s.rgb.shape == (480, 640, 3)
        np.testing.assert_array_equal(s.depth, expect)
        np.testing.assert_allclose(s.K, [[886.81 * 0.64, 0, (512 - 12) * 0.64], [0, 927.06 * 0.64, (384 - 9) * 0.64],
                                         [0, 0, 1]])
    # the step edge and the mask hole are gone; the near-zero corner is below the 0.1 m floor
    assert ds[0].depth[0, 0] == 0
    mask_file = next(t["path"].rglob("*_indoors_*_depth_mask.npy"))
    mask_file.unlink()
    with pytest.raises(DataError, match=r"_depth_mask\.npy: missing"):
        open_reader("diode", t["path"])


def test_eth3d(tmp_path):
    t = fx.write_eth3d(tmp_path)
    ds = open_reader("eth3d", t["path"])  # "test": office is one of OMNI-DC's validation scenes
    assert [it.key for it in ds.items] == ["eth3d/pipes/DSC_0634"]
    assert len(open_reader("eth3d", t["path"], "all")) == 2
    s = ds[0]
    assert s.depth.shape == (480, 640) and s.rgb.shape == (480, 640, 3)
    assert np.isfinite(s.depth).all()
    # every 8x8 block of the crop holds valid pixels of depth 2.0, except the all-inf block
    # at full-res (1000, 1000) -> crop (904, 536) -> block (113, 67)
    assert s.depth[113, 67] == 0
    assert np.allclose(s.depth[s.depth > 0], 2.0) and np.count_nonzero(s.depth == 0) == 1
    np.testing.assert_allclose(s.K, [[426.0, 0, 3117 / 8 - 58], [0, 3409 / 8, 2064 / 8 - 12], [0, 0, 1]])
    np.testing.assert_array_equal(s.raw[NATIVE], t["frames"][("pipes", "DSC_0634")]["sparse"])
    assert ds.default_patterns() == ["holes", "range_20_80", "native"]
    gt = next((t["path"] / "depth").rglob("DSC_0634.JPG"))
    gt.unlink()
    with pytest.raises(DataError, match=r"ground_truth_depth/dslr_images/DSC_0634\.JPG: missing"):
        open_reader("eth3d", t["path"], "all")


def test_eth3d_without_sfm_or_calibration(tmp_path):
    t = fx.write_eth3d(tmp_path, scenes=(("relief", "DSC_0427"),), sparse=False, calib=False)
    ds = open_reader("eth3d", t["path"])
    assert ds.default_patterns() == ["holes", "range_20_80", "sfm_orb"] and not ds.available_raw
    np.testing.assert_allclose(ds[0].K, [[425, 0, 320], [0, 425, 240], [0, 0, 1]])
    gt = next((t["path"] / "depth").rglob("DSC_0427.JPG"))
    gt.write_bytes(gt.read_bytes()[:1000])
    with pytest.raises(DataError, match="250 float32 values, expected 4032x6048"):
        ds[0]


def test_vkitti2(tmp_path):
    t = fx.write_vkitti2(tmp_path)
    ds = open_reader("vkitti2", tmp_path)
    assert len(ds) == 8  # 2 variations x 2 cameras x 2 frames
    it = next(i for i, x in enumerate(ds.items) if x.key == "vkitti2/Scene01/fog/Camera_1/00001")
    s = ds[it]
    want = t["frames"][("fog", 1, 1)]["depth"]
    ok = want <= 80.0
    np.testing.assert_array_equal(s.depth[ok], want[ok])
    assert (s.depth[:40] == 0).all() and (s.depth[~ok] == 0).all()  # sky (65535) and > 80 m
    np.testing.assert_allclose(s.K, [[725.0087, 0, 621.0], [0, 725.0087, 187.5], [0, 0, 1]])
    assert s.rgb.shape == (375, 1242, 3)
    (tmp_path / "vkitti_2.0.3_textgt" / "Scene01" / "clone" / "intrinsic.txt").unlink()
    with pytest.raises(DataError, match=r"clone/intrinsic\.txt: missing \(4 frame"):
        open_reader("vkitti2", tmp_path)


def test_tartanair(tmp_path):
    t = fx.write_tartanair(tmp_path, dtype=np.float16)  # the docs' "16-bit" .npy variant
    ds = open_reader("tartanair", tmp_path, "train", val_fraction=0.0)
    assert len(ds) == 4
    s = ds[[x.key for x in ds.items].index("tartanair/office/Hard/P000/000001_left")]
    want = t["frames"][("office", "Hard", 1)]["depth"]
    ok = want <= 100
    np.testing.assert_array_equal(s.depth[ok], want[ok])
    assert (s.depth[:30] == 0).all()  # the 10000 m sky
    np.testing.assert_array_equal(s.K, [[320, 0, 320], [0, 320, 240], [0, 0, 1]])
    # hash split: train and val partition the frames
    tr, va = (open_reader("tartanair", tmp_path, sp, val_fraction=0.5) for sp in ("train", "val"))
    assert sorted(x.key for x in tr.items + va.items) == sorted(x.key for x in ds.items)
    next(tmp_path.rglob("000000_left_depth.npy")).unlink()
    with pytest.raises(DataError, match=r"depth_left/000000_left_depth\.npy: missing"):
        open_reader("tartanair", tmp_path)


def test_capture_folder_and_reprojection(tmp_path):
    t = fx.write_capture(tmp_path / "cap", n=2)
    ds = open_reader("folder", t["path"])
    assert ds.has_gt and ds.default_patterns() == ["native", "holes", "range_20_80", "random_500"]
    s = ds[1]
    want = t["frames"]["frame_001"]
    np.testing.assert_array_equal(s.raw[NATIVE], want["raw"])  # PNG mm / depth_scale
    np.testing.assert_array_equal(s.depth, want["gt"])
    np.testing.assert_allclose(s.K, t["K"] + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    # a raw sensor at half resolution, 5 cm to the right of the RGB camera: reprojected with a z-buffer
    meta = json.loads((t["path"] / "intrinsics.json").read_text())
    h, w = want["gt"].shape
    Kr = [[0.4 * w, 0, w / 4 - 0.5], [0, 0.4 * w, h / 4 - 0.5], [0, 0, 1]]
    T = np.eye(4)
    T[0, 3] = 0.05  # raw frame -> rgb frame: raw camera sits at x = +5 cm in the RGB frame
    meta["raw_camera"] = {"K": Kr, "T_rgb_raw": T.tolist()}
    (t["path"] / "intrinsics.json").write_text(json.dumps(meta))
    plane = np.full((h // 2, w // 2), 2.0, np.float32)
    for stem in ("frame_000", "frame_001"):
        (t["path"] / "raw" / f"{stem}.png").unlink()
        np.save(t["path"] / "raw" / f"{stem}.npy", plane)
    r = open_reader("folder", t["path"])[0].raw[NATIVE]
    assert r.shape == (h, w) and np.allclose(r[r > 0], 2.0)
    # a fronto-parallel plane at 2 m shifted by 5 cm: u = fx * (x + 0.05) / z -> a 1.28 px shift to the right,
    # so the leftmost column(s) of the RGB image see no raw point
    assert (r[:, 0] == 0).all() and (r[:, 2:] > 0).mean() > 0.2
    # errors: missing intrinsics.json, a frame without raw/, a PNG without a scale
    del meta["raw_camera"]
    (t["path"] / "intrinsics.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="raw depth is 32x24 but frame_000.png is 64x48"):
        open_reader("folder", t["path"])[0]
    (t["path"] / "raw" / "frame_001.npy").unlink()
    with pytest.raises(DataError, match=r"raw/frame_001\.\{npy,png,exr\}: missing"):
        open_reader("folder", t["path"])
    (t["path"] / "intrinsics.json").unlink()
    with pytest.raises(DataError, match="intrinsics.json: missing"):
        open_reader("folder", t["path"])


def test_every_registered_reader_is_tested():
    assert set(READERS) == {"kitti_dc", "nyu", "ibims", "void", "diode", "eth3d", "vkitti2", "tartanair", "folder",
                            "rosbag"}  # rosbag: tests/trainer/test_rosbag.py


def test_paper_original_config_mixes_the_papers_training_sets():
    from pathlib import Path

    from trainer.run.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[2] / "configs" / "train" / "paper_vits_original.yaml")
    got = {s.name: (s.kind, s.weight) for s in cfg.data.sources}
    assert got == {"hypersim": ("hypersim", 60.0), "vkitti2": ("vkitti2", 10.0), "tartanair": ("tartanair", 15.0)}
    assert all(Path(s.path).is_absolute() and ":" not in Path(s.path).name for s in cfg.data.sources)
    assert (cfg.model.encoder, cfg.optim.lr, cfg.optim.steps, cfg.optim.batch_size) == ("vits", 5e-5, 224_000, 16)


def test_mixed_training_stream_over_readers(tmp_path):
    """vkitti2 + tartanair + a capture folder feed one training stream (the loop's own builder)."""
    from trainer.data.build import build_train_stream

    fx.write_vkitti2(tmp_path / "vk", h=60, w=200, frames=1)
    fx.write_tartanair(tmp_path / "ta", frames=1)
    cap = fx.write_capture(tmp_path / "cap", n=2)["path"]
    cfg = config_from_dict({
        "model": {"encoder": "vitt", "input_size": 42},
        "data": {"sources": [f"vkitti2:{tmp_path / 'vk'}", {"path": f"tartanair:{tmp_path / 'ta'}", "weight": 2},
                             {"path": str(cap), "kind": "folder", "raw_input": "native"}],
                 "crop": [42, 56], "raw_input": "random(50)", "val_fraction": 0.0, "num_workers": 0}})
    stream = build_train_stream(cfg, micro_batch=6)
    b = stream.batch(0)
    assert b["rgb"].shape == (6, 42, 56, 3) and b["raw"].shape == (6, 1, 42, 56)
    assert set(b["source"]) <= {"vk", "ta", "cap"} and len(set(b["source"])) >= 2
    for src, raw, depth in zip(b["source"], b["raw"], b["depth"]):
        assert (raw > 0).any() and (depth > 0).any()
        if src != "cap":
            assert int((raw > 0).sum()) <= 50


def test_capture_distance_to_planar(tmp_path):
    """A sensor reporting distance to the camera centre: a fronto-parallel plane at z = 2 m reads
    2 * |K^-1 [u, v, 1]| and decodes back to 2 m everywhere."""
    from scenes.frame import pixel_rays

    t = fx.write_capture(tmp_path / "cap", n=1, png=False)
    meta = json.loads((t["path"] / "intrinsics.json").read_text())
    meta.update(raw_distance=True, gt_distance=True)
    (t["path"] / "intrinsics.json").write_text(json.dumps(meta))
    K = t["K"] + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]
    dist = (2.0 * np.linalg.norm(pixel_rays(K, 64, 48), axis=-1)).astype(np.float32)
    np.save(t["path"] / "raw" / "frame_000.npy", dist)
    np.save(t["path"] / "gt" / "frame_000.npy", dist)
    s = open_reader("folder", t["path"])[0]
    np.testing.assert_allclose(s.depth, 2.0, rtol=1e-6)
    np.testing.assert_allclose(s.raw[NATIVE], 2.0, rtol=1e-6)
    assert dist[0, 0] > 2.2  # the corner's distance is well above its planar depth


def test_diode_edge_filter_drops_both_sides_of_a_step():
    from trainer.data.readers.diode import edge_filter

    d = np.full((6, 8), 2.0, np.float32)
    d[:, 4:] = 2.2  # a 10 % step: beyond the indoor 5 %, within the outdoor 15 %
    d[0, 0] = 0.0  # a hole is not an edge
    indoor = edge_filter(d, 0.05)
    assert (indoor[:, 3:5] == 0).all() and (indoor[:, :3][d[:, :3] > 0] == 2.0).all() and (indoor[:, 5:] == 2.2).all()
    np.testing.assert_array_equal(edge_filter(d, 0.15), d)


def test_lidar_lines_keep_whole_rings():
    """A synthetic 64-ring scan seen by KITTI's camera: the 16 / 4-line subsets keep whole rings
    (OMNI-DC's rule bins the pitch range the image sees, so 'L lines' counts bins, not sensor rings)."""
    from sensors.geometry import zbuffer_splat
    from trainer.data.readers.kitti_dc import lidar_lines

    K = np.array([[721.5377, 0, 597.06], [0, 721.5377, 150.35], [0, 0, 1]])
    P, A = np.meshgrid(np.deg2rad(np.linspace(2.0, -24.9, 64)), np.deg2rad(np.linspace(-45, 45, 4000)), indexing="ij")
    pts = 15.0 * np.stack([np.cos(P) * np.sin(A), -np.sin(P), np.cos(P) * np.cos(A)], -1).reshape(-1, 3)
    d, win, pix = zbuffer_splat(pts, K, 1216, 352)
    ring = np.full(352 * 1216, -1)
    ring[pix] = np.repeat(np.arange(64), 4000)[win]
    visible = np.unique(ring[ring >= 0])
    prev = np.count_nonzero(d)
    for lines in (16, 4):
        k = lidar_lines(d, K, lines)
        kept = ring[k.ravel() > 0]
        rings, counts = np.unique(kept, return_counts=True)
        total = np.array([np.count_nonzero(ring == r) for r in rings])
        assert 0.75 * lines <= len(rings) <= lines < len(visible)  # about one ring per kept bin
        assert (counts / total > 0.9).mean() >= 0.5  # most kept rings whole (pixel rounding splits a few)
        np.testing.assert_array_equal(k[k > 0], d[k > 0])
        assert np.count_nonzero(k) < prev
        prev = np.count_nonzero(k)


@pytest.mark.parametrize("kind", sorted(READERS))
def test_wrong_tree_gives_one_error_naming_the_layout(kind, tmp_path):
    (tmp_path / "something_else").mkdir()
    (tmp_path / "something_else" / "x.txt").write_text("not a dataset")
    with pytest.raises(DataError) as e:
        open_reader(kind, tmp_path, "all")
    msg = str(e.value)
    assert str(tmp_path) in msg and ("missing" in msg or "no " in msg) and len(msg.splitlines()) == 1
    with pytest.raises(DataError, match="not found"):
        open_reader(kind, tmp_path / "nope")
