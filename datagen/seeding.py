"""Every random number of sample i comes from (global seed S, sample index i) and nothing else.

This is the single place where per-sample seeds are derived, so that a sample is identical
whichever worker, shard split, engine (local pool or Ray) or resume history produced it.

Derivation: numpy's `SeedSequence` hashes its entropy words with a documented, platform-independent
mixing function (numpy.random.SeedSequence, NEP 19), so `SeedSequence([S, i, stream, ...])` gives
well-separated, reproducible streams for nearby (S, i). Stream ids:

    STREAM_SCENE   -> the seed passed to `scenes.generate(name, seed=...)`
    STREAM_RENDER  -> the seed passed to `Renderer.render(..., seed=...)` (Mitsuba sampler seed)
    STREAM_SENSOR  -> one `np.random.Generator` per sensor, keyed by the sensor's preset name

Sensor streams are keyed by name (CRC-32 of the UTF-8 name), not by position in the sensor list,
so adding or reordering sensors in a run leaves every other sensor's raw depth unchanged.

Seed widths (SEEDING_VERSION 2): the scene seed is one full 64-bit word of the SeedSequence, so by
the birthday bound two of n samples share a scene with probability ~ n^2 / 2^65 (1e-8 for a billion
samples; version 1 masked it to 31 bits: ~230 duplicate scenes per million samples, which could fall
on both sides of a train/validation split). `scenes.generate` seeds `numpy.random.default_rng` with
it, which takes any non-negative integer. The render seed is one full 32-bit word: Mitsuba's sampler
seed is a UInt32, so wider would be cut by the renderer anyway; a render-seed collision only repeats
a noise pattern, never a scene. Version 2 changes the bytes of every newly rendered dataset; the
service records SEEDING_VERSION in the dataset identity of the manifest, so a version-1 dataset is
never resumed with version-2 samples.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

STREAM_SCENE = 0
STREAM_RENDER = 1
STREAM_SENSOR = 2

SEEDING_VERSION = 2  # 1: 31-bit scene and render seeds; 2: 64-bit scene, 32-bit render seeds


def _check(global_seed: int, index: int) -> tuple[int, int]:
    s, i = int(global_seed), int(index)
    if s < 0 or i < 0:
        raise ValueError(f"seed and sample index must be >= 0, got seed={s}, index={i}")
    return s, i


def _word64(*entropy: int) -> int:
    return int(np.random.SeedSequence(list(entropy)).generate_state(1, np.uint64)[0])


def _word32(*entropy: int) -> int:
    return int(np.random.SeedSequence(list(entropy)).generate_state(1, np.uint32)[0])


def sensor_key(name: str) -> int:
    """Stable integer key of a sensor preset name (CRC-32, independent of Python's hash seed)."""
    return zlib.crc32(name.encode("utf-8"))


@dataclass(frozen=True)
class SampleSeeds:
    """The seeds of one sample (global seed S, index i)."""

    global_seed: int
    index: int
    scene: int  # 64-bit
    render: int  # 32-bit (Mitsuba's sampler seed width)

    def sensor_rng(self, sensor_name: str) -> np.random.Generator:
        """A fresh generator for sensor `sensor_name` of this sample (same name -> same stream)."""
        return np.random.default_rng([self.global_seed, self.index, STREAM_SENSOR, sensor_key(sensor_name)])


def derive(global_seed: int, index: int) -> SampleSeeds:
    """All seeds of sample `index` of a run with global seed `global_seed`."""
    s, i = _check(global_seed, index)
    return SampleSeeds(global_seed=s, index=i, scene=_word64(s, i, STREAM_SCENE),
                       render=_word32(s, i, STREAM_RENDER))
