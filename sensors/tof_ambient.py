"""Ambient light at the ToF's wavelength: the pass a ToF asks the renderer for, and its level B.

The renderer's "ambient" pass (`scenes.frame.SensorPass`, made by datagen.mitsuba.passes) is, at every
`ambient_stride`-th ToF pixel, E / pi: the in-band spectral irradiance E (W m^-2 nm^-1) at `wavelength_nm`
on the surface seen through the pixel under the scene's own emitters (sun, sky, lamps), without the ToF's
illuminator, as a white Lambertian surface would send it back. Spread over its block and times the NIR
reflectance rho the ToF sees there, it is the radiance L = rho E / pi reaching the pixel. The pixel
collects it through the band-pass filter (FWHM `filter_fwhm_nm`) with the same lens as the return, so in
the amplitude unit (A = exposure for a rho = 1 Lambertian target on axis at 1 m, whose radiance under the
illuminator's in-band irradiance E_ill at 1 m is E_ill / pi):

    B = exposure cos(alpha)^n pi L filter_fwhm_nm / illuminator_w_m2

B enters the noise law (sigma_R ~ sqrt(A + B + N0) / A, sensors.tof_filters.noise_sigma) and the
saturation test (A + B). The pass comes from the ToF's own pose and grid (`frame.rig["tof"]` or the
preset's offset, sensors.tof_geometry); where those are camera 0's, it is camera 0's pass. Without the
pass in `frame.passes` (a frame rebuilt from a shard on the fly, an analytic test frame) B = 0: the model
then omits ambient light (docs/tof.md says by how much its dropout differs).
"""

from __future__ import annotations

import numpy as np

from scenes.frame import SensorPass
from sensors.tof_geometry import tof_distortion, tof_grid, tof_pose
from sensors.tof_params import ToFParams
from sensors.tof_radiometry import small_pow


def ambient_request(frame, p: ToFParams) -> SensorPass | None:
    """The ambient pass this ToF reads on `frame`, or None when `p.ambient` is off."""
    if not p.ambient:
        return None
    K, w, h = tof_grid(frame, p)
    return SensorPass.make("ambient", K, w, h, tof_pose(frame, p), tof_distortion(frame, p),
                           wavelength_nm=float(p.wavelength_nm), spp=int(p.ambient_spp), stride=int(p.ambient_stride))


def tof_passes(p: ToFParams, frame) -> tuple[SensorPass, ...]:
    """`sensors.base.ModelSpec.passes` of the ToF and Mixed models: the ambient pass and, with
    `multipath: traced`, the multipath pass (sensors.tof_multipath)."""
    from sensors.tof_multipath import multipath_request

    return tuple(r for r in (ambient_request(frame, p), multipath_request(frame, p)) if r is not None)


def ambient_level(frame, p: ToFParams, cos_off: np.ndarray, hit: np.ndarray, rho: np.ndarray) -> np.ndarray | None:
    """B (float32 (H, W) on the ToF grid, amplitude unit; module docstring) from the pass and the NIR
    reflectance `rho` the ToF sees, or None when the ToF does not model ambient light or the frame carries
    no ambient pass."""
    req = ambient_request(frame, p)
    if req is None:
        return None
    L = (getattr(frame, "passes", None) or {}).get(req)
    if L is None:
        return None
    L = np.asarray(L, np.float32)
    if L.shape != req.shape:
        raise ValueError(f"ambient pass has shape {L.shape}, the request's is {req.shape}")
    scale = np.float32(p.exposure * np.pi * p.filter_fwhm_nm / p.illuminator_w_m2)
    B = np.maximum(req.spread(L), np.float32(0)) * scale
    B *= rho
    B *= small_pow(cos_off, p.falloff_exponent)
    B *= hit
    return B.astype(np.float32, copy=False)
