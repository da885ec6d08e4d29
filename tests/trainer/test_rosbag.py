"""`rosbag:` bags in, completed depth back out as a bag (README "From a robot's recordings", docs/rosbag.md).

Real bags written with rosbags' own writers (rosbag2 SQLite3, rosbag2 MCAP, ROS 1) from four frames of a
tiny warehouse_black render (tests/bag_fixtures.py): a depth camera beside the RGB camera on /tf_static,
depth stamps jittered within and beyond the 20 ms tolerance, a compressed colour topic, compressedDepth.
"""

from __future__ import annotations

import dataclasses
import json

import bag_fixtures as bf
import numpy as np
import pytest
import torch

from trainer.cli import main
from trainer.data.errors import DataError
from trainer.data.readers import open_reader
from trainer.data.readers.base import NATIVE
from trainer.model import Any2Full

SIZE = "42"
RGB_RAW = "/cam/color/image_raw"
COMPLETED = "/tof/depth/image_raw/completed"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    return bf.render_tiny(tmp_path_factory.mktemp("render") / "warehouse_black")


@pytest.fixture(scope="module")
def frames(rendered):
    return bf.rendered_frames(rendered)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    p = tmp_path_factory.mktemp("ckpt") / "Any2Full_vitt.pth"
    torch.save(Any2Full("vitt", input_size=int(SIZE)).state_dict(), p)
    return p


