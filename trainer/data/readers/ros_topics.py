"""Which topics of a bag to read, how their frames pair up, and where the depth camera sits.

Topic choice (docs/rosbag.md): when the address names no topic, the colour topic is the one image
topic whose first message is colour (rgb8 / bgr8 / rgba8 / bgra8 / JPEG / PNG), or the one mono8
topic when there is no colour topic at all (ToF drivers publish their IR image as mono8); the depth
topic is the one 16UC1 / 32FC1 / compressedDepth topic. Several candidates stop with one line that
lists them; the others are passed over, each with its reason (`passed_over`), and a depth camera's topic
(`looks_like_depth`) in an encoding the reader does not decode is named rather than skipped. Each
image topic's CameraInfo is `<namespace>/camera_info` (image_transport's rule:
`/cam/color/image_raw` and `/cam/color/image_raw/compressed` -> `/cam/color/camera_info`), else the
one CameraInfo topic in the same frame_id.

Pairing: each RGB frame takes the depth (and ground-truth) frame nearest by header stamp, if within
the tolerance; RGB frames without one are dropped and counted.

Extrinsics: `/tf_static` (tf2_msgs/TFMessage) is a tree of parent -> child transforms (the child's
pose in the parent: p_parent = T p_child). T_rgb_raw is composed along the path between the two
images' frame_ids. It holds OpenCV axes (x right, y down, z forward) only between optical frames:
REP 103 names a camera's z-forward frame `*_optical_frame` (its body frame is x forward, z up), so
both frame_ids must end in `_optical_frame` or `_optical`, else the transform is refused.
"""

from __future__ import annotations

import bisect
import re
from collections import deque

import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.ros_images import KNOWN

OPTICAL_SUFFIXES = ("_optical_frame", "_optical")
TF_STATIC = "/tf_static"


def info_topic_candidates(image_topic: str) -> list[str]:
    """CameraInfo topics image_transport would pair with `image_topic`, most specific first."""
    t = image_topic.rstrip("/")
    for suffix in ("/compressedDepth", "/compressed"):
        if t.endswith(suffix):
            t = t[: -len(suffix)]
    ns = t.rsplit("/", 1)[0]
    return [f"{ns}/camera_info"]


def choose(where: str, kinds: dict[str, tuple[str, str]], rgb: str | None, depth: str | None,
           gt: str | None) -> tuple[str, str, str]:
    """(rgb topic, depth topic, how they were chosen) from {topic: (kind, encoding)} of the image topics."""
    def pick(role: str, wanted: tuple[str, ...], given: str | None) -> tuple[str, str]:
        if given is not None:
            if given not in kinds:
                listed = ", ".join(f"{t} ({k[1]})" for t, k in sorted(kinds.items())) or "none"
                raise DataError(f"{where}: {given}: topic not in the bag ({role}=); its image topics: {listed}")
            if kinds[given][0] not in wanted:
                raise DataError(f"{where}: {given}: holds {kinds[given][0]} ({kinds[given][1]}), not {role}")
            return given, "given"
        for kind in wanted:  # in order of preference: colour before mono8
            cands = sorted(t for t, k in kinds.items() if k[0] == kind and t not in (gt, rgb, depth))
            if len(cands) == 1:
                return cands[0], f"the only {kind} topic"
            if len(cands) > 1:
                listed = ", ".join(f"{t} ({kinds[t][1]})" for t in cands)
                raise DataError(f"{where}: {len(cands)} {kind} topics, pick one with {role}=TOPIC in the address: "
                                f"{listed}")
        listed = ", ".join(f"{t} ({k[1]})" for t, k in sorted(kinds.items())) or "none"
        unread = [t for t, k in sorted(kinds.items()) if k[0] == "unknown" and looks_like_depth(t) == (role == "depth")]
        if unread:  # the topic the user meant is there, in an encoding this reader does not decode: say that alone
            named = "; ".join(f"{t} has {kinds[t][1].removeprefix('unknown ')}" for t in unread)
            raise DataError(f"{where}: no {role} topic this reader can decode: {named}, which it does not read "
                            f"(known: {KNOWN})")
        kinds_wanted = {"rgb": "colour or mono8", "depth": "16UC1, 32FC1 or compressedDepth"}[role]
        other = f" other than gt= {gt}" if role == "depth" and gt is not None else ""
        raise DataError(f"{where}: no {role} topic ({kinds_wanted}){other}; image topics: {listed}")

    rgb_topic, how_rgb = pick("rgb", ("colour", "mono"), rgb)
    depth_topic, how_depth = pick("depth", ("depth",), depth)
    return rgb_topic, depth_topic, f"rgb {how_rgb}, depth {how_depth}"


