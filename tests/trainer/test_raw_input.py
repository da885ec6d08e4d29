"""trainer.data.raw_input with the real `sensors` package: the paper recipe, presets, baked columns, seeding."""

from __future__ import annotations

import numpy as np
import pytest
from shard_fixtures import synthetic_frame

from trainer.data.errors import DataError
from trainer.data.raw_input import RawInput, eval_rng
from trainer.data.sample import Sample


def sample(seed: int = 0, h: int = 96, w: int = 128) -> Sample:
    fr = synthetic_frame(h, w, np.random.default_rng(seed))
    baked = np.zeros((h, w), np.float32)
    baked[::8, ::8] = fr["depth"][::8, ::8]
    return Sample(f"s/{seed}", fr["rgb"], fr["depth"], fr["K"], fr["instance"], fr["semantic"],
                  {"raw_lidar_hdl64": baked, "raw_holes": np.zeros((h, w), np.float32)}, "test")


def test_paper_recipe_mixes_random_points_and_holes():
    ri = RawInput("paper")
    s = sample()
    valid = int((s.depth > 0).sum())
    kinds = []
    for i in range(40):
        raw = ri(s, np.random.default_rng(i))
        assert raw.shape == s.depth.shape and raw.dtype == np.float32
        keep = raw > 0
        # raw depth is ground truth where present (no noise in the recipe) and only on valid pixels
        assert np.array_equal(raw[keep], s.depth[keep]) and not (keep & (s.depth == 0)).any()
        n = int(keep.sum())
        kinds.append("sparse" if n <= 2000 and n < 0.5 * valid else "holes")
    assert 8 <= kinds.count("sparse") <= 32, kinds  # about half and half


def test_patterns_are_seeded_per_sample_and_pattern():
    ri = RawInput("random_500")
    s = sample(1)
    a = ri(s, eval_rng(0, s.key, "random_500"))
    b = ri(s, eval_rng(0, s.key, "random_500"))
    np.testing.assert_array_equal(a, b)
    assert int((a > 0).sum()) == 500
    c = ri(s, eval_rng(0, "s/other", "random_500"))
    assert not np.array_equal(a, c)


def test_range_band_keeps_central_percentiles():
    s = sample(2)
    raw = RawInput("range_20_80")(s, np.random.default_rng(0))
    v = s.depth[s.depth > 0]
    lo, hi = np.percentile(v, [20, 80])
    kept = raw[raw > 0]
    assert kept.size > 0 and kept.min() >= lo - 1e-6 and kept.max() <= hi + 1e-6


def test_baked_columns_and_preference():
    s = sample(3)
    np.testing.assert_array_equal(RawInput("raw_lidar_hdl64")(s, np.random.default_rng(0)), s.raw["raw_lidar_hdl64"])
    np.testing.assert_array_equal(RawInput("column:lidar_hdl64")(s, np.random.default_rng(0)),
                                  s.raw["raw_lidar_hdl64"])
    # a preset whose column was baked at render time reads the column, not the on-the-fly model
    ri = RawInput("holes")
    assert ri.columns({"raw_holes"}) == ["raw_holes"] and ri.columns({"raw_tof_ds77c"}) == []
    assert not ri(s, np.random.default_rng(0)).any()
    s.raw.clear()
    assert ri(s, np.random.default_rng(0)).any()
    with pytest.raises(DataError, match="has no column raw_lidar_hdl64"):
        RawInput("raw_lidar_hdl64")(s, np.random.default_rng(0))


def test_bad_spec_is_one_clear_error():
    with pytest.raises(DataError, match=r"raw input '0\.5\*randm\(10\)'"):
        RawInput("0.5*randm(10)")