def read_bag(path):
    """{topic: [(log time, message)]} and {topic: connection} of a bag, read back with rosbags."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out, conns = {}, {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
            conns[c.topic] = c
    return out, conns


def predict(weights, spec, out, *extra):
    return main(["predict", "--input", spec, "--checkpoint", str(weights), "--input-size", SIZE,
                 "--out", str(out), *extra])


FORMATS = {  # storage -> (write_bag options, address query): every storage, colour and depth encoding
    "sqlite3": ({"rgb": "both", "gt": True, "ir": True}, f"?rgb={RGB_RAW}&depth=/tof/depth/image_raw"),
    "mcap": ({"rgb": "compressed", "depth": "compressedDepth"}, ""),
    "ros1": ({"depth": "32FC1", "bgr": True}, ""),
}


def test_predict_writes_one_completed_message_per_paired_frame(frames, weights, tmp_path, capsys):
    """Each storage in, the same storage out: 32FC1 completed depth with the RGB stamps, frame_id and size,
    equal to predict's .npy; the three bags (different encodings of the same frames) and the equivalent
    capture folder complete to identical depth."""
    preds = {}
    for storage, (opts, query) in FORMATS.items():
        bag = bf.write_bag(tmp_path / (storage + ".bag" if storage == "ros1" else storage), storage, frames, **opts)
        out, out_bag = tmp_path / f"pred_{storage}", tmp_path / (f"done_{storage}" + (".bag" * (storage == "ros1")))
        assert predict(weights, f"rosbag:{bag['path']}{query}", out, "--out-bag", str(out_bag)) == 0, \
            capsys.readouterr().err
        log = capsys.readouterr().out
        assert "6 RGB frames: 4 paired, 2 dropped (2 no depth within 20 ms)" in log
        assert f"T_rgb_raw from /tf_static ({bf.DEPTH_FRAME} -> {bf.RGB_FRAME})" in log
        msgs, _ = read_bag(out_bag)
        assert (out_bag.suffix == ".bag") == (storage == "ros1")
        if storage != "ros1":
            assert list(out_bag.glob("*.mcap" if storage == "mcap" else "*.db3"))
        completed = msgs[COMPLETED]
        assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in completed] == \
            [bag["rgb_stamps"][i] for i in bag["paired"]]
        for (_, m), i in zip(completed, bag["paired"]):
            name = f"{bag['rgb_stamps'][i] // 10**9}.{bag['rgb_stamps'][i] % 10**9:09d}"
            assert (m.encoding, m.width, m.height, m.header.frame_id, m.step) == ("32FC1", 64, 48, bf.RGB_FRAME, 256)
            depth = np.frombuffer(bytes(m.data), "<f4").reshape(48, 64)
            np.testing.assert_array_equal(depth, np.load(out / f"{name}.npy"))
            preds.setdefault(name, []).append(depth)
        infos = msgs["/tof/depth/image_raw/camera_info"]
        assert len(infos) == 4 and infos[0][1].header.frame_id == bf.RGB_FRAME
        k = getattr(infos[0][1], "k", None)
        np.testing.assert_allclose(np.reshape(k if k is not None else infos[0][1].K, (3, 3)), bag["K_rgb_cv"])
        assert set(msgs) == {COMPLETED, "/tof/depth/image_raw/camera_info"}  # no --copy-inputs
    cap = bf.write_equivalent_folder(tmp_path / "cap", frames, bag)
    assert predict(weights, f"folder:{cap}", tmp_path / "pred_folder") == 0
    for name, got in preds.items():
        assert len(got) == 3
        for d in got[1:] + [np.load(tmp_path / "pred_folder" / f"{name}.npy")]:
            np.testing.assert_array_equal(d, got[0])


def test_tf_static_reprojection_equals_intrinsics_json(frames, tmp_path, capsys):
    bag = bf.write_bag(tmp_path / "cell.bag", "ros1", frames)
    cap = bf.write_equivalent_folder(tmp_path / "cap", frames, bag)
    ds, fo = open_reader("rosbag", str(bag["path"])), open_reader("folder", cap)
    assert len(ds) == len(fo) == 4 and not ds.has_gt and ds.default_patterns() == ["native"]
    np.testing.assert_allclose(ds.T_rgb_raw, bf.T_RGB_RAW, atol=1e-12)
    for i in range(4):
        a, b = ds[i], fo[i]
        assert a.key.split("/")[-1] == b.key.split("/")[-1]
        np.testing.assert_array_equal(a.raw[NATIVE], b.raw[NATIVE])
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.K, b.K)
        assert (a.raw[NATIVE] > 0).mean() > 0.2
    # raw_to_rgb=FILE replaces /tf_static (here: the same transform, as text)
    np.savetxt(tmp_path / "T.txt", bf.T_RGB_RAW)
    capsys.readouterr()
    ds2 = open_reader("rosbag", f"{bag['path']}?raw_to_rgb={tmp_path / 'T.txt'}")
    assert f"T_rgb_raw from raw_to_rgb={tmp_path / 'T.txt'}" in capsys.readouterr().out
    np.testing.assert_array_equal(ds2[2].raw[NATIVE], fo[2].raw[NATIVE])


def test_distorted_depth_camera_is_undistorted(frames, tmp_path):
    """A depth lens with k1 = -0.3 (corners move ~3 px) looking at a sphere of 2 m around itself, so a
    misplaced pixel reads the wrong depth: undistorted with the CameraInfo's plumb_bob coefficients, the
    depth in the RGB camera is the sphere's to within the pixel footprint; read as pinhole it is not."""
    import copy

    from scenes.distortion import k_from_opencv, pixel_ray_grid
    from scenes.frame import pixel_rays

    coeffs, radius = (-0.3, 0.05, 0.001, -0.001, 0.0), 2.0
    x, y = pixel_ray_grid(k_from_opencv(bf.K_DEPTH_CV), bf.DEPTH_W, bf.DEPTH_H, coeffs)  # each pixel's true ray
    sphere_mm = np.round(1000 * radius / np.sqrt(x * x + y * y + 1)).astype(np.uint16)
    bag = bf.write_bag(tmp_path / "bent.bag", "ros1", [dict(f, depth_mm=sphere_mm) for f in frames], coeffs=coeffs)
    ds = open_reader("rosbag", str(bag["path"]))
    assert ds.depth_cam.coeffs[:5] == coeffs and ds.depth_cam.describe() == "plumb_bob undistorted"
    d = pixel_rays(ds.rgb_cam.K, 64, 48)  # the sphere seen from the RGB camera, 3 cm off its centre c
    c = bf.T_RGB_RAW[:3, 3]
    dc, dd = d @ c, (d * d).sum(-1)
    want = (dc + np.sqrt(dc ** 2 - dd * (c @ c - radius ** 2))) / dd
    pinhole = copy.copy(ds)
    pinhole.depth_cam, pinhole._rays = dataclasses.replace(ds.depth_cam, coeffs=()), None
    for name, got in (("undistorted", ds[0].raw[NATIVE]), ("pinhole", pinhole.to_rgb_camera(ds.depth_image(0)))):
        err = np.abs(got - want)[got > 0]
        assert (got > 0).mean() > 0.3
        if name == "undistorted":
            assert np.percentile(err, 90) < 0.01 and err.max() < 0.02, (name, np.percentile(err, 90), err.max())
        else:
            assert np.percentile(err, 90) > 0.04, (name, np.percentile(err, 90))


