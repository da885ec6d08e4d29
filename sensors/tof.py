"""Continuous-wave time-of-flight camera with co-located active NIR illumination.

The model follows a real ToF camera's processing chain; docs/tof.md gives every step's physical
model and its vendor or literature source. Per ToF pixel (ranges R in metres from the ToF centre):

1. Return amplitude A, noise-free: diffuse NIR term plus a GGX specular term driven by the
   material's roughness (sensors.tof_radiometry), with the emitter/vignetting falloff
   cos(alpha)^n and 1/R^2. A = 1 for rho = 1 at normal incidence on axis at 1 m with exposure 1;
   every amplitude threshold is in this unit.
2. Mixed ("flying") pixels at depth discontinuities: a pixel straddling an edge integrates both
   surfaces; its phasor is the coverage-weighted sum of the two returns, which for small phase
   differences gives an amplitude-weighted mean range:
       R_m = (c A_p R_p + (1-c) A_n R_n) / (c A_p + (1-c) A_n),   A_m = c A_p + (1-c) A_n
   with A_n, R_n the neighbour across the edge (the 4-neighbour with the largest range jump; a
   no-hit neighbour has A_n = 0) and c ~ U(0.5, 1) the coverage of the pixel's own surface. An
   edge is a jump larger than `edge_jump_rel` x the nearer range.
3. Measured amplitude: A (1 + amplitude_noise_rel N(0, 1)) (drawn near the thresholds only).
4. Range noise, AMCW phase noise: sigma_R = sigma0_m (amplitude_ref / A)^noise_exponent, or with
   noise_law "shot" sigma0_m (amplitude_ref / A) sqrt(1 + (A + B) / N0), B the ambient level from the
   renderer's ambient pass (sensors.tof_ambient; 0 without the pass) and N0 the sensor's floor.
5. Multipath: traced by the renderer (`multipath: traced`, sensors.tof_multipath: the phase of light
   bounced off another surface, per frequency) or the image-space bias in concave corners
   (`multipath_bias_m`, the fallback); then, with
   `modulation_mhz`, the phase: wrapped at c / (2 f) for one frequency, unwrapped for several, a wrong
   wrap count at low amplitude (sensors.tof_phase).
6. The invalidation chain `filters` (sensors.tof_filters): low amplitude, saturation (A + B), range,
   noise (confidence), unwrap, reflectivity, flying pixels, isolated pixels, stray-light halo, in the
   preset's order; each removed pixel gets its step's O3R-like reason bit.
7. The measured point (along the ToF ray; the ToF lens is a full K plus Brown-Conrady distortion,
   scenes.distortion) is expressed as planar depth in camera 0. When the ToF grid equals camera 0's
   and the ToF is co-located, the frame's G-buffer is used directly (fast path); otherwise the ToF
   casts its own rays through `frame.raycaster` and every pixel it hit is reprojected into camera
   0 with a min z-buffer (lower ToF resolution -> sparse regular sampling, a baseline -> parallax
   shadows, as in the paper's Mixed pattern); camera 0's own distortion, when the frame carries
   `distortion` coefficients, is applied in that projection.

Constants of the presets and their sources are in configs/sensors/tof_*.yaml and docs/tof.md.
The parameters are `sensors.tof_params.ToFParams`; the ToF grid, lens, pose, rays and the
reprojection into camera 0 (step 7) are `sensors.tof_geometry`.

Extras (camera 0's grid):
    "amplitude"        float32 (H, W): noise-free amplitude of every pixel the ToF saw, also those
                       the chain invalidated (unclipped above saturation), 0 where nothing was hit;
    "invalid_reasons"  uint16 (H, W): 0 = valid, else INVALID (1) | the bit of the step that removed
                       it (sensors.tof_filters); INVALID alone = no ToF sample landed there;
    "valid"            bool, depth > 0;
    "mixed"            bool, the return came from a mixed/flying pixel.
Re-filtering a stored sample with another chain: `sensors.tof_filters.refilter`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sensors import geometry
from sensors.base import GEOMETRY_READS, ModelSpec, RawDepth, finalize_depth
from sensors.tof_ambient import ambient_level, tof_passes
from sensors.tof_filters import INVALID, apply_chain, edge_jumps, noise_sigma, noisy_amplitude
from sensors.tof_geometry import (
    is_fast_path,
    ray_grid,
    rays,
    rotated_rays,
    to_camera0,
    tof_distortion,
    tof_grid,
    tof_pose,
)
from sensors.tof_multipath import traced_shift
from sensors.tof_params import ToFParams
from sensors.tof_phase import measure_phase, measure_phase_direct
from sensors.tof_radiometry import frame_materials, hit_materials, return_amplitude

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
    roughness: np.ndarray | None = None  # None = unknown (diffuse term only)
    metallic: np.ndarray | None = None
    # cast rays: world normals (N, 3) and R_world_tof, turned into the ToF frame only where needed
    normal_world: np.ndarray | None = None
    R_world_tof: np.ndarray | None = None
    ambient: np.ndarray | None = None  # B, the ambient level (amplitude unit); None = not modelled
    frame: object = None  # the frame, for passes read after the amplitude (traced multipath)

    def normals(self, sub: int) -> np.ndarray:
        """(H, W, 3)[::sub, ::sub] float32 normals in the ToF frame (the multipath estimate reads
        every sub-th pixel only, so cast normals are rotated there only: R^T n, in float64)."""
        if self.normal is not None:
            return self.normal[::sub, ::sub]
        h, w = self.range.shape
        n = self.normal_world.reshape(h, w, 3)[::sub, ::sub]
        hs, ws = n.shape[:2]
        n = np.asarray(n, np.float64).reshape(-1, 3)
        return geometry.rotate(self.R_world_tof.T, n).astype(np.float32).reshape(hs, ws, 3)


def _gbuffer_from_frame(frame, K: np.ndarray, dist, p: ToFParams, need_normal: bool) -> _Gbuffer:
    x, y = rays(K, frame.width, frame.height, dist)
    norm = np.sqrt(x * x + y * y + 1.0)
    z = frame.depth.astype(np.float32, copy=False)
    hit = z > 0
    n = frame.normal.astype(np.float32, copy=False)
    cos_inc = -(n[..., 0] * x + n[..., 1] * y + n[..., 2]) / norm
    rough, metal = frame_materials(frame) if p.specular else (None, None)
    return _Gbuffer(range=z * norm, hit=hit, cos_inc=cos_inc,
                    rho=frame.nir_reflectance.astype(np.float32, copy=False), ray_norm=norm,
                    normal=n if need_normal else None, roughness=rough, metallic=metal)


def _gbuffer_from_rays(frame, K: np.ndarray, w: int, h: int, dist, T_wt: np.ndarray, p: ToFParams,
                       need_normal: bool) -> _Gbuffer:
    if frame.raycaster is None:
        raise ValueError("ToF grid differs from camera 0 (or has a baseline) and the frame has no raycaster")
    grid = ray_grid(K, w, h, dist)
    R_wt = T_wt[:3, :3]
    # world directions R (x, y, 1) / |(x, y, 1)|, as a (N, 3) view of (3, N) rows: contiguous per component
    dirs_w = rotated_rays(R_wt, grid)
    dirs_w /= grid.norm64
    dirs_w = dirs_w.reshape(3, h * w).T
    # one origin for every ray, as a stride-0 view: a caster may trace such a bundle as coherent rays
    origins = np.broadcast_to(T_wt[:3, 3], dirs_w.shape)
    hits = frame.raycaster.cast(origins, dirs_w)
    hit = np.asarray(hits.hit, bool)
    rng_ = np.where(hit, np.asarray(hits.range, np.float32), np.float32(0))
    nrm_w = np.asarray(hits.normal)
    # -n.d in float64 (a float32 normal is widened exactly), rounded once to float32
    cos64 = nrm_w[:, 0] * dirs_w[:, 0]
    cos64 += nrm_w[:, 1] * dirs_w[:, 1]
    cos64 += nrm_w[:, 2] * dirs_w[:, 2]
    cos_inc = cos64.astype(np.float32)
    np.negative(cos_inc, out=cos_inc)
    rough, metal = hit_materials(frame, hits) if p.specular else (None, None)
    return _Gbuffer(range=rng_.reshape(h, w), hit=hit.reshape(h, w), cos_inc=cos_inc.reshape(h, w),
                    rho=np.asarray(hits.nir_reflectance, np.float32).reshape(h, w),
                    ray_norm=grid.norm, normal=None,
                    roughness=None if rough is None else rough.reshape(h, w),
                    metallic=None if metal is None else metal.reshape(h, w),
                    normal_world=nrm_w if need_normal else None, R_world_tof=R_wt)


def amplitude(g: _Gbuffer, K: np.ndarray, p: ToFParams, cos_off: np.ndarray | None = None) -> np.ndarray:
    """Noise-free amplitude A (step 1), 0 where nothing was hit; cos_off = 1 / ray_norm if the caller has it."""
    if cos_off is None:
        cos_off = np.float32(1.0) / g.ray_norm
    return return_amplitude(g.rho, g.cos_inc, cos_off, g.range, g.hit, p,
                            g.roughness, g.metallic, ifov=1.0 / float(K[0, 0]))


def _multipath_bias(g: _Gbuffer, K: np.ndarray, dist, p: ToFParams) -> np.ndarray:
    """Positive range bias (metres) in concave regions (step 5 of the module docstring), from
    window means of the ToF-frame points (box filters; no-hit pixels carry zeros), evaluated on
    every second pixel and interpolated back (the bias varies on the window's scale).

    For each pixel with point P and normal N, the window mean Q of neighbouring points gives
    s = N.(Q - P) / r (r = window half-width in metres), positive only where neighbours lie in front
    of the tangent plane (concave); bias = multipath_bias_m * clip(s, 0, 1) * mean window rho_NIR
    (light bounced off a facing surface arrives late; Toelgyessy et al. 2021, docs/tof.md)."""
    h, w = g.range.shape
    sub = 2 if min(h, w) >= 8 * p.multipath_window_px else 1
    x, y = rays(K, w, h, dist)
    x = np.broadcast_to(x, (h, w))[::sub, ::sub]
    y = np.broadcast_to(y, (h, w))[::sub, ::sub]
    hit = g.hit[::sub, ::sub]
    z = np.ascontiguousarray(g.range[::sub, ::sub] / np.broadcast_to(g.ray_norm, (h, w))[::sub, ::sub])
    n = g.normals(sub)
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


@dataclass
class Measurement:
    """One ToF exposure on its own grid ((H, W) each)."""

    range: np.ndarray  # float32 noise-free range (after mixing), 0 = no hit
    measured: np.ndarray  # float32 measured range (noise, multipath); meaningful where valid
    amplitude: np.ndarray  # float32 noise-free amplitude of every hit pixel (after mixing), 0 = no hit
    valid: np.ndarray  # bool
    reasons: np.ndarray  # uint16 reason bits, 0 = valid
    mixed: np.ndarray  # bool
    hit: np.ndarray  # bool: a surface facing the ToF was hit


def measure(g: _Gbuffer, K: np.ndarray, p: ToFParams, rng: np.random.Generator, dist=()) -> Measurement:
    """Steps 1-6 of the module docstring on the ToF grid."""
    R = g.range
    cos_off = np.float32(1.0) / g.ray_norm  # cos of each pixel's off-axis angle
    A = amplitude(g, K, p, cos_off)
    mixed = np.zeros(R.shape, bool)
    hit = g.hit & (g.cos_inc > 0)
    need_edges = p.mixed_pixels or ("flying" in p.filters and p.edge_filter_m > 0)
    edges = edge_jumps(R, g.hit, p.edge_jump_rel) if need_edges else None
    per_pixel = p.noise_draws == "pixel"  # every draw over the whole grid (ToFParams.noise_draws)
    cover = None
    if per_pixel and p.mixed_pixels:
        cover = rng.random(R.shape, dtype=np.float32)  # U(0, 1) per pixel, scaled to U(0.5, 1) where used
    if p.mixed_pixels and edges[0].size:
        e, nbe, _ = edges
        if cover is not None:
            c = cover.ravel()[e]
            c *= np.float32(0.5)
            c += np.float32(0.5)
        else:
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
    A_meas = noisy_amplitude(A, p, rng, per_pixel)
    # noise on every pixel (no-hit ones are invalid from the start, whatever their value)
    sigma = noise_sigma(A, p, g.ambient)
    chi = None
    if p.modulation_mhz:
        draw = rng.standard_normal(R.shape, dtype=np.float32)
        shift = traced_shift(g.frame, p, A, R, g.rho, cos_off, hit) if p.multipath == "traced" else None
        R_true = R + _multipath_bias(g, K, dist, p) if p.multipath_bias_m > 0 and shift is None else R
        if per_pixel:
            R_meas, chi = measure_phase_direct(R_true, sigma, draw, p.modulation_mhz, rng, shift,
                                               need_chi="unwrap" in p.filters and p.unwrap_max_chi > 0)
        else:
            R_meas, chi = measure_phase(R_true, sigma, draw, p.modulation_mhz, rng, shift)
    else:
        R_meas = sigma
        R_meas *= rng.standard_normal(R.shape, dtype=np.float32)
        R_meas += R
        if p.multipath_bias_m > 0:
            R_meas = R_meas + _multipath_bias(g, K, dist, p)
    valid, reasons = apply_chain(p, R_meas, A_meas, hit, cos_off=cos_off, edges=edges,
                                 A_true=A, ambient=g.ambient, chi=chi)
    return Measurement(range=R, measured=R_meas, amplitude=A, valid=valid, reasons=reasons, mixed=mixed & valid,
                       hit=hit)


def simulate_tof(frame, p: ToFParams, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
    """Simulate one ToF frame and express it as planar depth in camera 0 (module docstring)."""
    if depth is not None:
        raise ValueError("ToF is a source sensor: it measures the scene and cannot act on another model's depth")
    K_t, w_t, h_t = tof_grid(frame, p)
    dist = tof_distortion(frame, p)
    T_wt = tof_pose(frame, p)
    need_normal = p.multipath_bias_m > 0  # the image-space estimate (also the traced one's fallback)
    if is_fast_path(frame, p, K_t, w_t, h_t, T_wt):
        g = _gbuffer_from_frame(frame, K_t, dist, p, need_normal)
        g.ambient = ambient_level(frame, p, np.float32(1.0) / g.ray_norm, g.hit, g.rho)
        g.frame = frame
        m = measure(g, K_t, p, rng, dist)
        z = m.measured * m.valid
        z /= g.ray_norm
        return RawDepth(finalize_depth(z), {"amplitude": m.amplitude, "invalid_reasons": m.reasons,
                                            "valid": z > 0, "mixed": m.mixed})
    g = _gbuffer_from_rays(frame, K_t, w_t, h_t, dist, T_wt, p, need_normal)
    g.ambient = ambient_level(frame, p, np.float32(1.0) / g.ray_norm, g.hit, g.rho)
    g.frame = frame
    m = measure(g, K_t, p, rng, dist)
    # every pixel the ToF hit goes through the z-buffer (an invalid return still occludes what lies
    # behind it in camera 0); the winners carry depth (if valid), amplitude and reasons
    grid = ray_grid(K_t, w_t, h_t, dist)
    r_pos = np.where(m.valid, m.measured, m.range)  # invalid returns are placed at their true range
    r_pos /= g.ray_norm
    # planar depth in the ToF frame; a pixel without a return becomes a NaN point, which the z-buffer skips
    # (so the winners index the ToF grid itself: no gathers of 300k rows into and out of the hit subset)
    z_t = np.where(m.hit, r_pos, np.float32(np.nan)).astype(np.float64)
    T_cam_tof = np.linalg.inv(np.asarray(frame.T_world_cam, np.float64)) @ T_wt
    pts_cam = to_camera0(T_cam_tof, grid, z_t)
    zc, src, pix = geometry.zbuffer_camera0(pts_cam, frame)
    if p.reproject_fill:
        zc, src, pix = fill_gaps(zc, src, pix, p.edge_jump_rel)
    shape = frame.depth.shape
    amp = np.zeros(shape, np.float32)
    amp.ravel()[pix] = m.amplitude.ravel()[src]
    reasons = np.full(shape, INVALID, np.uint16)
    reasons.ravel()[pix] = m.reasons.ravel()[src]
    ok = m.valid.ravel()[src]
    z = np.zeros(shape, np.float32)
    z.ravel()[pix[ok]] = zc.ravel()[pix[ok]]
    mix = np.zeros(shape, bool)
    mix.ravel()[pix] = m.mixed.ravel()[src]
    z = finalize_depth(z)
    return RawDepth(z, {"amplitude": amp, "invalid_reasons": reasons, "valid": z > 0, "mixed": mix})


def fill_gaps(zc: np.ndarray, src: np.ndarray, pix: np.ndarray, jump_rel: float):
    """One-pixel gaps of the reprojection into camera 0 (`reproject_fill`): a camera-0 pixel that no ToF
    sample landed in, between two that did (left and right, or above and below) whose planar depths agree
    within `jump_rel` of the nearer (one surface; a parallax shadow's jump is never bridged), takes the
    nearer of the two samples (its depth, validity, amplitude and reasons), as a depth camera's registration
    to a colour camera rasterizes each depth pixel's footprint rather than its centre point. Without it a
    ToF grid as fine as camera 0's, seen from a baseline, leaves a gap beside every pair of samples that
    the range noise moved into one camera-0 pixel.

    zc: (H, W) float32 planar depth of the z-buffer's winners (0 = none); src, pix: the winners' ToF
    indices and flat camera-0 pixels (`sensors.geometry.zbuffer_splat`). Returns (zc, src, pix) with the
    filled pixels' depths written and their (source, pixel) pairs appended."""
    h, w = zc.shape
    own = np.full(h * w, -1, np.int64)
    own[pix] = src
    empty = np.flatnonzero(own < 0)
    if empty.size == 0:
        return zc, src, pix
    zf = zc.reshape(-1)
    row, col = np.divmod(empty, w)
    best_z = np.full(empty.size, np.inf, np.float32)
    best_src = np.full(empty.size, -1, np.int64)
    for step, inside in ((1, (col > 0) & (col < w - 1)), (w, (row > 0) & (row < h - 1))):
        k = np.flatnonzero(inside)
        e = empty[k]
        a, b = own[e - step], own[e + step]
        za, zb = zf[e - step], zf[e + step]
        near = np.minimum(za, zb)
        ok = (a >= 0) & (b >= 0) & (np.abs(za - zb) <= np.float32(jump_rel) * near) & (near < best_z[k])
        k = k[ok]
        best_z[k] = near[ok]
        best_src[k] = np.where(za[ok] <= zb[ok], a[ok], b[ok])
    fill = np.flatnonzero(best_src >= 0)
    if fill.size == 0:
        return zc, src, pix
    zc = zc.copy()
    zc.reshape(-1)[empty[fill]] = best_z[fill]
    return zc, np.concatenate([src, best_src[fill]]), np.concatenate([pix, empty[fill]])


def tof_reads(params: ToFParams) -> tuple[str, ...]:
    """The geometry, and the material maps when the specular term is on (ToF and Mixed)."""
    return GEOMETRY_READS + (("roughness", "metallic") if getattr(params, "specular", False) else ())


MODEL = ModelSpec(ToFParams, simulate_tof, True, tof_reads, tof_passes)
