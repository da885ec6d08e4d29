"""`sensors calibrate-tof`: simulate captures with known parameters, fit, recover them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from analytic_raycaster import Plane, look_at, make_frame, make_K

import sensors
import sensors.tof_filters
from sensors.tof import ToFParams, simulate_tof
from sensors.tof_calibrate import CalibrationError, Capture, fit_tof, load_capture

REPO = Path(__file__).resolve().parents[2]
W, H, FX = 224, 172, 160.0

TRUE = ToFParams(grid="camera", exposure=2.5, falloff_exponent=2.0, amplitude_min=0.06, amplitude_max=3.0,
                 amplitude_noise_rel=0.04, sigma0_m=0.004, amplitude_ref=0.5, noise_exponent=0.7,
                 mixed_pixels=False, multipath_bias_m=0.0, range_min_m=0.1, range_max_m=8.0,
                 filters=("low_amplitude", "saturation", "range", "isolated"), isolated_min_neighbours=2,
                 specular=False)
RHO = 0.25


def _captures(with_gt=(True, False, True, False, True)):
    """Five frames of a rho 0.25 wall: the far ones fade out through amplitude_min (corners first),
    the nearest saturates in its centre (A = 2.5 * 0.25 / 0.42^2 = 3.5 > 3)."""
    caps = []
    scenes = [(1.0, 0.0), (2.0, 10.0), (2.6, 0.0), (3.0, -15.0), (0.42, 0.0)]
    for i, ((dist, tilt), gt) in enumerate(zip(scenes, with_gt)):
        t = np.radians(tilt)
        objs = [Plane((dist, 0, 0), (-np.cos(t), np.sin(t), 0), nir=RHO, instance=1, semantic=1)]
        f = make_frame(objs, make_K(W, H, FX), W, H, look_at((0, 0, 0), (1, 0, 0)))
        raw = simulate_tof(f, TRUE, np.random.default_rng(100 + i))
        caps.append(Capture(depth=raw.depth, amplitude=raw.extras["amplitude"], K=f.K,
                            gt=f.depth if gt else None, name=f"cap{i}"))
    return caps


def test_calibration_round_trip_recovers_the_parameters():
    caps = _captures()
    base = sensors.get("tof_ds77c").params
    fit = fit_tof(caps, base, reflectance=RHO)
    p = fit.params
    assert abs(p.exposure / TRUE.exposure - 1) < 0.03
    assert abs(p.falloff_exponent - TRUE.falloff_exponent) < 0.1
    assert abs(p.amplitude_min / TRUE.amplitude_min - 1) < 0.08
    assert abs(p.amplitude_noise_rel - TRUE.amplitude_noise_rel) < 0.015
    # sigma at the true reference amplitude, and the exponent
    sig_at_ref = p.sigma0_m * (p.amplitude_ref / TRUE.amplitude_ref) ** p.noise_exponent
    assert abs(sig_at_ref / TRUE.sigma0_m - 1) < 0.1
    assert abs(p.noise_exponent - TRUE.noise_exponent) < 0.1
    assert p.isolated_min_neighbours == TRUE.isolated_min_neighbours
    assert fit.report["fitted"]["amplitude_max"] and abs(p.amplitude_max / TRUE.amplitude_max - 1) < 0.1
    assert p.grid == "native" and (p.width, p.height) == (W, H) and p.intrinsics[0] == FX
    # the fitted preset reproduces each capture's coverage
    for c in caps:
        sim = sensors.tof_filters.refilter(c.gt if c.gt is not None else c.depth, c.amplitude, p, c.K,
                                           np.random.default_rng(5), add_noise=True)
        if c.gt is not None:
            assert abs((sim.depth > 0).mean() - (c.depth > 0).mean()) < 0.02, c.name


def test_without_reflectance_the_base_unit_is_kept():
    caps = _captures()
    base = sensors.get("tof_ds77c").params
    fit = fit_tof(caps, base)
    assert fit.params.exposure == base.exposure and not fit.report["fitted"]["exposure"]
    assert abs(fit.params.amplitude_min / TRUE.amplitude_min - 1) < 0.08


def test_cli_writes_a_preset_that_loads(tmp_path):
    caps = _captures()
    paths = []
    for c in caps:
        p = tmp_path / f"{c.name}.npz"
        kw = {"gt": c.gt} if c.gt is not None else {}
        np.savez(p, depth=c.depth, amplitude=c.amplitude, K=c.K, **kw)
        paths.append(str(p))
    out = tmp_path / "presets" / "tof_mine.yaml"
    r = subprocess.run([sys.executable, "-m", "sensors", "calibrate-tof", *paths, "--out", str(out),
                        "--reflectance", str(RHO)], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.is_file() and "amplitude_min" in r.stdout
    import os

    os.environ["ANY2FULL_SENSOR_CONFIGS"] = str(out.parent)
    try:
        s = sensors.get("tof_mine")
    finally:
        del os.environ["ANY2FULL_SENSOR_CONFIGS"]
    assert abs(s.params.amplitude_min / TRUE.amplitude_min - 1) < 0.08
    # bad input: one clear error naming the file, non-zero exit
    bad = tmp_path / "bad.npz"
    np.savez(bad, depth=caps[0].depth, K=caps[0].K)
    r = subprocess.run([sys.executable, "-m", "sensors", "calibrate-tof", str(bad), "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and "bad.npz" in r.stderr and "amplitude" in r.stderr
    assert r.stderr.count("\n") == 1


def test_bad_captures_are_rejected(tmp_path):
    c = _captures()[0]
    with pytest.raises(CalibrationError, match="same"):
        fit_tof([Capture(depth=c.depth, amplitude=c.amplitude[:, :-1], K=c.K)], sensors.get("tof_ds77c").params)
    p = tmp_path / "x.npz"
    np.savez(p, depth=np.full((4, 4), np.nan, np.float32), amplitude=np.ones((4, 4), np.float32), K=np.eye(3))
    with pytest.raises(CalibrationError, match="x.npz.*finite"):
        load_capture(p)


TRUE_SHOT = ToFParams(grid="camera", exposure=2.5, falloff_exponent=2.0, amplitude_min=0.06, amplitude_max=6.0,
                      amplitude_noise_rel=0.04, sigma0_m=0.003, amplitude_ref=0.5, noise_law="shot",
                      noise_floor=0.8, ambient=True, mixed_pixels=False, multipath_bias_m=0.0, range_min_m=0.1,
                      range_max_m=8.0, filters=("low_amplitude", "saturation", "range"), specular=False)


def _shot_captures(ambient_radiance=(0.0, 0.0, 0.016, 0.0, 0.04), dists=(0.5, 1.0, 1.5, 2.2, 0.7)):
    """Walls with the shot-noise law; some with ambient light (the pass on the frame, as the renderer gives
    it, and the capture's `ambient` image B in the amplitude unit, as the camera would report it)."""
    from sensors.tof_ambient import ambient_level, ambient_request

    caps = []
    for i, (dist, L) in enumerate(zip(dists, ambient_radiance)):
        f = make_frame([Plane((dist, 0, 0), (-1, 0, 0), nir=RHO, instance=1, semantic=1)], make_K(W, H, FX), W, H,
                       look_at((0, 0, 0), (1, 0, 0)))
        req = ambient_request(f, TRUE_SHOT)
        f.passes = {req: np.full(req.shape, L, np.float32)}
        raw = simulate_tof(f, TRUE_SHOT, np.random.default_rng(200 + i))
        x = (np.arange(W) + 0.5 - f.K[0, 2]) / f.K[0, 0]
        y = (np.arange(H) + 0.5 - f.K[1, 2]) / f.K[1, 1]
        cos_off = (1 / np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1)).astype(np.float32)
        B = ambient_level(f, TRUE_SHOT, cos_off, f.depth > 0, f.nir_reflectance)
        caps.append(Capture(depth=raw.depth, amplitude=raw.extras["amplitude"], K=f.K, gt=f.depth,
                            ambient=B, name=f"wall{i}"))
    return caps


