"""Test bags written with `rosbags`' own writers (rosbag2 SQLite3, rosbag2 MCAP, ROS 1) from rendered frames.

A depth camera (a ToF beside the RGB camera, 40x30, its own K and an optional Brown-Conrady lens) sees
the rendered ToF returns: the ToF column of a tiny warehouse_black render is back-projected from the
RGB camera, moved by T_raw_rgb and splatted into the depth camera (millimetre-quantised, as a 16UC1
driver would publish it). The bag holds

    /cam/color/image_raw              sensor_msgs/Image rgb8 or bgr8           (rgb="raw" / "both")
    /cam/color/image_raw/compressed   sensor_msgs/CompressedImage PNG          (rgb="compressed" / "both")
    /cam/color/camera_info            its CameraInfo (frame cam_color_optical_frame, no distortion)
    /tof/depth/image_raw              16UC1, 32FC1, or CompressedImage "16UC1; compressedDepth png"
                                      (depth=...; on /tof/depth/image_raw/compressedDepth for the latter)
    /tof/depth/camera_info            frame tof_optical_frame, plumb_bob with `coeffs`
    /tof/ir/image_raw                 mono8 IR (ir=True)
    /cam/gt/depth                     32FC1 ground truth in the RGB camera (gt=True)
    /tf_static                        cam_link -> cam_color_optical_frame (4 deg about x, 12 mm) and
                                      cam_link -> tof_optical_frame (1.5 deg about y, 3 cm along x)
                                      (transient_local / latched)

RGB frame i is stamped t0 + i * 100 ms and logged 5-15 ms later; its depth frame is stamped
t0 + i * 100 ms + DEPTH_JITTER_MS[i] (within and beyond the 20 ms tolerance), and cycles over the
rendered frames.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

T0 = 1_700_000_000_000_000_000
PERIOD = 100_000_000
DEPTH_JITTER_MS = (3.0, -8.0, 14.0, -19.5, 27.0, -60.0)  # frames 4 and 5 fall beyond 20 ms
DEPTH_W, DEPTH_H = 40, 30
RGB_FRAME, DEPTH_FRAME = "cam_color_optical_frame", "tof_optical_frame"
IR_TOPIC, GT_TOPIC, AUX_TOPIC = "/tof/ir/image_raw", "/cam/gt/depth", "/cam/aux/image"


def rotation_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (its trace is positive for the small rotations used here)."""
    w = np.sqrt(1.0 + np.trace(R)) / 2
    return ((R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w)


def rigid(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rotation_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


# the two cameras on one mount, two non-identity /tf_static edges through cam_link (each the child's pose in
# cam_link), about different axes so that composing them in the wrong order or direction gives another
# transform: the colour camera 4 deg about x and 12 mm off, the ToF 1.5 deg about y and 3 cm along x.
T_LINK_RGB = rigid(rotation_x(4.0), [-0.012, 0.004, 0.001])
T_LINK_TOF = rigid(rotation_y(1.5), [0.03, -0.005, 0.002])
T_RGB_RAW = np.linalg.inv(T_LINK_RGB) @ T_LINK_TOF


def tof_to_rgb(p: np.ndarray) -> np.ndarray:
    """Points (N, 3) of the ToF's optical frame in the colour camera's, edge by edge and without a 4x4 inverse
    (the independent check of the composed T_RGB_RAW): into cam_link by the ToF's edge, then out of it by
    the colour camera's (R^T (x - t))."""
    in_link = p @ T_LINK_TOF[:3, :3].T + T_LINK_TOF[:3, 3]
    return (in_link - T_LINK_RGB[:3, 3]) @ T_LINK_RGB[:3, :3]
K_DEPTH_CV = np.array([[34.0, 0, 19.3], [0, 34.0, 14.6], [0, 0, 1]])  # OpenCV convention, as CameraInfo


def render_tiny(out: Path) -> Path:
    """`datagen render` of 4 tiny warehouse_black frames (64x48, 1 spp), the issue's rendered frames."""
    import subprocess
    import sys

    cfg = out.parent / "tiny_render.yaml"
    cfg.write_text("width: 64\nheight: 48\n")
    res = subprocess.run([sys.executable, "-m", "datagen.cli", "render", "--scene", "warehouse_black", "--n", "4",
                          "--config", str(cfg), "--spp", "1", "--no-denoise", "--workers", "1", "--out", str(out),
                          "--no-progress"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    return out


def depth_camera(size: tuple[int, int]) -> np.ndarray:
    """K_DEPTH_CV scaled to a depth camera of `size` (w, h) (the default 40x30 gives it unchanged)."""
    K = K_DEPTH_CV.copy()
    K[:2] *= size[0] / DEPTH_W
    return K


def rendered_frames(dataset: Path, coeffs=(), depth_size: tuple[int, int] = (DEPTH_W, DEPTH_H)) -> list[dict]:
    """Per rendered row: rgb, gt, K (project convention), the depth camera's K (OpenCV) and its 16UC1 image (mm)."""
    from scenes.distortion import distorted_points, k_from_opencv
    from scenes.frame import pixel_rays
    from sensors import geometry
    from trainer.data.shards import ShardDataset

    ds = ShardDataset(dataset, split="all", raw_columns=["raw_tof_ds77c"])
    K_d_cv = depth_camera(depth_size)
    K_d = k_from_opencv(K_d_cv)
    out = []
    for i in range(len(ds)):
        s = ds[i]
        tof = s.raw["raw_tof_ds77c"]
        h, w = tof.shape
        idx = np.flatnonzero(tof > 0)
        pts = pixel_rays(s.K, w, h).reshape(-1, 3)[idx] * tof.reshape(-1)[idx, None].astype(np.float64)
        pts_d = distorted_points(geometry.transform(np.linalg.inv(T_RGB_RAW), pts), coeffs)
        d, _, _ = geometry.zbuffer_splat(pts_d, K_d, *depth_size)
        mm = np.round(d * 1000).astype(np.uint16)
        out.append({"rgb": s.rgb, "gt": s.depth, "K": np.asarray(s.K, np.float64), "depth_mm": mm,
                    "K_depth_cv": K_d_cv})
    return out


def depth_metres(mm: np.ndarray) -> np.ndarray:
    """The reader's decoding of a 16UC1 image (and what the capture folder's raw/ .npy holds)."""
    return mm.astype(np.float32) * np.float32(1e-3)


def compressed_depth_png(depth: np.ndarray, enc: str, depth_max: float = 10.0, quant: float = 100.0) -> bytes:
    """compressed_depth_image_transport's encoding: 12-byte header, then a 16-bit PNG of mm (16UC1) or of
    quantised inverse depth (32FC1: q = A / z + B, A = quant (quant + 1), B = 1 - A / depth_max)."""
    if enc == "16UC1":
        header = struct.pack("<iff", 0, 0.0, 0.0)
        img = depth
    else:
        a = np.float32(quant * (quant + 1.0))
        b = np.float32(1.0 - a / depth_max)
        with np.errstate(divide="ignore"):
            q = np.where((depth > 0) & (depth < depth_max), a / depth + b, 0)
        img = q.astype(np.uint16)
        header = struct.pack("<iff", 0, float(a), float(b))
    ok, png = cv2.imencode(".png", img)
    assert ok
    return header + png.tobytes()


class BagWriter:
    """One bag of any storage, messages built from a typestore (ROS 1 or ROS 2 field names)."""

    def __init__(self, path: Path, storage: str):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.storage, self.ros1 = storage, storage == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:  # tf2_msgs is not in rosbags' ROS 1 store: registered from its message text
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            self.w = Writer(path, version=9, storage_plugin=StoragePlugin[storage.upper()])
        self.conns: dict[str, object] = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def T(self, name):
        return self.ts.types[name]

    def header(self, stamp: int, frame: str):
        t = self.T("builtin_interfaces/msg/Time")(sec=stamp // 10**9, nanosec=stamp % 10**9)
        Hdr = self.T("std_msgs/msg/Header")
        return Hdr(seq=0, stamp=t, frame_id=frame) if self.ros1 else Hdr(stamp=t, frame_id=frame)

    def write(self, topic: str, msgtype: str, msg, log_time: int, latched: bool = False) -> None:
        if topic not in self.conns:
            if self.ros1:
                self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts,
                                                          latching=1 if latched else None)
            else:
                from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

                qos = [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                           QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False)]
                self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts,
                                                          offered_qos_profiles=qos if latched else ())
        ser = self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr
        self.w.write(self.conns[topic], log_time, ser(msg, msgtype))

    def image(self, stamp: int, frame: str, a: np.ndarray, enc: str):
        a = np.ascontiguousarray(a)
        h, w = a.shape[:2]
        return self.T("sensor_msgs/msg/Image")(header=self.header(stamp, frame), height=h, width=w, encoding=enc,
                                                is_bigendian=0, step=a.nbytes // h,
                                                data=np.frombuffer(a.tobytes(), np.uint8))

    def compressed(self, stamp: int, frame: str, data: bytes, fmt: str):
        return self.T("sensor_msgs/msg/CompressedImage")(header=self.header(stamp, frame), format=fmt,
                                                          data=np.frombuffer(data, np.uint8))

    def camera_info(self, stamp: int, frame: str, K_cv: np.ndarray, w: int, h: int, coeffs=()):
        K = np.asarray(K_cv, np.float64)
        P = np.hstack([K, np.zeros((3, 1))])
        D = np.asarray(list(coeffs) or [0.0] * 5, np.float64)
        roi = self.T("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        keys = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        mats = dict(zip(keys, (D, K.ravel(), np.eye(3).ravel(), P.ravel())))
        model = "rational_polynomial" if len(coeffs) == 8 else "plumb_bob"
        return self.T("sensor_msgs/msg/CameraInfo")(header=self.header(stamp, frame), height=h, width=w,
                                                     distortion_model=model, binning_x=0, binning_y=0, roi=roi, **mats)

    def tf_static(self, stamp: int, edges):
        Tr, V3, Q = (self.T(n) for n in ("geometry_msgs/msg/Transform", "geometry_msgs/msg/Vector3",
                                        "geometry_msgs/msg/Quaternion"))
        TS = self.T("geometry_msgs/msg/TransformStamped")
        tfs = []
        for parent, child, T in edges:
            x, y, z, w = quaternion(T[:3, :3])
            tr = Tr(translation=V3(x=T[0, 3], y=T[1, 3], z=T[2, 3]), rotation=Q(x=x, y=y, z=z, w=w))
            tfs.append(TS(header=self.header(stamp, parent), child_frame_id=child, transform=tr))
        return self.T("tf2_msgs/msg/TFMessage")(transforms=tfs)


def write_bag(path: Path, storage: str, frames: list[dict], rgb: str = "raw", depth: str = "16UC1",
              gt: bool = False, ir: bool = False, coeffs=(), tf: bool = True, bgr: bool = False,
              rgb_enc: str | None = None, depth_fmt: str | None = None, depth_info_size: tuple | None = None,
              rgb_coeffs=(), frame_ids: tuple[str, str] = (RGB_FRAME, DEPTH_FRAME), damaged_from: int | None = None,
              jitter_ms=DEPTH_JITTER_MS, depth_enc: str | None = None, aux: bool = False,
              depth_K_from: dict | None = None) -> dict:
    """Write a bag (module docstring); returns what the tests compare against. rgb: "raw", "compressed",
    "both" or "none"; the keyword overrides make the bad inputs: rgb_enc / depth_fmt replace the
    encoding / format string, depth_info_size the depth CameraInfo's size, rgb_coeffs the colour lens,
    frame_ids the two images' frames, damaged_from the compressed colour data from that frame on, depth_enc
    the depth Image's encoding; aux adds AUX_TOPIC (32FC1 in the RGB camera, a name no depth driver uses);
    depth_K_from {frame index: K (OpenCV)} the depth CameraInfo's K from that frame on (a recalibration)."""
    rng = np.random.default_rng(7)
    h, w = frames[0]["rgb"].shape[:2]
    K_rgb_cv = frames[0]["K"] - np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    depth_topic = "/tof/depth/image_raw" + ("/compressedDepth" if depth == "compressedDepth" else "")
    rgb_frame, depth_frame = frame_ids
    rgb_stamps, depth_stamps = [], []
    path.parent.mkdir(parents=True, exist_ok=True)
    with BagWriter(path, storage) as b:
        if tf:
            b.write("/tf_static", "tf2_msgs/msg/TFMessage",
                    b.tf_static(T0, [("cam_link", rgb_frame, T_LINK_RGB), ("cam_link", depth_frame, T_LINK_TOF)]),
                    T0, latched=True)
        for i, jitter in enumerate(jitter_ms):
            f = frames[i % len(frames)]
            t = T0 + (i + 1) * PERIOD
            log = t + int(rng.integers(5, 15)) * 1_000_000
            rgb_stamps.append(t)
            if rgb in ("raw", "both"):
                a, enc = (f["rgb"][:, :, ::-1], "bgr8") if bgr else (f["rgb"], "rgb8")
                b.write("/cam/color/image_raw", "sensor_msgs/msg/Image", b.image(t, rgb_frame, a, rgb_enc or enc), log)
            if rgb in ("compressed", "both"):
                ok, png = cv2.imencode(".png", f["rgb"][:, :, ::-1])
                data = png.tobytes() if damaged_from is None or i < damaged_from else b"\x89PNG damaged" * 9
                b.write("/cam/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                        b.compressed(t, rgb_frame, data, "rgb8; png compressed bgr8"), log)
            if rgb != "none":
                b.write("/cam/color/camera_info", "sensor_msgs/msg/CameraInfo",
                        b.camera_info(t, rgb_frame, K_rgb_cv, w, h, rgb_coeffs), log)
            if gt:
                b.write(GT_TOPIC, "sensor_msgs/msg/Image", b.image(t, rgb_frame, f["gt"].astype(np.float32), "32FC1"),
                        log + 1)
            td = t + int(jitter * 1e6)
            logd = td + int(rng.integers(5, 15)) * 1_000_000
            depth_stamps.append(td)
            if aux:
                b.write(AUX_TOPIC, "sensor_msgs/msg/Image", b.image(t, rgb_frame, f["gt"].astype(np.float32), "32FC1"),
                        log + 2)
            if depth == "16UC1":
                msg = b.image(td, depth_frame, f["depth_mm"], depth_enc or "16UC1")
            elif depth == "32FC1":
                msg = b.image(td, depth_frame, depth_metres(f["depth_mm"]), "32FC1")
            else:
                msg = b.compressed(td, depth_frame, compressed_depth_png(f["depth_mm"], "16UC1"),
                                   depth_fmt or "16UC1; compressedDepth png")
            b.write(depth_topic, msg.__msgtype__, msg, logd)
            dh, dw = f["depth_mm"].shape
            K_d = f.get("K_depth_cv", K_DEPTH_CV)
            for since, K_new in sorted((depth_K_from or {}).items()):
                K_d = K_new if i >= since else K_d
            b.write("/tof/depth/camera_info", "sensor_msgs/msg/CameraInfo",
                    b.camera_info(td, depth_frame, K_d, *(depth_info_size or (dw, dh)), coeffs), logd)
            if ir:
                b.write(IR_TOPIC, "sensor_msgs/msg/Image",
                        b.image(td, depth_frame, np.full((dh, dw), 90, np.uint8), "mono8"), logd)
    paired = [i for i, j in enumerate(jitter_ms) if abs(j) <= 20]
    return {"path": path, "rgb_stamps": rgb_stamps, "depth_stamps": depth_stamps, "paired": paired,
            "depth_topic": depth_topic, "K_rgb_cv": K_rgb_cv, "size": (w, h)}


def write_equivalent_folder(root: Path, frames: list[dict], bag: dict) -> Path:
    """The paired frames of `bag` as a capture folder whose intrinsics.json says what the bag's
    CameraInfos and /tf_static say (raw_camera K in OpenCV's convention, T_rgb_raw)."""
    for d in ("rgb", "raw"):
        (root / d).mkdir(parents=True, exist_ok=True)
    for i in bag["paired"]:
        f = frames[i % len(frames)]
        name = f"{bag['rgb_stamps'][i] // 10**9}.{bag['rgb_stamps'][i] % 10**9:09d}"
        cv2.imwrite(str(root / "rgb" / f"{name}.png"), f["rgb"][:, :, ::-1])
        np.save(root / "raw" / f"{name}.npy", depth_metres(f["depth_mm"]))
    (root / "intrinsics.json").write_text(json.dumps({
        "K": bag["K_rgb_cv"].tolist(),
        "raw_camera": {"K": frames[0].get("K_depth_cv", K_DEPTH_CV).tolist(), "T_rgb_raw": T_RGB_RAW.tolist()}}))
    return root


# -- shared by tests/trainer/test_rosbag.py and test_rosbag_predict.py ---------------------------------
@pytest.fixture(scope="session")
def bag_frames(tmp_path_factory):
    """The four rendered frames (one `datagen render` for the whole session)."""
    return rendered_frames(render_tiny(tmp_path_factory.mktemp("render") / "warehouse_black"))


@pytest.fixture(scope="session")
def bag_weights(tmp_path_factory):
    """A random `vitt` Any2Full in the official state-dict layout (input size 42)."""
    import torch

    from trainer.model.any2full import Any2Full

    torch.manual_seed(0)
    p = tmp_path_factory.mktemp("ckpt") / "Any2Full_vitt.pth"
    torch.save(Any2Full("vitt", input_size=42).state_dict(), p)
    return p


def read_bag(path) -> tuple[dict, dict]:
    """{topic: [(log time, message)]} and {topic: connection} of a bag, read back with rosbags."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out, conns = {}, {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
            conns[c.topic] = c
    return out, conns


def predict(weights: Path, spec: str, out: Path, *extra: str) -> int:
    """`trainer predict --input SPEC` with the tiny model, in this process."""
    from trainer.cli import main

    return main(["predict", "--input", spec, "--checkpoint", str(weights), "--input-size", "42", "--out", str(out),
                 *extra])
