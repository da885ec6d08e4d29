"""Scenes of a dataset made before a config key was added: generated from the defaults its manifest recorded,
they are the parent commit's scenes (tests/scenes/data/legacy_scenes.json: the YAML defaults of commit `commit`;
tests/scenes/data/legacy_scenes_ref.npz: what that commit's `Scene.to_json()` gave at 64x48 for seeds 0-2,
written by `python tests/legacy_refs.py`). Every key, string and integer exactly; floats within
`legacy_refs.SCENE_RTOL` / `SCENE_ATOL`, since float64 results differ in their last bits between CPU types
(docs/reliability.md), and a hash of them tests the machine, not the code."""

from __future__ import annotations

import json
from pathlib import Path

import legacy_refs
import numpy as np
import pytest

import scenes

DATA = json.loads((Path(__file__).parent / "data" / "legacy_scenes.json").read_text())
REF = np.load(legacy_refs.SCENES_REF)


def test_the_references_are_the_recorded_commits():
    assert str(REF["commit"]) == DATA["commit"]
    assert {k.rsplit("/", 1)[0] for k in REF.files if k != "commit"} == \
        {f"{n}/{s}" for n, r in DATA["scenes"].items() for s in r["scene_json_sha256"]}


@pytest.mark.parametrize("name", sorted(DATA["scenes"]))
def test_recorded_defaults_give_the_parent_commits_scenes(name):
    rec = DATA["scenes"][name]
    for seed in rec["scene_json_sha256"]:
        skeleton, floats = legacy_refs.scene_values(name, int(seed), rec["defaults"])
        assert skeleton == str(REF[f"{name}/{seed}/skeleton"]), (name, seed)  # keys, ints, strings, lengths
        legacy_refs.assert_close(floats, REF[f"{name}/{seed}/floats"], legacy_refs.SCENE_RTOL,
                                 legacy_refs.SCENE_ATOL, f"{name} seed {seed}")
        s = scenes.generate_from(name, int(seed), rec["defaults"], {"width": 64, "height": 48})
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
