"""AMCW phase: wrapping at c / (2 f) and multi-frequency unwrapping (docs/tof.md, "Modulation").

A continuous-wave ToF measures, per modulation frequency f_k, the phase of the returned light modulo
2 pi, i.e. the range modulo R_k = c / (2 f_k) (the unambiguous range). This module turns a pixel's
true range R (metres, mixed-pixel blend and multipath bias included) and its range noise sigma into
what the camera reports:

- one frequency: rho = (R + sigma n) mod R_1. A surface beyond R_1 reads as R - m R_1, nearer, and
  no range filter can tell (the amplitude stays that of the far surface);
- K >= 2 frequencies: rho_k = (R + sigma_k n_k) mod R_k with sigma_k = sigma f_max / f_k (every
  frequency's phase is measured with the same phase noise, sigma_R = c sigma_phi / (4 pi f): the lower
  frequencies range less precisely). Unwrapping tries every wrap count m of the highest frequency
  within the combined unambiguous range R_c = c / (2 gcd(f_k)), the Chinese-remainder range of the
  set (Jongenelen et al. 2010; the lookup of Kinect v2 / Microsoft's multi-frequency patents, see
  docs/tof.md): the candidate r_m = rho_max + m R_max, each other frequency's nearest wrap of rho_k
  to it, and the cost sum_k (f_k / f_max)^2 d_k^2 (the disagreements d_k weighted by 1 / sigma_k^2).
  The least-cost candidate is reported. At low amplitude the noise of the low frequencies exceeds half
  the spacing of the candidates and the wrong m wins: the range jumps by a whole multiple of R_max.
  chi = sqrt(sum_k d_k^2 / (sigma^2 + sigma_k^2) / (K - 1)) at the chosen candidate is the disagreement in
  units of its expected noise (about |N(0, 1)| for K = 2 when the unwrapping is right); the
  `unwrap` step of sensors.tof_filters removes pixels where it exceeds `unwrap_max_chi` (vendors
  invalidate pixels whose frequencies disagree, docs/tof.md).
The range noise of the reported value is sigma (that of the highest frequency): the calibrated noise
law (sigma0_m at amplitude_ref) is what the camera outputs.

`measure_phase_direct` (presets with `noise_draws: pixel`) gives the same two-frequency result from the
range errors themselves, with no image-wide modulo: with e_k = R_k's error (noise, shift) and
s = a_1 / R_2 = a_2 / R_1, the lattice coordinate is x = s (e_2 - e_1) + an integer, so the wrap count is
wrong exactly where j = rint(s (e_2 - e_1)) != 0, the reported range is (R + e_1 + (j a_2^-1 mod a_1) R_1)
mod R_c, and the disagreement d = (s (e_2 - e_1) - j) / s; only those pixels (and ranges beyond R_c) are
corrected. It equals `measure_phase` up to float32 rounding (the modulo of the latter rounds R + e_1 once
more), from the same draws.
"""

from __future__ import annotations

import math

import numpy as np

C_M_S = 299_792_458.0  # speed of light in vacuum (m/s); air's n ~ 1.0003 is below the model's accuracy


def unambiguous_range(f_mhz: float) -> float:
    """c / (2 f), metres, for a modulation frequency in MHz."""
    return C_M_S / (2.0e6 * float(f_mhz))


def combined_range(freqs_mhz) -> float:
    """The unambiguous range of a frequency set, c / (2 gcd(f)), metres (frequencies taken to 1 kHz)."""
    khz = [int(round(float(f) * 1000)) for f in freqs_mhz]
    g = 0
    for k in khz:
        g = math.gcd(g, k)
    return C_M_S / (2.0e3 * g)


def measure_phase(R: np.ndarray, sigma: np.ndarray, noise: np.ndarray, freqs_mhz, rng: np.random.Generator,
                  shift: dict | None = None):
    """(reported range, chi) float32 (H, W) of true ranges R with noise sigma (both metres), the
    highest frequency's standard-normal draw `noise` (the model's range-noise draw) and, for K >= 2,
    one more draw per other frequency from `rng` (module docstring); chi is 0 for one frequency.
    `shift`: {frequency: range shift (H, W)} each frequency reads on top of R (traced multipath,
    sensors.tof_multipath), None = none."""
    freqs = sorted((float(f) for f in freqs_mhz), reverse=True)
    R = np.asarray(R, np.float32)
    shift = shift or {}

    def at(f):
        return R + shift[f] if f in shift else R

    r_hi = np.float32(unambiguous_range(freqs[0]))
    rho_hi = np.mod(at(freqs[0]) + sigma * noise, r_hi).astype(np.float32, copy=False)
    if len(freqs) == 1:
        return rho_hi, np.zeros(R.shape, np.float32)
    others = []
    for f in freqs[1:]:
        r_k = np.float32(unambiguous_range(f))
        s_k = sigma * np.float32(freqs[0] / f)
        rho = np.mod(at(f) + s_k * rng.standard_normal(R.shape, dtype=np.float32), r_k)
        # (unambiguous range, weight 1 / sigma_k^2 relative to the highest's, 1 / (1 + (sigma_k / sigma)^2) for chi)
        others.append((r_k, np.float32((f / freqs[0]) ** 2), np.float32(1.0 / (1.0 + (freqs[0] / f) ** 2)), rho))
    if len(freqs) == 2:
        return _unwrap_pair(rho_hi, freqs, others[0], sigma)
    n_cand = max(1, int(math.ceil(combined_range(freqs) / float(r_hi) - 1e-6)))  # R_c is a whole multiple of R_max
    best = np.full(R.shape, np.inf, np.float32)
    best_chi2 = np.zeros(R.shape, np.float32)
    out = rho_hi.copy()
    for m in range(n_cand):
        r = rho_hi + np.float32(m) * r_hi
        cost = np.zeros(R.shape, np.float32)
        chi2 = np.zeros(R.shape, np.float32)
        for r_k, w_k, c_k, rho in others:
            d = rho - r
            d -= r_k * np.rint(d / r_k)
            d *= d
            cost += w_k * d
            chi2 += c_k * d
        better = cost < best
        best = np.where(better, cost, best)
        best_chi2 = np.where(better, chi2, best_chi2)
        out = np.where(better, r, out)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi = np.sqrt(best_chi2 / np.float32(len(others))) / np.maximum(sigma, np.float32(1e-12))
    return out.astype(np.float32, copy=False), chi.astype(np.float32, copy=False)


