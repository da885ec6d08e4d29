"""The ToF camera's invalidation chain and its per-pixel reason bits (docs/tof.md, "Filter chain").

A real ToF camera runs a fixed sequence of validity tests before it outputs depth and flags every
removed pixel with the reason (ifm O3R confidence image; Basler blaze confidence threshold and
outlier removal; Azure Kinect invalidation; Vzense confidence / flying-pixel filters). Here the
sequence is the preset's `filters` tuple, run in order; each step looks only at pixels still valid
after the steps before it and sets its own bit on the pixels it removes, so a pixel's reason is the
step that removed it. Steps and their bits (values of the O3R confidence image, docs/tof.md):

    low_amplitude  A_meas < amplitude_min (also: no surface hit, back-facing)   LOWAMP        8
    saturation     A_meas + B > amplitude_max (B: ambient level, 0 without it)  SATURATED     2
    range          measured range outside [range_min_m, range_max_m]           INVALID_RANGE 64
    noise          predicted range sigma (with B) > max_noise_m (0 = off)      LOWAMP        8
    unwrap         frequencies disagree after unwrapping: chi > unwrap_max_chi UNWRAP        1024
                   (0 = off; sensors.tof_phase)
    reflectivity   estimated reflectance A R^2 / (exposure cos^n alpha)        REFLECTIVITY  2048
                   < reflectivity_min (0 = off)
    flying         edge pixel whose range jump to a 4-neighbour > edge_filter_m MIXEDPIXEL   16384
                   (0 = off)
    isolated       fewer than isolated_min_neighbours valid 8-neighbours       ISOLATED      512
                   (0 = off)
    halo           stray light from saturated regions (Gaussian PSF of width   DYNAMIC_AMP   4096
                   halo_sigma_px, fraction halo_fraction) > halo_ratio x own A
                   (halo_fraction 0 = off)

Every invalid pixel also carries INVALID (1), as on the O3R; 0 = valid. A camera-0 pixel that no
ToF sample reached (resolution gap, parallax shadow, sky on the reprojection path) is INVALID only.

`apply_chain` works on the ToF's own grid from (range, amplitude, hit); `refilter` re-applies a
preset's chain to a stored shard sample (depth, amplitude in camera 0's grid), so a user can
re-choose filters without rendering again.
"""

from __future__ import annotations

import cv2
import numpy as np

from sensors.tof_radiometry import small_pow

INVALID = 1
SATURATED = 2
LOWAMP = 8
INVALID_RANGE = 64
ISOLATED = 512
UNWRAP = 1024  # the O3R's CONF_UNPLAUSIBLE bit: the frequencies' distances do not agree (docs/tof.md)
REFLECTIVITY = 2048
DYNAMIC_AMPLITUDE = 4096
MIXEDPIXEL = 16384

STEPS = ("low_amplitude", "saturation", "range", "noise", "unwrap", "reflectivity", "flying", "isolated", "halo")
STEP_BIT = {"low_amplitude": LOWAMP, "saturation": SATURATED, "range": INVALID_RANGE, "noise": LOWAMP,
            "unwrap": UNWRAP, "reflectivity": REFLECTIVITY, "flying": MIXEDPIXEL, "isolated": ISOLATED,
            "halo": DYNAMIC_AMPLITUDE}
BIT_NAMES = {INVALID: "invalid", SATURATED: "saturated", LOWAMP: "low amplitude / noise",
             INVALID_RANGE: "outside range", ISOLATED: "isolated", UNWRAP: "unwrap", REFLECTIVITY: "reflectivity",
             DYNAMIC_AMPLITUDE: "stray-light halo", MIXEDPIXEL: "mixed / flying pixel"}
DEFAULT_STEPS = ("low_amplitude", "saturation", "range", "flying", "isolated", "halo")

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_RING8 = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], np.float32)


def noise_sigma(A: np.ndarray, p, B: np.ndarray | None = None) -> np.ndarray:
    """Predicted range noise (metres) of a return of amplitude A over an ambient level B (both in the
    amplitude unit; docs/tof.md, "Noise"). noise_law "power": sigma0_m (amplitude_ref / A)^noise_exponent
    (B not used); "shot": sigma_R = k sqrt(A + B + N0) / A, the AMCW shot-noise law with the sensor's own
    floor N0 = noise_floor, with k = sigma0_m amplitude_ref / sqrt(N0) so that it is the "power" law of
    exponent 1 where the floor dominates (A + B << N0): sigma0_m (amplitude_ref / A) sqrt(1 + (A + B) / N0)."""
    ratio = np.float32(p.amplitude_ref) / np.maximum(A, np.float32(1e-12))
    if getattr(p, "noise_law", "power") == "shot":
        load = np.maximum(A, np.float32(0)) if B is None else np.maximum(A, np.float32(0)) + B
        load = load * np.float32(1.0 / p.noise_floor)
        load += np.float32(1)
        np.sqrt(load, out=load)
        load *= ratio
        load *= np.float32(p.sigma0_m)
        return load
    if p.noise_exponent == 1:
        return np.float32(p.sigma0_m) * ratio
    return np.float32(p.sigma0_m) * np.power(ratio, np.float32(p.noise_exponent))


