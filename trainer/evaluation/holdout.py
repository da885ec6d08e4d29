"""Scoring captures that have no ground truth: hide part of the sensor's own depth, complete from the
rest, and score on what was hidden (`trainer eval --holdout FRACTION`).

Protocol, per frame: the image is tiled into square blocks of `block_size(W)` pixels (4 % of the
image width, 26 px at 640 wide, at least 8: the size of a small package's ToF hole or a dropout
cluster, so a hidden block is a hole to fill, not isolated pixels a median filter would fill), on a
grid shifted by a random offset. Blocks holding raw returns are taken in a seeded random order until
they hold at least `fraction` of the frame's valid raw pixels. Those pixels become the ground truth
and are removed from the input; every metric is computed on them alone.

Two limits, stated with every table: only the `native` input (the sensor's own depth) makes sense,
since the other patterns are drawn from the ground truth; and pixels the sensor never returned (black
packages under a ToF, beyond its range) are never scored, so the figures say how well the model
interpolates the sensor, not how it fills what the sensor misses.
"""

from __future__ import annotations

import numpy as np

from trainer.data.readers.base import NATIVE
from trainer.data.sample import Sample, key_hash

HOLDOUT_SALT = 0x484F  # "HO": apart from the raw-input and augmentation generators
BLOCK_FRACTION = 0.04
MIN_BLOCK = 8
PROTOCOL = ("holdout: {pct:g} % of each frame's raw returns hidden in {block} px blocks (seed {seed}) and scored; "
            "only the native input applies (other patterns need ground truth), and pixels the sensor never "
            "returned are never scored")


def block_size(width: int) -> int:
    return max(MIN_BLOCK, int(round(BLOCK_FRACTION * width)))


def hidden_mask(valid: np.ndarray, fraction: float, rng: np.random.Generator, block: int) -> np.ndarray:
    """(H, W) bool: the valid pixels of whole `block`-sized tiles, in a random order, until at least
    `fraction` of the valid pixels are covered (module docstring)."""
    h, w = valid.shape
    oy, ox = (int(v) for v in rng.integers(0, block, size=2))
    rows = (np.arange(h) + oy) // block
    cols = (np.arange(w) + ox) // block
    ncol = int(cols[-1]) + 1
    tile = rows[:, None] * ncol + cols[None, :]
    counts = np.bincount(tile[valid], minlength=int(tile.max()) + 1)
    candidates = np.flatnonzero(counts)
    order = rng.permutation(candidates)
    need = fraction * counts.sum()
    k = int(np.searchsorted(np.cumsum(counts[order]), need) + 1) if need > 0 else 0
    chosen = np.zeros(counts.size, bool)
    chosen[order[:k]] = True
    return chosen[tile] & valid


class HoldoutDataset:
    """A dataset reader's frames with part of their native raw depth moved into the ground truth.

    Forwards the reader's name, split, kind and labels; each `Sample` has depth = the hidden raw
    returns (0 elsewhere) and raw["raw_native"] = the rest."""

    def __init__(self, ds, fraction: float, seed: int = 0):
        if not 0 < fraction < 1:
            raise ValueError(f"--holdout must be a fraction in (0, 1), got {fraction:g}")
        self.ds, self.fraction, self.seed = ds, float(fraction), int(seed)
        self.name = getattr(ds, "name", "")
        self.split = getattr(ds, "split", None)
        self.kind = getattr(ds, "kind", "")
        self.pattern_labels = dict(getattr(ds, "pattern_labels", {}) or {})
        self.available_raw = {NATIVE}
        self.has_gt = True

    def __len__(self) -> int:
        return len(self.ds)

    def protocol(self, width: int) -> str:
        return PROTOCOL.format(pct=100 * self.fraction, block=block_size(width), seed=self.seed)

    def __getitem__(self, i: int) -> Sample:
        s = self.ds[i]
        raw = s.raw[NATIVE]
        rng = np.random.default_rng([self.seed, key_hash(s.key), HOLDOUT_SALT])
        hide = hidden_mask(raw > 0, self.fraction, rng, block_size(s.width))
        return Sample(key=s.key, rgb=s.rgb, depth=np.where(hide, raw, 0).astype(np.float32), K=s.K,
                      raw={NATIVE: np.where(hide, 0, raw).astype(np.float32)}, source=s.source)