def run_err(argv, capsys):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err.strip()
def test_import_gives_validated_shards_and_eval_scores_the_gt_topic(frames, weights, tmp_path, capsys):
    from datagen.validate import validate_dataset
    from trainer.data.shards import ShardDataset

    bag = bf.write_bag(tmp_path / "cell", "sqlite3", frames, rgb="both", gt=True, ir=True)
    address = f"rosbag:{bag['path']}?rgb={RGB_RAW}&depth=/tof/depth/image_raw"
    # no gt= topic: refused before a manifest is written, as folder: without gt/ is
    err = run_err(["import", address, "--out", str(tmp_path / "no_gt")], capsys)
    assert "no gt=TOPIC in the address; pass --depth-from raw" in err and not (tmp_path / "no_gt").exists()
    out = tmp_path / "imported"
    assert main(["import", f"{address}&gt={bf.GT_TOPIC}", "--out", str(out), "--shard-size", "3"]) == 0
    assert "imported 4 frame(s)" in capsys.readouterr().out
    assert validate_dataset(out) == []
    ds = ShardDataset(out, split="all", raw_columns=["raw_native"])
    reader = open_reader("rosbag", f"{bag['path']}?rgb={RGB_RAW}&depth=/tof/depth/image_raw&gt={bf.GT_TOPIC}")
    assert len(ds) == 4 and reader.has_gt
    for i in range(4):
        s, want = ds[i], reader[i]
        np.testing.assert_array_equal(s.depth, want.depth)
        np.testing.assert_array_equal(s.raw["raw_native"], want.raw[NATIVE])
        np.testing.assert_array_equal(s.depth, frames[i]["gt"])  # the gt topic is the rendered depth
    import pyarrow.parquet as pq

    row = pq.read_table(sorted((out / "shards").glob("*.parquet"))[0], columns=["scene_json"]).to_pylist()[1]
    scene = json.loads(row["scene_json"])
    assert scene["bag"] == "cell" and scene["topics"] == {"rgb": RGB_RAW, "depth": "/tof/depth/image_raw",
                                                          "gt": bf.GT_TOPIC}
    assert scene["stamps_ns"] == {"rgb": bag["rgb_stamps"][1], "depth": bag["depth_stamps"][1],
                                  "gt": bag["rgb_stamps"][1]}
    # eval scores against the gt topic; without one: one line, and --holdout scores the depth topic itself
    argv = ["eval", "--checkpoint", str(weights), "--input-size", SIZE, "--no-baseline"]
    assert main(argv + ["--data", f"{address}&gt={bf.GT_TOPIC}", "--out", str(tmp_path / "e1")]) == 0
    r = json.loads((tmp_path / "e1" / "eval.json").read_text())
    assert r["kind"] == "rosbag" and r["n_samples"] == 4 and r["patterns"][0] == "native"
    assert 0 < r["results"]["native"]["model"]["absrel"] < 10
    capsys.readouterr()
    assert "--holdout 0.2" in run_err(argv + ["--data", address], capsys)
    assert main(argv + ["--data", address, "--holdout", "0.2", "--out", str(tmp_path / "e2")]) == 0
    assert json.loads((tmp_path / "e2" / "eval.json").read_text())["n_samples"] == 4