def noisy_amplitude(A: np.ndarray, p, rng: np.random.Generator, per_pixel: bool = False) -> np.ndarray:
    """Measured amplitude A (1 + amplitude_noise_rel N(0, 1)). The noise can only change a pixel's
    fate near a threshold (amplitude_min, amplitude_max), so it is applied only within 8 sigma of one;
    elsewhere the measured amplitude equals A (same validity, a fraction of the cost). per_pixel
    (`noise_draws: pixel`): the draw covers the whole grid, so a pixel's draw does not depend on how
    many others are near a threshold; else only the near pixels are drawn."""
    if p.amplitude_noise_rel <= 0:
        return A
    k = 1.0 + 8.0 * p.amplitude_noise_rel
    near = np.flatnonzero(((A > p.amplitude_min / k) & (A < p.amplitude_min * k))
                          | ((A > p.amplitude_max / k) & (A < p.amplitude_max * k)))
    out = A.copy()
    n = rng.standard_normal(A.shape, dtype=np.float32).ravel()[near] if per_pixel else \
        rng.standard_normal(near.size, dtype=np.float32)
    out.ravel()[near] *= 1 + np.float32(p.amplitude_noise_rel) * n
    return out


def edge_jumps(R: np.ndarray, hit: np.ndarray, jump_rel: float):
    """Depth discontinuities: hit pixels with a 4-neighbour that is a no-hit or whose range differs
    by more than `jump_rel` x the nearer range. Returns (edge pixel flat indices, the flat index of
    the neighbour across the largest jump, that jump in metres (inf for a no-hit neighbour))."""
    h, w = R.shape
    big = np.float32(3.0e38)
    r_far = cv2.dilate(np.where(hit, R, 0).astype(np.float32, copy=False), _CROSS, borderType=cv2.BORDER_REPLICATE)
    r_near = cv2.erode(np.where(hit, R, big).astype(np.float32, copy=False), _CROSS, borderType=cv2.BORDER_REPLICATE)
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


def _remove(reasons: np.ndarray, valid: np.ndarray, bad: np.ndarray, bit: int) -> None:
    """Invalidate `bad & valid` with `bit` (in place): only the first step to remove a pixel marks it."""
    np.bitwise_or(reasons, np.uint16(bit | INVALID), out=reasons, where=bad & valid)
    valid &= ~bad


