"""NYUv2 in the depth-completion HDF5 export (sparse-to-dense / NLSPN / OMNI-DC), the paper's 304x228 set.

Layout:
    nyudepthv2/val/official/00001.h5 ... 00654.h5        the official 654 test frames ("test")
    nyudepthv2/train/<scene>/<nnnnn>.h5                  training frames ("train")
Each file holds `rgb` uint8 (3, 480, 640) and `depth` float32 (480, 640) in metres. `PATH` is the
`nyudepthv2` folder (or any folder of such .h5 files, read as "all").

Processing (NLSPN / OMNI-DC `nyu.py`): resize 640x480 -> 320x240 bilinearly (RGB and depth; a
depth pixel whose 2x2 source holds a missing value stays missing), centre-crop 304x228. Intrinsics of
the Kinect colour camera (OMNI-DC): fx 518.8579, fy 519.4696, cx 325.5824, cy 253.7362 at 640x480,
taken as integer-centred (+0.5 here), then halved and shifted by the crop: (fx/2, fy/2, cx/2 - 8,
cy/2 - 6). Depth is planar z (pinhole use). Valid ground truth: (1e-4, 10] m (NLSPN / OMNI-DC).
No sparse input ships: the paper's NYU pattern is 500 random GT pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import Item, K_from, ReaderDataset, clean_depth, crop_sample, need
from trainer.data.sample import Sample

K_640 = K_from(518.8579, 519.4696, 325.5824 + 0.5, 253.7362 + 0.5)
CROP = (228, 304)


def _h5(path, key):
    import h5py

    try:
        with h5py.File(need(path, "NYUv2 HDF5 frame"), "r") as f:
            if key not in f:
                raise DataError(f"{path}: no {key!r} array (NYUv2 depth-completion .h5 files hold 'rgb' and 'depth')")
            return f[key][()]
    except OSError as e:
        raise DataError(f"{path}: not a readable HDF5 file: {e}") from None


class NYUv2(ReaderDataset):
    kind = "nyu"
    layout = "nyudepthv2/val/official/NNNNN.h5 (and train/<scene>/NNNNN.h5), keys rgb (3,480,640) + depth (480,640)"
    splits = ("all", "test", "train")
    eval_split = "test"
    eval_patterns = ("holes", "range_20_80", "random_500")
    depth_range = (1e-4, 10.0)

    def scan(self, split):
        test = sorted((self.root / "val" / "official").glob("*.h5"))
        train = sorted((self.root / "train").glob("*/*.h5"))
        flat = sorted(self.root.glob("*.h5"))
        if split == "test":
            if not test:
                raise DataError(f"{self.root / 'val' / 'official'}: no *.h5 files (expected {self.layout})")
            files = test
        elif split == "train":
            if not train:
                raise DataError(f"{self.root / 'train'}: no <scene>/*.h5 files (expected {self.layout})")
            files = train
        else:
            files = test + train + flat
        return [Item("nyu/" + p.relative_to(self.root).with_suffix("").as_posix(), {"h5": p}) for p in files]

    def load(self, it: Item) -> Sample:
        p = it.files["h5"]
        rgb = np.asarray(_h5(p, "rgb"))
        depth = np.asarray(_h5(p, "depth"))
        if rgb.shape != (3, 480, 640) or rgb.dtype != np.uint8:
            raise DataError(f"{p}: 'rgb' must be uint8 (3, 480, 640), got {rgb.dtype} {rgb.shape}")
        if depth.shape != (480, 640):
            raise DataError(f"{p}: 'depth' must be (480, 640), got {depth.shape}")
        rgb = np.ascontiguousarray(rgb.transpose(1, 2, 0))
        d = clean_depth(depth)
        valid = (d > 0).astype(np.float32)
        rgb2 = cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_LINEAR)
        d2 = cv2.resize(d, (320, 240), interpolation=cv2.INTER_LINEAR)
        v2 = cv2.resize(valid, (320, 240), interpolation=cv2.INTER_AREA)
        d2 = np.where(v2 >= 1.0 - 1e-6, d2, 0.0).astype(np.float32)
        K = K_640.copy()
        K[:2] *= 0.5
        return Sample(key=it.key, rgb=rgb2, depth=d2, K=K)

    def finish(self, s: Sample) -> Sample:
        h, w = CROP
        s = crop_sample(s, (s.height - h) // 2, (s.width - w) // 2, h, w)
        return super().finish(s)
