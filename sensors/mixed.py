"""The paper's "Mixed" pattern (Logistic-Black): ToF absorption holes + resolution sparsity.

Logistic-Black pairs a Vzense DS77C Pro ToF (640x480 depth) with a much finer RGB camera
(2448x2048, cropped to 1448x1048); ToF depth reprojected into the RGB image covers only ~20 % of
its pixels (Any2Full Sec. 4 "Mixed") and black packages are missing entirely (NIR absorption).
This model is the ToF model (sensors.tof, same radiometry, noise, mixed pixels and thresholds)
on a grid `grid_scale` times as fine as camera 0's (same field of view) with a baseline, so each
ToF return lands in one camera pixel through the z-buffer: density ~ grid_scale^2 on surfaces
that return (0.447^2 = 0.2 by default), regular dot-lattice sampling, parallax shadows next to
occluding edges, and absorption holes where A < amplitude_min.
Extras: as sensors.tof, plus "tof_pixel_ratio" float32 scalar (ToF pixels / camera-0 pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensors.base import ModelSpec, RawDepth
from sensors.params import require
from sensors.tof import ToFParams, simulate_tof, tof_grid, tof_passes, tof_reads


@dataclass(frozen=True)
class MixedParams(ToFParams):
    """ToF parameters with Mixed defaults: a scaled grid (20 % of camera 0's pixels) and a 5 cm
    horizontal baseline between ToF and RGB (the Logistic-Black rig's baseline is not published;
    5 cm is typical of a ToF mounted beside an industrial RGB camera)."""

    grid: str = "scaled"
    grid_scale: float = 0.4472135955  # sqrt(0.2): a linear scale giving 20 % of camera 0's pixel count
    offset_m: tuple[float, float, float] = (0.05, 0.0, 0.0)

    def __post_init__(self):
        super().__post_init__()
        require(self.grid != "camera", "grid",
                "must be 'scaled' or 'native' for the Mixed pattern (a separate ToF grid)")


def simulate_mixed(frame, p: MixedParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    raw = simulate_tof(frame, p, rng, depth=depth)
    _, w_t, h_t = tof_grid(frame, p)
    raw.extras["tof_pixel_ratio"] = np.array(w_t * h_t / (frame.width * frame.height), np.float32)
    return raw


MODEL = ModelSpec(MixedParams, simulate_mixed, True, tof_reads, tof_passes)
