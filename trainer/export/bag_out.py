"""`trainer predict --input rosbag:IN --out-bag OUT`: the completed depth written back as a bag.

OUT has the input's storage (rosbag2 SQLite3, rosbag2 MCAP or ROS 1) and holds, per completed RGB frame,
    <depth topic>/completed     sensor_msgs/Image, 32FC1, metres (planar z), in the RGB camera: the RGB
                                frame's header stamp and frame_id, its log time
    <depth topic>/camera_info   the RGB camera's CameraInfo (image_transport's sibling of the topic
                                above, so a CameraSubscriber finds it); for a rectified RGB topic K is
                                its P and D is zero, since the completed depth is in the rectified camera
where <depth topic> drops a transport suffix (/compressed, /compressedDepth). With `copy_inputs` every
input message is copied too (raw bytes, the recorded definitions, QoS profiles and ROS 1 latching, so
/tf_static stays transient_local / latched) and the bag replays in one piece; the copy is merged
in log-time order with the completed frames.

rosbag2 output is metadata version 8 by default: Humble and Iron parse it (their metadata reader
takes the QoS profiles as one YAML string, which version 9 replaced by a list), and Jazzy and later
read both; version 9 is Jazzy's own (docs/rosbag.md). The write is atomic: the bag is built in a
hidden `.OUT.partial-PID` folder beside OUT, its files fsynced, and renamed to OUT only when complete;
a failure removes it, and a killed run's leftover is removed by the next run.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

import numpy as np

from scenes.atomic import fsync_dir
from trainer.errors import CLIError

PARTIAL = ".partial-"
REPLAYS = {8: "ROS 2 Humble, Iron, Jazzy and later", 9: "ROS 2 Jazzy and later"}


def topics_for(depth_topic: str) -> tuple[str, str]:
    """(completed image topic, its camera_info topic) for the input depth topic."""
    base = depth_topic.rstrip("/")
    for suffix in ("/compressedDepth", "/compressed"):
        if base.endswith(suffix):
            base = base[: -len(suffix)]
    return f"{base}/completed", f"{base}/camera_info"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(out: Path) -> None:
    """Delete `.OUT.partial-PID` folders of runs that are no longer alive."""
    for p in out.parent.glob(f".{out.name}{PARTIAL}*"):
        pid = p.name.rsplit(PARTIAL, 1)[1]
        if pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def check_out_bag(out: Path, storage: str | None = None) -> None:
    """One line for an --out-bag that cannot be written (`storage`: the input's, once known), before anything
    is computed."""
    ros1 = storage == "ros1"
    if storage is not None and ros1 != (out.suffix == ".bag"):  # readers tell ROS 1 from rosbag2 by the name
        raise CLIError(f"--out-bag {out}: the input is a {'ROS 1 bag' if ros1 else 'rosbag2'}, so the output is one "
                       f"too: {'name it NAME.bag' if ros1 else 'a folder, named without .bag'}")
    if out.exists():
        raise CLIError(f"--out-bag {out}: exists; choose another path or remove it (a bag is never overwritten)")
    if not out.parent.is_dir():
        raise CLIError(f"--out-bag {out}: the folder {out.parent} does not exist")
    if not os.access(out.parent, os.W_OK):
        raise CLIError(f"--out-bag {out}: the folder {out.parent} is not writable")


class CompletedBag:
    """Context manager writing completed frames of a `RosBag` reader `ds` to `out` (module docstring)."""

    def __init__(self, out: Path, ds, copy_inputs: bool = False, version: int = 8):
        from rosbags.typesys import Stores, get_typestore

        self.out, self.ds, self.copy_inputs, self.version = Path(out), ds, copy_inputs, version
        self.ros1 = ds.storage == "ros1"
        check_out_bag(self.out, ds.storage)
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.LATEST)
        self.image_topic, self.info_topic = topics_for(ds.depth_topic)
        self.written = self.copied = 0
        self._src = self._src_reader = None
        self._made: dict = {}

    # -- open / close -------------------------------------------------------------------------------
    def __enter__(self):
        check_out_bag(self.out)
        remove_stale(self.out)
        self.staging = self.out.parent / f".{self.out.name}{PARTIAL}{os.getpid()}"
        self.staging.mkdir()
        try:
            self.w = self._writer(self.staging / self.out.name)
            self.w.open()
            self.image_conn = self._add(self.image_topic, "sensor_msgs/msg/Image")
            self.info_conn = self._add(self.info_topic, "sensor_msgs/msg/CameraInfo")
            if self.copy_inputs:
                self._open_copy()
        except BaseException:
            self._discard()
            raise
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self._discard()
            return False
        try:
            self._copy_until(None)
            self.w.close()
            built = self.staging / self.out.name
            for f in built.rglob("*") if not self.ros1 else [built]:
                if f.is_file():
                    with open(f, "rb+") as fh:
                        os.fsync(fh.fileno())
            if not self.ros1:  # a rosbag2 folder: its entries (metadata.yaml, the storage files) durable before
                for d in [*(d for d in built.rglob("*") if d.is_dir()), built]:  # the rename, as the shard writer's
                    fsync_dir(d)
            os.replace(built, self.out)
            fsync_dir(self.out.parent)
        except BaseException:
            self._discard()
            raise
        finally:
            self._close_source()
        shutil.rmtree(self.staging, ignore_errors=True)
        return False

    def _discard(self) -> None:
        with contextlib.suppress(Exception):
            self.w.abort()
        self._close_source()
        shutil.rmtree(self.staging, ignore_errors=True)

    def _close_source(self) -> None:
        if self._src_reader is not None:
            with contextlib.suppress(Exception):
                self._src_reader.close()
            self._src_reader = self._src = None

    def _writer(self, path: Path):
        if self.ros1:
            from rosbags.rosbag1 import Writer

            return Writer(path)
        from rosbags.rosbag2 import StoragePlugin, Writer

        return Writer(path, version=self.version, storage_plugin=StoragePlugin[self.ds.storage.upper()])

    def _add(self, topic: str, msgtype: str):
        return self.w.add_connection(topic, msgtype, typestore=self.ts)

    # -- copying the input --------------------------------------------------------------------------
    def _open_copy(self) -> None:
        from trainer.data.readers.ros_bagfile import open_bag

        self._src_reader = open_bag(self.ds.bag)
        self._conn_map = {}
        for c in self._src_reader.connections:
            if c.topic in (self.image_topic, self.info_topic):
                continue  # an earlier run's output in the input: replaced, not copied
            self._conn_map[c.id] = self._copy_connection(c)
        conns = [c for c in self._src_reader.connections if c.id in self._conn_map]
        self._src = self._src_reader.messages(connections=conns)
        self._next = next(self._src, None)

    def _copy_connection(self, c):
        key = (c.topic, c.msgtype, repr(c.ext))  # one output connection per distinct publisher
        if key in self._made:
            return self._made[key]
        if self.ros1:
            conn = self.w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest,
                                         callerid=c.ext.callerid, latching=c.ext.latching)
        elif c.msgdef.data and c.digest:
            conn = self.w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                                         serialization_format=c.ext.serialization_format,
                                         offered_qos_profiles=c.ext.offered_qos_profiles)
        else:  # a bag without definitions (Humble or earlier): the reader's default types
            conn = self.w.add_connection(c.topic, c.msgtype, typestore=self._src_reader.typestore,
                                         serialization_format=c.ext.serialization_format,
                                         offered_qos_profiles=c.ext.offered_qos_profiles)
        self._made[key] = conn
        return conn

    def _copy_until(self, log_time: int | None) -> None:
        """Copy input messages logged at or before `log_time` (None: all that are left)."""
        while self._src is not None and self._next is not None and (log_time is None or self._next[1] <= log_time):
            c, t, raw = self._next
            self.w.write(self._conn_map[c.id], t, raw)
            self.copied += 1
            self._next = next(self._src, None)

    # -- the completed frames -----------------------------------------------------------------------
    def _header(self, stamp: int, seq: int):
        t = self.ts.types["builtin_interfaces/msg/Time"](sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
        Header = self.ts.types["std_msgs/msg/Header"]
        if self.ros1:
            return Header(seq=seq, stamp=t, frame_id=self.ds.rgb_frame_id)
        return Header(stamp=t, frame_id=self.ds.rgb_frame_id)

    def _camera_info(self, header):
        cam = self.ds.rgb_cam
        rec = cam.msg
        T = self.ts.types
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")

        def field(m, lower):
            return getattr(m, lower) if hasattr(m, lower) else getattr(m, lower.upper())

        D = np.asarray(field(rec, "d"), np.float64)
        P = np.asarray(field(rec, "p"), np.float64)
        K = np.asarray(field(rec, "k"), np.float64)
        if cam.rectified:
            K, D = cam.K_opencv.ravel(), np.zeros_like(D)
        r = rec.roi
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=r.x_offset, y_offset=r.y_offset, height=r.height,
                                                     width=r.width, do_rectify=r.do_rectify)
        mats = dict(zip(names, (D, K, np.asarray(field(rec, "r"), np.float64), P)))
        return T["sensor_msgs/msg/CameraInfo"](header=header, height=rec.height, width=rec.width,
                                                distortion_model=rec.distortion_model, binning_x=rec.binning_x,
                                                binning_y=rec.binning_y, roi=roi, **mats)

    def add(self, i: int, depth: np.ndarray) -> None:
        """Write frame i's completed depth (float32 metres at the RGB resolution)."""
        stamp, log_time = self.ds.items[i].meta["rgb"]
        self._copy_until(log_time)
        h, w = depth.shape
        header = self._header(stamp, self.written)
        data = np.frombuffer(np.ascontiguousarray(depth, "<f4").tobytes(), np.uint8)
        img = self.ts.types["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding="32FC1",
                                                     is_bigendian=0, step=4 * w, data=data)
        ser = self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr
        self.w.write(self.image_conn, log_time, ser(img, "sensor_msgs/msg/Image"))
        self.w.write(self.info_conn, log_time, ser(self._camera_info(header), "sensor_msgs/msg/CameraInfo"))
        self.written += 1

    def describe(self) -> str:
        fmt = "ROS 1 bag" if self.ros1 else \
            f"rosbag2 {self.ds.storage} v{self.version}, replays on {REPLAYS[self.version]}"
        copied = f"; {self.copied} input messages copied" if self.copy_inputs else ""
        return (f"wrote {self.out} ({fmt}): {self.written} frame(s) on {self.image_topic} (32FC1, m) and "
                f"{self.info_topic}{copied}")
