"""VOID (void_150 / void_500 / void_1500): RealSense D435i RGB-D with visual-inertial sparse points.

Layout (alexklwong/void-dataset; each density is a full copy):
    void_release/void_<N>/data/<sequence>/image/<timestamp>.png           RGB 640x480
    void_release/void_<N>/data/<sequence>/sparse_depth/<timestamp>.png    uint16, m x 256 (VIO points)
    void_release/void_<N>/data/<sequence>/validity_map/<timestamp>.png    uint16, 256 = point present
    void_release/void_<N>/data/<sequence>/ground_truth/<timestamp>.png    uint16, m x 256
    void_release/void_<N>/data/<sequence>/K.txt                           3x3 numpy text
    void_release/void_<N>/{train,test}_image.txt                          relative image paths
`PATH` is the `void_<N>` folder. "test" / "train" read the `*_image.txt` lists (lines may start with
`void_<N>/data/...` or `data/...`; both resolve); the sparse depth, validity map, GT and K of a frame
are its siblings in the same sequence (the release's other lists are parallel to the image list).
"all" reads every `data/*/image/*.png`.

Decoding: metres = value / 256, values <= 0 -> 0; the sparse input keeps only pixels the validity map
marks. K.txt is used as stored with integer pixel centres (+0.5 here). GT (active-stereo depth
aligned to RGB) is taken as planar z (unconfirmed; KBNet back-projects it with K). Valid GT range
[0.2, 5.0] m (KBNet's VOID scripts; stored as (0.2 - 1e-6, 5.0]).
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

VOID_SCALE = 256.0
_PREFIX = re.compile(r"^void_\d+/")


class VOID(ReaderDataset):
    kind = "void"
    layout = "void_<N>/data/<seq>/{image,sparse_depth,validity_map,ground_truth}/<ts>.png + data/<seq>/K.txt"
    splits = ("all", "test", "train")
    eval_split = "test"
    eval_patterns = ("holes", "range_20_80", "native")
    depth_range = (0.2 - 1e-6, 5.0)
    ships_native = True

    def _resolve(self, line: str):
        for cand in (self.root / line, self.root.parent / line, self.root / _PREFIX.sub("", line)):
            if cand.is_file():
                return cand
        return None

    def scan(self, split):
        if split == "all":
            images = sorted(self.root.glob("data/*/image/*.png"))
            if not images:
                raise DataError(f"{self.root / 'data'}: no <sequence>/image/<timestamp>.png files "
                                f"(expected {self.layout})")
        else:
            lst = need(self.root / f"{split}_image.txt", f"VOID {split} image list")
            lines = [ln.strip() for ln in lst.read_text().splitlines() if ln.strip()]
            images, bad = [], []
            for ln in lines:
                p = self._resolve(ln)
                (images if p is not None else bad).append(p if p is not None else ln)
            if bad:
                raise DataError(f"{self.root / _PREFIX.sub('', bad[0])}: missing ({len(bad)} of {len(lines)} "
                                f"images listed in {lst.name} not found)")
        def candidates():
            for img in images:
                seq = img.parent.parent
                yield Item(f"{self.root.name}/{seq.name}/{img.stem}", {
                    "image": img, "sparse": seq / "sparse_depth" / img.name, "gt": seq / "ground_truth" / img.name,
                    "K": seq / "K.txt", "validity": seq / "validity_map" / img.name})

        return complete_items(candidates(), "sparse_depth/, ground_truth/ or K.txt", self.layout,
                              optional=("validity",))

    def load(self, it: Item) -> Sample:
        f = it.files
        rgb = read_rgb8(f["image"])
        gt = read_png16(f["gt"], "VOID ground_truth (uint16, m x 256)").astype(np.float32) / VOID_SCALE
        sparse = read_png16(f["sparse"], "VOID sparse_depth (uint16, m x 256)").astype(np.float32) / VOID_SCALE
        maps = {"ground_truth": gt, "sparse_depth": sparse}
        if f["validity"].is_file():
            valid = read_png16(f["validity"], "VOID validity_map (uint16, 0 / 256)")
            maps["validity_map"] = valid
            check_shapes(f["image"], rgb, **maps)
            sparse = np.where(valid > 0, sparse, 0.0)
        check_shapes(f["image"], rgb, **maps)
        try:
            K = np.loadtxt(f["K"], dtype=np.float64).reshape(3, 3)
        except ValueError as e:
            raise DataError(f"{f['K']}: expected a 3x3 numpy text matrix: {e}") from None
        K[0, 2] += 0.5
        K[1, 2] += 0.5
        return Sample(key=it.key, rgb=rgb, depth=gt, K=K, raw={NATIVE: clean_depth(sparse)})