DEPTH_WORDS = ("depth", "tof", "range", "ranges", "distance")


def looks_like_depth(topic: str) -> bool:
    """A topic a depth camera's driver would publish, by its name (/tof/..., .../depth/..., aligned_depth_...)."""
    words = re.split(r"[/_.-]+", topic.lower())
    return any(w in DEPTH_WORDS for w in words)


def passed_over(kinds: dict[str, tuple[str, str]], chosen: tuple[str | None, ...], given: bool) -> dict[str, str]:
    """{image topic: why it is not read} for the image topics of `kinds` not among `chosen`."""
    have_colour = any(k[0] == "colour" for k in kinds.values())
    why = {}
    for t, (kind, label) in sorted(kinds.items()):
        if t in chosen:
            continue
        if kind == "unknown":
            why[t] = f"{label.removeprefix('unknown ')}, not read"
        elif given:
            why[t] = f"{label}, not named"
        elif kind == "mono" and have_colour:
            why[t] = f"{label}, taken for an IR image (the bag has a colour topic)"
        else:
            why[t] = f"{label}, not chosen"
    return why


def describe_transform(T: np.ndarray) -> str:
    """A rigid 4x4's translation in mm and its rotation as axis-angle in degrees (for a check against a calibration)."""
    R, t = T[:3, :3], T[:3, 3] * 1000
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if np.linalg.norm(axis) < 1e-9:  # 0 deg (no axis) or 180 deg (the axis is R + I's largest column)
        c = R + np.eye(3)
        axis = c[:, int(np.argmax(np.linalg.norm(c, axis=0)))] if angle > 90 else np.array([0.0, 0.0, 1.0])
    axis = axis / np.linalg.norm(axis)
    ts = ", ".join(f"{v:.1f}" for v in t)
    ax = ", ".join(f"{v:.3f}" for v in axis)
    return f"translation ({ts}) mm, rotation {angle:.2f} deg about ({ax})"


# -- pairing ----------------------------------------------------------------------------------------
def nearest(stamps: list[int], t: int) -> int | None:
    """Index of the stamp nearest to t in a sorted list (None for an empty list)."""
    if not stamps:
        return None
    i = bisect.bisect_left(stamps, t)
    if i == len(stamps) or (i > 0 and t - stamps[i - 1] <= stamps[i] - t):
        i -= 1
    return i


def pair(rgb_stamps: list[int], other: list[tuple[int, object]], tol_ns: int) -> list[object | None]:
    """For each RGB stamp, the payload of the `other` (stamp, payload) nearest in time, or None past tol_ns."""
    other = sorted(other, key=lambda x: x[0])
    stamps = [s for s, _ in other]
    out = []
    for t in rgb_stamps:
        i = nearest(stamps, t)
        out.append(None if i is None or abs(stamps[i] - t) > tol_ns else other[i][1])
    return out


# -- /tf_static -------------------------------------------------------------------------------------
def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """3x3 rotation of a unit quaternion (x, y, z, w), normalised first (recorded ones drift from 1)."""
    q = np.array([x, y, z, w], np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"rotation quaternion {q.tolist()} has no length")
    x, y, z, w = q / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def transform_matrix(tf) -> np.ndarray:
    """geometry_msgs/Transform -> 4x4 (metres)."""
    T = np.eye(4)
    r, t = tf.rotation, tf.translation
    T[:3, :3] = quaternion_matrix(r.x, r.y, r.z, r.w)
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def is_optical(frame_id: str) -> bool:
    return frame_id.endswith(OPTICAL_SUFFIXES)


class TfTree:
    """The static transforms of a bag: edges parent -> child with T_parent_child (module docstring)."""

    def __init__(self):
        self.edges: dict[str, list[tuple[str, np.ndarray]]] = {}

    def add(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")  # ROS 1 tf allowed a leading slash
        self.edges.setdefault(parent, []).append((child, T_parent_child))
        self.edges.setdefault(child, []).append((parent, np.linalg.inv(T_parent_child)))

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """T_target_source (points in `source` -> `target`), or None when no path joins them."""
        seen = {target: np.eye(4)}
        queue = deque([target])
        while queue:
            f = queue.popleft()
            if f == source:
                return seen[f]
            for g, T_f_g in self.edges.get(f, ()):
                if g not in seen:
                    seen[g] = seen[f] @ T_f_g
                    queue.append(g)
        return None

    def frames(self) -> list[str]:
        return sorted(self.edges)