def test_topic_choice(frames, tmp_path, capsys):
    both = bf.write_bag(tmp_path / "both", "sqlite3", frames, rgb="both", gt=True, ir=True)["path"]
    with pytest.raises(DataError, match=r"2 colour topics, pick one with rgb=TOPIC in the address: "
                                        r"/cam/color/image_raw \(rgb8\), /cam/color/image_raw/compressed \(rgb8 png\)"):
        open_reader("rosbag", str(both))
    with pytest.raises(DataError, match=r"2 depth topics, pick one with depth=TOPIC.*/cam/gt/depth \(32FC1\), "
                                        r"/tof/depth/image_raw \(16UC1\)"):
        open_reader("rosbag", f"{both}?rgb={RGB_RAW}")
    capsys.readouterr()
    ds = open_reader("rosbag", f"{both}?rgb=/cam/color/image_raw/compressed&gt={bf.GT_TOPIC}")
    out = capsys.readouterr().out
    assert "rgb given, depth the only depth topic" in out and ds.depth_topic == "/tof/depth/image_raw"
    assert ds.rgb_topic == "/cam/color/image_raw/compressed" and bf.IR_TOPIC not in out  # mono8 IR: not colour
    np.testing.assert_array_equal(ds[0].rgb, frames[0]["rgb"])
    # a ToF alone: its mono8 IR is the colour image (one frame with the depth: registered, used as is)
    tof = bf.write_bag(tmp_path / "tof.bag", "ros1", frames, rgb="none", ir=True, tf=False)["path"]
    capsys.readouterr()
    ds = open_reader("rosbag", str(tof))
    out = capsys.readouterr().out
    assert ds.rgb_topic == bf.IR_TOPIC and "rgb the only mono topic" in out and "(depth already registered)" in out
    assert "T_rgb_raw from the shared frame_id 'tof_optical_frame' (identity)" in out
    s = ds[0]
    assert s.rgb.shape == (30, 40, 3) and (s.rgb == 90).all()
    np.testing.assert_array_equal(s.raw[NATIVE], bf.depth_metres(frames[0]["depth_mm"]))
    # tol_ms widens the pairing; options in the address are checked
    assert len(ds) == 6  # IR and depth share their stamps
    assert len(open_reader("rosbag", f"{both}?rgb={RGB_RAW}&depth=/tof/depth/image_raw&tol_ms=30")) == 5
    with pytest.raises(DataError, match="unknown rosbag option 'topic'"):
        open_reader("rosbag", f"{tof}?topic=/x")


def test_training_source_and_forked_workers_reopen_the_bag(frames, tmp_path):
    import multiprocessing

    from trainer.config import config_from_dict

    bag = bf.write_bag(tmp_path / "cell.mcap_bag", "mcap", frames, rgb="compressed", depth="compressedDepth")
    cfg = config_from_dict({"model": {"encoder": "vitt", "input_size": 42},
                            "data": {"sources": [f"rosbag:{bag['path']}?tol_ms=20"], "crop": [42, 56],
                                     "raw_input": "native", "val_fraction": 0.0, "num_workers": 0}})
    src = cfg.data.sources[0]
    assert (src.kind, src.name) == ("rosbag", "cell.mcap_bag") and src.path.endswith("?tol_ms=20")
    ds = open_reader("rosbag", src.path)
    want = [float(ds[i].raw[NATIVE].sum()) for i in range(4)]
    # forked (the trainer's loader workers): each child opens its own handle on first use
    with multiprocessing.get_context("fork").Pool(2, initializer=_inherit, initargs=(ds,)) as pool:
        assert pool.map(_raw_sum, [3, 2, 1, 0, 3]) == want[::-1] + want[3:]
    import pickle

    copy = pickle.loads(pickle.dumps(ds))  # spawned workers get a pickled copy
    assert copy._handle is None and float(copy[1].raw[NATIVE].sum()) == want[1]


_INHERITED = {}


def _inherit(ds):
    _INHERITED["ds"] = ds


def _raw_sum(i):
    return float(_INHERITED["ds"][i].raw[NATIVE].sum())


