"""A dataset made before the ToF gained its phase, ambient light and shot-noise law (its manifest records the
sensors as they were) resumes with what it recorded: the same identity, sensors_json and rows."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import yaml
from shard_fixtures import same_row

from datagen import schema

REPO = Path(__file__).resolve().parents[2]
LEGACY = json.loads((REPO / "tests" / "sensors" / "data" / "tof_legacy.json").read_text())["sensors"]
ARGS = ["--scene", "warehouse_black", "--n", "2", "--shard-size", "1", "--workers", "1", "--spp", "1",
        "--no-denoise", "--seed", "3", "--sensors", "tof_ds77c"]


def _datagen(args, presets: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("ANY2FULL_SENSOR_CONFIGS", None)
    if presets is not None:
        env["ANY2FULL_SENSOR_CONFIGS"] = str(presets)
    return subprocess.run([sys.executable, "-m", "datagen.cli", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)


def test_a_pre_phase_dataset_resumes_with_its_recorded_sensors(tmp_path):
    old = tmp_path / "presets"
    old.mkdir()
    rec = LEGACY["tof_ds77c"]["sensor"]
    (old / "tof_ds77c.yaml").write_text(yaml.safe_dump({"model": rec["model"], "params": rec["params"]}))
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text("width: 32\nheight: 24\n")
    out = tmp_path / "ds"
    r = _datagen(["render", *ARGS, "--out", str(out), "--config", str(cfg)], presets=old)
    assert r.returncode == 0, r.stderr
    ident = json.loads((out / "manifest.json").read_text())["dataset"]
    assert ident["sensors"] == [{"name": "tof_ds77c", **rec}]  # no added field in the identity
    ref = list(schema.iter_dataset_rows(out))
    # today's tof_ds77c differs (phase, noise law, ambient): a fresh dataset would be another one
    m = json.loads((out / "manifest.json").read_text())
    m["shards"].pop("part-00001.parquet")
    (out / "manifest.json").write_text(json.dumps(m))
    (out / "shards" / "part-00001.parquet").unlink()
    r = _datagen(["render", *ARGS, "--out", str(out), "--config", str(cfg), "--resume"])
    assert r.returncode == 0, r.stderr
    assert "recorded" in r.stderr
    assert json.loads((out / "manifest.json").read_text())["dataset"] == ident
    got = list(schema.iter_dataset_rows(out))
    assert len(got) == 2 and same_row(got[1], ref[1])
    assert got[1]["sensors_json"] == ref[1]["sensors_json"]
    # without --resume into a new folder, today's presets make a dataset of their own
    r = _datagen(["render", *ARGS, "--out", str(tmp_path / "new"), "--config", str(cfg)])
    assert r.returncode == 0, r.stderr
    new = json.loads((tmp_path / "new" / "manifest.json").read_text())["dataset"]
    assert new["sensors"] != ident["sensors"] and "modulation_mhz" in new["sensors"][0]["params"]
