"""Shared machinery of the dataset readers: the dataset protocol, file decoding, crops and ranges.

Every reader is a `ReaderDataset`: a list of `Item`s found by scanning the published tree (no data is
read at construction), decoded one at a time by `load(item) -> Sample`, then post-processed by the
benchmark's own rules (`finish`: crop with K updated, valid depth range, 0 = invalid). The protocol
is the one the trainer already uses for shards and Hypersim (`__len__`, `__getitem__ -> Sample`,
`stream_order`, `name`, `unit_sizes`), so a reader can be a training source, an evaluation set or a
`trainer predict --input` source alike.

Splits: "all" (every frame of the tree), "test" (the benchmark's evaluation list where it has one),
"train" (its training list where it has one); "val" and a hash-split "train" hold out frames by
`trainer.data.shards.is_validation(key, val_fraction)`, as the Hypersim reader does without its CSV.

Depth in a `Sample` is planar z in metres, float32, 0 where the ground truth is missing or outside
the reader's valid range; never NaN, inf or negative. The benchmark's own sparse input, when it ships
one, is `Sample.raw["raw_native"]` (same rules). See docs/benchmarks.md for each reader's choices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from trainer.data.errors import DataError
from trainer.data.order import StreamOrder
from trainer.data.sample import Sample
from trainer.data.shards import is_validation

NATIVE = "raw_native"  # column of the benchmark's own sparse input


@dataclass(frozen=True)
class Item:
    """One frame: a stable key and the files (role -> path) plus any per-frame metadata."""

    key: str
    files: dict[str, Path]
    meta: dict = field(default_factory=dict)


class ReaderDataset:
    """Base of the per-dataset readers (see the module docstring).

    Class attributes a reader sets:
        kind: registry name ("kitti_dc", ...).
        layout: one line naming the file pattern it reads (used in the "no files" error).
        splits: the partitions `scan` understands natively ("all" always).
        eval_split: what `trainer eval` reads by default (the benchmark's evaluation set).
        eval_patterns: the paper's Table 1 patterns this benchmark supports, in table order.
        pattern_labels: table labels for this benchmark's patterns (e.g. "native" -> "Sparse-LiDAR 64L").
        depth_range: (min, max) metres of valid ground truth; pixels outside become 0.
    has_gt: whether the frames carry dense ground truth to score against (a capture reader sets it per
        tree; `trainer eval` asks it, and scores a tree without by `--holdout`).
    """

    kind = ""
    layout = ""
    splits: tuple[str, ...] = ("all",)
    eval_split = "all"
    eval_patterns: tuple[str, ...] = ("holes", "range_20_80", "random_500")
    pattern_labels: dict[str, str] = {}
    depth_range: tuple[float, float] = (0.0, float("inf"))
    ships_native = False
    has_gt = True

    def __init__(self, root: str | Path, split: str = "all", val_fraction: float = 0.0, name: str = ""):
        self.root = Path(root)
        self.name = name or self.kind
        self.split = split
        if not self.root.exists():
            raise DataError(f"{self.root}: {self.kind} data not found (expected {self.layout})")
        if split in ("train", "val"):
            base = "train" if "train" in self.splits else "all"
            items = [it for it in self.scan(base) if is_validation(it.key, val_fraction) == (split == "val")]
        elif split in self.splits:
            items = self.scan(split)
        else:
            raise DataError(f"{self.root}: {self.kind} has no {split!r} split (has: "
                            f"{', '.join(sorted(set(self.splits) | {'train', 'val'}))})")
        if not items and split != "val":
            raise DataError(f"{self.root}: no {self.kind} frames found (expected {self.layout})")
        self.items = items
        self.unit_sizes = np.ones(len(items), np.int64)
        self.available_raw: set[str] = {NATIVE} if self.ships_native else set()

    # -- protocol ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> Sample:
        it = self.items[i]
        s = self.load(it)
        s.source = self.name
        return self.finish(s)

    def stream_order(self, seed: int, buffer: int, rank: int = 0, world: int = 1, shuffle: bool = True) -> StreamOrder:
        return StreamOrder(self.unit_sizes, seed, buffer, rank, world, shuffle)

    def default_patterns(self) -> list[str]:
        return [p for p in self.eval_patterns if p != "native" or NATIVE in self.available_raw]

    # -- what a reader implements -----------------------------------------------------------------
    def scan(self, split: str) -> list[Item]:
        raise NotImplementedError

    def load(self, item: Item) -> Sample:
        raise NotImplementedError

    def finish(self, s: Sample) -> Sample:
        """The benchmark's valid range on GT and native input (override to crop first)."""
        s.depth = valid_range(s.depth, *self.depth_range)
        return s


# -- decoding helpers ---------------------------------------------------------------------------------
def complete_items(candidates, what_lacks: str, layout: str, optional: tuple[str, ...] = (),
                   noun: str = "frame") -> list[Item]:
    """The candidate `Item`s whose files all exist (the roles named in `optional` may be absent); any
    frame lacking one is a `DataError` naming the first missing file and how many `noun`s lack theirs
    (`what_lacks` says which files those are)."""
    items, missing = [], []
    for it in candidates:
        gone = [f for k, f in it.files.items() if k not in optional and not f.is_file()]
        if gone:
            missing.append(gone[0])
            continue
        items.append(it)
    if missing:
        raise DataError(f"{missing[0]}: missing ({len(missing)} {noun}(s) lack {what_lacks}; expected {layout})")
    return items


def need(path: Path, what: str) -> Path:
    """`path` or one clear error naming the missing file and what it should hold."""
    if not path.is_file():
        raise DataError(f"{path}: missing {what}")
    return path


def read_rgb8(path: Path) -> np.ndarray:
    """8-bit colour image (PNG / JPEG) -> (H, W, 3) uint8 RGB."""
    img = cv2.imread(str(need(path, "RGB image")), cv2.IMREAD_COLOR_RGB)
    if img is None:
        raise DataError(f"{path}: not a readable image")
    return img


def read_png16(path: Path, what: str) -> np.ndarray:
    """Single-channel 16-bit PNG as stored (uint16). 8-bit files are refused: every benchmark's depth
    PNG is 16-bit, and an 8-bit one is a conversion mistake that would silently divide wrong."""
    a = cv2.imread(str(need(path, what)), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise DataError(f"{path}: not a readable PNG ({what})")
    if a.ndim != 2 or a.dtype != np.uint16:
        raise DataError(f"{path}: {what} must be a single-channel 16-bit PNG, got {a.dtype} {a.shape}")
    return a


def read_npy(path: Path, what: str) -> np.ndarray:
    try:
        return np.load(need(path, what), allow_pickle=False)
    except (ValueError, OSError) as e:
        raise DataError(f"{path}: not a readable .npy array ({what}): {e}") from None


def clean_depth(d: np.ndarray) -> np.ndarray:
    """float32 copy with NaN / inf / negative values set to 0 (the 'no measurement' code)."""
    d = np.asarray(d, np.float32)
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


def valid_range(d: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Depth with pixels outside (lo, hi] set to 0 (lo exclusive: 0 is the invalid code)."""
    d = clean_depth(d)
    return np.where((d > lo) & (d <= hi), d, 0.0).astype(np.float32)


def crop_sample(s: Sample, top: int, left: int, h: int, w: int) -> Sample:
    """Crop every map of `s` to rows [top, top+h), cols [left, left+w); K's principal point moves by
    (-left, -top) (the crop keeps the pixel grid, so focal lengths are unchanged)."""
    if top < 0 or left < 0 or top + h > s.height or left + w > s.width:
        raise DataError(f"{s.key}: crop {h}x{w} at ({top}, {left}) outside the {s.height}x{s.width} image")
    sl = (slice(top, top + h), slice(left, left + w))
    K = np.array(s.K, np.float64, copy=True)
    K[0, 2] -= left
    K[1, 2] -= top
    return Sample(
        key=s.key, rgb=np.ascontiguousarray(s.rgb[sl]), depth=np.ascontiguousarray(s.depth[sl]), K=K,
        instance=None if s.instance is None else np.ascontiguousarray(s.instance[sl]),
        semantic=None if s.semantic is None else np.ascontiguousarray(s.semantic[sl]),
        raw={k: np.ascontiguousarray(v[sl]) for k, v in s.raw.items()}, source=s.source,
    )


def check_shapes(where: Path | str, rgb: np.ndarray, **maps: np.ndarray) -> None:
    """Every map must have the RGB image's H x W."""
    for name, a in maps.items():
        if a.shape[:2] != rgb.shape[:2]:
            raise DataError(f"{where}: {name} is {a.shape[1]}x{a.shape[0]} but the RGB image is "
                            f"{rgb.shape[1]}x{rgb.shape[0]}")


def distance_to_planar(dist: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Euclidean distance to the optical centre -> planar z: z = dist / ||K^-1 [u, v, 1]|| at each pixel
    centre (the ray has unit z, so its norm is the distance per metre of depth)."""
    from scenes.frame import pixel_rays

    h, w = dist.shape
    norm = np.linalg.norm(pixel_rays(np.asarray(K, np.float64), w, h), axis=-1)
    return (clean_depth(dist) / norm).astype(np.float32)


def K_from(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
