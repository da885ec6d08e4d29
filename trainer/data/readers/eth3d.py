"""ETH3D high-res multi-view DSLR images as Marigold / OMNI-DC pack them, processed to 640x480.

Layout:
    eth3d/rgb/<scene>/images/dslr_images/DSC_0219.JPG                                 6048x4032 JPEG
    eth3d/depth/<scene>_dslr_depth/<scene>/ground_truth_depth/dslr_images/DSC_0219.JPG  raw float32 (not a JPEG)
    eth3d/sparse_depth/<scene>/DSC_0219.npy                                            OMNI-DC SfM points, optional
    eth3d/rgb/<scene>/dslr_calibration_jpg/{cameras,images}.txt                        COLMAP text, optional
`PATH` is the `eth3d` folder. "all" reads the 13 scenes (454 images); "test" leaves out office and
courtyard, OMNI-DC's validation scenes, giving the paper's 390 images on 11 scenes.

Decoding: GT depth is headerless little-endian float32, row-major H x W of the (distorted) RGB image,
`inf` = no ground truth; planar z. Processing (OMNI-DC `eth3d_base.py`): centre-crop 5120x3840 (offset
(464, 96) at 6048x4032), RGB resized by 1/8 (area averaging), GT = mean of the valid pixels of each
8x8 block. K: the image's COLMAP camera (fx fy cx cy, first four THIN_PRISM_FISHEYE parameters, COLMAP's
pixel centres at +0.5 like this project) mapped by u' = u/8 - 58, v' = v/8 - 12; without calibration
files OMNI-DC's approximation [[425, 0, 320], [0, 425, 240]]. The lens distortion is ignored, as OMNI-DC
does. Native input: the sparse SfM depth of `sparse_depth/` (the paper's Sparse-SfM); without that
folder the image-space `sfm_orb` pattern stands in. Valid range (1e-5, inf).
"""

from __future__ import annotations

import cv2
import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import (
    NATIVE,
    Item,
    K_from,
    ReaderDataset,
    clean_depth,
    complete_items,
    need,
    read_npy,
    read_rgb8,
)
from trainer.data.sample import Sample

VAL_SCENES = ("office", "courtyard")
CROP_WH = (5120, 3840)
DOWN = 8
K_APPROX = K_from(425.0, 425.0, 320.0, 240.0)


