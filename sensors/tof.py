"""Continuous-wave time-of-flight camera with co-located active NIR illumination.

Physical model (per ToF pixel, ranges R in metres from the ToF optical centre):

1. Return amplitude (radar/lidar equation for an extended Lambertian target that fills the pixel,
   HELIOS++ / Carlsson et al. 2000; sensors.md 1.4 and 7):
       A = exposure * rho_NIR * max(cos theta, 0) * cos(alpha)^n / R^2
   theta = incidence angle between the surface normal and the ray, alpha = off-axis angle of the
   pixel (emitter profile x lens vignetting, cos^4 by default), rho_NIR = the material's diffuse
   reflectance at the sensor wavelength (`Frame.nir_reflectance`, never the RGB albedo).
   A is dimensionless, normalised so that A = 1 for rho = 1 at normal incidence on the axis at
   R = 1 m with exposure 1; thresholds below are in the same unit. `exposure` scales the
   integration time / emitter power.
2. Mixed ("flying") pixels at depth discontinuities: a pixel straddling an edge integrates both
   surfaces; its phasor is the coverage-weighted sum of the two returns, which for small phase
   differences gives an amplitude-weighted mean range (sensors.md 7.4):
       R_m = (c A_p R_p + (1-c) A_n R_n) / (c A_p + (1-c) A_n),   A_m = c A_p + (1-c) A_n
   with A_n, R_n the neighbour across the edge (the 4-neighbour with the largest range jump; a
   no-hit neighbour has A_n = 0) and c ~ U(0.5, 1) the coverage of the pixel's own surface (its
   centre lies on it, so it covers at least half for a straight edge). An edge is a jump larger
   than `edge_jump_rel` x the nearer range. Optionally the sensor's own flying-pixel filter
   removes edge pixels whose jump exceeds `edge_filter_m` (BlenderProc's Kinect rule: 0.8 m).
3. Amplitude noise (shot noise, relative `amplitude_noise_rel`), then validity: no return below
   `amplitude_min` (this is what makes black packages vanish: the Azure Kinect drops black hair at
   IR ~40-80, SDK #1394; IFM O3D `MinimumAmplitude`), no return above `amplitude_max`
   (saturation), no return outside [range_min_m, range_max_m].
4. Range noise, AMCW phase noise (Lange 2000, sensors.md 7.3):
       sigma_R = sigma0_m * (amplitude_ref / A)^noise_exponent
   (exponent 1: background-limited, 0.5: shot-noise-limited), so it grows with distance (A ~ 1/R^2)
   and with falling reflectance.
5. Optional multipath bias in concave corners: light bounced off a facing surface arrives late,
   lengthening the range (Tölgyessy et al. 2021 discuss it for the Azure Kinect). Estimated in image
   space: for each pixel with point P and normal N, the window mean Q of neighbouring points gives
   s = N.(Q - P) / r (r = window half-width in metres), positive only where neighbours lie in front
   of the tangent plane (concave); bias = multipath_bias_m * clip(s, 0, 1) * mean window rho_NIR.
6. The measured point (along the ToF ray) is expressed as planar depth in camera 0. When the ToF
   grid equals camera 0's and the ToF is co-located, the frame's G-buffer is used directly (fast
   path); otherwise the ToF casts its own rays through `frame.raycaster` and its returns are
   reprojected into camera 0 with a min z-buffer (lower ToF resolution -> sparse regular sampling,
   a baseline -> occlusion shadows, as in the paper's Mixed pattern).

Constants of the presets and where they come from are in configs/sensors/tof_*.yaml.

Extras (camera 0 grid): "amplitude" float32 (measured A, 0 where no return), "valid" bool,
"mixed" bool (return came from a mixed/flying pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sensors import geometry
from sensors.base import RawDepth, finalize_depth
from sensors.params import require

GRIDS = ("camera", "native", "scaled")


@dataclass(frozen=True)
class ToFParams:
    """ToF sensor parameters (units in the names; amplitudes in the normalised unit above).

    grid: "camera" = camera 0's K and resolution; "native" = width x height with fields of view
        hfov_deg x vfov_deg, centred principal point; "scaled" = camera 0's field of view on a grid
        `grid_scale` times as fine (e.g. 0.447 -> 20 % of camera 0's pixel count).
    offset_m: ToF optical centre in camera 0's frame when `frame.rig` has no "tof" pose (or
        `use_rig` is false); axes parallel to camera 0.
    """

    grid: str = "camera"
    width: int = 640
    height: int = 480
    hfov_deg: float = 70.0
    vfov_deg: float = 50.0
    grid_scale: float = 1.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    use_rig: bool = True
    exposure: float = 1.0
    falloff_exponent: float = 4.0
    amplitude_min: float = 0.03
    amplitude_max: float = 8.0
    amplitude_noise_rel: float = 0.05
    sigma0_m: float = 0.002
    amplitude_ref: float = 0.3
    noise_exponent: float = 1.0
    range_min_m: float = 0.15
    range_max_m: float = 5.0
    mixed_pixels: bool = True
    edge_jump_rel: float = 0.05
    edge_filter_m: float = 0.0
    multipath_bias_m: float = 0.0
    multipath_window_px: int = 7

    def __post_init__(self):
        require(self.grid in GRIDS, "grid", f"must be one of {', '.join(GRIDS)}, got {self.grid!r}")
        require(self.width >= 1 and self.height >= 1, "width/height", "must be >= 1")
        require(0 < self.hfov_deg < 180, "hfov_deg", f"must be in (0, 180), got {self.hfov_deg}")
        require(0 < self.vfov_deg < 180, "vfov_deg", f"must be in (0, 180), got {self.vfov_deg}")
        require(0 < self.grid_scale <= 4, "grid_scale", f"must be in (0, 4], got {self.grid_scale}")
        require(self.exposure > 0, "exposure", f"must be > 0, got {self.exposure}")
        require(self.falloff_exponent >= 0, "falloff_exponent", "must be >= 0")
        require(self.amplitude_min >= 0, "amplitude_min", f"must be >= 0, got {self.amplitude_min}")
        require(self.amplitude_max > self.amplitude_min, "amplitude_max", "must be > amplitude_min")
        require(self.amplitude_noise_rel >= 0, "amplitude_noise_rel", "must be >= 0")
        require(self.sigma0_m >= 0, "sigma0_m", f"must be >= 0, got {self.sigma0_m}")
        require(self.amplitude_ref > 0, "amplitude_ref", "must be > 0")
        require(self.noise_exponent >= 0, "noise_exponent", "must be >= 0")
        require(self.range_min_m >= 0, "range_min_m", f"must be >= 0, got {self.range_min_m}")
        require(self.range_max_m > self.range_min_m, "range_max_m",
                f"must be > range_min_m ({self.range_min_m}), got {self.range_max_m}")
        require(self.edge_jump_rel > 0, "edge_jump_rel", "must be > 0")
        require(self.edge_filter_m >= 0, "edge_filter_m", "must be >= 0 (0 = filter off)")
        require(self.multipath_bias_m >= 0, "multipath_bias_m", "must be >= 0")
        require(self.multipath_window_px >= 3 and self.multipath_window_px % 2 == 1, "multipath_window_px",
                "must be an odd integer >= 3")


# --------------------------------------------------------------------------------------------
# ToF grid and pose


def tof_grid(frame, p: ToFParams) -> tuple[np.ndarray, int, int]:
    """(K_tof, W_tof, H_tof) of the ToF pixel grid."""
    if p.grid == "camera":
        return np.asarray(frame.K, np.float64), frame.width, frame.height
    if p.grid == "scaled":
        return geometry.scaled_intrinsics(frame.K, frame.width, frame.height, p.grid_scale)
    return geometry.intrinsics_from_fov(p.width, p.height, p.hfov_deg, p.vfov_deg), p.width, p.height


def tof_pose(frame, p: ToFParams) -> np.ndarray:
    """T_world_tof: `frame.rig["tof"]` if present (and `use_rig`), else camera 0 shifted by offset_m."""
    if p.use_rig and "tof" in (frame.rig or {}):
        return np.asarray(frame.rig["tof"], np.float64)
    return np.asarray(frame.T_world_cam, np.float64) @ geometry.translation(p.offset_m)


def is_fast_path(frame, p: ToFParams, K_t: np.ndarray, w: int, h: int, T_wt: np.ndarray) -> bool:
    """True when the ToF samples exactly camera 0's pixels from camera 0's centre."""
    return (w == frame.width and h == frame.height and np.allclose(K_t, frame.K, rtol=0, atol=1e-9)
            and np.allclose(T_wt, frame.T_world_cam, rtol=0, atol=1e-9))


# --------------------------------------------------------------------------------------------
# the measurement on the ToF grid


@dataclass
class _Gbuffer:
    """What the ToF sees on its own grid (all (H, W) float32 unless noted)."""

    range: np.ndarray  # metres from the ToF centre, 0 = no hit
    hit: np.ndarray  # bool
    cos_inc: np.ndarray
    rho: np.ndarray
    ray_norm: np.ndarray  # |(x, y, 1)| of the unit-z ray, broadcastable
    normal: np.ndarray | None  # (H, W, 3) in the ToF frame, only when multipath is on


def _gbuffer_from_frame(frame, K: np.ndarray, need_normal: bool) -> _Gbuffer:
    x, y = geometry.ray_grid(K, frame.width, frame.height)
    norm = np.sqrt(x * x + y * y + 1.0)
    z = frame.depth.astype(np.float32, copy=False)
    hit = z > 0
    n = frame.normal.astype(np.float32, copy=False)
    cos_inc = -(n[..., 0] * x + n[..., 1] * y + n[..., 2]) / norm
    return _Gbuffer(range=z * norm, hit=hit, cos_inc=cos_inc,
                    rho=frame.nir_reflectance.astype(np.float32, copy=False), ray_norm=norm,
                    normal=n if need_normal else None)


def _gbuffer_from_rays(frame, K: np.ndarray, w: int, h: int, T_wt: np.ndarray, need_normal: bool) -> _Gbuffer:
    if frame.raycaster is None:
        raise ValueError("ToF grid differs from camera 0 (or has a baseline) and the frame has no raycaster")
    d = geometry.pixel_dirs(K, w, h)
    norm = np.linalg.norm(d, axis=1)
    d_unit = d / norm[:, None]
    R_wt = T_wt[:3, :3]
    dirs_w = d_unit @ R_wt.T
    origins = np.broadcast_to(T_wt[:3, 3], dirs_w.shape)
    hits = frame.raycaster.cast(np.ascontiguousarray(origins), np.ascontiguousarray(dirs_w))
    hit = np.asarray(hits.hit, bool)
    rng_ = np.where(hit, np.asarray(hits.range, np.float32), 0).astype(np.float32)
    nrm_w = np.asarray(hits.normal, np.float64)
    cos_inc = -(nrm_w * dirs_w).sum(axis=1)
    normal = None
    if need_normal:
        normal = (nrm_w @ R_wt).astype(np.float32).reshape(h, w, 3)  # world -> ToF frame
    return _Gbuffer(range=rng_.reshape(h, w), hit=hit.reshape(h, w),
                    cos_inc=cos_inc.astype(np.float32).reshape(h, w),
                    rho=np.asarray(hits.nir_reflectance, np.float32).reshape(h, w),
                    ray_norm=norm.astype(np.float32).reshape(h, w), normal=normal)


def return_amplitude(g: _Gbuffer, p: ToFParams) -> np.ndarray:
    """Noise-free amplitude A (step 1 of the module docstring), 0 where nothing was hit."""
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_off = 1.0 / g.ray_norm
        a = p.exposure * g.rho * np.maximum(g.cos_inc, 0) * cos_off ** p.falloff_exponent / (g.range * g.range)
    return np.where(g.hit, a, 0).astype(np.float32)


def _edge_neighbours(R: np.ndarray, hit: np.ndarray, jump_rel: float):
    """For each pixel: the 4-neighbour with the largest range jump. Returns (jump (H, W) float32,
    inf for a no-hit neighbour; flat index of that neighbour; edge mask)."""
    h, w = R.shape
    best = np.zeros((h, w), np.float32)
    best_nb = np.arange(h * w, dtype=np.int64).reshape(h, w)
    flat = best_nb.copy()
    big = np.float32(np.inf)
    # (slice of the pixel, slice of its neighbour) for right, left, down, up neighbours
    pairs = [((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
             ((slice(None), slice(1, None)), (slice(None), slice(0, -1))),
             ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
             ((slice(1, None), slice(None)), (slice(0, -1), slice(None)))]
    for sp, sn in pairs:
        jump = np.where(hit[sn], np.abs(R[sn] - R[sp]), big)
        better = jump > best[sp]
        best[sp] = np.where(better, jump, best[sp])
        best_nb[sp] = np.where(better, flat[sn], best_nb[sp])
    # compare with the nearer of the two ranges: a jump is relative to the foreground distance
    nb_R = R.ravel()[best_nb]
    nearer = np.where(np.isfinite(best), np.minimum(R, nb_R), R)
    edge = hit & (best > jump_rel * nearer)
    return best, best_nb, edge


def _multipath_bias(g: _Gbuffer, K: np.ndarray, p: ToFParams) -> np.ndarray:
    """Positive range bias (metres) in concave regions (step 5 of the module docstring)."""
    h, w = g.range.shape
    x, y = geometry.ray_grid(K, w, h)
    z = np.where(g.hit, g.range / g.ray_norm, 0).astype(np.float32)
    P = np.stack([np.broadcast_to(x, (h, w)) * z, np.broadcast_to(y, (h, w)) * z, z], axis=-1)
    m = g.hit.astype(np.float32)
    k = (p.multipath_window_px, p.multipath_window_px)
    cnt = cv2.blur(m, k)
    with np.errstate(divide="ignore", invalid="ignore"):
        Q = cv2.blur(P * m[..., None], k) / cnt[..., None]
        rho_bar = cv2.blur(g.rho * m, k) / cnt
        half_m = 0.5 * p.multipath_window_px * z / float(K[0, 0])
        s = (g.normal * (Q - P)).sum(axis=-1) / half_m
    s = np.nan_to_num(np.clip(s, 0, 1), nan=0.0)
    return np.where(g.hit, p.multipath_bias_m * s * np.nan_to_num(rho_bar), 0).astype(np.float32)


def measure(g: _Gbuffer, K: np.ndarray, p: ToFParams, rng: np.random.Generator):
    """Steps 1-5 on the ToF grid. Returns (measured range (H, W) float32, 0 = no return;
    measured amplitude; mixed mask)."""
    R = g.range
    A = return_amplitude(g, p)
    mixed = np.zeros(R.shape, bool)
    valid = g.hit.copy()
    if p.mixed_pixels or p.edge_filter_m > 0:
        jump, nb, edge = _edge_neighbours(R, g.hit, p.edge_jump_rel)
        if p.mixed_pixels:
            e = np.flatnonzero(edge)
            c = rng.uniform(0.5, 1.0, size=len(e)).astype(np.float32)
            Rf, Af, nbe = R.ravel(), A.ravel(), nb.ravel()[e]
            a_n = np.where(g.hit.ravel()[nbe], Af[nbe], 0)
            a_m = c * Af[e] + (1 - c) * a_n
            with np.errstate(divide="ignore", invalid="ignore"):
                r_m = (c * Af[e] * Rf[e] + (1 - c) * a_n * Rf[nbe]) / a_m
            r_m = np.where(a_m > 0, r_m, Rf[e])
            R = R.copy()
            A = A.copy()
            R.ravel()[e] = r_m
            A.ravel()[e] = a_m
            mixed.ravel()[e] = True
        if p.edge_filter_m > 0:
            valid &= ~(edge & (jump > p.edge_filter_m))
    if p.amplitude_noise_rel > 0:
        A = A * (1 + p.amplitude_noise_rel * rng.standard_normal(A.shape, dtype=np.float32))
        A = np.maximum(A, 0)
    valid &= (A >= p.amplitude_min) & (A <= p.amplitude_max) & (g.cos_inc > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = p.sigma0_m * (p.amplitude_ref / A) ** p.noise_exponent
    sigma = np.where(valid, sigma, 0).astype(np.float32)
    R_meas = R + sigma * rng.standard_normal(R.shape, dtype=np.float32)
    if p.multipath_bias_m > 0:
        R_meas = R_meas + _multipath_bias(g, K, p)
    valid &= (R_meas >= p.range_min_m) & (R_meas <= p.range_max_m)
    R_meas = np.where(valid, R_meas, 0).astype(np.float32)
    A = np.where(valid, A, 0).astype(np.float32)
    return R_meas, A, mixed & valid


def simulate_tof(frame, p: ToFParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    """Simulate one ToF frame and express it as planar depth in camera 0 (module docstring)."""
    if depth is not None:
        raise ValueError("ToF is a source sensor: it measures the scene and cannot act on another model's depth")
    K_t, w_t, h_t = tof_grid(frame, p)
    T_wt = tof_pose(frame, p)
    need_normal = p.multipath_bias_m > 0
    if is_fast_path(frame, p, K_t, w_t, h_t, T_wt):
        g = _gbuffer_from_frame(frame, K_t, need_normal)
        R, A, mixed = measure(g, K_t, p, rng)
        z = np.where(R > 0, R / g.ray_norm, 0)
        return RawDepth(finalize_depth(z), {"amplitude": A, "valid": z > 0, "mixed": mixed})
    g = _gbuffer_from_rays(frame, K_t, w_t, h_t, T_wt, need_normal)
    R, A, mixed = measure(g, K_t, p, rng)
    idx = np.flatnonzero(R)
    d = geometry.pixel_dirs(K_t, w_t, h_t)[idx]
    pts_tof = d * (R.ravel()[idx] / np.linalg.norm(d, axis=1))[:, None]
    T_cam_tof = np.linalg.inv(np.asarray(frame.T_world_cam, np.float64)) @ T_wt
    pts_cam = geometry.transform(T_cam_tof, pts_tof)
    z, win, pix = geometry.zbuffer_splat(pts_cam, frame.K, frame.width, frame.height)
    amp = np.zeros(frame.depth.shape, np.float32)
    amp.ravel()[pix] = A.ravel()[idx[win]]
    mix = np.zeros(frame.depth.shape, bool)
    mix.ravel()[pix] = mixed.ravel()[idx[win]]
    z = finalize_depth(z)
    return RawDepth(z, {"amplitude": amp, "valid": z > 0, "mixed": mix})


def min_reflectance_for_return(p: ToFParams, range_m: float, cos_inc: float = 1.0, cos_off: float = 1.0) -> float:
    """The NIR reflectance below which a surface at `range_m` gives no return (noise-free):
    rho_min = amplitude_min * R^2 / (exposure * cos theta * cos(alpha)^n). Useful for calibration."""
    return p.amplitude_min * range_m ** 2 / (p.exposure * cos_inc * cos_off ** p.falloff_exponent)


