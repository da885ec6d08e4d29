"""The `rosbag:` reader (docs/rosbag.md) on real bags written with rosbags' own writers from four frames of a
tiny warehouse_black render (tests/bag_fixtures.py): /tf_static reprojection equal to the equivalent
intrinsics.json, undistortion, topic choice, a training source read by forked workers, message decoding,
a bag without message definitions. The predict / import / eval side: test_rosbag_predict.py.
"""

from __future__ import annotations

import dataclasses

import bag_fixtures as bf
import numpy as np
import pytest
from bag_fixtures import bag_frames, bag_weights  # noqa: F401 - session fixtures, used through the two below

from trainer.data.errors import DataError
from trainer.data.readers import open_reader
from trainer.data.readers.base import NATIVE

RGB_RAW = "/cam/color/image_raw"
COMPLETED = "/tof/depth/image_raw/completed"


@pytest.fixture
def frames(bag_frames):  # noqa: F811
    return bag_frames


@pytest.fixture
def weights(bag_weights):  # noqa: F811
    return bag_weights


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
    assert ds.rgb_topic == "/cam/color/image_raw/compressed"  # mono8 IR: not colour, and named as passed over
    assert f"passed over {bf.IR_TOPIC} (mono8, not named)" in out and f"passed over {RGB_RAW} (rgb8, not named)" in out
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

    from trainer.run.config import config_from_dict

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
    assert bf.predict(weights, f"rosbag:{bag['path']}", tmp_path / "pred", "--out-bag", str(out_bag),
                   "--copy-inputs") == 0, capsys.readouterr().err
    got, conns = bf.read_bag(out_bag)
    assert len(got[COMPLETED]) == 4 and len(got["/tf_static"]) == 1 and conns["/tf_static"].msgdef.data


# -- issue 33: what the summary says, and what stops ------------------------------------------------------
def test_tf_static_chain_composes_in_order_and_the_summary_prints_it(frames, tmp_path, capsys):
    """Two non-identity edges through cam_link (bag_fixtures): the reader's T_rgb_raw moves points as the
    edge-by-edge computation does, and the composition in another order would not; the summary prints its
    translation (mm) and axis-angle rotation (deg) as scipy computes them from the same matrix's edges."""
    from scipy.spatial.transform import Rotation

    from trainer.data.readers.ros_topics import TfTree

    bag = bf.write_bag(tmp_path / "chain.bag", "ros1", frames)
    capsys.readouterr()
    ds = open_reader("rosbag", str(bag["path"]))
    out = capsys.readouterr().out
    pts = np.random.default_rng(3).uniform([-1, -1, 0.5], [1, 1, 3], (50, 3))
    got = pts @ ds.T_rgb_raw[:3, :3].T + ds.T_rgb_raw[:3, 3]
    np.testing.assert_allclose(got, bf.tof_to_rgb(pts), atol=1e-9)
    wrong = [bf.T_LINK_TOF @ np.linalg.inv(bf.T_LINK_RGB), np.linalg.inv(bf.T_LINK_TOF) @ bf.T_LINK_RGB,
             bf.T_LINK_RGB @ bf.T_LINK_TOF]
    for W in wrong:  # every other order or direction moves these points by more than a millimetre
        assert np.abs(pts @ W[:3, :3].T + W[:3, 3] - bf.tof_to_rgb(pts)).max() > 1e-3
    tree = TfTree()  # a longer chain: target <- a <- b, and target <- c, composed the same way
    Ta, Tb = bf.rigid(bf.rotation_x(10), [0.1, 0, 0]), bf.rigid(bf.rotation_y(20), [0, 0.2, 0])
    tree.add("target", "a", Ta)
    tree.add("a", "b", Tb)
    p_b = pts[:3]
    want = ((p_b @ Tb[:3, :3].T + Tb[:3, 3]) @ Ta[:3, :3].T) + Ta[:3, 3]
    T = tree.lookup("target", "b")
    np.testing.assert_allclose(p_b @ T[:3, :3].T + T[:3, 3], want, atol=1e-12)
    # the summary's figures, against scipy's rotation vector of R_rgb^T R_tof
    R = bf.T_LINK_RGB[:3, :3].T @ bf.T_LINK_TOF[:3, :3]
    t_mm = bf.tof_to_rgb(np.zeros((1, 3)))[0] * 1000
    rv = Rotation.from_matrix(R).as_rotvec()
    angle, axis = np.degrees(np.linalg.norm(rv)), rv / np.linalg.norm(rv)
    line = next(ln for ln in out.splitlines() if "T_rgb_raw from /tf_static" in ln)
    assert f"translation ({', '.join(f'{v:.1f}' for v in t_mm)}) mm" in line, line
    assert f"rotation {angle:.2f} deg about ({', '.join(f'{v:.3f}' for v in axis)})" in line, line
    assert 4.0 < angle < 4.5  # 4 deg about x and 1.5 deg about y


