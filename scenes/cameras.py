"""Camera intrinsics: reference pinhole models scaled to the requested resolution, with jitter.

Scaling rule: with the pixel-centre convention of `scenes.scene` (image coordinates run over
[0, W] x [0, H], pixel centres at +0.5), resizing an image by (sx, sy) = (W'/W, H'/H) maps image
coordinates exactly by u' = sx * u, v' = sy * v, so fx, cx scale by sx and fy, cy by sy.
"""

from __future__ import annotations

import numpy as np

from scenes.geometry import resize_intrinsics


def reference_intrinsics(ref: dict, width: int, height: int) -> np.ndarray:
    """K (3x3) of reference intrinsics `ref` = {fx, fy, cx, cy, width, height} at width x height."""
    K = np.array([[ref["fx"], 0.0, ref["cx"]], [0.0, ref["fy"], ref["cy"]], [0.0, 0.0, 1.0]], np.float64)
    return resize_intrinsics(K, float(ref["width"]), float(ref["height"]), width, height)


def jittered_intrinsics(ref: dict, width: int, height: int, rng: np.random.Generator, focal_jitter: float,
                        principal_jitter_px: float) -> np.ndarray:
    """`reference_intrinsics` with the focal length scaled by one factor uniform in 1 +- focal_jitter
    (fx/fy ratio kept) and the principal point moved uniformly by +- principal_jitter_px reference
    pixels (calibration spread between units of one camera model). Draws 3 numbers, always."""
    f = 1.0 + rng.uniform(-focal_jitter, focal_jitter)
    dc = rng.uniform(-principal_jitter_px, principal_jitter_px, size=2)
    jit = dict(ref)
    jit["fx"], jit["fy"] = ref["fx"] * f, ref["fy"] * f
    jit["cx"], jit["cy"] = ref["cx"] + dc[0], ref["cy"] + dc[1]
    return reference_intrinsics(jit, width, height)
