"""Random sparse sampling: N valid pixels drawn uniformly without replacement.

Protocols it reproduces (docs/sensors.md §5-6, docs/depth_models.md §4): 500 points for NYUv2, 1000 for
iBims-1, 0.1 % of valid pixels for DIODE; OMNI-DC's training draws N ~ U{100..2000} and can match
density (`match_density`: N_eff = max(round(N_valid * N / (H*W)), 5), so a half-empty input gets
half the points). Point values are the input depth at those pixels (exact unless chained after a
noisy model).
Extras: "mask" bool (H, W) of the sampled pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensors.base import ModelSpec, RawDepth, finalize_depth, input_depth
from sensors.params import require


@dataclass(frozen=True)
class RandomParams:
    """n_points: number of points (or the lower bound when n_max > 0: N ~ U{n_points..n_max} per
    sample); fraction: if > 0, N = round(fraction * N_valid) instead; match_density: OMNI-DC's rule."""

    n_points: int = 500
    n_max: int = 0
    fraction: float = 0.0
    match_density: bool = False

    def __post_init__(self):
        require(self.n_points >= 1, "n_points", f"must be >= 1, got {self.n_points}")
        require(self.n_max == 0 or self.n_max >= self.n_points, "n_max",
                f"must be 0 (fixed count) or >= n_points ({self.n_points}), got {self.n_max}")
        require(0 <= self.fraction <= 1, "fraction", f"must be in [0, 1], got {self.fraction}")


def point_count(p: RandomParams, n_valid: int, n_pixels: int, rng: np.random.Generator) -> int:
    if p.fraction > 0:
        return int(round(p.fraction * n_valid))
    n = int(rng.integers(p.n_points, p.n_max + 1)) if p.n_max > 0 else p.n_points
    if p.match_density:
        n = max(int(round(n_valid * n / max(n_pixels, 1))), 5)
    return n


def sample_valid(d: np.ndarray, n: int, rng: np.random.Generator, valid: np.ndarray | None = None) -> np.ndarray:
    """Flat indices of min(n, N_valid) distinct valid pixels, uniformly at random.
    valid: `np.flatnonzero(d > 0)` when the caller has it already (saves a full-frame pass)."""
    valid = np.flatnonzero(d > 0) if valid is None else valid
    n = min(n, valid.size)
    if n <= 0:
        return np.zeros(0, np.int64)
    return np.sort(rng.choice(valid, size=n, replace=False))


def simulate_random(frame, p: RandomParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    d = input_depth(frame, depth)
    valid = np.flatnonzero(d > 0)
    n = point_count(p, int(valid.size), d.size, rng)
    idx = sample_valid(d, n, rng, valid)
    out = np.zeros(d.shape, np.float32)
    out.ravel()[idx] = d.ravel()[idx]
    out = finalize_depth(out)
    return RawDepth(out, {"mask": out > 0})


MODEL = ModelSpec(RandomParams, simulate_random, False)
