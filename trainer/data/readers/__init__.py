"""Dataset readers behind one registry, addressed as `KIND:PATH` (`trainer eval --data`, `data.sources`).

    kitti_dc   KITTI depth completion, val_selection_cropped (GT + velodyne_raw + intrinsics)
    nyu        NYUv2, the depth-completion HDF5 export (nyudepthv2/{val/official,train/<scene>}/NNNNN.h5)
    ibims      iBims-1, one .mat per image + imagelist.txt
    void       VOID 150 / 500 / 1500 (image, sparse_depth, validity_map, ground_truth, K.txt)
    diode      DIODE val (indoors + outdoor: .png, _depth.npy, _depth_mask.npy)
    eth3d      ETH3D as Marigold / OMNI-DC pack it (DSLR JPEG + raw float32 depth + optional SfM .npy)
    vkitti2    Virtual KITTI 2 (training): rgb JPEG, depth PNG in cm, textgt intrinsic.txt
    tartanair  TartanAir (training): image_left PNG, depth_left .npy
    folder     a user's own captures (trainer/data/readers/folder.py)
    rosbag     a robot's recording: rosbag2 (SQLite3 / MCAP) or ROS 1 .bag, options in the address
               (`rosbag:PATH?rgb=TOPIC&depth=TOPIC&gt=TOPIC&tol_ms=20&raw_to_rgb=FILE`; docs/rosbag.md)
    hypersim   a Hypersim-layout tree (trainer/data/hypersim.py)
    shards     datagen Parquet shards (trainer/data/shards.py)

Layouts, decoding, crops and ranges of each are in docs/benchmarks.md and the reader's docstring.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from trainer.data.errors import DataError

# kind -> "module:Class" of a ReaderDataset (imported on use: a reader's optional dependency, e.g.
# scipy for iBims' .mat files, is only needed when that reader runs)
READERS: dict[str, str] = {
    "kitti_dc": "trainer.data.readers.kitti_dc:KittiDC",
    "nyu": "trainer.data.readers.nyu:NYUv2",
    "ibims": "trainer.data.readers.ibims:IBims",
    "void": "trainer.data.readers.void:VOID",
    "diode": "trainer.data.readers.diode:DIODE",
    "eth3d": "trainer.data.readers.eth3d:ETH3D",
    "vkitti2": "trainer.data.readers.vkitti2:VKITTI2",
    "tartanair": "trainer.data.readers.tartanair:TartanAir",
    "folder": "trainer.data.readers.folder:CaptureFolder",
    "rosbag": "trainer.data.readers.rosbag:RosBag",
}
BUILTIN = ("shards", "hypersim")  # the two sources that predate the registry (opened by trainer.data.build)
KINDS = tuple(READERS) + BUILTIN


def split_source(spec: str) -> tuple[str | None, str]:
    """'KIND:PATH' -> (KIND, PATH) when KIND is registered; anything else -> (None, spec) (a bare path,
    whose kind the caller detects: shards or a Hypersim tree)."""
    kind, sep, path = str(spec).partition(":")
    if sep and kind in KINDS:
        if not path:
            raise DataError(f"{spec!r}: no path after '{kind}:'")
        return kind, path
    return None, str(spec)


def address_path(path: str) -> str:
    """The file-system path of a reader address: the part before a `?options` query (rosbag:)."""
    return str(path).partition("?")[0]


def reader_class(kind: str):
    try:
        mod, cls = READERS[kind].split(":")
    except KeyError:
        raise DataError(f"unknown data kind {kind!r}; valid: {', '.join(KINDS)}") from None
    return getattr(importlib.import_module(mod), cls)


def open_reader(kind: str, path: str | Path, split: str | None = None, val_fraction: float = 0.0, name: str = ""):
    """The `ReaderDataset` of `kind` over `path`; split None = the benchmark's own evaluation set."""
    cls = reader_class(kind)
    return cls(path, split=split or cls.eval_split, val_fraction=val_fraction, name=name)
