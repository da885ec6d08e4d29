"""A robot's recording as a dataset: rosbag2 (SQLite3 or MCAP) or ROS 1 `.bag`, read with `rosbags`.

    rosbag:PATH[?rgb=TOPIC&depth=TOPIC&gt=TOPIC&tol_ms=20&raw_to_rgb=FILE]

PATH is a rosbag2 folder (metadata.yaml + .db3 / .mcap), one of its storage files, or a ROS 1 .bag.
The options live in the address because readers are opened from an address alone (`open_reader`,
`trainer eval --data`, `trainer import`, `data.sources`):
    rgb, depth   the colour and the depth image topics (default: chosen by type and encoding,
                 `ros_topics.choose`, and printed)
    gt           a dense ground-truth depth topic in the RGB camera at its resolution (eval, import)
    tol_ms       largest |stamp difference| of a depth / gt frame paired with an RGB frame (default 20)
    raw_to_rgb   a file holding the 4x4 T_rgb_raw (raw-camera points -> RGB camera, metres, OpenCV
                 axes: .json list, .npy or whitespace text); overrides /tf_static

Each RGB frame is one item; its raw depth is the depth camera's frame nearest in header stamp
(`ros_topics.pair`), undistorted with its CameraInfo's lens (`scenes.distortion`, OpenCV's 4, 5 or 8
coefficients), moved into the RGB camera by T_rgb_raw (/tf_static between the two optical frames,
`raw_to_rgb`, or identity when both images share a frame_id) and splatted with the nearest-point
z-buffer, as `folder.reproject` does (a depth image already registered to the RGB camera is used as
is). The RGB topic must be undistorted: a rectified topic (image_rect*, K from P) or one whose
CameraInfo has no distortion. Message formats and conventions: `ros_images`, docs/rosbag.md.

The bag is scanned once at open (topics, each chosen topic's first message, every header stamp, the
pairs, /tf_static, and every CameraInfo of the two cameras: one that differs from the first stops);
the summary names the topics it chose and passed over, and T_rgb_raw with its source. Each item keeps
(stamp, log time) per topic and `load` fetches its messages by log time. The trainer forks loader
workers, so each process opens its own handle on first use.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import NATIVE, Item, ReaderDataset
from trainer.data.readers.ros_bagfile import (
    DEFAULT_TOL_MS,
    bag_errors,
    load_transform,
    not_readable,
    one_line,
    open_bag,
    split_address,
    storage_of,
)
from trainer.data.readers.ros_images import (
    CAMERA_INFO,
    COMPRESSED,
    IMAGE,
    KNOWN,
    Camera,
    MessageError,
    calibration_change,
    camera_from_info,
    decode_colour,
    decode_depth,
    header_stamp,
    image_kind,
    image_size,
)
from trainer.data.readers.ros_topics import (
    TF_STATIC,
    TfTree,
    choose,
    describe_transform,
    info_topic_candidates,
    is_optical,
    looks_like_depth,
    nearest,
    pair,
    passed_over,
    transform_matrix,
)
from trainer.data.sample import Sample


class RosBag(ReaderDataset):
    kind = "rosbag"
    layout = "a rosbag2 folder (SQLite3 or MCAP) or a ROS 1 .bag with sensor_msgs Image + CameraInfo topics"
    splits = ("all", "test")
    eval_patterns = ("native", "holes", "range_20_80", "random_500")
    pattern_labels = {"native": "Native (depth topic)"}
    ships_native = True
    missing_gt = "no gt=TOPIC in the address"

    def __init__(self, root, split="all", val_fraction=0.0, name=""):
        self.address = str(root)
        base, self.options = split_address(self.address)
        self.bag = Path(base)
        self.address_query = self.address[len(base):]
        self._handle = None
        self._pid = None
        self._stale: list = []
        self._rays = None
        super().__init__(base, split, val_fraction, name or self.bag.name)
        self.has_gt = "gt" in self.options

    def default_patterns(self) -> list[str]:
        return list(self.eval_patterns) if self.has_gt else ["native"]

    def __getstate__(self):  # a pickled copy (spawned worker) opens its own handle
        d = dict(self.__dict__)
        d["_handle"], d["_stale"], d["_conns"] = None, [], {}
        return d

    # -- the bag handle, one per process ------------------------------------------------------------
    def _reader(self):
        if self._handle is None or self._pid != os.getpid():
            if self._handle is not None:  # inherited by fork: never used or closed here, only kept alive
                self._stale.append(self._handle)
            self._handle = open_bag(self.bag)
            self._pid = os.getpid()
            self._conns: dict[str, list] = {}
            for c in self._handle.connections:
                self._conns.setdefault(c.topic, []).append(c)
        return self._handle

    def _first(self, topic: str):
        """(msgtype, message) of the first message on `topic`, or None for a topic without messages."""
        r = self._reader()
        for c, _, raw in r.messages(connections=self._conns[topic]):
            return c.msgtype, r.deserialize(raw, c.msgtype)
        return None

    def _fetch(self, topic: str, stamp: int, log_time: int):
        """(msgtype, message) recorded on `topic` at `log_time` with header stamp `stamp`."""
        r = self._reader()
        for c, _, raw in r.messages(connections=self._conns[topic], start=log_time, stop=log_time + 1):
            if header_stamp(raw, r.is2) == stamp:
                return c.msgtype, r.deserialize(raw, c.msgtype)
        raise DataError(f"{self.bag}: {topic}: no message at log time {log_time} with stamp {stamp} (the bag "
                        "changed since it was opened?)")

    # -- scan ---------------------------------------------------------------------------------------
    def scan(self, split):
        try:
            return self._scan()
        except bag_errors() as e:
            if isinstance(e, DataError):
                raise
            raise DataError(not_readable(self.bag, e)) from None

    def _scan(self) -> list[Item]:
        where = str(self.bag)
        self._reader()
        self.storage = storage_of(self.bag)
        try:
            tol_ms = float(self.options.get("tol_ms", DEFAULT_TOL_MS))
        except ValueError:
            tol_ms = -1.0
        if not tol_ms >= 0:
            raise DataError(f"{where}: tol_ms={self.options['tol_ms']} must be a number of milliseconds >= 0")
        kinds, firsts, unknown, empty = {}, {}, {}, []
        types = {t: cs[0].msgtype for t, cs in self._conns.items()}
        for topic, msgtype in sorted(types.items()):
            if msgtype not in (IMAGE, COMPRESSED):
                continue
            first = self._first(topic)
            if first is None:
                empty.append(topic)
                continue
            firsts[topic] = first
            try:
                kinds[topic] = image_kind(*first)
            except MessageError as e:
                unknown[topic] = str(e)
                kinds[topic] = ("unknown", str(e).split(" (known")[0])
        for role in ("rgb", "depth", "gt"):
            given = self.options.get(role)
            if given is not None and given in unknown:
                raise DataError(f"{where}: {given}: {unknown[given]}")
        gt = self.options.get("gt")
        self.rgb_topic, self.depth_topic, how = choose(where, kinds, self.options.get("rgb"),
                                                       self.options.get("depth"), gt)
        if gt is not None:
            if gt not in kinds:
                raise DataError(f"{where}: {gt}: topic not in the bag (gt=), or it holds no image messages")
            if kinds[gt][0] != "depth":
                raise DataError(f"{where}: {gt}: holds {kinds[gt][0]} ({kinds[gt][1]}), not depth (gt=)")
        self.gt_topic = gt
        given = any(r in self.options for r in ("rgb", "depth"))
        skipped = passed_over(kinds, (self.rgb_topic, self.depth_topic, gt), given)
        skipped.update({t: "no messages" for t in empty})
        if "depth" not in self.options and not looks_like_depth(self.depth_topic):
            unread = [t for t in unknown if looks_like_depth(t) and t != gt]
            if unread:  # the depth camera's topic is the one passed over: completing another would mislead
                raise DataError(f"{where}: {unread[0]} looks like the depth camera's topic but has "
                                f"{kinds[unread[0]][1].removeprefix('unknown ')}, which this reader does not decode "
                                f"(known: {KNOWN}); the only depth topic it reads is {self.depth_topic} "
                                f"({kinds[self.depth_topic][1]}): name it with depth={self.depth_topic} to complete it")
        infos = sorted(t for t, m in types.items() if m == CAMERA_INFO)
        self.rgb_cam = self._camera(self.rgb_topic, firsts[self.rgb_topic], infos)
        self.depth_cam = self._camera(self.depth_topic, firsts[self.depth_topic], infos)
        if self.rgb_cam.coeffs:
            ns = info_topic_candidates(self.rgb_topic)[0].rsplit("/", 1)[0]
            raise DataError(f"{where}: {self.rgb_topic}: a distorted colour image ({self.rgb_cam.model}, D = "
                            f"{[round(c, 5) for c in self.rgb_cam.coeffs if c]}) and the reprojection is pinhole: "
                            f"record the rectified {ns}/image_rect_color (image_proc) and name it with rgb=")
        self._check_first(self.rgb_topic, firsts, decode_colour, self.rgb_cam)
        self._check_first(self.depth_topic, firsts, decode_depth, self.depth_cam)
        if gt is not None:
            self._check_first(gt, firsts, decode_depth, self.rgb_cam, what="the RGB camera's")
        self.rgb_frame_id = firsts[self.rgb_topic][1].header.frame_id  # as recorded (the output bag's frame_id)
        self.rgb_frame = self.rgb_frame_id.lstrip("/")
        self.depth_frame = firsts[self.depth_topic][1].header.frame_id.lstrip("/")
        self.T_rgb_raw, t_source = self._extrinsic(where)
        c_r, c_d = self.rgb_cam, self.depth_cam
        self._registered = (np.allclose(self.T_rgb_raw, np.eye(4)) and not c_d.coeffs
                            and (c_d.width, c_d.height) == (c_r.width, c_r.height) and np.allclose(c_d.K, c_r.K))
        items = self._pair(where, tol_ms)
        print(f"rosbag {self.bag.name} ({self.storage}): {how}\n"
              f"  rgb   {self.rgb_topic} ({kinds[self.rgb_topic][1]}, {c_r.width}x{c_r.height}, {c_r.describe()}, "
              f"frame {self.rgb_frame})\n"
              f"  depth {self.depth_topic} ({kinds[self.depth_topic][1]}, {c_d.width}x{c_d.height}, {c_d.describe()}, "
              f"frame {self.depth_frame})" + (f"\n  gt    {gt} ({kinds[gt][1]})" if gt else "") +
              f"\n  T_rgb_raw from {t_source}" + ("" if not self._registered else " (depth already registered)") +
              f": {describe_transform(self.T_rgb_raw)}" +
              "".join(f"\n  passed over {t} ({why})" for t, why in skipped.items()) +
              f"\n  {self.summary}", flush=True)
        return items

    def _camera(self, topic: str, first, infos: list[str]) -> Camera:
        where = str(self.bag)
        frame = first[1].header.frame_id.lstrip("/")
        cands = [t for t in info_topic_candidates(topic) if t in infos]
        if not cands:
            same = []
            for t in infos:
                m = self._first(t)
                if m is not None and m[1].header.frame_id.lstrip("/") == frame:
                    same.append(t)
            cands = same if len(same) == 1 else []
        if not cands:
            raise DataError(f"{where}: {topic}: no CameraInfo topic (looked for {info_topic_candidates(topic)[0]} and "
                            f"for one CameraInfo topic in frame {frame!r}; CameraInfo topics: "
                            f"{', '.join(infos) or 'none'})")
        info = self._first(cands[0])
        if info is None:
            raise DataError(f"{where}: {cands[0]}: no messages (the CameraInfo of {topic})")
        rectified = "image_rect" in topic
        try:
            return camera_from_info(info[1], cands[0], rectified)
        except MessageError as e:
            raise DataError(f"{where}: {cands[0]}: {e}") from None

    def _check_first(self, topic: str, firsts, decode, cam: Camera, what: str = "") -> None:
        where = str(self.bag)
        try:
            w, h = image_size(*firsts[topic])
            decode(*firsts[topic])
        except MessageError as e:
            raise DataError(f"{where}: {topic}: {e}") from None
        if (w, h) != (cam.width, cam.height):
            says = f"{what} CameraInfo {cam.info_topic}" if what else cam.info_topic
            raise DataError(f"{where}: {topic}: image is {w}x{h} but {says} says {cam.width}x{cam.height}")

    def _extrinsic(self, where: str) -> tuple[np.ndarray, str]:
        if "raw_to_rgb" in self.options:
            return load_transform(self.options["raw_to_rgb"], where), f"raw_to_rgb={self.options['raw_to_rgb']}"
        if self.rgb_frame == self.depth_frame:
            return np.eye(4), f"the shared frame_id {self.rgb_frame!r} (identity)"
        tree = TfTree()
        if TF_STATIC in self._conns:
            r = self._reader()
            for c, _, raw in r.messages(connections=self._conns[TF_STATIC]):
                for tf in r.deserialize(raw, c.msgtype).transforms:
                    try:
                        tree.add(tf.header.frame_id, tf.child_frame_id, transform_matrix(tf.transform))
                    except ValueError as e:
                        raise DataError(f"{where}: {TF_STATIC}: {tf.header.frame_id} -> {tf.child_frame_id}: {e}") \
                            from None
        T = tree.lookup(self.rgb_frame, self.depth_frame)
        if T is None:
            have = f"its frames: {', '.join(tree.frames())}" if tree.frames() else "the bag has no /tf_static"
            raise DataError(f"{where}: no transform between the depth frame {self.depth_frame!r} and the RGB frame "
                            f"{self.rgb_frame!r} in {TF_STATIC} ({have}); give raw_to_rgb=FILE (4x4 T_rgb_raw)")
        for f in (self.depth_frame, self.rgb_frame):
            if not is_optical(f):
                raise DataError(f"{where}: {TF_STATIC}: {f!r} is not an optical frame (REP 103: *_optical_frame, "
                                "z forward, x right, y down), so the transform does not hold OpenCV axes; record "
                                "the images in their optical frames or give raw_to_rgb=FILE")
        return T, f"{TF_STATIC} ({self.depth_frame} -> {self.rgb_frame})"

    def _pair(self, where: str, tol_ms: float) -> list[Item]:
        r = self._reader()
        topics = [t for t in (self.rgb_topic, self.depth_topic, self.gt_topic) if t is not None]
        seen: dict[str, list[tuple[int, int]]] = {t: [] for t in topics}
        cams = {c.info_topic: c for c in (self.rgb_cam, self.depth_cam)}  # every CameraInfo must repeat the first
        for c, log_time, raw in r.messages(connections=[c for t in [*topics, *cams] for c in self._conns[t]]):
            if c.topic in cams:
                change = calibration_change(cams[c.topic], r.deserialize(raw, c.msgtype), log_time,
                                            self.bag.name, self.storage)
                if change:
                    raise DataError(f"{self.bag}: {change}")
            else:
                seen[c.topic].append((header_stamp(raw, r.is2), log_time))
        rgb = sorted(seen[self.rgb_topic])
        stamps = [s for s, _ in rgb]
        tol = int(round(tol_ms * 1e6))
        depth = pair(stamps, [(s, (s, t)) for s, t in seen[self.depth_topic]], tol)
        gt = pair(stamps, [(s, (s, t)) for s, t in seen[self.gt_topic]], tol) if self.gt_topic else [None] * len(rgb)
        items, no_depth, no_gt, dup = [], 0, 0, 0
        for j, ((stamp, log_time), d, g) in enumerate(zip(rgb, depth, gt)):
            if j and stamp == rgb[j - 1][0]:
                dup += 1
            elif d is None:
                no_depth += 1
            elif self.gt_topic and g is None:
                no_gt += 1
            else:
                key = f"rosbag/{self.bag.name}/{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}"
                items.append(Item(key, {}, {"stamp": stamp, "rgb": (stamp, log_time), "depth": d, "gt": g}))
        why = [f"{n} {what}" for n, what in ((no_depth, f"no depth within {tol_ms:g} ms"),
                                             (no_gt, f"no gt within {tol_ms:g} ms"), (dup, "repeated stamp")) if n]
        self.summary = (f"{len(rgb)} RGB frames: {len(items)} paired, {len(rgb) - len(items)} dropped"
                        + (f" ({', '.join(why)})" if why else ""))
        if not items:
            d_stamps = sorted(s for s, _ in seen[self.depth_topic])
            gaps = [abs(d_stamps[i] - s) for s in stamps if (i := nearest(d_stamps, s)) is not None]
            near = f"; the nearest depth frame is {min(gaps) / 1e6:.1f} ms away: raise tol_ms=" if gaps else ""
            raise DataError(f"{where}: no RGB frame of {self.rgb_topic} pairs with {self.depth_topic} "
                            f"({self.summary}){near}")
        return items

    # -- frames -------------------------------------------------------------------------------------
    def _decoded(self, topic: str, at: tuple[int, int], decode, cam: Camera) -> np.ndarray:
        try:
            a = decode(*self._fetch(topic, *at))
        except MessageError as e:
            raise DataError(f"{self.bag}: {topic} at stamp {at[0]}: {e}") from None
        except bag_errors() as e:
            if isinstance(e, DataError):
                raise
            raise DataError(f"{self.bag}: {topic} at stamp {at[0]}: not readable: {one_line(e)}") from None
        if a.shape[:2] != (cam.height, cam.width):
            raise DataError(f"{self.bag}: {topic} at stamp {at[0]}: image is {a.shape[1]}x{a.shape[0]} but "
                            f"{cam.info_topic} says {cam.width}x{cam.height}")
        return a

    def depth_image(self, i: int) -> np.ndarray:
        """Frame i's depth as recorded: metres in the depth camera, before undistortion and reprojection."""
        return self._decoded(self.depth_topic, self.items[i].meta["depth"], decode_depth, self.depth_cam)

    def to_rgb_camera(self, raw: np.ndarray) -> np.ndarray:
        """Raw depth of the depth camera -> planar depth in the RGB camera (module docstring)."""
        from sensors import geometry

        if self._registered:
            return raw
        c_d, c_r = self.depth_cam, self.rgb_cam
        if self._rays is None:  # per process; the same for every frame
            if c_d.coeffs:
                from scenes.distortion import pixel_ray_grid

                try:
                    x, y = pixel_ray_grid(c_d.K, c_d.width, c_d.height, c_d.coeffs)
                except ValueError as e:
                    raise DataError(f"{self.bag}: {c_d.info_topic}: {e}") from None
                self._rays = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3)
            else:
                from scenes.frame import pixel_rays

                self._rays = pixel_rays(c_d.K, c_d.width, c_d.height).reshape(-1, 3)
        idx = np.flatnonzero(raw > 0)
        pts = self._rays[idx] * raw.reshape(-1)[idx, None].astype(np.float64)
        depth, _, _ = geometry.zbuffer_splat(geometry.transform(self.T_rgb_raw, pts), c_r.K, c_r.width, c_r.height)
        return depth

    def load(self, it: Item) -> Sample:
        m = it.meta
        rgb = self._decoded(self.rgb_topic, m["rgb"], decode_colour, self.rgb_cam)
        raw = self.to_rgb_camera(self._decoded(self.depth_topic, m["depth"], decode_depth, self.depth_cam))
        depth = np.zeros(rgb.shape[:2], np.float32)
        if self.gt_topic is not None:
            depth = self._decoded(self.gt_topic, m["gt"], decode_depth, self.rgb_cam)
        return Sample(key=it.key, rgb=rgb, depth=depth, K=self.rgb_cam.K.copy(), raw={NATIVE: raw})

    def provenance(self, i: int) -> dict:
        """Where frame i came from (an imported row's scene_json)."""
        m = self.items[i].meta
        topics = {"rgb": self.rgb_topic, "depth": self.depth_topic, "gt": self.gt_topic}
        stamps = {k: (m[k][0] if m.get(k) else None) for k in topics}
        return {"bag": self.bag.name, "topics": topics, "stamps_ns": stamps, "rgb_frame_id": self.rgb_frame}

