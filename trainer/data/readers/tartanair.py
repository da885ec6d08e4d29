"""TartanAir (training): synthetic environments, left camera.

Layout (castacks/tartanair_tools):
    <ENV>/{Easy,Hard}/P000/image_left/000000_left.png           RGB PNG 640x480
    <ENV>/{Easy,Hard}/P000/depth_left/000000_left_depth.npy     depth, metres (float32 or float16)
`PATH` holds the environment folders (or is one environment / difficulty / trajectory folder).

Decoding: fixed intrinsics fx = fy = 320, cx = 320, cy = 240 (90 deg FOV at 640x480; the principal
point is the image centre, this project's convention already). Sky is a large finite value
(~10000 m), not inf: depth beyond 100 m becomes 0, as OMNI-DC's TartanAir loader does. Depth is taken
as planar z (unconfirmed: TartanAir's docs do not say; OMNI-DC does not convert it, unlike Hypersim's
distances).
"""

from __future__ import annotations

import numpy as np

from trainer.data.errors import DataError
from trainer.data.readers.base import Item, K_from, ReaderDataset, check_shapes, complete_items, read_npy, read_rgb8
from trainer.data.sample import Sample

K_TARTANAIR = K_from(320.0, 320.0, 320.0, 240.0)


class TartanAir(ReaderDataset):
    kind = "tartanair"
    layout = "<ENV>/{Easy,Hard}/PNNN/image_left/NNNNNN_left.png + depth_left/NNNNNN_left_depth.npy"
    splits = ("all",)
    eval_patterns = ("holes", "range_20_80", "random_500", "sfm_orb")
    depth_range = (0.0, 100.0)

    def scan(self, split):
        pattern = "image_left/*_left.png"
        images = sorted(self.root.glob(pattern)) or sorted(self.root.rglob(pattern))
        def candidates():
            for img in images:
                traj = img.parent.parent
                rel = traj.relative_to(self.root).as_posix() if traj != self.root else traj.name
                yield Item(f"tartanair/{rel}/{img.stem}",
                           {"image": img, "depth": traj / "depth_left" / f"{img.stem}_depth.npy"})

        return complete_items(candidates(), "depth_left/<n>_left_depth.npy", self.layout, optional=("image",),
                              noun="image")

    def load(self, it: Item) -> Sample:
        f = it.files
        rgb = read_rgb8(f["image"])
        depth = read_npy(f["depth"], "TartanAir depth (metres)")
        if depth.dtype.kind != "f":
            raise DataError(f"{f['depth']}: depth must be float16/float32 metres, got {depth.dtype}")
        depth = np.squeeze(depth)
        check_shapes(f["image"], rgb, depth=depth)
        return Sample(key=it.key, rgb=rgb, depth=depth.astype(np.float32), K=K_TARTANAIR.copy())
