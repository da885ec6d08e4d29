"""Sensors in the training loop: weighted mixtures of baked columns and grammar patterns, and
geometry-aware models (ToF, Mixed) run on the fly on shard samples from their stored normals and NIR."""

from __future__ import annotations

import numpy as np
import pytest
from shard_fixtures import synthetic_frame, write_shards

from trainer.data.build import open_source
from trainer.data.errors import DataError
from trainer.data.raw_input import RawInput, eval_rng
from trainer.data.sample import Sample
from trainer.data.shards import ShardDataset
from trainer.run.config import TrainConfig, config_from_dict

MIX = "0.5*column(raw_tof_ds77c) + 0.25*random(100~2000) + 0.25*hole"


def sample(seed: int = 0, h: int = 60, w: int = 80, key: str | None = None) -> Sample:
    fr = synthetic_frame(h, w, np.random.default_rng(seed))
    baked = np.where(fr["nir"] > 0.1, fr["depth"], 0).astype(np.float32)
    baked[0, 5] = 0.0  # mark the column: never equal to what the grammar terms return
    return Sample(key or f"s/{seed}", fr["rgb"], fr["depth"], fr["K"], fr["instance"], fr["semantic"],
                  {"raw_tof_ds77c": baked}, "test", normal=fr["normal"], nir=fr["nir"], rig={})


def test_mixture_draws_each_component_at_its_weight_and_is_deterministic():
    ri = RawInput(MIX)
    assert ri.columns({"raw_tof_ds77c"}) == ["raw_tof_ds77c"]
    s = sample(0)
    counts = np.zeros(3, int)
    for i in range(1000):
        key = f"warehouse_black/0/{i}"
        k, raw = ri.draw(s, eval_rng(7, key, MIX))
        counts[k] += 1
        if k == 0:
            np.testing.assert_array_equal(raw, s.raw["raw_tof_ds77c"])
        elif k == 1:
            assert 100 <= np.count_nonzero(raw) <= 2000
    # binomial sd at n=1000: 15.8 (p=.5), 13.7 (p=.25); 4 sd bounds
    assert abs(counts[0] - 500) < 64 and abs(counts[1] - 250) < 55 and abs(counts[2] - 250) < 55, counts
    for i in (3, 17, 256):  # same (seed, sample id) -> same component and the same bytes
        key = f"warehouse_black/0/{i}"
        a, b = ri.draw(s, eval_rng(7, key, MIX)), ri.draw(s, eval_rng(7, key, MIX))
        assert a[0] == b[0] and np.array_equal(a[1], b[1])


def test_pure_grammar_spec_keeps_its_own_draw():
    """A spec with no column keeps the grammar's Pattern (same random stream as before mixtures)."""
    import sensors

    s = sample(1)
    spec = "0.5*random(100~2000)+0.5*hole"
    pat = sensors.parse_pattern(spec)
    from trainer.data.raw_input import sample_frame

    for i in range(5):
        a = RawInput(spec)(s, np.random.default_rng(i))
        b = pat(sample_frame(s, ("instance",)), np.random.default_rng(i)).depth
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("spec, msg", [
    ("-0.5*hole + 1.5*random(500)", "weights must be positive"),
    ("0*hole + 1*random(500)", "weights must be positive"),
    ("0.5*column(raw_tof_ds77c) + 0.5*", "empty component"),
])
def test_mixture_weights_must_be_positive(spec, msg):
    with pytest.raises(DataError, match=msg):
        RawInput(spec)


def test_a_column_the_shard_lacks_is_one_error(tmp_path):
    write_shards(tmp_path, n=4, h=24, w=32)
    with pytest.raises(DataError, match="missing shard column.*raw_tof_kinect_nfov"):
        open_source(cfg_source(tmp_path), "train", 0.0, [RawInput("0.5*column(raw_tof_kinect_nfov)+0.5*hole")])


def cfg_source(path) -> object:
    cfg: TrainConfig = config_from_dict({"data": {"sources": [{"path": str(path / "shards")}], "crop": [14, 28]}})
    return cfg.data.sources[0]


