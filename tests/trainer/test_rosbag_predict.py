"""`rosbag:` in, completed depth back out as a bag (README "From a robot's recordings", docs/rosbag.md).

Real bags written with rosbags' own writers (rosbag2 SQLite3, rosbag2 MCAP, ROS 1) from four frames of a
tiny warehouse_black render (tests/bag_fixtures.py): a depth camera beside the RGB camera on /tf_static,
depth stamps jittered within and beyond the 20 ms tolerance, a compressed colour topic, compressedDepth.
"""

from __future__ import annotations

import json

import bag_fixtures as bf
import numpy as np
import pytest
import torch
from bag_fixtures import bag_frames, bag_weights  # noqa: F401 - session fixtures, used through the two below

from trainer.cli import main
from trainer.data.readers import open_reader
from trainer.data.readers.base import NATIVE
from trainer.model.any2full import Any2Full

SIZE = "42"
RGB_RAW = "/cam/color/image_raw"
COMPLETED = "/tof/depth/image_raw/completed"


@pytest.fixture
def frames(bag_frames):  # noqa: F811
    return bag_frames


@pytest.fixture
def weights(bag_weights):  # noqa: F811
    return bag_weights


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
        assert bf.predict(weights, f"rosbag:{bag['path']}{query}", out, "--out-bag", str(out_bag)) == 0, \
            capsys.readouterr().err
        log = capsys.readouterr().out
        assert "6 RGB frames: 4 paired, 2 dropped (2 no depth within 20 ms)" in log
        assert f"T_rgb_raw from /tf_static ({bf.DEPTH_FRAME} -> {bf.RGB_FRAME})" in log
        msgs, _ = bf.read_bag(out_bag)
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
    assert bf.predict(weights, f"folder:{cap}", tmp_path / "pred_folder") == 0
    for name, got in preds.items():
        assert len(got) == 3
        for d in got[1:] + [np.load(tmp_path / "pred_folder" / f"{name}.npy")]:
            np.testing.assert_array_equal(d, got[0])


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
    # a ROS 1 bag cut short: a sentence, not rosbags' tuple repr
    whole = bf.write_bag(tmp_path / "whole.bag", "ros1", frames)["path"]
    (tmp_path / "short.bag").write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    err = run_err(["predict", "--input", f"rosbag:{tmp_path / 'short.bag'}", "--out", str(out)], capsys)
    assert "short.bag: not a readable bag: Bag index looks damaged: Header could not be read from file (a ROS 1 bag " \
           "cut short, or still being recorded, has no index: `rosbag reindex` rebuilds it)" in err, err
    assert "('" not in err and "',)" not in err
    # a topic that is not there, an unknown encoding, an RVL compressedDepth, a size unlike the CameraInfo's
    err = bad("ok", query="?rgb=/cam/left/image_raw")
    assert "ok.bag: /cam/left/image_raw: topic not in the bag (rgb=); its image topics: /cam/color/image_raw (rgb8)" \
        in err
    assert "yuv.bag: /cam/color/image_raw: unknown encoding 'yuv422'" in bad("yuv", query=f"?rgb={RGB_RAW}",
                                                                            rgb_enc="yuv422")
    assert ("yuv_auto.bag: no rgb topic this reader can decode: /cam/color/image_raw has encoding 'yuv422', which "
            "it does not read (known: rgb8") in bad("yuv_auto", rgb_enc="yuv422")  # not a candidate when choosing
    err = bad("rvl", "sqlite3", depth="compressedDepth", depth_fmt="16UC1; compressedDepth rvl")
    assert ("rvl: no depth topic this reader can decode: /tof/depth/image_raw/compressedDepth has encoding "
            "'16UC1; compressedDepth rvl', which it does not read") in err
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
        assert bf.predict(weights, f"rosbag:{bag['path']}", tmp_path / storage / "pred", *args) == 0
        assert "4 frame(s) on /tof/depth/image_raw/completed" in capsys.readouterr().out
        assert not stale.exists() and sorted(os.listdir(out_bag.parent)) == sorted([name, out_bag.name, "pred"])
        got, conns = bf.read_bag(out_bag)
        want, in_conns = bf.read_bag(bag["path"])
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
        wrong = tmp_path / storage / ("out_folder" if storage == "ros1" else "out2.bag")
        err = run_err(["predict", "--input", f"rosbag:{bag['path']}", "--checkpoint", str(weights), "--out",
                       str(tmp_path / "p2"), "--out-bag", str(wrong)], capsys)
        assert ("name it NAME.bag" if storage == "ros1" else "named without .bag") in err and not wrong.exists()
    err = run_err(["predict", "--rgb", "a.png", "--depth", "a.npy", "--out", str(tmp_path / "p3"), "--out-bag",
                   str(tmp_path / "x")], capsys)
    assert "--out-bag: for --input rosbag:PATH only" in err


