"""Continuous-wave time-of-flight camera with co-located active NIR illumination.

Physical model (per ToF pixel, ranges R in metres from the ToF optical centre):

1. Return amplitude (radar/lidar equation for an extended Lambertian target that fills the pixel,
   HELIOS++ / Carlsson et al. 2000; sensors.md 1.4 and 7):
       A = exposure * rho_NIR * max(cos theta, 0) * cos(alpha)^n / R^2
   theta = incidence angle between the surface normal and the ray, alpha = off-axis angle of the
   pixel (residual emitter profile x lens vignetting), rho_NIR = the material's diffuse
   reflectance at the sensor wavelength (`Frame.nir_reflectance`, never the RGB albedo).
   A is dimensionless, normalised so that A = 1 for rho = 1 at normal incidence on the axis at
   R = 1 m with exposure 1; thresholds below are in the same unit. `exposure` scales the
   integration time / emitter power. Flood illuminators of ToF cameras are shaped to flatten the
   field on a plane and partly offset the lens's cos^4 vignetting, so the residual falloff is mild
   (n = 1 for the DS77C preset); a black surface still fades first toward the periphery (Azure
   Kinect SDK #1570).
2. Mixed ("flying") pixels at depth discontinuities: a pixel straddling an edge integrates both
   surfaces; its phasor is the coverage-weighted sum of the two returns, which for small phase
   differences gives an amplitude-weighted mean range (sensors.md 7.4):
       R_m = (c A_p R_p + (1-c) A_n R_n) / (c A_p + (1-c) A_n),   A_m = c A_p + (1-c) A_n
   with A_n, R_n the neighbour across the edge (the 4-neighbour with the largest range jump; a
   no-hit neighbour has A_n = 0) and c ~ U(0.5, 1) the coverage of the pixel's own surface (its
   centre lies on it, so it covers at least half for a straight edge). An edge is a jump larger
   than `edge_jump_rel` x the nearer range. Optionally the sensor's own flying-pixel filter
   removes edge pixels whose jump exceeds `edge_filter_m` (BlenderProc's Kinect rule: 0.8 m).
3. Amplitude noise (shot noise, relative Gaussian `amplitude_noise_rel`; drawn only where it can
   flip a threshold, within 8 sigma of it), then validity: no return below
   `amplitude_min` (this is what makes black packages vanish: the Azure Kinect drops black hair at
   IR ~40-80, SDK #1394; IFM O3D `MinimumAmplitude`), no return above `amplitude_max`
   (saturation), no return outside [range_min_m, range_max_m].
4. Range noise, AMCW phase noise (Lange 2000, sensors.md 7.3):
       sigma_R = sigma0_m * (amplitude_ref / A)^noise_exponent
   (exponent 1: background-limited, 0.5: shot-noise-limited) with A the expected (noise-free)
   amplitude, so it grows with distance (A ~ 1/R^2) and with falling reflectance.
5. Optional multipath bias in concave corners: light bounced off a facing surface arrives late,
   lengthening the range (Tölgyessy et al. 2021 discuss it for the Azure Kinect). Estimated in image
   space: for each pixel with point P and normal N, the window mean Q of neighbouring points gives
   s = N.(Q - P) / r (r = window half-width in metres), positive only where neighbours lie in front
   of the tangent plane (concave); bias = multipath_bias_m * clip(s, 0, 1) * mean window rho_NIR.
   It varies on the window's scale, so it is evaluated on a 2x-subsampled grid and interpolated.
6. The measured point (along the ToF ray) is expressed as planar depth in camera 0. When the ToF
   grid equals camera 0's and the ToF is co-located, the frame's G-buffer is used directly (fast
   path); otherwise the ToF casts its own rays through `frame.raycaster` and its returns are
   reprojected into camera 0 with a min z-buffer (lower ToF resolution -> sparse regular sampling,
   a baseline -> occlusion shadows, as in the paper's Mixed pattern).

Constants of the presets and where they come from are in configs/sensors/tof_*.yaml.

Extras (camera 0 grid): "amplitude" float32 (expected A of the return, 0 where none), "valid" bool,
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
        `use_rig` is false); axes parallel to camera 0. `frame.rig["tof"]` is T_world_tof with
        OpenCV axes (x right, y down, z along the optical axis), as scenes.warehouse writes it.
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
    falloff_exponent: float = 1.0
    amplitude_min: float = 0.02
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
    x, y = geometry.ray_grid(K, w, h)
    x = np.broadcast_to(x, (h, w)).ravel().astype(np.float64)
    y = np.broadcast_to(y, (h, w)).ravel().astype(np.float64)
    norm = np.sqrt(x * x + y * y + 1.0)
    d_unit = np.stack([x / norm, y / norm, 1.0 / norm], axis=1)
    R_wt = T_wt[:3, :3]
    dirs_w = geometry.rotate(R_wt, d_unit)
    origins = np.broadcast_to(T_wt[:3, 3], dirs_w.shape)
    hits = frame.raycaster.cast(np.ascontiguousarray(origins), np.ascontiguousarray(dirs_w))
    hit = np.asarray(hits.hit, bool)
    rng_ = np.where(hit, np.asarray(hits.range, np.float32), 0).astype(np.float32)
    nrm_w = np.asarray(hits.normal, np.float64)
    cos_inc = -(nrm_w[:, 0] * dirs_w[:, 0] + nrm_w[:, 1] * dirs_w[:, 1] + nrm_w[:, 2] * dirs_w[:, 2])
    normal = None
    if need_normal:
        normal = geometry.rotate(R_wt.T, nrm_w).astype(np.float32).reshape(h, w, 3)  # world -> ToF frame
    return _Gbuffer(range=rng_.reshape(h, w), hit=hit.reshape(h, w),
                    cos_inc=cos_inc.astype(np.float32).reshape(h, w),
                    rho=np.asarray(hits.nir_reflectance, np.float32).reshape(h, w),
                    ray_norm=norm.astype(np.float32).reshape(h, w), normal=normal)


def _pow(x: np.ndarray, n: float) -> np.ndarray:
    """x**n, by repeated multiplication for small integer n (np.power with a float exponent is
    several times slower and this runs on every pixel)."""
    if float(n).is_integer() and 0 <= n <= 8:
        out = np.ones_like(x)
        for _ in range(int(n)):
            out = out * x
        return out
    return np.power(x, n)


def return_amplitude(g: _Gbuffer, p: ToFParams) -> np.ndarray:
    """Noise-free amplitude A (step 1 of the module docstring), 0 where nothing was hit."""
    # no-hit pixels have rho = 0 and a zero normal (Frame / RayHits contract), so A = 0 there; the
    # floor on R^2 only keeps 0 / 0 out
    cos_off = np.float32(1.0) / g.ray_norm
    r2 = np.maximum(g.range * g.range, np.float32(1e-12))
    a = (np.float32(p.exposure) * g.rho) * np.maximum(g.cos_inc, 0) * _pow(cos_off, p.falloff_exponent) / r2
    return (a * g.hit).astype(np.float32, copy=False)


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def _edge_neighbours(R: np.ndarray, hit: np.ndarray, jump_rel: float):
    """Depth discontinuities on the ToF grid.

    A hit pixel is an edge pixel when one of its 4-neighbours is a no-hit or differs in range by
    more than `jump_rel` x the nearer of the two ranges. Returns (edge pixel flat indices, for each
    the flat index of its neighbour across the edge (the largest absolute jump; a no-hit
    neighbour counts as an infinite jump), and that jump in metres (inf for a no-hit))."""
    h, w = R.shape
    big = np.float32(3.0e38)
    r_far = cv2.dilate(np.where(hit, R, 0).astype(np.float32), _CROSS, borderType=cv2.BORDER_REPLICATE)
    r_near = cv2.erode(np.where(hit, R, big).astype(np.float32), _CROSS, borderType=cv2.BORDER_REPLICATE)
    nohit_nb = cv2.dilate((~hit).astype(np.uint8), _CROSS, borderType=cv2.BORDER_REPLICATE) > 0
    cand = hit & ((r_far - R > jump_rel * R) | (R - r_near > jump_rel * r_near) | nohit_nb)
    e = np.flatnonzero(cand)
    if e.size == 0:
        return e, e, np.zeros(0, np.float32)
    row, col = e // w, e % w
    Rf, hf = R.ravel(), hit.ravel()
    nbs = np.stack([row * w + np.minimum(col + 1, w - 1), row * w + np.maximum(col - 1, 0),
                    np.minimum(row + 1, h - 1) * w + col, np.maximum(row - 1, 0) * w + col])
    jumps = np.where(hf[nbs], np.abs(Rf[nbs] - Rf[e][None, :]), np.inf)
    k = np.argmax(jumps, axis=0)
    cols = np.arange(e.size)
    return e, nbs[k, cols], jumps[k, cols].astype(np.float32)


def _multipath_bias(g: _Gbuffer, K: np.ndarray, p: ToFParams) -> np.ndarray:
    """Positive range bias (metres) in concave regions (step 5 of the module docstring), from
    window means of the ToF-frame points (box filters; no-hit pixels carry zeros), evaluated on
    every second pixel and interpolated back (the bias varies on the window's scale)."""
    h, w = g.range.shape
    sub = 2 if min(h, w) >= 8 * p.multipath_window_px else 1
    x, y = geometry.ray_grid(K, w, h)
    x = np.broadcast_to(x, (h, w))[::sub, ::sub]
    y = np.broadcast_to(y, (h, w))[::sub, ::sub]
    hit = g.hit[::sub, ::sub]
    z = np.ascontiguousarray(g.range[::sub, ::sub] / g.ray_norm[::sub, ::sub])  # 0 where no hit
    n = g.normal[::sub, ::sub]
    xz, yz = x * z, y * z
    win = max(3, p.multipath_window_px // sub | 1)
    k = (win, win)
    inv = np.float32(1.0) / np.maximum(cv2.blur(hit.astype(np.float32), k), np.float32(1e-6))
    num = (n[..., 0] * (cv2.blur(xz, k) * inv - xz) + n[..., 1] * (cv2.blur(yz, k) * inv - yz)
           + n[..., 2] * (cv2.blur(z, k) * inv - z))
    rho_bar = cv2.blur(np.ascontiguousarray(g.rho[::sub, ::sub]) * hit, k) * inv
    # divide by the half-window width in metres (z * half / f); no-hit pixels have num = 0
    s = num * np.float32(2.0 * float(K[0, 0]) / (win * sub)) / np.maximum(z, np.float32(1e-6))
    s = np.minimum(np.maximum(s, np.float32(0)), np.float32(1))
    bias = (np.float32(p.multipath_bias_m) * s * rho_bar).astype(np.float32, copy=False)
    if sub > 1:
        bias = cv2.resize(bias, (w, h), interpolation=cv2.INTER_LINEAR)
    return bias * g.hit


def measure(g: _Gbuffer, K: np.ndarray, p: ToFParams, rng: np.random.Generator):
    """Steps 1-5 on the ToF grid. Returns (measured range (H, W) float32, 0 = no return;
    measured amplitude; mixed mask)."""
    R = g.range
    A = return_amplitude(g, p)
    mixed = np.zeros(R.shape, bool)
    valid = g.hit.copy()
    if p.mixed_pixels or p.edge_filter_m > 0:
        e, nbe, jump = _edge_neighbours(R, g.hit, p.edge_jump_rel)
        if p.mixed_pixels and e.size:
            c = rng.uniform(0.5, 1.0, size=e.size).astype(np.float32)
            Rf, Af = R.ravel(), A.ravel()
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
            valid.ravel()[e[jump > p.edge_filter_m]] = False
    valid &= g.cos_inc > 0
    A_meas = A
    if p.amplitude_noise_rel > 0:
        # the noisy amplitude can only change the validity of pixels near a threshold: draw it there
        k = 1.0 + 8.0 * p.amplitude_noise_rel
        near = np.flatnonzero(((A > p.amplitude_min / k) & (A < p.amplitude_min * k))
                              | ((A > p.amplitude_max / k) & (A < p.amplitude_max * k)))
        A_meas = A.copy()
        A_meas.ravel()[near] *= 1 + np.float32(p.amplitude_noise_rel) * rng.standard_normal(near.size, dtype=np.float32)
    valid &= (A_meas >= p.amplitude_min) & (A_meas <= p.amplitude_max)
    ratio = np.float32(p.amplitude_ref) / np.maximum(A, np.float32(1e-12))
    sigma = np.float32(p.sigma0_m) * (ratio if p.noise_exponent == 1 else _pow(ratio, p.noise_exponent))
    R_meas = R + (sigma * valid) * rng.standard_normal(R.shape, dtype=np.float32)
    if p.multipath_bias_m > 0:
        R_meas = R_meas + _multipath_bias(g, K, p)
    valid &= (R_meas >= p.range_min_m) & (R_meas <= p.range_max_m)
    return (R_meas * valid).astype(np.float32, copy=False), (A * valid).astype(np.float32, copy=False), mixed & valid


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
        z = R / g.ray_norm
        return RawDepth(finalize_depth(z), {"amplitude": A, "valid": z > 0, "mixed": mixed})
    g = _gbuffer_from_rays(frame, K_t, w_t, h_t, T_wt, need_normal)
    R, A, mixed = measure(g, K_t, p, rng)
    idx = np.flatnonzero(R)
    x, y = geometry.ray_grid(K_t, w_t, h_t)
    z_t = (R.ravel()[idx] / g.ray_norm.ravel()[idx]).astype(np.float64)  # planar depth in the ToF frame
    pts_tof = np.stack([np.broadcast_to(x, (h_t, w_t)).ravel()[idx] * z_t,
                        np.broadcast_to(y, (h_t, w_t)).ravel()[idx] * z_t, z_t], axis=1)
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


