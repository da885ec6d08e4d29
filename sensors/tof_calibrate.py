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
- sigma0_m and noise_exponent: log-log least squares of the robust (1.4826 MAD) range residual
  per amplitude bin against amplitude_ref / A;
- isolated_min_neighbours: the threshold whose simulated chain (sensors.tof_filters.refilter on
  the captures' truth with the fitted law) best matches the observed histogram of valid
  8-neighbour counts.
The other settings (grid, range, reflectivity gate, flying pixels, halo, multipath) are the base
preset's; the report lists what was fitted and the fit residuals.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from scenes import distortion as lens
from scenes.atomic import atomic_write_text
from sensors import tof_filters as tf
from sensors.errors import CalibrationError
from sensors.params import params_to_dict
from sensors.tof import ToFParams


@dataclass
class Capture:
    """One frame: depth (H, W) float32 planar metres (0 = invalid), amplitude (H, W) float32,
    K (3, 3) (this project's pixel-centre convention), optional gt (H, W) planar metres and lens
    distortion (OpenCV order)."""

    depth: np.ndarray
    amplitude: np.ndarray
    K: np.ndarray
    gt: np.ndarray | None = None
    distortion: tuple[float, ...] = ()
    name: str = "capture"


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


def fit_tof(captures: list[Capture], base: ToFParams, reflectance: float | None = None, seed: int = 0) -> FitResult:
    """Fit the preset (module docstring) from `captures`, starting from `base`."""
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
    # 4. noise law
    a_ref = base.amplitude_ref * unit
    lr, ls, wts = [], [], []
    res_all, a_all = [], []
    for r in rows:
        c = r["cap"]
        m = (c.depth > 0) & ~r["edge"] & (c.amplitude > 0)
        res_all.append((c.depth[m] - r["z_gt"][m]) * r["norm"][m])
        a_all.append(c.amplitude[m])
    res, amp = np.concatenate(res_all), np.concatenate(a_all)
    if res.size < 200:
        raise CalibrationError("fewer than 200 valid pixels to fit the noise law")
    edges = np.quantile(np.log(amp), np.linspace(0, 1, 21))
    k = np.clip(np.digitize(np.log(amp), edges) - 1, 0, 19)
    for b in range(20):
        e = res[k == b]
        if e.size < 50:
            continue
        sig = 1.4826 * float(np.median(np.abs(e - np.median(e))))
        if sig <= 0:
            continue
        lr.append(np.log(a_ref) - float(np.median(np.log(amp[k == b]))))
        ls.append(np.log(sig))
        wts.append(math.sqrt(e.size))
    if len(lr) < 2:
        raise CalibrationError("the range residuals do not span enough amplitudes to fit the noise law")
    lr, ls, wts = np.array(lr), np.array(ls), np.array(wts)
    if np.ptp(lr) > 0.1:
        expo, lsig0 = np.linalg.lstsq(np.stack([lr, np.ones_like(lr)], axis=1) * wts[:, None], ls * wts,
                                      rcond=None)[0]
        expo = max(float(expo), 0.0)
    else:
        expo = base.noise_exponent
        lsig0 = float(np.average(ls - expo * lr, weights=wts))
    sigma0 = float(np.exp(lsig0))

    fitted = dataclasses.replace(base, exposure=exposure, falloff_exponent=falloff, amplitude_min=amin,
                                 amplitude_max=max(amax, amin * 1.01), amplitude_noise_rel=float(s),
                                 amplitude_ref=a_ref, sigma0_m=sigma0, noise_exponent=expo)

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
                   "sigma0_m": True, "noise_exponent": True, "isolated_min_neighbours": bool(scores)},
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


# --------------------------------------------------------------------------------------------
# files


def load_capture(path: str | Path, opencv_k: bool = False) -> Capture:
    """A capture from an .npz with keys depth (planar metres, or depth_mm uint16 millimetres),
    amplitude, K (3x3), optional gt (metres) and distortion. Errors name the file."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise CalibrationError(f"{path}: cannot read as .npz: {e}") from None
    keys = set(z.files)
    if "depth" in keys:
        depth = np.asarray(z["depth"], np.float32)
    elif "depth_mm" in keys:
        depth = np.asarray(z["depth_mm"], np.float32) / 1000.0
    else:
        raise CalibrationError(f"{path}: missing key 'depth' (metres) or 'depth_mm'; has {sorted(keys)}")
    for k in ("amplitude", "K"):
        if k not in keys:
            raise CalibrationError(f"{path}: missing key '{k}'; has {sorted(keys)}")
    K = np.asarray(z["K"], np.float64)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationError(f"{path}: K must be a 3x3 intrinsics matrix with positive focal lengths, got {K!r}")
    if opencv_k:
        K = lens.k_from_opencv(K)
    try:
        dist = lens.check_distortion(tuple(np.asarray(z["distortion"], np.float64).ravel()) if "distortion" in keys
                                     else (), f"{path}: distortion")
    except ValueError as e:
        raise CalibrationError(str(e)) from None
    gt = np.asarray(z["gt"], np.float32) if "gt" in keys else None
    amp = np.asarray(z["amplitude"], np.float32)
    if depth.ndim != 2 or amp.shape != depth.shape or (gt is not None and gt.shape != depth.shape):
        raise CalibrationError(f"{path}: depth {depth.shape}, amplitude {amp.shape}"
                               + (f", gt {gt.shape}" if gt is not None else "") + " must all be the same (H, W)")
    if not np.all(np.isfinite(depth)) or (depth < 0).any():
        raise CalibrationError(f"{path}: depth must be finite and >= 0 (0 = invalid)")
    return Capture(depth=depth, amplitude=amp, K=K, gt=gt, distortion=dist, name=str(path))


def write_preset(path: str | Path, fit: FitResult, base_name: str) -> None:
    """The fitted preset as configs/sensors-style YAML, written atomically (scenes.atomic)."""
    path = Path(path)
    rep = fit.report
    fitted = ", ".join(k for k, v in rep["fitted"].items() if v)
    kept = ", ".join(k for k, v in rep["fitted"].items() if not v)
    desc = (f"Fitted by `sensors calibrate-tof` from {len(rep['captures'])} capture(s) "
            f"({', '.join(sorted(set(rep['truth'])))} as truth), starting from preset {base_name}. Fitted: {fitted}"
            + (f"; kept from the base: {kept}" if kept else "") + ". Amplitudes are in the camera's unit. "
            f"Median |range residual| {rep['residual_median_abs_m'] * 1000:.2f} mm over {rep['valid_pixels']} pixels.")
    params = params_to_dict(fit.params)
    doc = {"description": desc, "model": "tof", "params": params}
    text = yaml.safe_dump(doc, sort_keys=False, width=100)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)
