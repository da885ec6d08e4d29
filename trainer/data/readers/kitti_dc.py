"""KITTI depth completion, the 1,000-frame `val_selection_cropped` set (the paper's KITTI DC split).

Layout (the devkit's `depth_selection/` zip, `data_depth_selection/` in most repositories):
    val_selection_cropped/image/<drive>_sync_image_<frame:010d>_image_0<c>.png               RGB, 1216x352
    val_selection_cropped/groundtruth_depth/<drive>_sync_groundtruth_depth_<frame>_image_0<c>.png
    val_selection_cropped/velodyne_raw/<drive>_sync_velodyne_raw_<frame>_image_0<c>.png
    val_selection_cropped/intrinsics/<drive>_sync_image_<frame>_image_0<c>.txt               9 floats, row-major K
`PATH` may be `val_selection_cropped/` itself or the folder holding it.

Decoding: GT and velodyne_raw are 1-channel uint16 PNGs, metres = value / 256, 0 = no data (KITTI
devkit). Depth is planar z (the projected LiDAR points' camera z). K is the cropped image's; KITTI's
calibration puts pixel centres on integers (OpenCV), so cx, cy gain +0.5 for this project's
pixel-centre convention.

Evaluation (docs/benchmarks.md): the full 1216x352 image, valid GT in (0, 100] m (KBNet's KITTI
validation range). Native input: `velodyne_raw` (64-line HDL-64E). 16- and 4-line inputs are made
from it as OMNI-DC does (`lidar_lines`): they are raw columns raw_lidar_hdl64_16 / raw_lidar_hdl64_4.
"""

from __future__ import annotations

import re

import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import (
    NATIVE,
    Item,
    ReaderDataset,
    check_shapes,
    clean_depth,
    complete_items,
    need,
    read_png16,
    read_rgb8,
)
from trainer.data.sample import Sample

KITTI_SCALE = 256.0
_IMAGE_RE = re.compile(r"^(?P<drive>\d{4}_\d\d_\d\d_drive_\d{4})_sync_image_(?P<frame>\d{10})"
                       r"_image_0(?P<cam>[23])\.png$")
LINE_COLUMNS = {16: "raw_lidar_hdl64_16", 4: "raw_lidar_hdl64_4"}


def lidar_lines(raw: np.ndarray, K: np.ndarray, lines: int, total: int = 64) -> np.ndarray:
    """Keep `lines` of a `total`-line LiDAR depth map (OMNI-DC's `sample_lidar_lines`): back-project every
    point, pitch = asin(y / |p|), split [min, max] pitch into `total` equal bins (one per laser), keep
    the points whose bin index % (total / lines) == 0. Deterministic; planar depth kept as is."""
    if total % lines:
        raise ValueError(f"lines must divide {total}, got {lines}")
    out = np.zeros_like(raw, dtype=np.float32)
    idx = np.flatnonzero(raw > 0)
    if idx.size == 0:
        return out
    r, c = np.divmod(idx, raw.shape[1])
    z = raw.reshape(-1)[idx].astype(np.float64)
    y = (r + 0.5 - K[1, 2]) / K[1, 1] * z
    x = (c + 0.5 - K[0, 2]) / K[0, 0] * z
    pitch = np.arcsin(y / np.sqrt(x * x + y * y + z * z))
    lo, hi = pitch.min(), pitch.max()
    b = np.clip(((pitch - lo) / max(hi - lo, 1e-12) * total).astype(np.int64), 0, total - 1)
    keep = b % (total // lines) == 0
    out.reshape(-1)[idx[keep]] = z[keep].astype(np.float32)
    return out


class KittiDC(ReaderDataset):
    kind = "kitti_dc"
    layout = ("val_selection_cropped/{image,groundtruth_depth,velodyne_raw,intrinsics}/"
              "<drive>_sync_<kind>_<frame>_image_0<c>.*")
    splits = ("all", "test")
    eval_patterns = ("holes", "range_20_80", "native", LINE_COLUMNS[16], LINE_COLUMNS[4])
    pattern_labels = {"native": "Sparse-LiDAR 64L (velodyne_raw)"}
    depth_range = (0.0, 100.0)
    ships_native = True

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.available_raw |= set(LINE_COLUMNS.values())

    def _dir(self):
        d = self.root
        for cand in (d / "val_selection_cropped", d / "data_depth_selection" / "val_selection_cropped",
                     d / "depth_selection" / "val_selection_cropped"):
            if cand.is_dir():
                return cand
        return d

    def scan(self, split):
        d = self._dir()
        img_dir = d / "image"
        if not img_dir.is_dir():
            raise DataError(f"{img_dir}: missing folder (expected {self.layout})")
        def candidates():
            for p in sorted(img_dir.iterdir()):
                m = _IMAGE_RE.match(p.name)
                if not m:
                    continue
                drive, frame, cam = m["drive"], m["frame"], m["cam"]
                yield Item(f"kitti_dc/{drive}/{frame}/image_0{cam}", {
                    "image": p,
                    "gt": d / "groundtruth_depth" / f"{drive}_sync_groundtruth_depth_{frame}_image_0{cam}.png",
                    "velodyne": d / "velodyne_raw" / f"{drive}_sync_velodyne_raw_{frame}_image_0{cam}.png",
                    "K": d / "intrinsics" / f"{drive}_sync_image_{frame}_image_0{cam}.txt",
                })

        return complete_items(candidates(), f"their groundtruth_depth / velodyne_raw / intrinsics file in {d}",
                              self.layout)

    def load(self, it: Item) -> Sample:
        f = it.files
        rgb = read_rgb8(f["image"])
        gt = read_png16(f["gt"], "KITTI groundtruth_depth (uint16, m x 256)").astype(np.float32) / KITTI_SCALE
        vel = read_png16(f["velodyne"], "KITTI velodyne_raw (uint16, m x 256)").astype(np.float32) / KITTI_SCALE
        check_shapes(f["image"], rgb, groundtruth_depth=gt, velodyne_raw=vel)
        try:
            K = np.loadtxt(need(f["K"], "KITTI intrinsics (9 floats)"), dtype=np.float64).reshape(3, 3)
        except ValueError as e:
            raise DataError(f"{f['K']}: expected 9 numbers (row-major 3x3 K): {e}") from None
        K[0, 2] += 0.5  # integer pixel centres (KITTI calibration) -> +0.5 centres (this project)
        K[1, 2] += 0.5
        vel = clean_depth(vel)
        raw = {NATIVE: vel}
        for n, col in LINE_COLUMNS.items():
            raw[col] = lidar_lines(vel, K, n)
        return Sample(key=it.key, rgb=rgb, depth=gt, K=K, raw=raw)