def test_bad_inputs_give_one_line_and_write_nothing(frames, weights, tmp_path, capsys):
    out = tmp_path / "pred"

    def bad(name, storage="ros1", query="", **opts):
        path = tmp_path / (name + ".bag" if storage == "ros1" else name)
        bf.write_bag(path, storage, frames, **opts)
        return run_err(["predict", "--input", f"rosbag:{path}{query}", "--checkpoint", str(weights), "--out", str(out),
                        "--out-bag", str(tmp_path / f"{name}_out.bag")], capsys)

    # a missing bag, a corrupt one, a truncated one
    assert "nope.bag: rosbag data not found (expected a rosbag2 folder" in run_err(
        ["predict", "--input", f"rosbag:{tmp_path / 'nope.bag'}", "--out", str(out)], capsys)
    (tmp_path / "garbage.bag").write_bytes(b"not a bag at all" * 100)
    assert "garbage.bag: not a readable bag" in run_err(
        ["predict", "--input", f"rosbag:{tmp_path / 'garbage.bag'}", "--out", str(out)], capsys)
    bf.write_bag(tmp_path / "cut", "mcap", frames)
    mcap = next((tmp_path / "cut").glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:2000])
    assert "cut: not a readable bag" in run_err(["predict", "--input", f"rosbag:{tmp_path / 'cut'}", "--out",
                                                 str(out)], capsys)
    # a topic that is not there, an unknown encoding, an RVL compressedDepth, a size unlike the CameraInfo's
    err = bad("ok", query="?rgb=/cam/left/image_raw")
    assert "ok.bag: /cam/left/image_raw: topic not in the bag (rgb=); its image topics: /cam/color/image_raw (rgb8)" \
        in err
    assert "yuv.bag: /cam/color/image_raw: unknown encoding 'yuv422'" in bad("yuv", query=f"?rgb={RGB_RAW}",
                                                                            rgb_enc="yuv422")
    assert "no rgb image topic" in bad("yuv_auto", rgb_enc="yuv422")  # not a candidate when choosing
    err = bad("rvl", "sqlite3", depth="compressedDepth", depth_fmt="16UC1; compressedDepth rvl")
    assert "rvl: no depth image topic" in err and "(unknown encoding '16UC1; compressedDepth rvl')" in err
    err = bad("size", depth_info_size=(32, 24))
    assert "size.bag: /tof/depth/image_raw: image is 40x30 but /tof/depth/camera_info says 32x24" in err
    # a distorted colour image, non-optical frames, no extrinsic, an unknown lens model
    err = bad("bent_rgb", rgb_coeffs=(0.1, 0.0, 0.0, 0.0, 0.0))
    assert "a distorted colour image (plumb_bob" in err and "/cam/color/image_rect_color" in err
    assert "'tof_link' is not an optical frame (REP 103" in bad("links", frame_ids=(bf.RGB_FRAME, "tof_link"))
    err = bad("no_tf", tf=False)
    assert "no transform between the depth frame 'tof_optical_frame'" in err and "raw_to_rgb=FILE" in err
    assert "raise tol_ms=" in bad("far", jitter_ms=(40.0, 45.0))
    assert not out.exists() and not list(tmp_path.glob("*_out.bag")) and not list(tmp_path.glob(".*partial*"))
    # a later damaged message: the frames before it are whole, the output bag is never written
    bag = bf.write_bag(tmp_path / "late", "mcap", frames, rgb="compressed", damaged_from=2)
    err = run_err(["predict", "--input", f"rosbag:{bag['path']}", "--checkpoint", str(weights), "--input-size", SIZE,
                   "--out", str(out), "--out-bag", str(tmp_path / "late_out")], capsys)
    assert "late: /cam/color/image_raw/compressed at stamp 1700000000300000000: compressed data" in err
    assert sorted(p.name for p in out.glob("*.npy")) == ["1700000000.100000000.npy", "1700000000.200000000.npy"]
    assert not (tmp_path / "late_out").exists() and not list(tmp_path.glob(".late_out*"))


