"""Presets, parameter validation, to_dict round trip, composition grammar, no renderer import."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from shard_fixtures import shard_frame

import sensors
from sensors import SensorConfigError

REQUIRED = ["tof_ds77c", "tof_kinect_nfov", "mixed_ds77c", "lidar_hdl64", "lidar_hdl64_16", "lidar_hdl64_4",
            "lidar_hdl32", "lidar_vlp16", "range_20_80", "random_500", "holes", "sfm_orb"]
REPO = Path(__file__).resolve().parents[2]


def test_required_presets_exist_and_round_trip_exactly():
    assert set(REQUIRED) <= set(sensors.names())
    for name in sensors.names():
        s = sensors.get(name)
        assert s.name == name
        d = json.loads(json.dumps(s.to_dict()))
        assert d == s.to_dict()
        assert sensors.from_dict(d, name) == s
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        sensors.get("random_500").params.n_points = 3


def test_unknown_preset_names_it_and_lists_valid():
    with pytest.raises(SensorConfigError, match=r"unknown sensor preset 'tof_ds99'.*tof_ds77c"):
        sensors.get("tof_ds99")


@pytest.mark.parametrize("name,kw,needle", [
    ("tof_ds77c", {"range_min_m": -1.0}, "range_min_m"),
    ("tof_ds77c", {"range_max_m": 0.1}, "range_max_m"),
    ("tof_ds77c", {"grid": "fisheye"}, "grid"),
    ("tof_ds77c", {"amplitude_min": "low"}, "amplitude_min: expected number, got str 'low'"),
    ("lidar_hdl64", {"ring_step": 0}, "ring_step"),
    ("lidar_hdl64", {"range_max_m": -5.0}, "range_max_m"),
    ("lidar_hdl64_4", {"ring_offset": 16}, "ring_offset"),
    ("random_500", {"n_points": 2.5}, "n_points: expected int, got float 2.5"),
    ("random_500", {"n_points": True}, "n_points: expected int, got bool True"),
    ("holes", {"p_black": 1.5}, "p_black"),
    ("sfm_orb", {"detector": "surf"}, "detector"),
    ("sfm_orb", {"colour": 1}, "unknown parameter 'colour'"),
])
def test_bad_parameters_give_one_clear_error(name, kw, needle):
    with pytest.raises(SensorConfigError, match=needle) as e:
        sensors.get(name, **kw)
    assert name in str(e.value)


def test_bad_yaml_names_the_file_and_key(tmp_path, monkeypatch):
    (tmp_path / "bad_range.yaml").write_text("model: range\nparams: {mode: percentile, low: 70, high: 30}\n")
    (tmp_path / "bad_key.yaml").write_text("model: random\nparams: {n_point: 5}\n")
    (tmp_path / "bad_model.yaml").write_text("model: sonar\n")
    (tmp_path / "bad_top.yaml").write_text("model: random\nparam: {}\n")
    (tmp_path / "bad_syntax.yaml").write_text("model: [random\n")
    monkeypatch.setenv("ANY2FULL_SENSOR_CONFIGS", str(tmp_path))
    assert sensors.names() == ["bad_key", "bad_model", "bad_range", "bad_syntax", "bad_top"]
    for stem, needle in [("bad_range", "'high' must be > low"), ("bad_key", "unknown parameter 'n_point'"),
                         ("bad_model", "unknown sensor model 'sonar'"), ("bad_top", "unknown top-level key 'param'"),
                         ("bad_syntax", "not valid YAML")]:
        with pytest.raises(SensorConfigError, match=needle) as e:
            sensors.get(stem)
        assert f"{stem}.yaml" in str(e.value)


def test_pattern_parses_and_draws_terms_by_weight():
    pat = sensors.parse_pattern("0.5*random(100~2000)+0.25*sfm+0.25*hole")
    assert pat.weights == (0.5, 0.25, 0.25)
    assert [t[0].model for t in pat.terms] == ["random", "sfm", "holes"]
    assert (pat.terms[0][0].params.n_points, pat.terms[0][0].params.n_max) == (100, 2000)
    f = shard_frame(64, 48)
    rng = np.random.default_rng(0)
    drawn = np.array([int(pat(f, rng).extras["term"]) for _ in range(400)])
    freq = np.bincount(drawn, minlength=3) / len(drawn)
    assert np.allclose(freq, [0.5, 0.25, 0.25], atol=0.07)
    a = [pat(f, np.random.default_rng(5)).depth for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])
    json.dumps(pat.to_dict())


def test_pattern_forms():
    p = sensors.parse_pattern("random(0.1%) + 2*range(2m~5m) + orb(150) | noise(1%) + sift + "
                              "hole(blocks, semantic) + random_500(n_points=42) + outliers(0~0.05)")
    t = p.terms
    assert t[0][0].params.fraction == pytest.approx(0.001)
    assert (t[1][0].params.mode, t[1][0].params.low, t[1][0].params.high) == ("metric", 2, 5)
    assert p.weights[1] == pytest.approx(2 / 8)
    assert (t[2][0].params.detector, t[2][0].params.n_points, t[2][1].params.sigma_rel) == ("orb", 150, 0.01)
    assert t[3][0].params.detector == "sift"
    hp = t[4][0].params
    assert (hp.p_blocks, hp.p_semantic, hp.p_highlight, hp.p_black, hp.p_spatter) == (1, 1, 0, 0, 0)
    assert t[5][0].name == "random_500" and t[5][0].params.n_points == 42
    assert (t[6][0].params.outlier_p, t[6][0].params.outlier_p_max) == (0, 0.05)
    assert sensors.parse_pattern("tof(exposure=2)").terms[0][0].params.exposure == 2


@pytest.mark.parametrize("spec,needle,pos", [
    ("", "empty pattern", 0),
    ("0.5*random(100~", "expected a number after '~'", 15),
    ("0.5*random(100~2000)+0.25*sfm+0.25*hol", "unknown pattern 'hol'", 35),
    ("random(500) random(5)", "expected '+', '|' or end", 12),
    ("-1*random", "expected a pattern name, got '-'", 0),
    ("random(100) $ sfm", "unexpected character '\\$'", 12),
    ("0*random", "weight must be a positive number", 0),
    ("random | lidar_hdl64", "source sensor and must come first", 9),
    ("hole(glare)", "unknown hole mask 'glare'", 5),
    ("random(500, n_points=-3)", "n_points", 0),
    ("range(80~20)", "out of order", 0),
    ("random(5m)", "count or a percentage", 7),
    ("tof(3)", "keyword arguments only", 4),
])
def test_pattern_errors_give_the_position(spec, needle, pos):
    with pytest.raises(SensorConfigError, match=needle) as e:
        sensors.parse_pattern(spec)
    assert f"at position {pos}" in str(e.value)


def test_importing_sensors_does_not_import_a_renderer():
    code = ("import sys, sensors, sensors.tof, sensors.lidar, sensors.mixed, sensors.grammar; "
            "bad = [m for m in ('mitsuba', 'drjit') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
    for path in (REPO / "sensors").glob("*.py"):
        text = path.read_text()
        assert "import mitsuba" not in text and "import drjit" not in text, path
        assert "from mitsuba" not in text and "from drjit" not in text, path
