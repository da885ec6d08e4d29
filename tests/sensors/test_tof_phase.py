"""ToF phase wrapping, multi-frequency unwrapping and the shot-noise law with ambient light, against closed
forms on analytic flat targets (no renderer: the ambient pass is put on the frame as the renderer would)."""

from __future__ import annotations

import numpy as np
import pytest
from analytic_raycaster import Plane, look_at, make_frame, make_K

import sensors.tof_filters as tf
from sensors.tof import ToFParams, simulate_tof
from sensors.tof_ambient import ambient_request
from sensors.tof_phase import combined_range, unambiguous_range

W, H, FX = 120, 90, 110.0


def _wall(dist: float, rho: float):
    objs = [Plane((dist, 0, 0), (-1, 0, 0), nir=rho, instance=1, semantic=1)]
    return make_frame(objs, make_K(W, H, FX), W, H, look_at((0, 0, 0), (1, 0, 0)))


def _norm(f):
    x = (np.arange(f.width) + 0.5 - f.K[0, 2]) / f.K[0, 0]
    y = (np.arange(f.height) + 0.5 - f.K[1, 2]) / f.K[1, 1]
    return np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1)


def _params(**kw) -> ToFParams:
    base = dict(amplitude_noise_rel=0.0, mixed_pixels=False, multipath_bias_m=0.0, amplitude_min=1e-5,
                range_max_m=30.0, specular=False, filters=("low_amplitude", "range"))
    base.update(kw)
    return ToFParams(**base)


def test_unambiguous_ranges_are_c_over_2f():
    assert unambiguous_range(30.0) == pytest.approx(4.99654, abs=1e-5)
    assert combined_range((100.0, 80.0)) == pytest.approx(299_792_458 / (2 * 20e6))
    assert combined_range((16.0, 80.0, 120.0)) == pytest.approx(18.737, abs=1e-3)  # the Kinect v2's 18.75 m


def test_a_wall_beyond_the_range_wraps_for_one_frequency_and_unwraps_for_two():
    f = _wall(6.0, 0.9)
    R = f.depth * _norm(f)
    r_u = unambiguous_range(30.0)
    one = simulate_tof(f, _params(modulation_mhz=(30.0,), exposure=50.0), np.random.default_rng(0))
    assert (one.depth > 0).all()
    # it reads as the near depth R - R_u (a range filter cannot catch it: 1.0-1.3 m is inside every range)
    np.testing.assert_allclose(one.depth * _norm(f), R - r_u, atol=0.004)
    two = simulate_tof(f, _params(modulation_mhz=(30.0, 20.0), exposure=50.0), np.random.default_rng(0))
    assert combined_range((30.0, 20.0)) > 6.0
    np.testing.assert_allclose(two.depth, f.depth, atol=0.004)
    # with the phase left out (datasets made before it) the far wall is simply far
    none = simulate_tof(f, _params(exposure=50.0), np.random.default_rng(0))
    np.testing.assert_allclose(none.depth, f.depth, atol=0.004)


def test_when_unwrapping_fails_the_jump_is_a_whole_multiple_of_the_range():
    # a dim target: sigma ~ 8 cm at the highest frequency, 10 cm at the lower one: some wrap counts go wrong
    f = _wall(2.0, 0.9)
    p = _params(modulation_mhz=(100.0, 80.0), exposure=0.08)
    raw = simulate_tof(f, p, np.random.default_rng(1))
    err = (raw.depth - f.depth) * _norm(f)
    r_hi = unambiguous_range(100.0)
    k = np.rint(err / r_hi)
    wrong = k != 0
    assert 0.005 < wrong.mean() < 0.5
    # the wrong ones are off by k R_max plus range noise (sigma of the law), not by an arbitrary amount:
    # a uniform error would leave |rest| < 3 sigma on only ~6 sigma / R_max of them
    norm = _norm(f)
    A = p.exposure * 0.9 * (1 / norm) ** (p.falloff_exponent + 1) / (f.depth * norm) ** 2
    sigma = p.sigma0_m * p.amplitude_ref / A
    rest = err - k * r_hi
    assert (np.abs(rest[wrong]) < 3 * sigma[wrong]).mean() > 0.9
    assert np.median(6 * sigma[wrong]) / r_hi < 0.5
    # a bright target at the same place unwraps everywhere
    bright = simulate_tof(f, _params(modulation_mhz=(100.0, 80.0), exposure=4.0), np.random.default_rng(1))
    assert np.abs(bright.depth - f.depth).max() < 0.05
    # the unwrap step removes the pixels whose frequencies disagree, with its own bit
    q = _params(modulation_mhz=(100.0, 80.0), exposure=0.08, unwrap_max_chi=2.0,
                filters=("low_amplitude", "unwrap", "range"))
    cut = simulate_tof(f, q, np.random.default_rng(1))
    removed = cut.extras["invalid_reasons"] == (tf.INVALID | tf.UNWRAP)
    assert removed.mean() > 0.02 and ((cut.depth > 0) | removed).all()


