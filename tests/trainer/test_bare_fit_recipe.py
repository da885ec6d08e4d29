"""Bare `trainer fit` trains on the sensors that were rendered: each discovered dataset's baked
simulated columns share half the raw input with the paper recipe; a real sensor's column
(`raw_native`) is never mixed in; a `--set` of the raw input wins; no simulated column keeps paper."""

from __future__ import annotations

import shard_fixtures as sf

from trainer.data.raw_input import RawInput
from trainer.run.config import load_config
from trainer.training import defaults


def test_sensor_recipe_weights_and_real_columns():
    assert defaults.sensor_recipe({"raw_tof_ds77c", "raw_mixed_ds77c"}) == \
        "0.25*column(raw_mixed_ds77c) + 0.25*column(raw_tof_ds77c) + 0.5*paper"
    assert defaults.sensor_recipe({"raw_native"}) is None and defaults.sensor_recipe(set()) is None
    assert defaults.sensor_recipe({"raw_native", "raw_lidar_hdl64"}) == "0.5*column(raw_lidar_hdl64) + 0.5*paper"
    ri = RawInput(defaults.sensor_recipe({"raw_tof_ds77c", "raw_mixed_ds77c"}))  # a spec the trainer parses
    assert ri.required_columns() == ["raw_mixed_ds77c", "raw_tof_ds77c"] and ri.weights.sum() == 1


def _bare(tmp_path, sets=None):
    """What `trainer fit` without --config does, with `sets` as its --set overrides."""
    from trainer.run.config import merge

    path, _ = defaults.default_config()
    over = merge({"data": {"discover": str(tmp_path / "data")}}, sets or {})
    cfg = load_config(path, over)
    defaults.use_rendered_sensors(cfg, over)
    return cfg


def test_bare_fit_mixes_each_datasets_rendered_sensors(tmp_path):
    sf.write_shards(tmp_path / "data" / "warehouse_black", 4, sensors=("tof_ds77c", "mixed_ds77c"))
    sf.write_shards(tmp_path / "data" / "imported", 4, sensors=("native",))
    cfg = _bare(tmp_path)
    got = {s.name: s.raw_input for s in cfg.data.sources}
    assert got == {"imported": None,  # a real sensor's column: the paper recipe (data.raw_input)
                   "warehouse_black": "0.25*column(raw_mixed_ds77c) + 0.25*column(raw_tof_ds77c) + 0.5*paper"}
    text = defaults.describe_choice(*defaults.default_config(), cfg)
    assert "raw input 0.25*column(raw_mixed_ds77c)" in text and "raw input paper" in text
    # a --set of the raw input is the user's choice
    cfg = _bare(tmp_path, {"data": {"raw_input": "holes"}})
    assert {s.raw_input for s in cfg.data.sources} == {None} and cfg.data.raw_input == "holes"


def test_bare_fit_prints_its_plan_first(tmp_path):
    sf.write_shards(tmp_path / "data" / "warehouse_black", 10, sensors=("tof_ds77c",))
    path, _ = defaults.default_config()
    cfg = _bare(tmp_path)
    text = defaults.describe_plan(path, "cpu", cfg)
    o = cfg.optim
    frames = round(10 * (1 - cfg.data.val_fraction))
    assert defaults.training_frames(cfg) == frames
    assert f"plan: {o.steps} steps x batch {o.batch_size} = {o.steps * o.batch_size} samples" in text
    assert f"passes over {frames} training frames" in text
    assert f"expected ~{o.steps * defaults.CPU_STEP_S / 60:.0f} min on 2 idle cores" in text
    assert text in defaults.describe_choice(path, "cpu", cfg)  # printed with the choice, before training
    # the time was measured for the shipped model and crop: an override says it is not
    over = {"model": {"input_size": 70}, "data": {"crop": [70, 98]}}
    text = defaults.describe_plan(path, "cpu", _bare(tmp_path, over))
    assert "expected time not measured with model.input_size, data.crop changed" in text
