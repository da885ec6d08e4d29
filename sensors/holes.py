"""Hole masks on dense depth (the paper's "Hole" pattern; RDF-GAN `pseudo_hole.py` family,
docs/depth_models.md §5). Each mask models one real failure of indoor RGB-D sensors:

- highlight: specular highlights saturate active sensors. Luminance E = 0.2989 R + 0.5870 G +
  0.1140 B (RGB 0-255); masked where G > (G/E) T1, B > (B/E) T1 and E > T1, T1 = 210 (RDF-GAN
  `SegmentationHighLight`), i.e. bright pixels with non-zero green and blue.
- black: strongly absorbing surfaces return nothing; masked where all three channels lie in
  [0, black_max], black_max = 5 (RDF-GAN `MaskBlacks`). On synthetic renders dark objects are
  rarely this dark in RGB; the ToF model produces absorption holes physically from NIR reflectance.
- spatter: irregular blobs (dust, speckle dropout): uniform noise blurred by a Gaussian of sigma
  `spatter_granularity` px, masked above its (1 - spatter_fraction) quantile (RDF-GAN `Spatter`,
  granularity 8, 5 %). The blurred field is band-limited, so it is drawn on a grid granularity/2
  times coarser and upsampled (`spatter_field`); the quantile is taken at full resolution.
- blocks: `blocks_count` non-overlapping axis-aligned rectangles with sides uniform in
  [block_min_frac, block_max_frac] of the image side (RDF-GAN `RandomPseudoHole`, which ships no
  size defaults; ours are documented here).
- semantic: whole objects vanish (glass, mirrors, black plastics): all pixels of the listed
  `semantic_classes` present, plus `semantic_random` random labels present (classes or instances,
  `semantic_by`) whose area is at most `semantic_max_area` of the image, so the floor or a wall is
  not erased (RDF-GAN `DeterministicPseudoHole`, 2 random classes).

Composition (RDF-GAN NYUv2: each of highlight / spatter / black with p = 0.5, OR-ed): every mask is
drawn independently with its probability p_*; when none is drawn and `min_masks` is 1, one of the
masks with p > 0 is forced (uniformly), so the pattern always has holes if any mask can fire.
Extras: "mask" bool (H, W) the union of holes applied; "kinds" bool (5,) which masks were applied
in the order highlight, black, spatter, blocks, semantic.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sensors.base import ModelSpec, RawDepth, finalize_depth, input_depth
from sensors.params import require

KINDS = ("highlight", "black", "spatter", "blocks", "semantic")


@dataclass(frozen=True)
class HoleParams:
    """Probabilities p_* in [0, 1]; thresholds on 0-255 RGB; sizes as documented above."""

    p_highlight: float = 0.5
    highlight_threshold: float = 210.0
    p_black: float = 0.5
    black_max: int = 5
    p_spatter: float = 0.5
    spatter_granularity: float = 8.0
    spatter_fraction: float = 0.05
    p_blocks: float = 0.5
    blocks_count: int = 3
    block_min_frac: float = 0.05
    block_max_frac: float = 0.2
    p_semantic: float = 0.5
    semantic_by: str = "instance"
    semantic_classes: tuple[int, ...] = ()
    semantic_random: int = 2
    semantic_max_area: float = 0.25
    min_masks: int = 1

    def __post_init__(self):
        for k in KINDS:
            v = getattr(self, f"p_{k}")
            require(0 <= v <= 1, f"p_{k}", f"must be a probability in [0, 1], got {v}")
        require(0 < self.highlight_threshold <= 255, "highlight_threshold", "must be in (0, 255]")
        require(0 <= self.black_max <= 255, "black_max", "must be in [0, 255]")
        require(self.spatter_granularity > 0, "spatter_granularity", "must be > 0")
        require(0 < self.spatter_fraction < 1, "spatter_fraction", "must be in (0, 1)")
        require(self.blocks_count >= 1, "blocks_count", "must be >= 1")
        require(0 < self.block_min_frac <= self.block_max_frac <= 1, "block_min_frac/block_max_frac",
                "must satisfy 0 < block_min_frac <= block_max_frac <= 1")
        require(self.semantic_by in ("class", "instance"), "semantic_by", "must be 'class' or 'instance'")
        require(self.semantic_random >= 0, "semantic_random", "must be >= 0")
        require(0 < self.semantic_max_area <= 1, "semantic_max_area", "must be in (0, 1]")
        require(self.min_masks in (0, 1), "min_masks", "must be 0 or 1")


def highlight_mask(rgb: np.ndarray, threshold: float = 210.0) -> np.ndarray:
    """RDF-GAN's highlight rule. With E > T1 > 0, `G > (G/E) T1` holds exactly when G > 0 (and the
    same for B), so the mask is E > T1 & G > 0 & B > 0. OpenCV's grey level is E + 0.0001 R rounded
    in fixed point (error < 1), so only pixels with grey > T1 - 1 can pass: those few are found with
    one `cv2.cvtColor` pass and E is evaluated (float64) on them alone instead of on the whole frame."""
    rgb = np.ascontiguousarray(rgb)
    h, w = rgb.shape[:2]
    out = np.zeros(h * w, bool)
    if threshold >= 256:
        return out.reshape(h, w)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    idx = np.flatnonzero(grey.reshape(-1) > threshold - 1.0)
    if idx.size:
        c = rgb.reshape(-1, 3)[idx].astype(np.float64)
        e = 0.2989 * c[:, 0] + 0.5870 * c[:, 1] + 0.1140 * c[:, 2]
        out[idx] = (e > threshold) & (c[:, 1] > 0) & (c[:, 2] > 0)
    return out.reshape(h, w)


def black_mask(rgb: np.ndarray, vmax: int = 5) -> np.ndarray:
    """All three channels in [0, vmax] (one `cv2.inRange` pass over the interleaved image)."""
    v = int(vmax)
    return cv2.inRange(np.ascontiguousarray(rgb), (0, 0, 0), (v, v, v)).astype(bool)


def _spatter_factor(granularity: float) -> int:
    """Grid coarsening for the spatter field: the blur sigma stays >= 2 coarse pixels."""
    return max(1, int(granularity // 2))


def spatter_field(shape: tuple[int, int], rng: np.random.Generator, granularity: float = 8.0) -> np.ndarray:
    """Smooth random field: uniform noise blurred by a Gaussian of sigma `granularity` px.

    A Gaussian of sigma s has the frequency response exp(-2 (pi s f)^2): 3e-9 at f = 1/s cycles/px,
    the Nyquist limit of a grid of spacing s/2, so the blurred field carries nothing such a grid
    cannot hold. It is drawn on that grid (factor `_spatter_factor`, 4 for sigma 8: 16x fewer noise
    samples and blur work) with sigma s/factor and bilinearly upsampled; the interpolation adds only a
    sub-pixel extra smoothing, so blob sizes stay those of the full-resolution rule (measured at
    640x480 over 20 seeds: 66 vs 70 blobs, median 153 vs 144 px). Granularity < 4 px: full resolution."""
    h, w = shape
    f = _spatter_factor(granularity)
    hl, wl = -(-h // f), -(-w // f)
    noise = rng.random((hl, wl), dtype=np.float32)
    blur = cv2.GaussianBlur(noise, (0, 0), sigmaX=granularity / f, sigmaY=granularity / f,
                            borderType=cv2.BORDER_REFLECT)
    if f == 1:
        return blur
    return cv2.resize(blur, (wl * f, hl * f), interpolation=cv2.INTER_LINEAR)[:h, :w]


def _upper_quantile(field: np.ndarray, q: int, coarse_hint: float) -> float:
    """The q-th smallest value of `field` (what `np.partition(field.ravel(), q)[q]` gives), found by
    partitioning only the values above `coarse_hint` when they hold every rank from q up (exact:
    all values above the hint are above all the others); otherwise by partitioning everything."""
    flat = field.reshape(-1)
    cand = flat[flat > coarse_hint]
    below = flat.size - cand.size
    if below <= q:
        return float(np.partition(cand, q - below)[q - below])
    return float(np.partition(flat, q)[q])


def spatter_mask(shape: tuple[int, int], rng: np.random.Generator, granularity: float = 8.0,
                 fraction: float = 0.05) -> np.ndarray:
    """`spatter_field` above its (1 - fraction) quantile: the masked fraction is `fraction` (up to
    ties), as RDF-GAN's percentile rule."""
    field = spatter_field(shape, rng, granularity)
    q = int((1 - fraction) * (field.size - 1))
    # The quantile of a 1/64 subsample at 3x the tail is a cut-off just below the full-resolution one
    # (smooth field), so only ~15 % of the pixels are partitioned; `_upper_quantile` falls back to
    # the whole frame in the rare case it is not below.
    hint = -np.inf
    if fraction < 1 / 3:
        sub = field[::8, ::8].ravel()
        k = int((1 - 3 * fraction) * (sub.size - 1))
        hint = float(np.partition(sub, k)[k])
    return field > _upper_quantile(field, q, hint)


