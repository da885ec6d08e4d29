"""Range truncation: keep only depths inside a band (the paper's "Range" pattern).

Physical motivation (Any2Full, Sec. 4 "Range"): indoor ToF is unreliable very near and far, and
outdoor LiDAR is range-limited on dark or specular surfaces, so completion must extrapolate scale
beyond the observed band. Two modes:
- "percentile": keep valid depths d with P_low <= d <= P_high, where P_q is the q-th percentile
  (linear interpolation, numpy's default) of the valid input depths. The paper keeps the central
  20-80 % for both indoor and outdoor sets.
- "metric": keep near_m <= d <= far_m (e.g. iBims-1 "range" demo input: 2.9-4.9 m kept, 59.8 %).
Extras: "band" float32 (2,) the [low, high] bounds in metres actually applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensors.base import ModelSpec, RawDepth, finalize_depth, input_depth
from sensors.params import require

MODES = ("percentile", "metric")


@dataclass(frozen=True)
class RangeParams:
    """mode: "percentile" (low/high in percent of valid depths) or "metric" (low/high in metres)."""

    mode: str = "percentile"
    low: float = 20.0
    high: float = 80.0

    def __post_init__(self):
        require(self.mode in MODES, "mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}")
        require(self.low >= 0, "low", f"must be >= 0, got {self.low}")
        require(self.high > self.low, "high", f"must be > low ({self.low}), got {self.high} (bounds out of order)")
        if self.mode == "percentile":
            require(self.high <= 100, "high", f"is a percentile and must be <= 100, got {self.high}")


def band(depth: np.ndarray, p: RangeParams) -> tuple[float, float]:
    """The [low, high] metric band for this depth map."""
    if p.mode == "metric":
        return p.low, p.high
    v = depth[depth > 0]
    if v.size == 0:
        return 0.0, 0.0
    lo, hi = np.percentile(v, [p.low, p.high])
    return float(lo), float(hi)


def simulate_range(frame, p: RangeParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    """Zero every depth outside the band (deterministic: `rng` is unused)."""
    d = input_depth(frame, depth)
    lo, hi = band(d, p)
    keep = (d > 0) & (d >= lo) & (d <= hi)
    return RawDepth(finalize_depth(np.where(keep, d, 0)), {"band": np.array([lo, hi], np.float32)})


MODEL = ModelSpec(RangeParams, simulate_range, False)