def test_describe_transform_edge_cases():
    from trainer.data.readers.ros_topics import describe_transform

    assert describe_transform(np.eye(4)) == ("translation (0.0, 0.0, 0.0) mm, rotation 0.00 deg about "
                                             "(0.000, 0.000, 1.000)")
    T = bf.rigid(bf.rotation_y(180.0), [0.025, 0, 0])
    assert describe_transform(T) == "translation (25.0, 0.0, 0.0) mm, rotation 180.00 deg about (0.000, 1.000, 0.000)"


def test_passed_over_topics_are_named_and_an_unread_depth_camera_stops(frames, tmp_path, capsys):
    """A ToF topic in an encoding the reader does not decode is not skipped without a word: the summary names
    every image topic passed over and why, and when it is the only topic that looks like a depth camera's
    (the 32FC1 topic that would be completed is /cam/aux/image), the reader stops with one line."""
    bag = bf.write_bag(tmp_path / "tof8.bag", "ros1", frames, depth_enc="8UC3", aux=True, ir=True)["path"]
    with pytest.raises(DataError) as e:
        open_reader("rosbag", str(bag))
    msg = str(e.value)
    assert "\n" not in msg
    assert ("/tof/depth/image_raw looks like the depth camera's topic but has encoding '8UC3', which this reader "
            "does not decode") in msg
    assert f"the only depth topic it reads is {bf.AUX_TOPIC} (32FC1): name it with depth={bf.AUX_TOPIC}" in msg
    # named: completed, and the summary says what it passed over and why
    capsys.readouterr()
    ds = open_reader("rosbag", f"{bag}?depth={bf.AUX_TOPIC}")
    out = capsys.readouterr().out
    assert ds.depth_topic == bf.AUX_TOPIC
    assert "passed over /tof/depth/image_raw (encoding '8UC3', not read)" in out
    assert f"passed over {bf.IR_TOPIC} (mono8, not named)" in out
    # a depth topic that looks like one (the gt topic, not named gt=): completed, the 8UC3 one still named
    gt = bf.write_bag(tmp_path / "tof8_gt.bag", "ros1", frames, depth_enc="8UC3", gt=True, ir=True)["path"]
    capsys.readouterr()
    ds = open_reader("rosbag", str(gt))
    out = capsys.readouterr().out
    assert ds.depth_topic == bf.GT_TOPIC
    assert "passed over /tof/depth/image_raw (encoding '8UC3', not read)" in out
    assert f"passed over {bf.IR_TOPIC} (mono8, taken for an IR image (the bag has a colour topic))" in out
    # gt= named: no depth topic left, said once, with the reason
    with pytest.raises(DataError) as e:
        open_reader("rosbag", f"{gt}?gt={bf.GT_TOPIC}")
    msg = str(e.value)
    assert msg.endswith(")") and "(depth)" not in msg and msg.count("no depth") == 1, msg
    assert "no depth topic this reader can decode: /tof/depth/image_raw has encoding '8UC3', which it does not read" \
        in msg


def test_a_calibration_that_changes_mid_bag_stops(frames, tmp_path):
    """The depth camera's K changes from frame 2 on (a recalibration): one line naming the topic, the stamp,
    the old and new K and how to split the bag; an unchanged K still reads."""
    K2 = bf.K_DEPTH_CV * np.array([[1.05], [1.05], [1]])
    bag = bf.write_bag(tmp_path / "recal.bag", "ros1", frames, depth_K_from={2: K2})
    with pytest.raises(DataError) as e:
        open_reader("rosbag", str(bag["path"]))
    msg = str(e.value)
    t2 = bag["depth_stamps"][2]
    assert "\n" not in msg and "/tof/depth/camera_info: the calibration changes at stamp " \
        f"{t2 // 10**9}.{t2 % 10**9:09d}" in msg, msg
    assert "K (fx, fy, cx, cy) [34.0, 34.0, 19.3, 14.6] -> [35.7, 35.7, 20.265, 15.33]" in msg, msg
    assert "split the bag at that log time" in msg and "rosbag filter recal.bag before.bag 't.to_nsec() < " in msg
    same = bf.write_bag(tmp_path / "same", "sqlite3", frames, depth_K_from={2: bf.K_DEPTH_CV.copy()})
    assert len(open_reader("rosbag", str(same["path"]))) == 4
