"""Multipath traced by the renderer (`multipath: traced`): the phase shift of light that reaches a pixel's
surface after one other surface (docs/tof.md, "Multipath").

The renderer's "multipath" pass (`scenes.frame.SensorPass`, datagen.mitsuba.passes) gives, at every
`multipath_stride`-th ToF pixel and per modulation frequency f, the phasor S_f of the illuminator's light
(unit intensity at the ToF centre) arriving at the surface point P over a second surface. In the
amplitude unit that light returns as

    Z_i = exposure cos(alpha)^n rho S_f        (the direct return's normalisation: A = exposure cos^n rho cos / R^2)

and the pixel measures the phase of Z_d + Z_i, Z_d = A exp(i 4 pi f R / c) being the direct return of
sensors.tof_radiometry (the analytic term with its specular lobe: the black / cardboard targets rest on it as
before). The range each frequency reads is shifted by

    delta_f = arg(1 + Z_i / Z_d) c / (4 pi f)

(positive for the small, later indirect light of a concave corner), and sensors.tof_phase wraps and
unwraps the shifted ranges, so the frequencies disagree as they do on a real camera. Without the pass in
`frame.passes` (on the fly from a shard, an analytic frame) the image-space estimate (`multipath_bias_m`)
stands in.
"""

from __future__ import annotations

import numpy as np

from scenes.frame import SensorPass
from sensors.tof_geometry import tof_distortion, tof_grid, tof_pose
from sensors.tof_params import ToFParams
from sensors.tof_phase import C_M_S
from sensors.tof_radiometry import small_pow


def multipath_request(frame, p: ToFParams) -> SensorPass | None:
    """The multipath pass this ToF reads on `frame`, or None unless `multipath: traced`."""
    if p.multipath != "traced":
        return None
    K, w, h = tof_grid(frame, p)
    return SensorPass.make("multipath", K, w, h, tof_pose(frame, p), tof_distortion(frame, p),
                           spp=int(p.multipath_spp), stride=int(p.multipath_stride),
                           modulation_mhz=tuple(float(f) for f in p.modulation_mhz))


def traced_shift(frame, p: ToFParams, A: np.ndarray, R: np.ndarray, rho: np.ndarray, cos_off: np.ndarray,
                 hit: np.ndarray) -> dict[float, np.ndarray] | None:
    """{frequency MHz: range shift delta_f (float32 (H, W), metres)} from the multipath pass (module
    docstring), or None without `multipath: traced` or without the pass on the frame."""
    req = multipath_request(frame, p)
    img = None if req is None else (getattr(frame, "passes", None) or {}).get(req)
    if img is None:
        return None
    img = np.asarray(img, np.float32)
    want = (2 * len(req.modulation_mhz), *req.shape)
    if img.shape != want:
        raise ValueError(f"multipath pass has shape {img.shape}, the request's is {want}")
    scale = np.float32(p.exposure) * small_pow(cos_off, p.falloff_exponent) * rho
    safe_A = np.where(hit & (A > 0), A, np.float32(1)).astype(np.float64)
    out = {}
    for k, f in enumerate(req.modulation_mhz):
        z_i = (req.spread(img[2 * k]) + 1j * req.spread(img[2 * k + 1])) * scale
        ratio = z_i * np.exp(-1j * (4 * np.pi * f * 1e6 / C_M_S) * R.astype(np.float64)) / safe_A
        delta = np.angle(1 + ratio) * (C_M_S / (4 * np.pi * f * 1e6))
        out[float(f)] = np.where(hit & (A > 0), delta, 0).astype(np.float32)
    return out