def block_rects(shape: tuple[int, int], rng: np.random.Generator, count: int, min_frac: float,
                max_frac: float, tries: int = 100) -> list[tuple[int, int, int, int]]:
    """Up to `count` non-overlapping rectangles (row0, col0, row1, col1), end-exclusive."""
    h, w = shape
    rects: list[tuple[int, int, int, int]] = []
    for _ in range(tries):
        if len(rects) == count:
            break
        bh = max(1, int(round(rng.uniform(min_frac, max_frac) * h)))
        bw = max(1, int(round(rng.uniform(min_frac, max_frac) * w)))
        r0 = int(rng.integers(0, h - bh + 1))
        c0 = int(rng.integers(0, w - bw + 1))
        cand = (r0, c0, r0 + bh, c0 + bw)
        if all(cand[2] <= q[0] or q[2] <= cand[0] or cand[3] <= q[1] or q[3] <= cand[1] for q in rects):
            rects.append(cand)
    return rects


def blocks_mask(shape, rng, count=3, min_frac=0.05, max_frac=0.2) -> np.ndarray:
    m = np.zeros(shape, bool)
    for r0, c0, r1, c1 in block_rects(shape, rng, count, min_frac, max_frac):
        m[r0:r1, c0:c1] = True
    return m


def semantic_labels(labels: np.ndarray, rng: np.random.Generator, fixed: tuple[int, ...], n_random: int,
                    max_area: float) -> np.ndarray:
    """The labels to erase: `fixed` ones present plus `n_random` random present labels (not 0)
    covering at most `max_area` of the image each."""
    ids, counts = np.unique(labels, return_counts=True)
    present = ids[ids != 0]
    chosen = [i for i in fixed if i in set(present.tolist())]
    small = ids[(ids != 0) & (counts <= max_area * labels.size)]
    pool = np.array([i for i in small if i not in chosen], dtype=labels.dtype)
    if n_random > 0 and pool.size:
        chosen += rng.choice(pool, size=min(n_random, pool.size), replace=False).tolist()
    return np.array(sorted(chosen), dtype=labels.dtype)