def test_out_bag_copies_the_inputs_and_is_atomic(frames, weights, tmp_path, capsys):
    import os

    for storage in ("sqlite3", "ros1"):
        name = "in.bag" if storage == "ros1" else "in"
        bag = bf.write_bag(tmp_path / storage / name, storage, frames, ir=True)
        out_bag = tmp_path / storage / ("out.bag" if storage == "ros1" else "out")
        stale = out_bag.parent / f".{out_bag.name}.partial-999999999"  # a killed run's leftover
        stale.mkdir()
        args = ["--out-bag", str(out_bag), "--copy-inputs"]
        assert predict(weights, f"rosbag:{bag['path']}", tmp_path / storage / "pred", *args) == 0
        assert "4 frame(s) on /tof/depth/image_raw/completed" in capsys.readouterr().out
        assert not stale.exists() and sorted(os.listdir(out_bag.parent)) == sorted([name, out_bag.name, "pred"])
        got, conns = read_bag(out_bag)
        want, in_conns = read_bag(bag["path"])
        assert set(got) == set(want) | {COMPLETED, "/tof/depth/image_raw/camera_info"}
        for topic, msgs in want.items():  # copied whole, in log-time order with the completed frames
            assert [t for t, _ in got[topic]] == [t for t, _ in msgs]
        if storage == "ros1":
            assert conns["/tf_static"].ext.latching == 1
        else:
            from rosbags.interfaces import QosDurability

            assert conns["/tf_static"].ext.offered_qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL
        # the output replays as an input: its completed depth is already in the RGB camera
        ds = open_reader("rosbag", f"{out_bag}?rgb={RGB_RAW}&depth={COMPLETED}")
        assert len(ds) == 4 and ds._registered
        first = np.load(tmp_path / storage / "pred" / "1700000000.100000000.npy")
        np.testing.assert_array_equal(ds[0].raw[NATIVE], first)
        # never overwritten: one line, before any work
        err = run_err(["predict", "--input", f"rosbag:{bag['path']}", "--out", str(tmp_path / "p2"), *args], capsys)
        assert "exists; choose another path" in err and not (tmp_path / "p2").exists()
    err = run_err(["predict", "--rgb", "a.png", "--depth", "a.npy", "--out", str(tmp_path / "p3"), "--out-bag",
                   str(tmp_path / "x")], capsys)
    assert "--out-bag: for --input rosbag:PATH only" in err


