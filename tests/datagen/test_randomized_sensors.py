"""A randomized preset end to end: `datagen render --sensors tof_any,tof_ds77c` gives every row its own
ToF draw, recorded in that row's sensors_json and equal to the draw the trainer makes on the fly from
the sample id; the fixed preset's record is the same on every row; the on-the-fly ToF runs on the
stored G-buffer with the row's recorded camera, also after the preset file changed."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sensors
from datagen import schema
from trainer.data.raw_input import RawInput, eval_rng, sample_frame, sample_seed_index, sample_sensor
from trainer.data.shards import ShardDataset

REPO = Path(__file__).resolve().parents[2]
SEED = 5
LABELS = ["normal", "nir", "rig_json", "instance", "semantic", "roughness", "metallic", "sensors_json"]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("randomized")
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text("width: 48\nheight: 36\n")
    out = tmp_path / "ds"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "datagen.cli", "render", "--scene", "warehouse_black", "--n", "4",
                        "--out", str(out), "--config", str(cfg), "--sensors", "tof_any,tof_ds77c", "--spp", "1",
                        "--no-denoise", "--seed", str(SEED), "--workers", "1", "--no-progress"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    v = subprocess.run([sys.executable, "-m", "datagen.cli", "validate", str(out)], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    return out


def on_the_fly(s, camera):
    """The on-the-fly raw of tof_any on sample `s` (no baked column loaded) and the same run by `camera`."""
    raw = RawInput("tof_any")(s, eval_rng(0, s.key, "tof_any"))
    fields = RawInput("tof_any").components[0].fields
    return raw, camera(sample_frame(s, fields), eval_rng(0, s.key, "tof_any")).depth


def test_render_records_each_rows_draw_and_the_trainer_draws_the_same(rendered):
    out = rendered
    ds = ShardDataset(out / "shards", split="all", labels=LABELS)
    tof_any = sensors.get("tof_any")
    drawn, fixed = [], []
    for g in range(len(ds)):
        s = ds[g]
        rec = ds.sensor_params(g)
        seed, index = sample_seed_index(s.key)
        assert seed == SEED
        assert rec["raw_tof_any"] == tof_any.drawn(seed, index).to_dict()  # what the trainer draws
        drawn.append(json.dumps(rec["raw_tof_any"], sort_keys=True))
        fixed.append(json.dumps(rec["raw_tof_ds77c"], sort_keys=True))
        # on the fly (no baked column loaded): the row's camera, on the row's stored G-buffer
        assert sample_sensor(tof_any, s).to_dict() == rec["raw_tof_any"]
        raw, by_row = on_the_fly(s, sensors.from_dict(rec["raw_tof_any"], "tof_any"))
        assert raw.shape == s.depth.shape and np.isfinite(raw).all() and (raw >= 0).all()
        np.testing.assert_array_equal(raw, by_row)  # what the row's camera measures there, bit for bit
    assert len(set(drawn)) == len(ds) and len(set(fixed)) == 1
    assert fixed[0] == json.dumps(sensors.get("tof_ds77c").to_dict(), sort_keys=True)
    rows = list(schema.iter_dataset_rows(out))
    assert {r["sample_id"] for r in rows} == {ds[g].key for g in range(len(ds))}


def test_the_on_the_fly_camera_is_the_rows_draw_after_the_preset_file_changed(rendered, tmp_path, monkeypatch):
    """Item 9 of issue 33: a key removed from tof_any (or a range changed) moves every later key of the
    stream for the same (seed, index); rendered rows keep the camera they recorded."""
    import yaml

    cfg = tmp_path / "sensors"
    shutil.copytree(REPO / "configs" / "sensors", cfg)
    doc = yaml.safe_load((cfg / "tof_any.yaml").read_text())
    del doc["params"]["noise_floor"]  # a drawn key gone
    doc["params"]["exposure"] = {"uniform": [0.5, 2.5]}  # and a range widened
    (cfg / "tof_any.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    ds = ShardDataset(rendered / "shards", split="all", labels=LABELS)
    recorded = [ds.sensor_params(g)["raw_tof_any"] for g in range(len(ds))]
    monkeypatch.setenv("ANY2FULL_SENSOR_CONFIGS", str(cfg))
    edited = sensors.get("tof_any")
    for g, rec in enumerate(recorded):
        s = ds[g]
        assert edited.drawn(*sample_seed_index(s.key)).to_dict() != rec  # today's file draws another camera
        assert sample_sensor(edited, s).to_dict() == rec
        raw, by_row = on_the_fly(s, sensors.from_dict(rec, "tof_any"))
        np.testing.assert_array_equal(raw, by_row)
    # a row without a record (a source without sensors_json) draws from today's file
    s = ds[0]
    s.sensors = None
    assert sample_sensor(edited, s).to_dict() == edited.drawn(*sample_seed_index(s.key)).to_dict()
