"""The legacy path: a ToF as datasets recorded it before the phase, the ambient light and the shot-noise law
(their `sensors_json` entries, which lack those fields) gives what the parent commit gave.

tests/sensors/data/tof_legacy.json holds, per preset, `Sensor.to_dict()` at commit `commit` (and the sha256 of
its output on the machine that recorded it, which `python tests/legacy_refs.py` checks when it regenerates);
tests/sensors/data/tof_legacy_ref.npz holds that commit's (raw depth, amplitude, reasons) on a fixed analytic
frame. Reason bits exactly; depth and amplitude within `legacy_refs.TOF_RTOL` / `TOF_ATOL_M`: float32
results differ in their last bits between CPU types (docs/reliability.md)."""

from __future__ import annotations

import json
from pathlib import Path

import legacy_refs
import numpy as np
import pytest

import sensors

DATA = json.loads((Path(__file__).parent / "data" / "tof_legacy.json").read_text())
REF = np.load(legacy_refs.TOF_REF)


@pytest.fixture(scope="module")
def frame():
    return legacy_refs.tof_frame()


@pytest.mark.parametrize("name", sorted(DATA["sensors"]))
def test_a_recorded_legacy_sensor_gives_the_parent_commits_maps(frame, name):
    rec = DATA["sensors"][name]
    assert str(REF["commit"]) == DATA["commit"]
    s = sensors.from_dict(rec["sensor"], name.split("@")[0])
    # the rebuilt sensor writes exactly what was recorded: no added field appears at its legacy default
    assert json.dumps(s.to_dict(), sort_keys=True) == json.dumps(rec["sensor"], sort_keys=True)
    got = legacy_refs.tof_values(s, frame)
    np.testing.assert_array_equal(got["reasons"], REF[f"{name}/reasons"])
    assert got["reasons"].dtype == REF[f"{name}/reasons"].dtype
    assert np.array_equal(got["depth"] > 0, REF[f"{name}/depth"] > 0)  # which pixels return: exact
    legacy_refs.assert_close(got["depth"], REF[f"{name}/depth"], legacy_refs.TOF_RTOL, legacy_refs.TOF_ATOL_M,
                             f"{name} depth")
    legacy_refs.assert_close(got["amplitude"], REF[f"{name}/amplitude"], legacy_refs.TOF_RTOL,
                             legacy_refs.TOF_ATOL_M, f"{name} amplitude")


def test_the_shipped_presets_are_no_longer_legacy():
    """The presets gained the phase, noise law and ambient fields (docs/tof.md), so their dict names them."""
    for name in ("tof_ds77c", "mixed_ds77c", "tof_kinect_nfov", "tof_femto", "tof_o3r"):
        p = sensors.get(name).to_dict()["params"]
        assert p["modulation_mhz"] and p["noise_law"] == "shot" and p["ambient"] is True, name
        assert sensors.get(name).to_dict() != DATA["sensors"][name]["sensor"]