def apply_chain(p, R: np.ndarray, A_meas: np.ndarray, hit: np.ndarray, *, cos_off: np.ndarray | None = None,
                edges=None, A_true: np.ndarray | None = None, ambient: np.ndarray | None = None,
                chi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run the preset's `filters` in order on one ToF grid.

    R: measured range (metres, (H, W) float32; anything where `hit` is False); A_meas: measured
    amplitude (0 where nothing returned); hit: a surface was hit (a back-facing or no-hit pixel has
    A = 0 and falls to low_amplitude); cos_off: cos of each pixel's off-axis angle (reflectivity
    step; 1 when None); edges: `edge_jumps(...)` result if the caller has it (flying step);
    A_true: amplitude before saturation / noise, for the halo's stray light (A_meas when None);
    ambient: the ambient level B (amplitude unit; saturation and noise steps), None = 0; chi: the
    unwrapping disagreement (sensors.tof_phase; unwrap step), None = frequencies not modelled.
    Returns (valid bool, reasons uint16)."""
    valid = hit.copy()
    reasons = (~hit).astype(np.uint16)
    reasons *= np.uint16(LOWAMP | INVALID)
    for step in p.filters:
        if step == "low_amplitude":
            _remove(reasons, valid, ~(A_meas >= p.amplitude_min), LOWAMP)
        elif step == "saturation":
            _remove(reasons, valid, (A_meas if ambient is None else A_meas + ambient) > p.amplitude_max, SATURATED)
        elif step == "range":
            _remove(reasons, valid, ~((R >= p.range_min_m) & (R <= p.range_max_m)), INVALID_RANGE)
        elif step == "noise" and p.max_noise_m > 0:
            _remove(reasons, valid, noise_sigma(A_meas, p, ambient) > p.max_noise_m, LOWAMP)
        elif step == "unwrap" and getattr(p, "unwrap_max_chi", 0) > 0 and chi is not None:
            _remove(reasons, valid, ~(chi <= p.unwrap_max_chi), UNWRAP)
        elif step == "reflectivity" and p.reflectivity_min > 0:
            # rho_est < min  <=>  A R^2 < min exposure cos^n (no division on every pixel)
            lim = np.float32(p.reflectivity_min * p.exposure)
            if cos_off is not None:
                lim = lim * small_pow(cos_off, p.falloff_exponent)
            _remove(reasons, valid, A_meas * R * R < lim, REFLECTIVITY)
        elif step == "flying" and p.edge_filter_m > 0:
            e, _, jump = edges if edges is not None else edge_jumps(R, hit, p.edge_jump_rel)
            bad = np.zeros(R.shape, bool)
            bad.ravel()[e[jump > p.edge_filter_m]] = True
            _remove(reasons, valid, bad, MIXEDPIXEL)
        elif step == "isolated" and p.isolated_min_neighbours > 0:
            n = cv2.filter2D(valid.astype(np.float32), -1, _RING8, borderType=cv2.BORDER_CONSTANT)
            _remove(reasons, valid, n < p.isolated_min_neighbours - 0.5, ISOLATED)
        elif step == "halo" and p.halo_fraction > 0:
            src = A_meas if A_true is None else A_true
            sat = hit & (src > p.amplitude_max)
            if sat.any():
                stray = np.float32(p.halo_fraction) * cv2.GaussianBlur(
                    np.where(sat, src, 0).astype(np.float32), (0, 0), p.halo_sigma_px, borderType=cv2.BORDER_CONSTANT)
                _remove(reasons, valid, stray > np.float32(p.halo_ratio) * A_meas, DYNAMIC_AMPLITUDE)
    return valid, reasons


def refilter(depth: np.ndarray, amplitude: np.ndarray, params, K: np.ndarray, rng: np.random.Generator | None = None,
             add_noise: bool = False):
    """Re-apply `params`' filter chain to a stored sample in camera 0's grid (a shard's exact depth
    or a ToF's raw depth, and the ToF's `amp_<name>` amplitude column): returns `RawDepth` with the
    new depth (0 where invalid) and extras "amplitude" (as given) and "invalid_reasons" (uint16).

    depth: (H, W) float32 planar metres, 0 = no surface (with the exact depth, every pixel the ToF
        saw is there, so filters can be relaxed as well as tightened); amplitude: (H, W) float32,
        the ToF's noise-free amplitude of every pixel it saw, 0 where nothing was hit; K: camera 0's
        intrinsics (planar depth -> range along the ray).
    rng: draws the amplitude noise near the thresholds and, with `add_noise`, the range noise of
        the preset's law (use it on exact depth; leave it off on a ToF's already noisy depth).
    The radiometry (amplitude) and the mixed-pixel blending are not redone: they are in the stored
    amplitude and depth. Pixels with amplitude 0 stay invalid (LOWAMP: nothing was measured there)."""
    from sensors.base import RawDepth, finalize_depth
    from sensors.geometry import ray_grid

    depth = np.asarray(depth, np.float32)
    A = np.asarray(amplitude, np.float32)
    if depth.ndim != 2 or depth.shape != A.shape:
        raise ValueError(f"refilter: depth {depth.shape} and amplitude {A.shape} must be the same (H, W)")
    h, w = depth.shape
    x, y = ray_grid(np.asarray(K, np.float64), w, h)
    norm = np.sqrt(x * x + y * y + 1.0).astype(np.float32)
    hit = (depth > 0) & (A > 0)
    R = depth * norm
    A_meas = A if rng is None else noisy_amplitude(A, params, rng)
    if add_noise:
        if rng is None:
            raise ValueError("refilter: add_noise needs an rng")
        R = R + (noise_sigma(A, params) * hit) * rng.standard_normal(R.shape, dtype=np.float32)
    edges = edge_jumps(R, hit, params.edge_jump_rel) if ("flying" in params.filters and params.edge_filter_m > 0) \
        else None
    valid, reasons = apply_chain(params, R, A_meas, hit, cos_off=np.float32(1.0) / norm, edges=edges, A_true=A)
    z = finalize_depth(np.where(valid, R / norm, 0).astype(np.float32))
    return RawDepth(z, {"amplitude": A, "invalid_reasons": reasons, "valid": z > 0})


def reason_counts(reasons: np.ndarray) -> dict[str, int]:
    """Pixels per reason bit (for reports): {bit name: count}."""
    r = np.asarray(reasons)
    return {name: int(np.count_nonzero(r & bit)) for bit, name in BIT_NAMES.items()}
