"""The dataset card DIR/README.md: rewritten with the manifest, loadable by `datasets.load_dataset(DIR)`,
and told apart from a user's own README by its `datagen` key, never by its name."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from shard_fixtures import MODELS, fixture_row

from datagen import card, manifest, schema
from datagen.errors import DatagenError
from datagen.out_dir import foreign_content
from datagen.render_plan import RenderRequest, plan
from datagen.writer import ShardWriter, shard_name


def _front(path) -> dict:
    text = path.read_text()
    return yaml.safe_load(text[4:text.index("\n---", 4)])


def _dataset(out, n=4, k=2):
    dataset = {"scene": "synthetic", "seed": 7, "n": n, "shard_size": k, "schema_version": schema.SCHEMA_VERSION,
               "sensors": [{"name": s, "model": m, "params": {"p": 1}} for s, m in MODELS.items()]}
    (out / "shards").mkdir(parents=True)
    manifest.start_run(out, dataset, n // k, manifest.run_record(["datagen", "render", "--seed", "7"], "local", 2))
    return dataset


def _shard(out, j, k=2):
    w = ShardWriter(out / "shards" / shard_name(j), MODELS, j * k, (j + 1) * k)
    for i in range(j * k, (j + 1) * k):
        w.add(fixture_row(i, 6, 8, seed=7))
    manifest.record_shard(out, w.commit())


def test_the_card_follows_every_manifest_rewrite(tmp_path):
    out = tmp_path / "ds"
    _dataset(out)
    readme = out / card.CARD_NAME
    fm = _front(readme)
    assert fm["datagen"]["samples_written"] == 0 and not fm["datagen"]["complete"]
    _shard(out, 0)
    assert _front(readme)["datagen"]["samples_written"] == 2
    _shard(out, 1)
    fm = _front(readme)
    assert fm["datagen"] == {"format": "any2full-datagen", "schema_version": schema.SCHEMA_VERSION,
                             "scene": "synthetic", "seed": 7, "samples_planned": 4, "samples_written": 4,
                             "complete": True}
    assert fm["configs"][0]["data_files"] == [{"split": "train", "path": "shards/part-*.parquet"}]
    assert "license" in fm
    text = readme.read_text()
    assert "`datagen render --seed 7`" in text and "pyarrow " in text  # the command and its versions
    assert "sensor `tof_ds77c` (model `tof`)" in text and '"p": 1' in text
    assert "planar z along the optical axis in metres" in text and "0 means" in text and "OpenCV" in text
    assert "| `amp_tof_ds77c` |" in text and "| `depth` | exact planar depth" in text
    assert "rounding error <= 2^-11" in text and "relative step 2^-11" not in text  # 11 bits: steps up to 2^-10
    assert not list(out.glob("README.md.tmp-*"))


def test_card_features_are_datasets_own_yaml(tmp_path):
    datasets = pytest.importorskip("datasets")
    feats = schema.hf_features(MODELS)
    mine = [{"name": c, **card.yaml_feature(f)} for c, f in feats.items()]
    assert mine == datasets.Features.from_dict(feats)._to_yaml_list()


def test_load_dataset_on_the_folder_uses_the_card(tmp_path):
    datasets = pytest.importorskip("datasets")
    out = tmp_path / "ds"
    _dataset(out)
    _shard(out, 0)
    _shard(out, 1)
    ds = datasets.load_dataset(str(out), split="train", cache_dir=str(tmp_path / "hf"))
    assert len(ds) == 4 and ds.features == datasets.Features.from_dict(schema.hf_features(MODELS))
    r = ds.with_format("numpy")[3]
    want = schema.decode_map("depth", fixture_row(3, 6, 8, seed=7)["depth"], 6, 8)
    assert r["depth"].shape == (6, 8) and np.array_equal(r["depth"], want)


def _code_block(text: str, section: str) -> str:
    body = text[text.index(f"## {section}"):]
    return body[body.index("```python\n") + len("```python\n"):body.index("\n```", body.index("```python"))]


def test_the_cards_loading_example_streams_the_maps_it_names_and_runs_as_printed(tmp_path, monkeypatch):
    """Issue 33: `load_dataset(DIR)` alone copied every row into the uncompressed cache (~14 MB a 640x480
    row) and filled a disk. The card streams first, names its maps, and says what the cache would cost."""
    datasets = pytest.importorskip("datasets")
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "hf_default"))  # the example's own cache, if any
    out = tmp_path / "ds"
    h, w = 96, 128
    dataset = {"scene": "synthetic", "seed": 7, "n": 4, "shard_size": 2, "schema_version": schema.SCHEMA_VERSION,
               "scene_defaults": {"width": w, "height": h},
               "sensors": [{"name": s, "model": m, "params": {"p": 1}} for s, m in MODELS.items()]}
    (out / "shards").mkdir(parents=True)
    manifest.start_run(out, dataset, 2, manifest.run_record(["datagen", "render"], "local", 1))
    for j in range(2):
        wr = ShardWriter(out / "shards" / shard_name(j), MODELS, 2 * j, 2 * j + 2)
        for i in range(2 * j, 2 * j + 2):
            wr.add(fixture_row(i, h, w, seed=7))
        manifest.record_shard(out, wr.commit())
    text = (out / card.CARD_NAME).read_text()
    code = _code_block(text, "Loading")
    assert code.index("streaming=True") < code.index("select_columns")  # streaming first, then the maps
    assert card.EXAMPLE_PATH in code
    ns: dict = {}
    exec(code.replace(card.EXAMPLE_PATH, str(out)), ns)  # the example exactly as the card prints it
    cols = card.example_columns(MODELS)
    assert cols == ["rgb", "depth", "raw_tof_ds77c"] and sorted(ns["row"]) == sorted(cols)
    want = schema.decode_map("depth", fixture_row(0, h, w, seed=7)["depth"], h, w)
    assert ns["row"]["depth"].dtype == np.float32 and np.array_equal(ns["row"]["depth"], want)
    assert ns["row"]["rgb"].shape == (h, w, 3)
    assert not (tmp_path / "hf_default").exists() or not list((tmp_path / "hf_default").rglob("*.arrow"))

    # what the card says the cache costs, against the cache itself: every column, then only the named ones
    bpp = card.cache_bytes_per_pixel(MODELS)
    stated = float(text.split(f"{bpp} bytes a pixel of maps, about ")[1].split(" MB")[0]) * 1e6
    assert stated == pytest.approx(bpp * h * w, rel=0.01)
    full = datasets.load_dataset(str(out), split="train", cache_dir=str(tmp_path / "full"))
    cached = sum(p.stat().st_size for p in (tmp_path / "full").rglob("*.arrow")) / len(full)
    # the maps are the cache; RGB (QOI), JSON and offsets add the rest: ~2 % on a render, more on the
    # fixture, whose RGB is noise
    assert stated <= cached <= 1.15 * stated
    assert f'columns={json.dumps(cols)}' in text
    some = datasets.load_dataset(str(out), split="train", cache_dir=str(tmp_path / "some"), columns=cols)
    assert some.column_names == cols
    assert sum(p.stat().st_size for p in (tmp_path / "some").rglob("*.arrow")) / len(some) < cached / 3


def test_a_users_readme_is_foreign_and_the_card_is_not(tmp_path):
    out = tmp_path / "ds"
    _dataset(out)
    assert not foreign_content(out)
    (out / "manifest.json").unlink()  # e.g. a Slurm task's folder before any manifest: only the card is left
    assert not foreign_content(out)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "README.md").write_text("# my notes\n")
    assert foreign_content(mine)
    (mine / "README.md").write_text("---\ndatagen: yes\n---\nnot one of ours\n")  # a key alone is not enough
    assert foreign_content(mine)
    with pytest.raises(DatagenError, match="holds files that are not a datagen dataset"):
        plan(RenderRequest(scene="warehouse_black", n=2, out=str(mine), config={"width": 32, "height": 24}))
