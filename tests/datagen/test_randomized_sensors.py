"""A randomized preset end to end: `datagen render --sensors tof_any,tof_ds77c` gives every row its own
ToF draw, recorded in that row's sensors_json and equal to the draw the trainer makes on the fly from
the sample id; the fixed preset's record is the same on every row; the on-the-fly ToF runs on the
stored G-buffer with the drawn camera."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

import sensors
from datagen import schema
from trainer.data.raw_input import RawInput, eval_rng, sample_seed_index
from trainer.data.shards import ShardDataset

REPO = Path(__file__).resolve().parents[2]
SEED = 5


def test_render_records_each_rows_draw_and_the_trainer_draws_the_same(tmp_path):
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
    ds = ShardDataset(out / "shards", split="all", labels=["normal", "nir", "rig_json", "instance", "semantic",
                                                             "roughness", "metallic"])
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
        # on the fly (no baked column loaded): the same camera, on the row's stored G-buffer
        raw = RawInput("tof_any")(s, eval_rng(0, s.key, "tof_any"))
        assert raw.shape == s.depth.shape and np.isfinite(raw).all() and (raw >= 0).all()
    assert len(set(drawn)) == len(ds) and len(set(fixed)) == 1
    assert fixed[0] == json.dumps(sensors.get("tof_ds77c").to_dict(), sort_keys=True)
    rows = list(schema.iter_dataset_rows(out))
    assert {r["sample_id"] for r in rows} == {ds[g].key for g in range(len(ds))}