def _with_ambient(f, p: ToFParams, L: float):
    """The frame carrying a uniform ambient pass E / pi = L (what the renderer would attach)."""
    req = ambient_request(f, p)
    f.passes = {req: np.full(req.shape, L, np.float32)}
    return f


@pytest.mark.parametrize("dist,rho,L", [(1.0, 0.8, 0.0), (2.0, 0.8, 0.0), (1.5, 0.3, 0.0), (1.0, 0.8, 0.0125),
                                        (2.0, 0.4, 0.075), (1.5, 0.8, 0.125)])
def test_range_noise_follows_the_shot_noise_law_with_ambient_light(dist, rho, L):
    p = _params(noise_law="shot", noise_floor=0.5, ambient=True, exposure=2.0)
    f = _with_ambient(_wall(dist, rho), p, L)
    raw = simulate_tof(f, p, np.random.default_rng(2))
    norm = _norm(f)
    A = p.exposure * rho * (1 / norm) ** (p.falloff_exponent + 1) / (f.depth * norm) ** 2
    B = p.exposure * (1 / norm) ** p.falloff_exponent * np.pi * rho * L * p.filter_fwhm_nm / p.illuminator_w_m2
    sigma = p.sigma0_m * p.amplitude_ref / A * np.sqrt(1 + (A + B) / p.noise_floor)
    r = (raw.depth - f.depth) * norm / sigma
    assert abs(r.std() - 1) < 0.03 and abs(r.mean()) < 0.03


def test_where_the_floor_dominates_the_shot_law_keeps_todays_sigma():
    f = _wall(3.0, 0.2)  # A ~ 0.02, the threshold region the presets were calibrated in
    old = simulate_tof(f, _params(), np.random.default_rng(3))
    new = simulate_tof(f, _params(noise_law="shot", noise_floor=1.0), np.random.default_rng(3))
    e_old, e_new = (old.depth - f.depth), (new.depth - f.depth)
    # sigma ratio sqrt(1 + A / N0) ~ 1.01 here; the same draws, so the errors scale pixel by pixel
    ratio = np.median(np.abs(e_new)) / np.median(np.abs(e_old))
    assert 1.0 < ratio < 1.02
    # and the bend appears only where the return dominates (A = 4 >> N0 = 1: sqrt(5) / sqrt(1) wider)
    near = _wall(0.5, 1.0)
    o = simulate_tof(near, _params(), np.random.default_rng(4)).depth - near.depth
    n = simulate_tof(near, _params(noise_law="shot", noise_floor=1.0), np.random.default_rng(4)).depth - near.depth
    assert 1.6 < np.median(np.abs(n)) / np.median(np.abs(o)) < 2.3


def test_ambient_light_empties_pixels_through_the_noise_step_and_saturation():
    # sigma at B = 0: 4.6 mm on axis, 9 mm in the corners; with B ~ 6-7.5 (rho E / pi = 0.06): 20-38 mm
    p = _params(noise_law="shot", noise_floor=0.3, ambient=True, max_noise_m=0.015, amplitude_max=8.0,
                exposure=2.0, filters=("low_amplitude", "saturation", "range", "noise"))
    dark = simulate_tof(_with_ambient(_wall(2.5, 0.5), p, 0.0), p, np.random.default_rng(5))
    sun = simulate_tof(_with_ambient(_wall(2.5, 0.5), p, 0.12), p, np.random.default_rng(5))
    assert (dark.depth > 0).mean() > 0.99
    assert (sun.depth == 0).all()
    assert (sun.extras["invalid_reasons"][sun.depth == 0] == (tf.INVALID | tf.LOWAMP)).all()
    glare = simulate_tof(_with_ambient(_wall(0.6, 0.9), p, 1.0), p, np.random.default_rng(5))
    assert (glare.extras["invalid_reasons"] == (tf.INVALID | tf.SATURATED)).mean() > 0.9
    # no pass on the frame (on the fly from a shard): the ambient light is left out
    plain = simulate_tof(_wall(2.5, 0.5), p, np.random.default_rng(5))
    np.testing.assert_array_equal(plain.depth, dark.depth)
