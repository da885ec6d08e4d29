"""Core sensor types: `RawDepth` (what every model returns) and `ModelSpec` (what a model declares).

A sensor model is a pure function `model(frame, params, rng, depth=None) -> RawDepth`:
- `frame` is a `scenes.frame.Frame` (camera 0 is the RGB camera whose depth is ground truth);
- `params` is the model's frozen parameter dataclass (`sensors.params`);
- `rng` is an explicit `numpy.random.Generator` (all randomness comes from it, so the same seed
  gives bit-identical output);
- `depth`, when given, is the depth map the model acts on instead of `frame.depth` (this is how
  image-space models chain: "range then random then outliers"). Source models (ToF, LiDAR) ignore it
  and reject being chained after another model.
Each model module declares `MODEL = ModelSpec(params class, function, source?, reads)`, `reads`
naming the `Frame` fields (of `FRAME_READS`) it reads with given parameters, and `passes`, the
light-transport images (`scenes.frame.SensorPass`: pose, grid and settings) it asks the renderer for
on a given frame; the renderer makes them with the frame and `Frame.passes` carries them as plain
arrays, so no model imports a renderer. Passes are model inputs, not shard columns. `sensors.registry`
collects the specs by name. This module imports nothing of `sensors`.

Output depth is float32 (H, W), planar metres in camera 0's image grid, 0 = no return; never NaN,
inf or negative (the project's depth convention, DESIGN.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class RawDepth:
    """One simulated raw depth measurement.

    depth: (H, W) float32 planar depth in metres in camera 0's grid, 0 = no return.
    extras: model-specific arrays (ToF amplitude, LiDAR point list with ring index and intensity,
        hole masks, ...); each model's docstring lists its keys.
    """

    depth: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        return self.depth > 0

    @property
    def density(self) -> float:
        """Fraction of pixels holding a measurement."""
        return float(np.count_nonzero(self.depth)) / max(self.depth.size, 1)


def finalize_depth(depth: np.ndarray) -> np.ndarray:
    """Enforce the depth convention on a model's output: float32, and 0 wherever a value is not a
    finite positive number (a guard: models are written not to produce such values)."""
    d = np.asarray(depth, dtype=np.float32)
    # fast path (two reductions): NaN propagates through min and max, so min >= 0 and a finite max
    # mean every value is already 0 or finite positive (the normal case)
    if d.size == 0 or (d.min() >= 0 and d.max() < np.inf):
        return d
    bad = ~(d > 0) | ~np.isfinite(d)
    if bad.any():
        d = d.copy() if d is depth else d
        d[bad] = 0.0
    return d


def input_depth(frame: Any, depth: np.ndarray | None) -> np.ndarray:
    """The depth an image-space model acts on: `depth` if given (chaining), else the frame's exact
    depth. Checks the shape against the frame so a mismatched chain fails loudly."""
    d = frame.depth if depth is None else depth
    d = np.asarray(d)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {d.shape}")
    if d.shape != frame.depth.shape:
        raise ValueError(f"depth shape {d.shape} does not match the frame's {frame.depth.shape}")
    return d.astype(np.float32, copy=False)


ModelFn = Callable[..., RawDepth]

# What a model reads of a `Frame` beyond rgb, depth and K (which every model may read): label
# maps, geometry (normal, nir_reflectance), the sensor rig, a ray caster for its own rays, and the
# material maps a ToF's specular term reads (roughness, metallic).
FRAME_READS = ("instance", "semantic", "normal", "nir_reflectance", "rig", "raycaster", "roughness", "metallic")
GEOMETRY_READS = ("normal", "nir_reflectance", "rig", "raycaster")


def _reads_nothing(_params: Any) -> tuple[str, ...]:
    return ()


def _no_passes(_params: Any, _frame: Any) -> tuple:
    return ()


@dataclass(frozen=True)
class ModelSpec:
    """What a model module declares of itself (its `MODEL`); `sensors.registry` names them."""

    params: type
    fn: ModelFn
    source: bool  # measures the scene itself (needs geometry), cannot follow another model
    reads: Callable[[Any], tuple[str, ...]] = _reads_nothing  # params -> Frame fields read (FRAME_READS)
    # (params, frame) -> the scenes.frame.SensorPass requests the model reads from frame.passes
    passes: Callable[[Any, Any], tuple] = _no_passes
