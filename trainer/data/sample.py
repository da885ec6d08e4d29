"""`Sample`: one decoded RGB-D example as every source returns it (before augmentation)."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Sample:
    """key: stable unique id (a shard's sample_id, or "hypersim/<scene>/<cam>/<frame>").
    rgb: (H, W, 3) uint8 sRGB. depth: (H, W) float32 planar metres, 0 = invalid (never NaN).
    K: (3, 3) float64 intrinsics, OpenCV convention. instance / semantic: (H, W) int32 or None.
    raw: baked raw-depth columns, column name ("raw_<sensor>") -> (H, W) float32, 0 = no return.
    """

    key: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    instance: np.ndarray | None = None
    semantic: np.ndarray | None = None
    raw: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = ""

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])


def key_hash(key: str) -> int:
    """A stable 32-bit integer for a sample key (seeds per-sample generators; Python's hash() is salted)."""
    return zlib.crc32(key.encode("utf-8")) & 0xFFFFFFFF
