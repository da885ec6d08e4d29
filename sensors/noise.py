"""Depth noise and outliers, composable after any model (OMNI-DC's robustness protocol).

- Gaussian noise: d' = d + N(0, sigma_m + sigma_rel * d) on every valid point (an axial noise that
  grows linearly with depth; set sigma_rel ~ 0.001-0.01 for ToF/stereo-like inputs).
- Bernoulli outliers (OMNI-DC `add_noise`, docs/depth_models.md §4): each valid point is replaced,
  with probability p, by a value uniform between the 10th and 90th percentile of the valid input
  depths. p is fixed (`outlier_p`) or drawn per sample uniformly in [outlier_p, outlier_p_max]
  (OMNI-DC trains with 0.0~0.05 and evaluates with 0.01 / 0.05 / 0.1).
Noisy values that would be <= 0 are clamped to 1 mm so a measured point never turns into "missing".
Extras: "outliers" bool (H, W) of replaced points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensors.base import ModelSpec, RawDepth, finalize_depth, input_depth
from sensors.params import require

MIN_DEPTH_M = 1e-3


@dataclass(frozen=True)
class NoiseParams:
    sigma_m: float = 0.0
    sigma_rel: float = 0.0
    outlier_p: float = 0.0
    outlier_p_max: float = 0.0

    def __post_init__(self):
        require(self.sigma_m >= 0, "sigma_m", f"must be >= 0, got {self.sigma_m}")
        require(self.sigma_rel >= 0, "sigma_rel", f"must be >= 0, got {self.sigma_rel}")
        require(0 <= self.outlier_p <= 1, "outlier_p", f"must be in [0, 1], got {self.outlier_p}")
        require(self.outlier_p_max == 0 or self.outlier_p <= self.outlier_p_max <= 1, "outlier_p_max",
                f"must be 0 (fixed p) or in [outlier_p, 1], got {self.outlier_p_max}")


def simulate_noise(frame, p: NoiseParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    d = input_depth(frame, depth)
    idx = np.flatnonzero(d > 0)
    out = d.copy()
    vals = d.ravel()[idx].astype(np.float64)
    if p.sigma_m > 0 or p.sigma_rel > 0:
        vals = vals + (p.sigma_m + p.sigma_rel * vals) * rng.standard_normal(len(vals))
        vals = np.maximum(vals, MIN_DEPTH_M)
    prob = float(rng.uniform(p.outlier_p, p.outlier_p_max)) if p.outlier_p_max > 0 else p.outlier_p
    outl = np.zeros(d.shape, bool)
    if prob > 0 and len(idx):
        lo, hi = np.percentile(d.ravel()[idx], [10, 90])
        replace = rng.random(len(idx)) < prob
        vals[replace] = rng.uniform(lo, hi, int(replace.sum()))
        outl.ravel()[idx[replace]] = True
    out.ravel()[idx] = vals
    return RawDepth(finalize_depth(out), {"outliers": outl})


MODEL = ModelSpec(NoiseParams, simulate_noise, False)