def test_readme_from_a_robots_recordings_runs_as_written(frames, tmp_path, monkeypatch, capsys):
    """The README section's two commands, verbatim, on a bag of the user's own (here: SQLite3)."""
    import re
    import shlex
    from pathlib import Path

    from trainer.model.checkpoint import save_checkpoint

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
    msgs, _ = bf.read_bag(tmp_path / "cell_bag_completed")
    assert len(msgs[COMPLETED]) == 4 and len(list((tmp_path / "pred").glob("*.npy"))) == 4
    assert json.loads((tmp_path / "runs" / "eval_cell" / "eval.json").read_text())["n_samples"] == 4




def test_path_arguments_are_checked_before_the_bag_is_scanned(frames, weights, tmp_path, capsys):
    """issue 33: a missing --checkpoint, --data or raw_to_rgb= file stops before any long step (the bag's scan
    prints its summary, so nothing of it may appear), in predict, eval and import."""
    bag = bf.write_bag(tmp_path / "cell.bag", "ros1", frames, gt=True)["path"]
    capsys.readouterr()

    def first_line(argv):
        rc = main(argv)
        cap = capsys.readouterr()
        assert rc == 2 and "rosbag cell.bag" not in cap.out and len(cap.err.strip().splitlines()) == 1, cap
        return cap.err.strip()

    missing = tmp_path / "runs" / "tiny_cpu" / "model.safetensors"
    err = first_line(["predict", "--input", f"rosbag:{bag}", "--checkpoint", str(missing), "--out",
                      str(tmp_path / "p")])
    assert f"{missing}: checkpoint not found" in err
    err = first_line(["predict", "--input", f"rosbag:{bag}", "--raw-to-rgb", str(tmp_path / "T.json"), "--checkpoint",
                      str(weights), "--out", str(tmp_path / "p")])
    assert f"raw_to_rgb={tmp_path / 'T.json'}: no such file" in err
    err = first_line(["predict", "--rgb", str(tmp_path / "a.png"), "--depth", str(tmp_path / "a.npy"), "--checkpoint",
                      str(weights), "--out", str(tmp_path / "p")])
    assert f"--rgb {tmp_path / 'a.png'}: no such file" in err
    err = first_line(["eval", "--checkpoint", str(missing), "--data", f"rosbag:{bag}?gt={bf.GT_TOPIC}"])
    assert f"{missing}: checkpoint not found" in err
    err = first_line(["eval", "--checkpoint", str(weights), "--data", f"rosbag:{tmp_path / 'nope.bag'}"])
    assert f"{tmp_path / 'nope.bag'}: rosbag data not found" in err
    err = first_line(["eval", "--checkpoint", str(weights), "--data", str(tmp_path / "no_shards")])
    assert f"--data {tmp_path / 'no_shards'}: {tmp_path / 'no_shards'}: no such file or folder" in err
    err = first_line(["import", f"rosbag:{bag}?gt={bf.GT_TOPIC}&raw_to_rgb={tmp_path / 'T.txt'}", "--out",
                      str(tmp_path / "imp")])
    assert f"raw_to_rgb={tmp_path / 'T.txt'}: no such file" in err and not (tmp_path / "imp").exists()
    assert not (tmp_path / "p").exists()


def test_the_output_bag_folder_is_fsynced_before_its_rename(frames, weights, tmp_path, monkeypatch, capsys):
    """issue 33: OUT/'s entries (metadata.yaml, the .db3) are durable before the rename makes OUT appear."""
    import os

    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(a, b):
        events.append(("replace", str(a)))
        return real_replace(a, b)

    bag = bf.write_bag(tmp_path / "in", "sqlite3", frames)
    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    assert bf.predict(weights, f"rosbag:{bag['path']}", tmp_path / "pred", "--out-bag", str(tmp_path / "out")) == 0
    built = next(p for kind, p in events if kind == "replace" and p.endswith("/out"))
    at = events.index(("replace", built))
    assert ("fsync", built) in events[:at], events  # the folder itself, before the rename
    assert ("fsync", str(tmp_path)) in events[at:]  # then its parent, as before