def test_message_decoding_conventions():
    """ros_images against hand-made messages: stamps from raw bytes, padded rows, big-endian depth,
    compressedDepth's inverse-depth form, CameraInfo's OpenCV K (+0.5) and the lenses it refuses."""
    from rosbags.typesys import Stores, get_typestore

    from trainer.data.readers import ros_images as ri

    for store, ros2 in ((Stores.ROS2_HUMBLE, True), (Stores.ROS1_NOETIC, False)):
        b = bf.BagWriter.__new__(bf.BagWriter)
        b.ts, b.ros1 = get_typestore(store), not ros2
        stamp = 1_700_000_123_456_789_012
        img = b.image(stamp, "f", np.arange(12, dtype=np.uint16).reshape(3, 4), "16UC1")
        raw = (b.ts.serialize_cdr if ros2 else b.ts.serialize_ros1)(img, ri.IMAGE)
        assert ri.header_stamp(raw, ros2) == stamp == ri.message_stamp(img)
    # a padded 16UC1 row (step 10 for 4 pixels), big-endian
    a = np.array([[1000, 0, 2500, 65535], [1, 2, 3, 4]], ">u2")
    data = np.zeros((2, 10), np.uint8)
    data[:, :8] = a.view(np.uint8).reshape(2, 8)
    msg = b.T("sensor_msgs/msg/Image")(header=b.header(0, "f"), height=2, width=4, encoding="16UC1",
                                       is_bigendian=1, step=10, data=data.ravel())
    np.testing.assert_array_equal(ri.decode_depth(ri.IMAGE, msg), a.astype(np.float32) * np.float32(1e-3))
    msg.step = 7
    with pytest.raises(ri.MessageError, match=r"step >= 8"):
        ri.decode_depth(ri.IMAGE, msg)
    # compressedDepth 32FC1: quantised inverse depth, within one quantum; 0 and beyond depth_max: no return
    z = np.array([[0.5, 1.0, 2.0], [4.0, 0.0, 12.0]], np.float32)
    cm = b.compressed(0, "f", bf.compressed_depth_png(z, "32FC1"), "32FC1; compressedDepth png")
    got = ri.decode_depth(ri.COMPRESSED, cm)
    assert got[1, 1] == 0 and got[1, 2] == 0
    np.testing.assert_allclose(got[z > 0][:4], z[z > 0][:4], rtol=z.max() / (100 * 101) * 2)
    assert ri.image_kind(ri.COMPRESSED, cm) == ("depth", "32FC1 compressedDepth png")
    # CameraInfo: K + 0.5 on cx, cy; an image_rect topic takes P; no calibration and fisheye are refused
    info = b.camera_info(0, "/cam_optical_frame", bf.K_DEPTH_CV, 40, 30, (0.1, 0.01, 0, 0, 0))
    cam = ri.camera_from_info(info, "/c/camera_info", rectified=False)
    np.testing.assert_array_equal(cam.K, bf.K_DEPTH_CV + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    assert cam.frame_id == "cam_optical_frame" and cam.coeffs == (0.1, 0.01, 0, 0, 0, 0, 0, 0)
    np.testing.assert_array_equal(cam.K_opencv, bf.K_DEPTH_CV)
    info.P = np.array([[30.0, 0, 20, 0], [0, 30, 15, 0], [0, 0, 1, 0]]).ravel()
    rect = ri.camera_from_info(info, "/c/camera_info", rectified=True)
    assert rect.coeffs == () and rect.K[0, 0] == 30 and rect.K[0, 2] == 20.5
    info.distortion_model = "equidistant"
    with pytest.raises(ri.MessageError, match="distortion model 'equidistant' is not supported"):
        ri.camera_from_info(info, "/c/camera_info", rectified=False)
    info.K = np.zeros(9)
    with pytest.raises(ri.MessageError, match="not a camera matrix"):
        ri.camera_from_info(info, "/c/camera_info", rectified=False)


def test_readme_from_a_robots_recordings_runs_as_written(frames, tmp_path, monkeypatch, capsys):
    """The README section's two commands, verbatim, on a bag of the user's own (here: SQLite3)."""
    import re
    import shlex
    from pathlib import Path

    from trainer.checkpoint import save_checkpoint

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    start = text.index("## From a robot's recordings")
    sec = text[start:text.find("\n## ", start + 3)]
    commands = [ln for ln in re.search(r"```bash\n(.*?)```", sec, re.S).group(1).splitlines() if ln.strip()]
    assert [c.split()[1] for c in commands] == ["predict", "eval"]
    monkeypatch.chdir(tmp_path)
    bf.write_bag(tmp_path / "cell_bag", "sqlite3", frames)
    torch.manual_seed(0)
    save_checkpoint(Any2Full("vitt", input_size=int(SIZE)), tmp_path / "runs" / "tiny_cpu" / "model.safetensors")
    for cmd in commands:
        assert main(shlex.split(cmd)[1:]) == 0, (cmd, capsys.readouterr().err)
    msgs, _ = read_bag(tmp_path / "cell_bag_completed")
    assert len(msgs[COMPLETED]) == 4 and len(list((tmp_path / "pred").glob("*.npy"))) == 4
    assert json.loads((tmp_path / "runs" / "eval_cell" / "eval.json").read_text())["n_samples"] == 4


def test_humble_bag_without_message_definitions(frames, weights, tmp_path, capsys):
    """rosbag2 of Humble and earlier stores no message definitions: read with the Humble type store, and
    its topics copied into the output bag with definitions from that store."""
    import re
    import sqlite3

    bag = bf.write_bag(tmp_path / "humble", "sqlite3", frames)
    con = sqlite3.connect(next((tmp_path / "humble").glob("*.db3")))
    con.execute("DELETE FROM message_definitions")
    con.commit()
    con.close()
    meta = tmp_path / "humble" / "metadata.yaml"
    meta.write_text(re.sub(r"type_description_hash:.*\n(\s+RIHS01_\w+\n)?", "type_description_hash: ''\n",
                           meta.read_text()))
    ds = open_reader("rosbag", str(bag["path"]))
    assert ds._handle.connections[0].msgdef.data == "" and len(ds) == 4
    out_bag = tmp_path / "humble_completed"
    assert predict(weights, f"rosbag:{bag['path']}", tmp_path / "pred", "--out-bag", str(out_bag),
                   "--copy-inputs") == 0, capsys.readouterr().err
    got, conns = read_bag(out_bag)
    assert len(got[COMPLETED]) == 4 and len(got["/tf_static"]) == 1 and conns["/tf_static"].msgdef.data