def _unwrap_pair(rho_hi: np.ndarray, freqs, other, sigma: np.ndarray):
    """Two frequencies f_1 > f_2 with f_k = g a_k (a_1, a_2 coprime): the least-cost candidate of the
    search above in closed form. In cycles p_k = rho_k / R_k, the true wrap counts satisfy
    a_2 n_1 - a_1 n_2 = a_1 p_2 - a_2 p_1 = x, an integer but for the noise; every candidate n_1 in
    [0, a_1) leaves the lower frequency a disagreement of R_2 dist(x - a_2 n_1, a_1 Z) / a_1, least for
    the n_1 with a_2 n_1 = rint(x) (mod a_1) (a_2 is invertible mod a_1), and that least disagreement is
    R_2 (x - rint(x)) / a_1: the same range and chi as the search, in a few passes over the image."""
    r_lo, _, c_lo, rho_lo = other
    khz = [int(round(f * 1000)) for f in freqs]
    g = math.gcd(*khz)
    a1, a2 = khz[0] // g, khz[1] // g
    r_hi = np.float32(unambiguous_range(freqs[0]))
    x = np.float32(a1) * (rho_lo / r_lo) - np.float32(a2) * (rho_hi / r_hi)
    k = np.rint(x)
    n1 = np.mod(k.astype(np.int64) * pow(a2, -1, a1), a1) if a1 > 1 else np.zeros(x.shape, np.int64)
    out = rho_hi + n1.astype(np.float32) * r_hi
    d = (x - k) * (r_lo / np.float32(a1))
    with np.errstate(divide="ignore", invalid="ignore"):
        chi = np.abs(d) * np.sqrt(c_lo) / np.maximum(sigma, np.float32(1e-12))
    return out.astype(np.float32, copy=False), chi.astype(np.float32, copy=False)



def measure_phase_direct(R: np.ndarray, sigma: np.ndarray, noise: np.ndarray, freqs_mhz, rng: np.random.Generator,
                         shift: dict | None = None, need_chi: bool = True):
    """`measure_phase` (same arguments, the same draws from `rng`) for presets with `noise_draws: pixel`;
    two frequencies in closed form on the range errors (module docstring), others by `measure_phase`.
    need_chi False: chi is not computed (None), for a chain without the unwrap step."""
    freqs = sorted((float(f) for f in freqs_mhz), reverse=True)
    if len(freqs) != 2:
        return measure_phase(R, sigma, noise, freqs_mhz, rng, shift)
    shift = shift or {}
    f1, f2 = freqs
    R = np.asarray(R, np.float32)
    khz = [int(round(f * 1000)) for f in freqs]
    g = math.gcd(*khz)
    a1, a2 = khz[0] // g, khz[1] // g
    r_hi = unambiguous_range(f1)
    r_c = a1 * r_hi  # the combined range c / (2 g)
    s = a1 / unambiguous_range(f2)  # = a2 / r_hi
    e1 = sigma * noise  # the highest frequency's range error (its draw, the model's range noise)
    if f1 in shift:
        e1 += shift[f1]
    e2 = sigma * np.float32(f1 / f2)
    e2 *= rng.standard_normal(R.shape, dtype=np.float32)  # the lower frequency's draw, as measure_phase's
    if f2 in shift:
        e2 += shift[f2]
    delta = e2
    delta -= e1
    delta *= np.float32(s)  # s (e_2 - e_1): the lattice coordinate's offset from its integer
    out = R + e1
    wrong = np.flatnonzero(np.abs(delta.ravel()) >= np.float32(0.5))
    if wrong.size:  # a wrong wrap count: a whole number of highest-frequency ranges added
        j = np.rint(delta.ravel()[wrong]).astype(np.int64)
        out.ravel()[wrong] += np.mod(j * pow(a2, -1, a1), a1).astype(np.float32) * np.float32(r_hi)  # a1 >= 2
    far = np.flatnonzero((out.ravel() >= np.float32(r_c)) | (out.ravel() < 0))
    if far.size:  # beyond the combined range (or below 0): it wraps
        out.ravel()[far] = np.mod(out.ravel()[far], np.float32(r_c))
    if not need_chi:
        return out, None
    delta -= np.rint(delta)
    np.abs(delta, out=delta)
    delta *= np.float32(math.sqrt(1.0 / (1.0 + (f1 / f2) ** 2)) / s)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi = delta / np.maximum(sigma, np.float32(1e-12))
    return out, chi.astype(np.float32, copy=False)
