"""tof_ds77c's warehouse targets (docs/tof.md, "Calibration of tof_ds77c") on fresh 640x480 warehouse_black
frames cast by `scenes.raycast.TrimeshRayCaster` (the renderer's exact G-buffer, no Mitsuba), with the scene
rig's 2-5 cm ToF baseline: at 1.0-2.5 m, non-metal cardboard-like pixels (NIR 0.5-0.95) return, black ones
(NIR < 0.045) do not. Targets: >= 95 % of cardboard kept, >= 95 % of black missing; the test asks a point of
margin on the cardboard. `bench/tof_returns.py` measures the same on rendered shards."""

from __future__ import annotations

import numpy as np
import pytest

import sensors
from sensors.tof_radiometry import frame_materials

scenes = pytest.importorskip("scenes")
raycast = pytest.importorskip("scenes.raycast")

SEEDS = (40, 41, 42)  # 640x480 frames; no other test uses these scenes at this size


def test_tof_ds77c_keeps_cardboard_and_loses_black_at_one_to_two_and_a_half_metres():
    # before reproject_fill: 93.6 % of the cardboard kept here (the shot law's range noise put two ToF
    # samples into one camera-0 pixel and left a gap beside them), 98.7 % with it; black 99.3 % missing
    card = black = card_kept = black_kept = 0
    for seed in SEEDS:
        f = raycast.TrimeshRayCaster(scenes.generate("warehouse_black", seed, width=640, height=480)).frame(0)
        assert "tof" in f.rig  # the ToF beside camera 0: the reprojection path
        metal = frame_materials(f)[1]
        metal = np.zeros(f.depth.shape, np.float32) if metal is None else metal
        ret = sensors.get("tof_ds77c")(f, np.random.default_rng(seed)).depth > 0
        band = (f.depth >= 1.0) & (f.depth < 2.5)
        c = band & (f.nir_reflectance >= 0.5) & (f.nir_reflectance < 0.95) & (metal < 0.5)
        b = band & (f.nir_reflectance < 0.045)
        card += np.count_nonzero(c)
        card_kept += np.count_nonzero(c & ret)
        black += np.count_nonzero(b)
        black_kept += np.count_nonzero(b & ret)
    assert card > 50_000 and black > 10_000
    assert card_kept / card >= 0.96, card_kept / card
    assert 1 - black_kept / black >= 0.95, 1 - black_kept / black
