"""iBims-1 (all 100 images), the official .mat release.

Layout:
    <PATH>/imagelist.txt                       one image name per line, e.g. corridor_01
    <PATH>/{ibims1_core_mat,gt_depth,.}/<name>.mat
Each .mat (MATLAB v5, `scipy.io.loadmat(path)["data"]`) is a struct with `rgb` (480x640x3 uint8),
`depth` (metres, 0 = missing), `calib` (3x3, stored transposed), `mask_invalid`, `mask_transp`
(both 1 = usable, despite their names), plus edges and plane masks this reader does not need.

Decoding (official evaluation script): valid = mask_invalid * mask_transp * (depth != 0). K: fx =
calib[0,0], fy = calib[1,1], cx = calib[2,0], cy = calib[2,1] in MATLAB's 1-based pixel coordinates
(pixel i's centre at i), so cx, cy lose 0.5 for this project's convention (centre of pixel c at
c + 0.5). Depth is planar z (the official planarity code back-projects it so). Valid range (0, 50] m:
the paper evaluates iBims "with GT up to 50 m". No sparse input ships: the paper uses 1,000 random
GT pixels.
"""

from __future__ import annotations

import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import Item, K_from, ReaderDataset, check_shapes, clean_depth, need
from trainer.data.sample import Sample

MAT_DIRS = ("ibims1_core_mat", "gt_depth", ".")


class IBims(ReaderDataset):
    kind = "ibims"
    layout = "imagelist.txt + {ibims1_core_mat,gt_depth}/<name>.mat (struct 'data': rgb, depth, calib, masks)"
    splits = ("all", "test")
    eval_patterns = ("holes", "range_20_80", "random(1000)")
    pattern_labels = {"random(1000)": "Sparse-Random (1000)"}
    depth_range = (0.0, 50.0)

    def _find(self, name: str):
        for d in MAT_DIRS:
            p = self.root / d / f"{name}.mat"
            if p.is_file():
                return p
        return None

    def scan(self, split):
        lst = self.root / "imagelist.txt"
        if lst.is_file():
            names = [ln.strip() for ln in lst.read_text().splitlines() if ln.strip()]
            missing = [n for n in names if self._find(n) is None]
            if missing:
                raise DataError(f"{self.root / MAT_DIRS[0] / (missing[0] + '.mat')}: missing ({len(missing)} of "
                                f"{len(names)} images in {lst} have no <name>.mat in {', '.join(MAT_DIRS)})")
            return [Item(f"ibims/{n}", {"mat": self._find(n)}) for n in names]
        for d in MAT_DIRS:
            mats = sorted((self.root / d).glob("*.mat"))
            if mats:
                return [Item(f"ibims/{p.stem}", {"mat": p}) for p in mats]
        raise DataError(f"{lst}: missing, and no <name>.mat files (expected {self.layout})")

    def load(self, it: Item) -> Sample:
        import scipy.io

        p = need(it.files["mat"], "iBims-1 .mat")
        try:
            data = scipy.io.loadmat(p)["data"]
        except (ValueError, OSError, NotImplementedError, KeyError) as e:
            raise DataError(f"{p}: not an iBims-1 .mat with a 'data' struct ({e})") from None

        def field(name):
            try:
                return np.asarray(data[name][0][0])
            except (ValueError, IndexError):
                raise DataError(f"{p}: struct 'data' has no field {name!r}") from None

        rgb = field("rgb")
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise DataError(f"{p}: rgb must be HxWx3, got {rgb.shape}")
        rgb = np.ascontiguousarray(rgb.astype(np.uint8))
        depth = clean_depth(field("depth"))
        usable = (field("mask_invalid") != 0) & (field("mask_transp") != 0)
        check_shapes(p, rgb, depth=depth, mask=usable)
        calib = field("calib").astype(np.float64)
        if calib.shape != (3, 3):
            raise DataError(f"{p}: calib must be 3x3, got {calib.shape}")
        K = K_from(calib[0, 0], calib[1, 1], calib[2, 0] - 0.5, calib[2, 1] - 0.5)
        return Sample(key=it.key, rgb=rgb, depth=np.where(usable, depth, 0.0).astype(np.float32), K=K)