@pytest.mark.parametrize("name", ["tof_ds77c", "mixed_ds77c"])
def test_tof_on_the_fly_reads_the_stored_normals_and_nir(tmp_path, name):
    write_shards(tmp_path, n=8, h=60, w=80, sensors=("lidar_hdl64",))  # no baked ToF: the model runs
    ri = RawInput(name)
    ds = open_source(cfg_source(tmp_path), "all", 0.0, [ri])
    assert {"normal", "nir"} <= set(ds.columns)
    n_bright = n_bright_got = n_black = n_black_got = 0
    for g in range(len(ds)):
        s = ds[g]
        raw = ri(s, eval_rng(0, s.key, name))
        valid = s.depth > 0
        got = raw > 0
        bright = valid & (s.nir > 0.1) & (s.depth < 3.0)  # rho 0.5 within 3 m: A > 0.05 at normal incidence
        black = valid & (s.nir < 0.05) & (s.depth > 1.5)  # rho 0.03 beyond 1.5 m: A < 0.014, below 0.02
        n_bright, n_bright_got = n_bright + bright.sum(), n_bright_got + (got & bright).sum()
        n_black, n_black_got = n_black + black.sum(), n_black_got + (got & black).sum()
        # sigma = 2 mm (0.3 / A) sqrt(1 + A / 0.1), the presets' shot-noise law (docs/tof.md): ~1.3 cm at 2.5 m at
        # rho 0.5 off axis, so the median error stays under 2 cm
        ok = got & valid & (s.depth < 2.5)
        if ok.any():
            assert np.median(np.abs(raw[ok] - s.depth[ok])) < 0.02
    density = 0.2 if name.startswith("mixed") else 0.95  # Mixed: a 0.447x grid keeps ~20 % of pixels
    assert n_bright > 500 and n_bright_got / n_bright > 0.8 * density
    assert n_black > 100 and n_black_got / n_black < 0.05


def test_geometry_aware_model_without_normals_is_one_error(tmp_path):
    """Schema-1 shards (no normal / nir columns), and a sample whose normals are missing."""
    write_shards(tmp_path, n=3, h=24, w=32, sensors=("lidar_hdl64",), drop_columns=("normal", "rig_json"))
    with pytest.raises(DataError, match=r"needs the shard column\(s\) normal"):
        open_source(cfg_source(tmp_path), "train", 0.0, [RawInput("tof_ds77c")])
    # the paper recipe needs no geometry: the old shards still train
    ds = open_source(cfg_source(tmp_path), "all", 0.0, [RawInput("paper")])
    assert RawInput("paper")(ds[0], np.random.default_rng(0)).any()
    s = sample(2)
    s.normal, s.raw = None, {}  # no baked column to fall back on
    with pytest.raises(DataError, match="has no column normal"):
        RawInput("tof_ds77c")(s, np.random.default_rng(0))
    s.normal = np.zeros((s.height, s.width, 3), np.float32)  # what `trainer import` stores for captures
    with pytest.raises(DataError, match="all-zero normals"):
        RawInput("tof_ds77c")(s, np.random.default_rng(0))


def test_shards_store_normals_and_aux_columns(tmp_path):
    from datagen import schema

    write_shards(tmp_path, n=2, h=24, w=32)
    import pyarrow.parquet as pq

    f = sorted((tmp_path / "shards").glob("*.parquet"))[0]
    row = schema.decode_row(pq.read_table(f).to_pylist()[0])
    assert row["normal"].shape == (24, 32, 3)
    np.testing.assert_allclose(np.linalg.norm(row["normal"][row["depth"] > 0], axis=-1), 1.0, atol=1e-6)
    assert row["aux"]["amp_tof_ds77c"].shape == (24, 32)
    assert row["aux"]["reasons_tof_ds77c"].dtype == np.uint16
    pts = row["aux"]["points_lidar_hdl64"]
    assert pts.shape[1] == 5 and len(pts) == np.count_nonzero(row["raw"]["lidar_hdl64"])
    assert row["aux"]["pose_lidar_hdl64"].shape == (4, 4)
    ds = ShardDataset(tmp_path / "shards", split="all", labels=("normal", "nir", "rig_json"))
    s = ds[0]
    assert s.normal.shape == (24, 32, 3) and s.nir.shape == (24, 32) and s.rig == {}