def read_colmap_cameras(calib_dir) -> dict[str, tuple[float, float, float, float]]:
    """image name (e.g. 'DSC_0219.JPG') -> (fx, fy, cx, cy) from COLMAP text cameras.txt + images.txt."""
    cams, out = {}, {}
    cam_file, img_file = calib_dir / "cameras.txt", calib_dir / "images.txt"
    for line in need(cam_file, "COLMAP cameras.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            t = line.split()
            try:
                cams[t[0]] = tuple(float(v) for v in t[4:8])
            except (ValueError, IndexError):
                raise DataError(f"{cam_file}: bad camera line {line!r}") from None
    lines = [ln for ln in need(img_file, "COLMAP images.txt").read_text().splitlines() if not ln.startswith("#")]
    for line in lines[::2]:  # each image takes two lines: pose + camera + name, then its 2D points
        t = line.split()
        if len(t) >= 10 and t[8] in cams:
            out[t[9].split("/")[-1]] = cams[t[8]]
    return out


class ETH3D(ReaderDataset):
    kind = "eth3d"
    layout = ("eth3d/rgb/<scene>/images/dslr_images/DSC_NNNN.JPG + "
              "eth3d/depth/<scene>_dslr_depth/<scene>/ground_truth_depth/dslr_images/DSC_NNNN.JPG")
    splits = ("all", "test")
    eval_split = "test"
    eval_patterns = ("holes", "range_20_80", "native")
    pattern_labels = {"native": "Sparse-SfM (COLMAP points)"}
    depth_range = (1e-5, float("inf"))

    def __init__(self, *a, **kw):
        self._calib: dict[str, dict] = {}
        super().__init__(*a, **kw)
        self.ships_native = (self.root / "sparse_depth").is_dir()
        self.available_raw = {NATIVE} if self.ships_native else set()

    def default_patterns(self) -> list[str]:
        return [p if p != "native" or self.ships_native else "sfm_orb" for p in self.eval_patterns]

    def scan(self, split):
        rgb_root = self.root / "rgb"
        images = sorted(rgb_root.glob("*/images/dslr_images/*.JPG"))
        if not images:
            raise DataError(f"{rgb_root}: no <scene>/images/dslr_images/*.JPG files (expected {self.layout})")
        def candidates():
            for img in images:
                scene = img.parents[2].name
                if split == "test" and scene in VAL_SCENES:
                    continue
                gt = (self.root / "depth" / f"{scene}_dslr_depth" / scene / "ground_truth_depth" / "dslr_images"
                      / img.name)
                yield Item(f"eth3d/{scene}/{img.stem}",
                           {"image": img, "gt": gt, "sparse": self.root / "sparse_depth" / scene / f"{img.stem}.npy",
                            "calib": rgb_root / scene / "dslr_calibration_jpg"}, {"scene": scene})

        return complete_items(candidates(), "their ground_truth_depth file", self.layout,
                              optional=("image", "sparse", "calib"), noun="image")

    def _K(self, it: Item) -> np.ndarray:
        calib = it.files["calib"]
        if not (calib / "cameras.txt").is_file():
            return K_APPROX.copy()
        scene = it.meta["scene"]
        if scene not in self._calib:
            self._calib[scene] = read_colmap_cameras(calib)
        cam = self._calib[scene].get(it.files["image"].name)
        if cam is None:
            raise DataError(f"{calib / 'images.txt'}: no camera for {it.files['image'].name}")
        fx, fy, cx, cy = cam
        return K_from(fx / DOWN, fy / DOWN, cx / DOWN, cy / DOWN)

    def load(self, it: Item) -> Sample:
        f = it.files
        rgb = read_rgb8(f["image"])
        h, w = rgb.shape[:2]
        raw = np.fromfile(need(f["gt"], "ETH3D ground-truth depth (raw float32)"), dtype="<f4")
        if raw.size != h * w:
            raise DataError(f"{f['gt']}: {raw.size} float32 values, expected {h}x{w} for {f['image'].name}")
        cw, ch = CROP_WH
        top, left = (h - ch) // 2, (w - cw) // 2
        if top < 0 or left < 0:
            raise DataError(f"{f['image']}: image is {w}x{h}, smaller than the {cw}x{ch} evaluation crop")
        sl = (slice(top, top + ch), slice(left, left + cw))
        d = clean_depth(raw.reshape(h, w)[sl])
        oh, ow = ch // DOWN, cw // DOWN
        blocks = d.reshape(oh, DOWN, ow, DOWN)
        n = (blocks > 0).sum(axis=(1, 3))
        depth = np.where(n > 0, blocks.sum(axis=(1, 3), dtype=np.float64) / np.maximum(n, 1), 0.0).astype(np.float32)
        rgb = cv2.resize(np.ascontiguousarray(rgb[sl]), (ow, oh), interpolation=cv2.INTER_AREA)
        K = self._K(it)
        if f["calib"].joinpath("cameras.txt").is_file():
            K[0, 2] -= left / DOWN
            K[1, 2] -= top / DOWN
        raws = {}
        if self.ships_native:
            sp = np.squeeze(read_npy(f["sparse"], "ETH3D sparse SfM depth (480x640)"))
            if sp.shape != depth.shape:
                raise DataError(f"{f['sparse']}: sparse depth is {sp.shape}, expected {depth.shape}")
            raws[NATIVE] = clean_depth(sp)
        return Sample(key=it.key, rgb=rgb, depth=depth, K=K, raw=raws)
