"""Randomized presets (`sensors.randomize`): every draw lies inside its ranges, is a pure function of
(dataset seed, sample index, preset name), is recorded by `to_dict`, contains the vendor presets it
is meant to cover, and a bad range is one error naming the preset file and the key."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import yaml

import sensors
from sensors import SensorConfigError
from sensors.presets import config_dir
from sensors.randomize import is_distribution


def _ranges(name: str) -> dict:
    return yaml.safe_load((config_dir() / f"{name}.yaml").read_text())["params"]


def _all_params(params) -> dict:
    """Every field as to_dict writes it (which leaves an added field out at its default, sensors.params)."""
    return {f.name: (list(v) if isinstance(v := getattr(params, f.name), tuple) else v)
            for f in dataclasses.fields(params)}


@pytest.mark.parametrize("name", ["tof_any", "lidar_any"])
def test_draws_stay_inside_their_ranges_and_are_deterministic(name):
    s = sensors.get(name)
    assert s.randomized
    spec = _ranges(name)
    seen = {}
    for i in range(200):
        d = s.drawn(7, i)
        assert not d.randomized and d == s.drawn(7, i)  # the same (seed, index) draws the same camera
        p = _all_params(d.params)
        for key, v in spec.items():
            keys = key.split(",")
            got = [p[k] for k in keys]
            seen.setdefault(key, set()).add(json.dumps(got))
            if not is_distribution(v):
                assert got == [v], key
                continue
            kind, arg = next(iter(v.items()))
            if kind == "choice":
                assert (got if len(keys) > 1 else got[0]) in arg, key
            else:
                lo, hi = (np.asarray(a, np.float64) for a in arg)
                g = np.asarray(got[0], np.float64)
                assert np.all(lo <= g) and np.all(g <= hi), (key, got, arg)
    # every drawn key actually varies over 200 samples; another seed draws other cameras
    assert all(len(seen[k]) > 1 for k, v in spec.items() if is_distribution(v))
    assert any(s.drawn(7, i) != s.drawn(8, i) for i in range(5))


def test_a_draw_is_recorded_and_rebuilds_exactly():
    s = sensors.get("tof_any")
    d = s.drawn(0, 3)
    assert "randomize" in s.to_dict() and "randomize" not in d.to_dict()
    assert sensors.from_dict(json.loads(json.dumps(d.to_dict())), "tof_any") == d
    assert sensors.from_dict(json.loads(json.dumps(s.to_dict())), "tof_any") == s
    # a fixed preset is its own draw: its bytes cannot change
    fixed = sensors.get("tof_ds77c")
    assert fixed.drawn(0, 3) is fixed
    with pytest.raises(SensorConfigError, match="randomized"):
        s(None, np.random.default_rng(0))
    # an override fixes a drawn key
    assert all(s_.params.sigma0_m == 0.004 for s_ in (sensors.get("tof_any", sigma0_m=0.004).drawn(0, i)
                                                      for i in range(5)))


def test_tof_any_contains_the_vendor_presets():
    """Every parameter tof_any draws holds each shipped ToF preset's value inside its range or choices."""
    spec = _ranges("tof_any")
    for name in ("tof_ds77c", "tof_kinect_nfov", "tof_femto", "tof_o3r", "mixed_ds77c"):
        p = _all_params(sensors.get(name).params)
        for key, v in spec.items():
            if not is_distribution(v):
                continue
            keys = key.split(",")
            kind, arg = next(iter(v.items()))
            got = [p[k] for k in keys]
            if key == "width,height,hfov_deg,vfov_deg" and p["grid"] != "native":
                continue  # the camera / scaled grids take camera 0's lens
            if key == "grid_scale" and p["grid"] != "scaled":
                continue
            if key == "offset_m" or key == "specular":
                continue  # the pose comes from the rig where the scene has one; both values are drawn
            if kind == "choice":
                assert (got if len(keys) > 1 else got[0]) in arg, (name, key, got)
            else:
                lo, hi = (np.asarray(a, np.float64) for a in arg)
                assert np.all(lo <= np.asarray(got[0])) and np.all(np.asarray(got[0]) <= hi), (name, key, got)


@pytest.mark.parametrize("params,needle", [
    ("sigma0_m: {uniform: [0.005, 0.001]}", "parameter 'sigma0_m'.*lo > hi"),
    ("sigma0_m: {uniform: [-0.01, 0.001]}", "sigma0_m"),
    ("amplitude_min: {log_uniform: [0.0, 0.1]}", "log_uniform range must lie above 0"),
    ("grid: {uniform: [0, 1]}", "use choice"),
    ("grid: {choice: [camera, fisheye]}", "grid"),
    ("sigma0: {uniform: [0.001, 0.002]}", "unknown parameter 'sigma0'"),
    ("width,height: {choice: [[224, 172], [640]]}", "each choice must list 2 values"),
    ("isolated_min_neighbours: {uniform: [0, 12]}", "isolated_min_neighbours"),
    ("range_min_m: {uniform: [0.1, 9.0]}", "range_max_m"),
])
def test_bad_ranges_name_the_file_and_the_key(tmp_path, monkeypatch, params, needle):
    (tmp_path / "tof_mine.yaml").write_text(f"model: tof\nparams:\n  {params}\n")
    monkeypatch.setenv("ANY2FULL_SENSOR_CONFIGS", str(tmp_path))
    with pytest.raises(SensorConfigError, match=needle) as e:
        sensors.get("tof_mine")
    assert "tof_mine.yaml" in str(e.value)
