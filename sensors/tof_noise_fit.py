"""The range-noise law of a ToF fitted to flat-target residuals (`sensors calibrate-tof`, step 4).

Input: per valid pixel, the range residual e (metres, measured minus the target's truth), the amplitude A
and the ambient level B (0 without an `ambient` image), both in the camera's amplitude unit. The pixels
are binned by amplitude (and, where B varies, by B within each amplitude bin); each bin's robust sigma is
1.4826 MAD of its residuals. Two laws (docs/tof.md, "Noise"; sensors.tof_filters.noise_sigma):

- "power": sigma = sigma0 (A_ref / A)^k, by weighted least squares of log sigma on log(A_ref / A);
- "shot": sigma = sigma0 (A_ref / A) sqrt(1 + (A + B) / N0), i.e. sigma^2 A^2 = c0 + c1 (A + B) with
  c0 = (sigma0 A_ref)^2 and c1 = c0 / N0: weighted linear least squares of sigma^2 A^2 on A + B, so N0 =
  c0 / c1. N0 is determined only when the captures reach A + B of the order of N0 (near, bright targets or
  ambient light): where every bin has A + B << N0 the data are the floor-dominated limit and only c0 is
  seen; the fit reports N0 as undetermined (c1 <= 0, or N0 above 10x the largest A + B seen).

`law` "auto" keeps the shot law when N0 is determined and it fits the bins' log sigma no worse than the
power law (weighted rms, 2 % slack for its one parameter fewer), else the power law.
"""

from __future__ import annotations

import math

import numpy as np

from sensors.errors import CalibrationError

LAWS = ("auto", "shot", "power")


def _bins(res: np.ndarray, amp: np.ndarray, amb: np.ndarray):
    """(A, B, sigma, n) per bin: 20 amplitude quantile bins, each split in up to 3 ambient quantile bins
    where the ambient level varies within it; bins of fewer than 50 pixels or zero spread are left out."""
    la = np.log(amp)
    edges = np.quantile(la, np.linspace(0, 1, 21))
    k = np.clip(np.digitize(la, edges) - 1, 0, 19)
    out = []
    for b in range(20):
        sel = np.flatnonzero(k == b)
        groups = [sel]
        if sel.size >= 150 and np.ptp(amb[sel]) > 0.05 * max(float(np.median(amp[sel])), 1e-12):
            q = np.quantile(amb[sel], [1 / 3, 2 / 3])
            j = np.digitize(amb[sel], q)
            groups = [sel[j == g] for g in range(3)]
        for g in groups:
            if g.size < 50:
                continue
            e = res[g]
            sig = 1.4826 * float(np.median(np.abs(e - np.median(e))))
            if sig > 0:
                out.append((float(np.exp(np.median(la[g]))), float(np.median(amb[g])), sig, g.size))
    if len(out) < 2:
        raise CalibrationError("the range residuals do not span enough amplitudes to fit the noise law")
    A, B, S, N = (np.array(c, np.float64) for c in zip(*out))
    return A, B, S, N


def _rms(log_pred: np.ndarray, S: np.ndarray, w: np.ndarray) -> float:
    return float(np.sqrt(np.average((np.log(S) - log_pred) ** 2, weights=w)))


def fit_noise_law(res: np.ndarray, amp: np.ndarray, amb: np.ndarray | None, a_ref: float,
                  base_exponent: float, law: str = "auto") -> dict:
    """The fitted law (module docstring): {"noise_law", "sigma0_m", "noise_exponent", "noise_floor" (None when
    undetermined), "rms_power", "rms_shot", "max_load"} with every amplitude in the captures' unit."""
    if law not in LAWS:
        raise CalibrationError(f"noise law must be one of {', '.join(LAWS)}, got {law!r}")
    if res.size < 200:
        raise CalibrationError("fewer than 200 valid pixels to fit the noise law")
    amb = np.zeros_like(amp) if amb is None else amb
    A, B, S, N = _bins(res, amp, amb)
    w = np.sqrt(N)
    lr = np.log(a_ref / A)
    if np.ptp(lr) > 0.1:
        expo, lsig0 = np.linalg.lstsq(np.stack([lr, np.ones_like(lr)], 1) * w[:, None], np.log(S) * w, rcond=None)[0]
        expo = max(float(expo), 0.0)
    else:
        expo = base_exponent
        lsig0 = float(np.average(np.log(S) - expo * lr, weights=w))
    rms_power = _rms(lsig0 + expo * lr, S, w)
    # shot: sigma^2 A^2 = c0 + c1 (A + B); weights for the squared quantity ~ n / (sigma^2 A^2)^2
    y, x = (S * A) ** 2, A + B
    wy = np.sqrt(N) / y
    c0, c1 = np.linalg.lstsq(np.stack([np.ones_like(x), x], 1) * wy[:, None], y * wy, rcond=None)[0]
    load = float(x.max())
    n0 = c0 / c1 if c0 > 0 and c1 > 0 else math.inf
    determined = math.isfinite(n0) and n0 < 10 * load
    rms_shot = math.inf
    if c0 > 0:
        c1_ = max(float(c1), 0.0)
        rms_shot = _rms(0.5 * np.log(c0 + c1_ * x) - np.log(A), S, w)
    shot = law == "shot" or (law == "auto" and determined and rms_shot <= 1.02 * rms_power)
    if law == "shot" and not c0 > 0:
        raise CalibrationError("the shot-noise law does not fit these residuals (no positive noise floor term)")
    out = {"rms_power": rms_power, "rms_shot": rms_shot, "max_load": load,
           "noise_floor": float(n0) if determined else None}
    if shot:
        out.update(noise_law="shot", sigma0_m=float(math.sqrt(c0)) / a_ref, noise_exponent=1.0)
    else:
        out.update(noise_law="power", sigma0_m=float(np.exp(lsig0)), noise_exponent=expo)
    return out
