"""The legacy path: a ToF as datasets recorded it before the phase, the ambient light and the shot-noise law
(their `sensors_json` entries, which lack those fields) gives the bytes the parent commit gave.

tests/sensors/data/tof_legacy.json holds, per preset, `Sensor.to_dict()` at commit `commit` and the sha256
of (raw depth, amplitude, reasons) it produced there on a fixed analytic frame."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from analytic_raycaster import make_frame, warehouse_scene

import sensors

DATA = json.loads((Path(__file__).parent / "data" / "tof_legacy.json").read_text())


@pytest.fixture(scope="module")
def frame():
    objs, K, T = warehouse_scene(160, 120)
    return make_frame(objs, K, 160, 120, T)


@pytest.mark.parametrize("name", sorted(DATA["sensors"]))
def test_a_recorded_legacy_sensor_gives_the_parent_commits_bytes(frame, name):
    rec = DATA["sensors"][name]
    s = sensors.from_dict(rec["sensor"], name.split("@")[0])
    # the rebuilt sensor writes exactly what was recorded: no added field appears at its legacy default
    assert json.dumps(s.to_dict(), sort_keys=True) == json.dumps(rec["sensor"], sort_keys=True)
    raw = s(frame, np.random.default_rng(7))
    h = hashlib.sha256()
    for a in (raw.depth, raw.extras["amplitude"], raw.extras["invalid_reasons"]):
        h.update(np.ascontiguousarray(a).tobytes())
    assert h.hexdigest() == rec["sha256"]


def test_the_shipped_presets_are_no_longer_legacy():
    """The presets gained the phase, noise law and ambient fields (docs/tof.md), so their dict names them."""
    for name in ("tof_ds77c", "mixed_ds77c", "tof_kinect_nfov", "tof_femto", "tof_o3r"):
        p = sensors.get(name).to_dict()["params"]
        assert p["modulation_mhz"] and p["noise_law"] == "shot" and p["ambient"] is True, name
        assert sensors.get(name).to_dict() != DATA["sensors"][name]["sensor"]
