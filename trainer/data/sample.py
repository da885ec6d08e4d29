"""`Sample`: one decoded RGB-D example as every source returns it (before augmentation)."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Sample:
    """key: stable unique id (a shard's sample_id, or "hypersim/<scene>/<cam>/<frame>").
    rgb: (H, W, 3) uint8 sRGB. depth: (H, W) float32 planar metres, 0 = invalid (never NaN).
    K: (3, 3) float64 intrinsics, OpenCV convention. instance / semantic: (H, W) integer label maps
    (uint16 from version-3 shards, int32 from older shards and other sources) or None.
    raw: baked raw-depth columns, column name ("raw_<sensor>") -> (H, W) float32, 0 = no return.
    normal: (H, W, 3) float32 unit normals in the camera (OpenCV) frame, or None (not read / not stored).
    nir: (H, W) float32 NIR reflectance, or None.
    rig: sensor name -> (4, 4) float64 T_cam_sensor (pose in this camera's frame), or None (not read).
    roughness, metallic: (H, W) float32 in [0, 1] of each pixel's material (roughness: the NIR-band
        value the ToF's specular term uses), or None (not read / not stored).
    scene: the parsed `scene_json` of a rendered row (its shapes with instance ids, parents and
        materials: `trainer.scoring.package_metrics`), or None (not read / not a shard).
    sensors: the parsed `sensors_json` of a rendered row (raw column -> the `Sensor.to_dict()` that made
        it; a randomized preset's own draw for this row), or None (not read / not a shard): what an
        on-the-fly run of a randomized preset draws its camera from (`trainer.data.raw_input`).
    """

    key: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    instance: np.ndarray | None = None
    semantic: np.ndarray | None = None
    raw: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = ""
    normal: np.ndarray | None = None
    nir: np.ndarray | None = None
    rig: dict[str, np.ndarray] | None = None
    roughness: np.ndarray | None = None
    metallic: np.ndarray | None = None
    scene: dict | None = None
    sensors: dict | None = None

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])


def key_hash(key: str) -> int:
    """A stable 32-bit integer for a sample key (seeds per-sample generators; Python's hash() is salted)."""
    return zlib.crc32(key.encode("utf-8")) & 0xFFFFFFFF
