"""Scenes of a dataset made before a config key was added: generated from the defaults its manifest recorded,
they are byte for byte the parent commit's (tests/scenes/data/legacy_scenes.json: the YAML defaults of commit
`commit` and the sha256 of `Scene.to_json()` it gave at 64x48 for seeds 0-2)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

import scenes

DATA = json.loads((Path(__file__).parent / "data" / "legacy_scenes.json").read_text())


@pytest.mark.parametrize("name", sorted(DATA["scenes"]))
def test_recorded_defaults_give_the_parent_commits_scenes(name):
    rec = DATA["scenes"][name]
    for seed, sha in rec["scene_json_sha256"].items():
        s = scenes.generate_from(name, int(seed), rec["defaults"], {"width": 64, "height": 48})
        assert hashlib.sha256(s.to_json().encode()).hexdigest() == sha, (name, seed)
        assert all(not light.nir for light in s.lights)  # lights.nir absent: nothing emits in the ToF band


def test_todays_defaults_add_the_tof_band_and_keep_every_other_key():
    for name, rec in DATA["scenes"].items():
        now = scenes.load_config(name)
        assert "nir" in now["lights"] and "nir" not in rec["defaults"]["lights"]
        added = {"nir"} | ({"sun_probability", "sun_elevation_deg", "sun_azimuth_deg", "sun_irradiance"}
                           if name == "indoor_room" else set())
        trimmed = dict(now, lights={k: v for k, v in now["lights"].items() if k not in added})
        assert trimmed == rec["defaults"], name
        s = scenes.generate(name, seed=0, width=64, height=48)
        assert any(light.nir for light in s.lights)