def test_shot_noise_law_and_its_floor_are_recovered_with_ambient_captures():
    fit = fit_tof(_shot_captures(), sensors.get("tof_ds77c").params, reflectance=RHO)
    p = fit.params
    assert p.noise_law == "shot" and fit.report["fitted"]["noise_floor"]
    assert abs(p.noise_floor / TRUE_SHOT.noise_floor - 1) < 0.25
    a = TRUE_SHOT.amplitude_ref  # sigma at A = 0.5 camera units, B = 0, by the fitted and the true law
    sig_fit = p.sigma0_m * (p.amplitude_ref / a) * np.sqrt(1 + a / p.noise_floor)
    assert abs(sig_fit / (TRUE_SHOT.sigma0_m * np.sqrt(1 + a / TRUE_SHOT.noise_floor)) - 1) < 0.1


def test_floor_only_captures_leave_the_floor_undetermined():
    """Far, dim walls (A + B << N0): the data are the floor-dominated limit, so N0 cannot be seen; forcing the
    shot law keeps the base's floor and says so."""
    caps = _shot_captures(ambient_radiance=(0.0, 0.0, 0.0), dists=(3.0, 4.0, 5.0))
    fit = fit_tof(caps, sensors.get("tof_ds77c").params, reflectance=RHO, noise_law="shot")
    assert fit.params.noise_law == "shot" and not fit.report["fitted"]["noise_floor"]
    assert fit.report["noise_law"]["noise_floor"] is None


def test_a_preset_with_todays_noise_exponent_still_loads(tmp_path, monkeypatch):
    (tmp_path / "tof_old.yaml").write_text("model: tof\nparams:\n  sigma0_m: 0.004\n  noise_exponent: 0.7\n")
    monkeypatch.setenv("ANY2FULL_SENSOR_CONFIGS", str(tmp_path))
    p = sensors.get("tof_old").params
    assert p.noise_law == "power" and p.noise_exponent == 0.7 and not p.modulation_mhz and not p.ambient