def label_mask(labels: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """Pixels whose label is one of `chosen` (a few equality passes; `np.isin` for many labels)."""
    if chosen.size > 4:
        return np.isin(labels, chosen)
    m = np.zeros(labels.shape, bool)
    for c in chosen.tolist():
        m |= labels == c
    return m


def label_maps_read(p: HoleParams) -> tuple[str, ...]:
    """The frame label maps `simulate_holes` reads with these parameters ("instance" / "semantic"),
    so a loader can skip decoding the others."""
    if p.p_semantic <= 0:
        return ()
    return ("instance",) if p.semantic_by == "instance" else ("semantic",)


def simulate_holes(frame, p: HoleParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    d = input_depth(frame, depth)
    probs = np.array([getattr(p, f"p_{k}") for k in KINDS])
    apply = rng.random(len(KINDS)) < probs
    if p.min_masks and not apply.any() and (probs > 0).any():
        apply[rng.choice(np.flatnonzero(probs > 0))] = True
    mask = np.zeros(d.shape, bool)
    if apply[0]:
        mask |= highlight_mask(frame.rgb, p.highlight_threshold)
    if apply[1]:
        mask |= black_mask(frame.rgb, p.black_max)
    if apply[2]:
        mask |= spatter_mask(d.shape, rng, p.spatter_granularity, p.spatter_fraction)
    if apply[3]:
        mask |= blocks_mask(d.shape, rng, p.blocks_count, p.block_min_frac, p.block_max_frac)
    if apply[4]:
        labels = frame.instance if p.semantic_by == "instance" else frame.semantic
        chosen = semantic_labels(labels, rng, p.semantic_classes, p.semantic_random, p.semantic_max_area)
        if chosen.size:
            mask |= label_mask(labels, chosen)
    out = np.where(mask, 0, d)
    return RawDepth(finalize_depth(out), {"mask": mask, "kinds": apply})


MODEL = ModelSpec(HoleParams, simulate_holes, False, label_maps_read)
