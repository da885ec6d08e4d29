"""Virtual KITTI 2 (training): synthetic driving scenes, both stereo cameras.

Layout (the three release archives unpacked side by side under `PATH`):
    vkitti_2.0.3_rgb/Scene01/clone/frames/rgb/Camera_0/rgb_00000.jpg          RGB JPEG 1242x375
    vkitti_2.0.3_depth/Scene01/clone/frames/depth/Camera_0/depth_00000.png    uint16, centimetres
    vkitti_2.0.3_textgt/Scene01/clone/intrinsic.txt                           per frame and camera
Scenes 01/02/06/18/20, variations (clone, fog, morning, overcast, rain, sunset, 15/30-deg-left/right),
Camera_0 (left) and Camera_1 (right). A tree unpacked into one folder (no `vkitti_2.0.3_*` level) works too.

Decoding: depth = value / 100 m (read with IMREAD_ANYDEPTH); 65535 (655.35 m) is the sky / far
saturation and becomes 0, as does everything beyond 80 m (Depth Anything v2's metric VKITTI2 loader
masks > 80 m; Marigold 1e-5..80 m). Depth is taken as planar z (unconfirmed). intrinsic.txt lines
`frame cameraID fx fy cx cy` (header first); cx 620.5 at W 1242 shows integer pixel centres, so
cx, cy gain +0.5 here.
"""

from __future__ import annotations

import re

import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import (
    Item,
    K_from,
    ReaderDataset,
    check_shapes,
    complete_items,
    need,
    read_png16,
    read_rgb8,
)
from trainer.data.sample import Sample

_RGB_RE = re.compile(r"^rgb_(\d{5})\.jpg$")
SATURATED = 65535


def read_intrinsics(path) -> dict[tuple[int, int], tuple[float, float, float, float]]:
    out = {}
    lines = need(path, "VKITTI2 intrinsic.txt").read_text().splitlines()
    for ln in lines[1:]:
        t = ln.split()
        if not t:
            continue
        try:
            out[(int(t[0]), int(t[1]))] = tuple(float(v) for v in t[2:6])
        except (ValueError, IndexError):
            raise DataError(f"{path}: bad line {ln!r} (expected 'frame cameraID fx fy cx cy')") from None
    return out


class VKITTI2(ReaderDataset):
    kind = "vkitti2"
    layout = ("vkitti_2.0.3_rgb/SceneNN/<variation>/frames/rgb/Camera_<c>/rgb_NNNNN.jpg + "
              "vkitti_2.0.3_depth/.../frames/depth/Camera_<c>/depth_NNNNN.png + "
              "vkitti_2.0.3_textgt/SceneNN/<variation>/intrinsic.txt")
    splits = ("all",)
    eval_patterns = ("holes", "range_20_80", "random_500", "sfm_orb")
    depth_range = (1e-5, 80.0)

    def __init__(self, *a, **kw):
        self._K: dict = {}
        super().__init__(*a, **kw)

    def _part(self, name: str):
        p = self.root / f"vkitti_2.0.3_{name}"
        return p if p.is_dir() else self.root

    def scan(self, split):
        rgb_root, depth_root, gt_root = self._part("rgb"), self._part("depth"), self._part("textgt")
        candidates = []
        for img in sorted(rgb_root.glob("Scene*/*/frames/rgb/Camera_*/rgb_*.jpg")):
            m = _RGB_RE.match(img.name)
            if not m:
                continue
            cam_dir = img.parent
            var_dir = cam_dir.parents[2]
            scene, var, cam = var_dir.parent.name, var_dir.name, cam_dir.name
            depth = depth_root / scene / var / "frames" / "depth" / cam / f"depth_{m[1]}.png"
            candidates.append(Item(f"vkitti2/{scene}/{var}/{cam}/{m[1]}",
                                   {"image": img, "depth": depth, "K": gt_root / scene / var / "intrinsic.txt"},
                                   {"frame": int(m[1]), "camera": int(cam.split("_")[-1])}))
        if not candidates:
            raise DataError(f"{rgb_root}: no SceneNN/<variation>/frames/rgb/Camera_<c>/rgb_NNNNN.jpg files "
                            f"(expected {self.layout})")
        return complete_items(candidates, "their depth PNG or intrinsic.txt", self.layout, optional=("image",))

    def load(self, it: Item) -> Sample:
        f = it.files
        rgb = read_rgb8(f["image"])
        cm = read_png16(f["depth"], "VKITTI2 depth (uint16, centimetres)")
        check_shapes(f["image"], rgb, depth=cm)
        depth = np.where(cm == SATURATED, 0.0, cm.astype(np.float32) / 100.0).astype(np.float32)
        key = str(f["K"])
        if key not in self._K:
            self._K[key] = read_intrinsics(f["K"])
        k = self._K[key].get((it.meta["frame"], it.meta["camera"]))
        if k is None:
            raise DataError(f"{f['K']}: no line for frame {it.meta['frame']} camera {it.meta['camera']}")
        fx, fy, cx, cy = k
        return Sample(key=it.key, rgb=rgb, depth=depth, K=K_from(fx, fy, cx + 0.5, cy + 0.5))
