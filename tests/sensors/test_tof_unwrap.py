"""Two-frequency unwrapping: the closed form (`sensors.tof_phase._unwrap_pair`, what `measure_phase` runs for
K = 2) against the candidate search it replaces (module docstring: every wrap count m of the highest
frequency within the combined range R_c, the lower frequency's nearest wrap, the least weighted squared
disagreement), on random phases for every preset's frequency pair and every pair `tof_any` draws.

The search runs here in float64 over all candidates; the closed form in float32. Ties are allowed: where
two candidates' disagreements are equal up to float32 rounding (the lattice coordinate x within rounding of
a half-integer), either answer is right, so the closed form's candidate must cost no more than the best
one's within TIE_M."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import sensors
from sensors.tof_phase import _unwrap_pair, combined_range, measure_phase, unambiguous_range

N = 200_000  # random phase pairs per frequency pair
TIE_M = 2e-5  # metres: a few float32 ulps of the phases (R_k <= 2.5 m) times the lattice factor a_1 <= 15
TIE_SHARE = 1e-3  # ties are rare: the share of pairs whose answer differs from the search's argmin


def _pairs() -> list[tuple[float, float]]:
    """Every two-frequency set of a preset, and the pairs of `tof_any`'s draws (within a drawn triple too)."""
    out = set()
    for name in sensors.names():
        s = sensors.get(name)
        draws = [s.drawn(0, i) for i in range(200)] if "randomize" in s.to_dict() else [s]
        for d in draws:
            f = getattr(getattr(d, "params", None), "modulation_mhz", None) or ()
            for pair in itertools.combinations(sorted(map(float, f), reverse=True), 2):
                out.add(pair)
    return sorted(out)


PAIRS = _pairs()


def test_the_pairs_cover_the_presets_and_the_draws():
    assert {(100.0, 80.0), (200.0, 140.0), (80.0, 60.0)} <= set(PAIRS)  # DS77C, Kinect / Femto, O3R
    assert (120.0, 80.0) in PAIRS  # from tof_any's Kinect-v2-like triple


def _search(rho_hi, rho_lo, f1, f2):
    """float64 (candidates (N, M), disagreement d (N, M) metres) of the candidate search for f1 > f2."""
    r1, r2 = unambiguous_range(f1), unambiguous_range(f2)
    m = int(round(combined_range((f1, f2)) / r1))
    cand = rho_hi.astype(np.float64)[:, None] + np.arange(m)[None, :] * r1
    d = rho_lo.astype(np.float64)[:, None] - cand
    d -= r2 * np.rint(d / r2)
    return cand, d


@pytest.mark.parametrize("f1,f2", PAIRS)
def test_closed_form_unwrap_equals_the_candidate_search_on_random_phases(f1, f2):
    rng = np.random.default_rng([int(f1 * 1000), int(f2 * 1000)])
    r1, r2 = unambiguous_range(f1), unambiguous_range(f2)
    rho_hi = (rng.random(N) * r1).astype(np.float32)
    rho_lo = (rng.random(N) * r2).astype(np.float32)
    sigma = np.full(N, 0.01, np.float32)
    c_lo = np.float32(1.0 / (1.0 + (f1 / f2) ** 2))
    other = (np.float32(r2), np.float32((f2 / f1) ** 2), c_lo, rho_lo)
    out, chi = _unwrap_pair(rho_hi, (f1, f2), other, sigma)

    cand, d = _search(rho_hi, rho_lo, f1, f2)
    n_closed = np.rint((out.astype(np.float64) - rho_hi) / r1).astype(np.int64)
    assert n_closed.min() >= 0 and n_closed.max() < cand.shape[1]  # a candidate within R_c
    # the reported range is that candidate (float32 of rho + n R_1)
    assert np.allclose(out, cand[np.arange(N), n_closed], rtol=0, atol=4 * np.spacing(np.float32(cand.max())))
    best = np.argmin(np.abs(d), axis=1)  # equal weights across candidates: least |d| = least cost
    d_best = np.abs(d[np.arange(N), best])
    d_closed = np.abs(d[np.arange(N), n_closed])
    assert np.all(d_closed <= d_best + TIE_M), float(np.max(d_closed - d_best))
    tie = n_closed != best
    assert tie.mean() <= TIE_SHARE, tie.mean()
    # chi: the least disagreement in units of its expected noise, as the search states it
    chi_search = d_best * np.sqrt(float(c_lo)) / 0.01
    assert np.allclose(chi[~tie], chi_search[~tie], rtol=1e-3, atol=TIE_M * np.sqrt(float(c_lo)) / 0.01)


@pytest.mark.parametrize("f1,f2", PAIRS)
def test_both_read_a_true_range_back_within_the_combined_range(f1, f2):
    """Phases of one true range R in [0, R_c) with small noise: the closed form and the search give R."""
    rng = np.random.default_rng(5)
    r_c = combined_range((f1, f2))
    R = (rng.random(N) * r_c * 0.999).astype(np.float32)
    sigma = np.full(N, 1e-4, np.float32)
    out, _ = measure_phase(R, sigma, rng.standard_normal(N, dtype=np.float32), (f1, f2), rng)
    assert np.percentile(np.abs(out - R), 99.9) < 0.002  # metres: noise, no wrap error
    rho_hi = np.mod(R, np.float32(unambiguous_range(f1)))
    rho_lo = np.mod(R, np.float32(unambiguous_range(f2)))
    cand, d = _search(rho_hi, rho_lo, f1, f2)
    picked = cand[np.arange(N), np.argmin(np.abs(d), axis=1)]
    assert np.percentile(np.abs(picked - R), 99.9) < 0.002
