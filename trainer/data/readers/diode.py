"""DIODE validation set (325 indoor + 446 outdoor), processed to 640x480 as OMNI-DC evaluates it.

Layout (official `val.tar.gz`; Marigold's `diode_val.tar` drops the `val/` level):
    val/indoors/scene_00021/scan_00189/00021_00189_indoors_200_010.png              RGB 1024x768
    val/indoors/scene_00021/scan_00189/00021_00189_indoors_200_010_depth.npy        float32 m, (768, 1024[, 1])
    val/indoors/scene_00021/scan_00189/00021_00189_indoors_200_010_depth_mask.npy   1 = valid return
    val/outdoor/scene_00022/...                                                     (note: "outdoor")
`PATH` may be any level: the folder holding `val/`, `val/`, or `val/indoors` for one half.

Processing (OMNI-DC `diode_base.py`): depth is zeroed where the mask is 0 and below 0.1 m; a pixel is
dropped when a valid 3x3 neighbour differs from it by more than 5 % (indoor) / 15 % (outdoor) of its
depth (scanner mixed pixels at edges); then centre-crop 1000x750 and resize to 640x480 (RGB area
averaging, depth nearest by pixel centre). K (DIODE devkit, constant): fx 886.81, fy 927.06, cx 512,
cy 384 (the image centre, i.e. already this project's convention), shifted by the crop (12, 9) and
scaled by 0.64. Depth is taken as planar z (unconfirmed: the devkit does not say; every loader uses
it so). Valid range (0.1, 350] m: OMNI-DC's floor, Marigold's declared cap. No sparse input ships:
the paper uses 0.1 % random GT pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import (
    Item,
    K_from,
    ReaderDataset,
    check_shapes,
    clean_depth,
    complete_items,
    read_npy,
    read_rgb8,
)
from trainer.data.sample import Sample

K_FULL = K_from(886.81, 927.06, 512.0, 384.0)
CROP_WH = (1000, 750)
OUT_WH = (640, 480)
EDGE_TOL = {"indoors": 0.05, "outdoor": 0.15}


def edge_filter(d: np.ndarray, tol: float) -> np.ndarray:
    """Zero pixels whose valid 3x3 neighbours differ from them by more than tol * depth."""
    valid = d > 0
    k = np.ones((3, 3), np.uint8)
    dmax = cv2.dilate(d, k)
    dmin = cv2.erode(np.where(valid, d, np.float32(np.inf)).astype(np.float32), k)
    bad = (dmax - d > tol * d) | (d - dmin > tol * d)
    return np.where(valid & ~bad, d, 0.0).astype(np.float32)


class DIODE(ReaderDataset):
    kind = "diode"
    layout = "val/{indoors,outdoor}/scene_*/scan_*/<name>.png + <name>_depth.npy + <name>_depth_mask.npy"
    splits = ("all", "test")
    eval_patterns = ("holes", "range_20_80", "random(0.1%)")
    pattern_labels = {"random(0.1%)": "Sparse-Random (0.1 %)"}
    depth_range = (0.1, 350.0)

    def scan(self, split):
        def candidates():
            for img in sorted(self.root.rglob("scan_*/*.png")):
                domain = "indoors" if "_indoors_" in img.name else "outdoor" if "_outdoor_" in img.name else None
                if domain is not None:
                    yield Item(f"diode/{domain}/{img.stem}",
                               {"image": img, "depth": img.with_name(img.stem + "_depth.npy"),
                                "mask": img.with_name(img.stem + "_depth_mask.npy")}, {"domain": domain})

        return complete_items(candidates(), "<name>_depth.npy or <name>_depth_mask.npy", self.layout,
                              noun="image")

    def load(self, it: Item) -> Sample:
        f = it.files
        rgb = read_rgb8(f["image"])
        depth = np.squeeze(read_npy(f["depth"], "DIODE depth (float32 m)"))
        mask = np.squeeze(read_npy(f["mask"], "DIODE depth mask"))
        check_shapes(f["image"], rgb, depth=depth, depth_mask=mask)
        d = clean_depth(depth)
        d = np.where((mask > 0) & (d >= 0.1), d, 0.0).astype(np.float32)
        d = edge_filter(d, EDGE_TOL[it.meta["domain"]])
        h, w = d.shape
        cw, ch = CROP_WH
        top, left = (h - ch) // 2, (w - cw) // 2
        if top < 0 or left < 0:
            raise DataError(f"{f['image']}: image is {w}x{h}, smaller than the {cw}x{ch} evaluation crop")
        sl = (slice(top, top + ch), slice(left, left + cw))
        rgb = cv2.resize(np.ascontiguousarray(rgb[sl]), OUT_WH, interpolation=cv2.INTER_AREA)
        d = cv2.resize(np.ascontiguousarray(d[sl]), OUT_WH, interpolation=cv2.INTER_NEAREST_EXACT)
        s = OUT_WH[0] / cw
        K = K_FULL.copy()
        K[0, 2] -= left
        K[1, 2] -= top
        K[:2] *= s
        return Sample(key=it.key, rgb=rgb, depth=d, K=K)
