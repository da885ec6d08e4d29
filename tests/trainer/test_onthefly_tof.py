"""The on-the-fly ToF (trainer.data.raw_input on a sample's stored G-buffer) against the ToF run on the scene
itself (what datagen bakes), on warehouse_black frames cast by `scenes.raycast.TrimeshRayCaster` (the
renderer's exact G-buffer, no Mitsuba) with the same generator: with `noise_draws: pixel` both draw the same
noise per ToF pixel, so their valid masks differ only where the G-buffer caster's geometry does (a ToF
beside camera 0 cannot see what camera 0 did not). docs/tof.md, "On the fly vs baked", gives the bench on
rendered shards (`bench/onthefly.py`)."""

from __future__ import annotations

import numpy as np
import pytest

import sensors
from sensors.tof_radiometry import frame_materials
from trainer.data.raw_input import RawInput
from trainer.data.sample import Sample

scenes = pytest.importorskip("scenes")
raycast = pytest.importorskip("scenes.raycast")

SEEDS = (40, 41, 42, 43)  # 320x240 frames; no other test uses these scenes


def shard_sample(f, key: str) -> Sample:
    """What a shard row stores of frame `f`, as the loader decodes it: camera 0 is the world (the rig in
    camera 0's frame), the material maps of the scene's materials."""
    rough, metal = frame_materials(f)
    T_cam_world = np.linalg.inv(f.T_world_cam)
    return Sample(key=key, rgb=f.rgb, depth=f.depth, K=f.K, instance=f.instance, semantic=f.semantic,
                  normal=f.normal, nir=f.nir_reflectance,
                  rig={k: T_cam_world @ np.asarray(v, np.float64) for k, v in f.rig.items()},
                  roughness=rough, metallic=np.zeros(f.depth.shape, np.float32) if metal is None else metal)


@pytest.fixture(scope="module")
def frames():
    return [raycast.TrimeshRayCaster(scenes.generate("warehouse_black", s, width=320, height=240)).frame(0)
            for s in SEEDS]


@pytest.mark.parametrize("preset", ["tof_ds77c", "mixed_ds77c"])
def test_on_the_fly_tof_returns_where_the_scenes_tof_does(frames, preset):
    # before noise_draws: pixel (the draws sized by the edge and near-threshold pixels, so one more edge
    # pixel moved every later draw): IoU 0.926 (tof_ds77c) and 0.893 (mixed_ds77c) on these frames;
    # with it 0.990 and 0.980
    ious = []
    for seed, f in zip(SEEDS, frames):
        baked = sensors.get(preset)(f, np.random.default_rng(seed)).depth
        otf = RawInput(preset)(shard_sample(f, f"warehouse_black/0/{seed}"), np.random.default_rng(seed))
        a, b = baked > 0, otf > 0
        ious.append(np.count_nonzero(a & b) / np.count_nonzero(a | b))
        both = a & b
        # the same noise draw: pixels valid in both read the same depth but where the geometry differs
        assert np.median(np.abs(otf[both] - baked[both])) < 2e-3, (preset, seed)
    assert np.mean(ious) >= 0.96 and min(ious) >= 0.95, (preset, ious)
