"""A schema-3 dataset under schema-4 code: validate passes it and says so, export reads it, the trainer
loads it, and --resume refuses to add schema-4 shards to it with the line that says what to do."""

from __future__ import annotations

import json

import numpy as np
import pytest
from shard_fixtures import MODELS, fixture_row

from datagen import cli, manifest, schema
from datagen.errors import DatagenError
from datagen.render_plan import RenderRequest, plan
from datagen.writer import ShardWriter, shard_name
from trainer.data.shards import ShardDataset


def _dataset(out, version: int, n: int = 4, k: int = 2) -> dict:
    """A complete dataset of fixture rows written by datagen's writer in the layout of `version`."""
    dataset = {"scene": "synthetic", "seed": 0, "n": n, "shard_size": k, "schema_version": version,
               "sensors": [{"name": s, "model": m} for s, m in MODELS.items()]}
    (out / "shards").mkdir(parents=True)
    manifest.start_run(out, dataset, n // k, manifest.run_record(["datagen", "render"], "local", 1))
    m = json.loads((out / "manifest.json").read_text())
    m["schema_version"] = version  # what a datagen of that version wrote
    (out / "manifest.json").write_text(json.dumps(m))
    for j in range(n // k):
        w = ShardWriter(out / "shards" / shard_name(j), MODELS, j * k, (j + 1) * k, version=version)
        for i in range(j * k, (j + 1) * k):
            w.add(fixture_row(i, 6, 8))
        manifest.record_shard(out, w.commit())
    return dataset


@pytest.mark.parametrize("version", [3, 4])
def test_validate_export_and_the_trainer_read_either_version(tmp_path, capsys, version):
    out = tmp_path / "ds"
    _dataset(out, version)
    assert cli.main(["validate", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"OK (2 shards, 4 samples, schema version {version}" in said
    assert ("this datagen writes schema 4" in said) == (version == 3)
    assert cli.main(["export", str(out), "--format", "png16", "--out", str(tmp_path / "png")]) == 0
    assert f"4 samples (schema version {version})" in capsys.readouterr().out
    s = ShardDataset(out, split="all")[3]
    assert np.array_equal(s.depth, schema.decode_map("depth", fixture_row(3, 6, 8)["depth"], 6, 8))


def test_validate_names_a_shard_whose_version_disagrees_with_the_manifest(tmp_path, capsys):
    out = tmp_path / "ds"
    _dataset(out, 3)
    w = ShardWriter(out / "shards" / shard_name(1), MODELS, 2, 4)  # a schema-4 shard in a schema-3 dataset
    for i in (2, 3):
        w.add(fixture_row(i, 6, 8))
    manifest.record_shard(out, w.commit())
    assert cli.main(["validate", str(out)]) == 1
    assert "part-00001.parquet: schema version 4, the manifest says 3" in capsys.readouterr().out


def test_resume_on_a_schema_3_dataset_says_to_render_into_a_new_out(tmp_path):
    out = tmp_path / "old"
    req = RenderRequest(scene="warehouse_black", n=2, out=str(out), config={"width": 32, "height": 24},
                        resume=True)
    p = plan(req)  # the identity this code would record
    old = dict(p.dataset, schema_version=3)
    out.mkdir()
    manifest.start_run(out, old, p.total_shards, manifest.run_record(["datagen"], "local", 1))
    with pytest.raises(DatagenError, match=r"holds a schema-3 dataset; this datagen writes schema 4 .*re-render "
                                           r"the dataset into a new --out"):
        plan(req)
