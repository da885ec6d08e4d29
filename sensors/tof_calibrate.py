"""Fit a ToF preset to a user's captures (`sensors calibrate-tof`; docs/tof.md, "Calibration from captures").

Input: a few frames of a static, matte, roughly planar target (a wall, the floor, a grey card) as
the camera outputs them: raw depth (planar metres, 0 = invalid), the amplitude / IR image (the
camera's unit), the pinhole K (+ distortion) and, when known, the ground-truth depth; without it
the dominant plane is fitted (RANSAC, then least squares) and taken as the truth.

Fitted (amplitudes in the camera's unit; the preset's `exposure` becomes "camera units per
normalised unit", so every amplitude parameter is in the camera's unit):
- exposure and falloff_exponent: least squares of log(A R^2 / (rho cos theta)) = log(exposure) +
  n log(cos alpha) over valid pixels (needs the target's NIR reflectance rho; without it the
  base preset's exposure and falloff are kept and the amplitude is taken to be in its unit);
- amplitude_min and amplitude_noise_rel: probit fit of P(valid | A) = Phi((ln A - ln A_min) / s)
  on pixels with a surface in range (the measured amplitude A (1 + s eps) crosses A_min);
- amplitude_max: between the largest valid and the smallest saturated amplitude, when pixels
  brighter than every valid one are invalid (else the base's, in the fitted unit);
- the noise law (sensors.tof_noise_fit): the shot law sigma0_m (amplitude_ref / A) sqrt(1 + (A + B) / N0),
  B from the captures' optional `ambient` image, by linear least squares of sigma^2 A^2 on A + B (N0 needs
  captures where A + B reaches it: near or bright targets, or ambient light), else the power law
  sigma0_m (amplitude_ref / A)^noise_exponent by log-log least squares; per bin, the robust (1.4826 MAD)
  range residual;
- isolated_min_neighbours: the threshold whose simulated chain (sensors.tof_filters.refilter on
  the captures' truth with the fitted law) best matches the observed histogram of valid
  8-neighbour counts.
The other settings (grid, range, reflectivity gate, flying pixels, halo, multipath) are the base
preset's; the report lists what was fitted and the fit residuals.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from scenes import distortion as lens
from sensors import tof_filters as tf
from sensors.errors import CalibrationError
from sensors.tof import ToFParams
from sensors.tof_capture import Capture, load_capture, write_preset
from sensors.tof_noise_fit import fit_noise_law

__all__ = ["CalibrationError", "Capture", "FitResult", "fit_tof", "load_capture", "write_preset"]


@dataclass
class FitResult:
    params: ToFParams
    report: dict = field(default_factory=dict)


def _rays(c: Capture):
    h, w = c.depth.shape
    x, y = lens.pixel_ray_grid(c.K, w, h, c.distortion)
    return x, y


def fit_plane(c: Capture, rng: np.random.Generator, iters: int = 300, tol_m: float = 0.05):
    """(n, d) of the dominant plane n.X = d (|n| = 1, d > 0) through the valid points: RANSAC
    with a `tol_m` inlier band, then least squares on the inliers, re-selected twice within
    4 robust sigma of the plane (the noise grows with distance, so one band does not fit all)."""
    x, y = _rays(c)
    v = c.depth > 0
    if v.sum() < 100:
        raise CalibrationError(f"{c.name}: fewer than 100 valid depth pixels, cannot fit a plane")
    z = c.depth[v].astype(np.float64)
    P = np.stack([x[v] * z, y[v] * z, z], axis=1)
    best, best_n = None, -1
    for _ in range(iters):
        a, b, cc = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, cc - a)
        nn = np.linalg.norm(n)
        if nn < 1e-12:
            continue
        n /= nn
        inl = np.abs(P @ n - n @ a) < tol_m
        if inl.sum() > best_n:
            best, best_n = inl, int(inl.sum())
    for _ in range(3):
        Q = P[best]
        cen = Q.mean(axis=0)
        n = np.linalg.svd(Q - cen, full_matrices=False)[2][-1]
        d = float(n @ cen)
        e = P @ n - d
        sig = 1.4826 * float(np.median(np.abs(e[best])))
        best = np.abs(e) < max(4 * sig, 1e-4)
    best_n = int(best.sum())
    if d < 0:
        n, d = -n, -d
    if best_n < 0.5 * len(P):
        raise CalibrationError(f"{c.name}: no dominant plane (best plane holds {best_n} of {len(P)} valid pixels); "
                               "give the ground-truth depth or capture a flat target")
    return n, d


def truth(c: Capture, rng: np.random.Generator):
    """(planar gt depth, cos of the incidence angle) per pixel; from `c.gt` (normals by finite
    differences of the back-projected points) or from the fitted plane."""
    x, y = _rays(c)
    norm = np.sqrt(x * x + y * y + 1.0)
    if c.gt is not None:
        z = np.asarray(c.gt, np.float64)
        P = np.stack([x * z, y * z, z], axis=-1)
        du = np.gradient(P, axis=1)
        dv = np.gradient(P, axis=0)
        n = np.cross(du, dv)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        cos = np.abs((n[..., 0] * x + n[..., 1] * y + n[..., 2]) / norm)
        return np.where(z > 0, z, 0.0), cos
    n, d = fit_plane(c, rng)
    den = n[0] * x + n[1] * y + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(den > 1e-6, d / den, 0.0)
    cos = np.abs(den) / norm
    return z, cos


def _binned(logA, valid, lo, hi, nbins):
    edges = np.linspace(lo, hi, nbins + 1)
    k = np.digitize(logA, edges) - 1
    inb = (k >= 0) & (k < nbins)
    cnt = np.bincount(k[inb], minlength=nbins)
    frac = np.bincount(k[inb], weights=valid[inb].astype(np.float64), minlength=nbins) / np.maximum(cnt, 1)
    return 0.5 * (edges[1:] + edges[:-1]), cnt, frac


def _probit_fit(logA: np.ndarray, valid: np.ndarray):
    """(ln A_min, s) of P(valid | ln A) = Phi((ln A - ln A_min) / s): the 50 % crossing on coarse
    bins, then least squares on the probits of fine bins (3-97 % valid) around it; s = 0 for a step."""
    from statistics import NormalDist

    if not valid.any() or valid.all():
        raise CalibrationError("no transition between valid and invalid pixels in amplitude: capture a target that "
                               "fades out (a dark card, a far wall, or the image corners)")
    lo, hi = np.quantile(logA, [0.001, 0.999])
    mid, cnt, frac = _binned(logA, valid, lo, hi, 30)
    ok = cnt >= 10
    cross = mid[ok][np.argmin(np.abs(frac[ok] - 0.5))]
    mid, cnt, frac = _binned(logA, valid, cross - 0.4, cross + 0.4, 80)
    use = (cnt >= 20) & (frac > 0.03) & (frac < 0.97)
    if use.sum() >= 3:
        q = np.array([NormalDist().inv_cdf(f) for f in frac[use]])
        w = np.sqrt(cnt[use])
        A = np.stack([mid[use], np.ones(use.sum())], axis=1) * w[:, None]
        slope, icpt = np.linalg.lstsq(A, q * w, rcond=None)[0]
        if slope > 0:
            return -icpt / slope, 1.0 / slope
    # a sharp step: the midpoint of the bins on either side of the crossing
    up = mid[(cnt > 0) & (frac >= 0.5)]
    down = mid[(cnt > 0) & (frac < 0.5)]
    if up.size and down.size:
        return 0.5 * (up.min() + down[down < up.min()].max(initial=up.min())), 0.0
    return float(cross), 0.0


def fit_tof(captures: list[Capture], base: ToFParams, reflectance: float | None = None, seed: int = 0,
            noise_law: str = "auto") -> FitResult:
    """Fit the preset (module docstring) from `captures`, starting from `base`; `noise_law` "auto", "shot" or
    "power" (sensors.tof_noise_fit)."""
    if not captures:
        raise CalibrationError("no captures given")
    rng = np.random.default_rng(seed)
    shape0, K0 = captures[0].depth.shape, np.asarray(captures[0].K, np.float64)
    rows = []  # per capture: dict of flat arrays
    for c in captures:
        if c.depth.ndim != 2 or c.depth.shape != c.amplitude.shape:
            raise CalibrationError(f"{c.name}: depth {c.depth.shape} and amplitude {c.amplitude.shape} must be the "
                                   "same (H, W)")
        if c.depth.shape != shape0 or not np.allclose(c.K, K0):
            raise CalibrationError(f"{c.name}: every capture must come from the same camera (size and K)")
        if not (np.all(np.isfinite(c.depth)) and np.all(np.isfinite(c.amplitude))):
            raise CalibrationError(f"{c.name}: depth and amplitude must be finite (0 = invalid depth)")
        z_gt, cos_inc = truth(c, rng)
        x, y = _rays(c)
        norm = np.sqrt(x * x + y * y + 1.0)
        edge = cv2.dilate(_edge_mask(z_gt).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        rows.append(dict(cap=c, z_gt=z_gt, cos_inc=cos_inc, norm=norm, edge=edge))

    # 1. exposure and falloff (amplitude unit)
    exposure, falloff = base.exposure, base.falloff_exponent
    if reflectance is not None:
        if not 0 < reflectance <= 1:
            raise CalibrationError(f"reflectance must be in (0, 1], got {reflectance}")
        ys, xs = [], []
        for r in rows:
            c = r["cap"]
            m = (c.depth > 0) & (c.amplitude > 0) & ~r["edge"] & (r["cos_inc"] > 0.2)
            R = r["z_gt"][m] * r["norm"][m]
            ys.append(np.log(c.amplitude[m] * R * R / (reflectance * r["cos_inc"][m])))
            xs.append(np.log(1.0 / r["norm"][m]))
        yv, xv = np.concatenate(ys), np.concatenate(xs)
        if yv.size < 100:
            raise CalibrationError("fewer than 100 valid pixels with amplitude to fit the exposure")
        if np.ptp(xv) > 0.02:
            falloff, icpt = np.linalg.lstsq(np.stack([xv, np.ones_like(xv)], axis=1), yv, rcond=None)[0]
            falloff = max(float(falloff), 0.0)
        else:  # too narrow a field of view to see the falloff: keep the base's exponent
            icpt = float(np.median(yv - falloff * xv))
        exposure = float(np.exp(icpt))
    unit = exposure / base.exposure  # camera units per base-preset unit

    # 2. amplitude threshold and amplitude noise
    la, vv = [], []
    for r in rows:
        c = r["cap"]
        R = r["z_gt"] * r["norm"]
        m = (r["z_gt"] > 0) & (c.amplitude > 0) & ~r["edge"] & (R > base.range_min_m) & (R < base.range_max_m)
        la.append(np.log(c.amplitude[m]))
        vv.append(c.depth[m] > 0)
    la, vv = np.concatenate(la), np.concatenate(vv)
    amax_base = base.amplitude_max * unit
    if not vv.any():
        raise CalibrationError("no valid depth pixel on the target in any capture")
    # the faint and the bright transitions lie on either side of the valid pixels' median amplitude
    upper = la > float(np.median(la[vv]))
    ln_amin, s = _probit_fit(la[~upper], vv[~upper])
    amin = float(np.exp(ln_amin))
    # 3. saturation: invalid pixels brighter than the valid median
    amax, sat_seen = amax_base, False
    if int((~vv[upper]).sum()) >= 5:
        amax, sat_seen = float(np.exp(-_probit_fit(-la[upper], vv[upper])[0])), True
    # 4. noise law (sensors.tof_noise_fit): the shot law's floor N0 where the captures reach it, else the power law
    a_ref = base.amplitude_ref * unit
    res_all, a_all, b_all = [], [], []
    for r in rows:
        c = r["cap"]
        m = (c.depth > 0) & ~r["edge"] & (c.amplitude > 0)
        res_all.append((c.depth[m] - r["z_gt"][m]) * r["norm"][m])
        a_all.append(c.amplitude[m])
        b_all.append(c.ambient[m] if c.ambient is not None else np.zeros(int(m.sum()), np.float32))
    law = fit_noise_law(np.concatenate(res_all), np.concatenate(a_all), np.concatenate(b_all), a_ref,
                        base.noise_exponent, noise_law)
    n0 = law["noise_floor"] if law["noise_floor"] is not None else base.noise_floor * unit
    fitted = dataclasses.replace(base, exposure=exposure, falloff_exponent=falloff, amplitude_min=amin,
                                 amplitude_max=max(amax, amin * 1.01), amplitude_noise_rel=float(s),
                                 amplitude_ref=a_ref, sigma0_m=law["sigma0_m"], noise_exponent=law["noise_exponent"],
                                 noise_law=law["noise_law"], noise_floor=n0)
    res = np.concatenate(res_all)

    # 5. isolated-pixel threshold: the one whose simulated chain matches the observed neighbour counts
    def hist(valid):
        n = cv2.filter2D(valid.astype(np.float32), -1, tf._RING8, borderType=cv2.BORDER_CONSTANT)
        inner = np.zeros_like(valid)
        inner[1:-1, 1:-1] = True
        hcount = np.bincount(np.rint(n[valid & inner]).astype(int), minlength=9)[:9].astype(np.float64)
        return hcount

    obs = sum(hist(r["cap"].depth > 0) for r in rows)
    scores = {}
    if "isolated" in base.filters:
        for kk in range(0, 5):
            p_k = dataclasses.replace(fitted, isolated_min_neighbours=kk)
            sim = 0
            for r in rows:
                amp_true = _expected_amplitude(r, p_k, reflectance, r["cap"].amplitude)
                raw = tf.refilter(r["z_gt"].astype(np.float32), amp_true, p_k, r["cap"].K,
                                  np.random.default_rng(seed + kk), add_noise=True)
                sim = sim + hist(raw.depth > 0)
            scores[kk] = float(np.abs(sim[:3] - obs[:3]).sum() / max(obs.sum(), 1))
        fitted = dataclasses.replace(fitted, isolated_min_neighbours=min(scores, key=scores.get))

    h, w = shape0
    fitted = dataclasses.replace(fitted, grid="native", width=w, height=h,
                                 intrinsics=(float(K0[0, 0]), float(K0[1, 1]), float(K0[0, 2]), float(K0[1, 2])),
                                 distortion=tuple(captures[0].distortion))
    report = {
        "captures": [c.name for c in captures],
        "truth": ["given" if c.gt is not None else "plane fit" for c in captures],
        "fitted": {"exposure": reflectance is not None, "falloff_exponent": reflectance is not None,
                   "amplitude_min": True, "amplitude_noise_rel": True, "amplitude_max": sat_seen,
                   "sigma0_m": True, "noise_exponent": law["noise_law"] == "power",
                   "noise_floor": law["noise_law"] == "shot" and law["noise_floor"] is not None,
                   "isolated_min_neighbours": bool(scores)},
        "noise_law": {k: law[k] for k in ("noise_law", "rms_power", "rms_shot", "max_load", "noise_floor")},
        "isolated_scores": scores,
        "residual_median_abs_m": float(np.median(np.abs(res))),
        "valid_pixels": int(res.size),
    }
    return FitResult(fitted, report)


def _edge_mask(z: np.ndarray) -> np.ndarray:
    """Pixels next to a depth jump (> 5 %) or a no-surface pixel: excluded from the fits."""
    R = z.astype(np.float32)
    e, _, _ = tf.edge_jumps(R, R > 0, 0.05)
    m = np.zeros(z.shape, bool)
    m.ravel()[e] = True
    return m


def _expected_amplitude(r, p: ToFParams, reflectance, observed: np.ndarray) -> np.ndarray:
    """The target's model amplitude (for the simulated chain): from the fitted radiometry when the
    reflectance is known, else the observed amplitude itself."""
    z, norm = r["z_gt"], r["norm"]
    if reflectance is None:
        return np.where(z > 0, observed, 0).astype(np.float32)
    R2 = np.maximum((z * norm) ** 2, 1e-12)
    a = p.exposure * reflectance * r["cos_inc"] * (1.0 / norm) ** p.falloff_exponent / R2
    return np.where(z > 0, a, 0).astype(np.float32)


