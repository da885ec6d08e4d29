"""trainer.data: shard and Hypersim sources, deterministic order, mixing, augmentation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from shard_fixtures import synthetic_frame, write_hypersim, write_shards

from trainer.data.augment import color_jitter, random_geometry, resize_sparse
from trainer.data.errors import DataError
from trainer.data.hypersim import HypersimDataset, intrinsics, planar_factor, tonemap
from trainer.data.mixing import SourceMix
from trainer.data.order import StreamOrder, epoch_order
from trainer.data.sample import Sample
from trainer.data.shards import ShardDataset
from trainer.run.config import AugmentConfig


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return write_shards(tmp_path_factory.mktemp("sh"), n=20, per_shard=7, row_group=3)


def test_shards_decode_exactly(shards):
    ds = ShardDataset(shards, split="all", raw_columns=["raw_tof_ds77c"])
    assert len(ds) == 20
    keys = [ds[g].key for g in range(len(ds))]
    assert keys == [f"synthetic/0/{i}" for i in range(20)]
    s = ds[5]
    ref = synthetic_frame(48, 64, np.random.default_rng([0, 5]))
    np.testing.assert_array_equal(s.rgb, ref["rgb"])
    np.testing.assert_array_equal(s.depth, ref["depth"])
    np.testing.assert_array_equal(s.K, ref["K"])
    assert s.raw["raw_tof_ds77c"].dtype == np.float32 and s.raw["raw_tof_ds77c"].shape == (48, 64)
    assert "nir" not in ds.columns and "scene_json" not in ds.columns  # column projection


def test_validation_split_is_disjoint_and_stable(shards):
    tr = ShardDataset(shards, split="train", val_fraction=0.3)
    va = ShardDataset(shards, split="val", val_fraction=0.3)
    ktr = {tr[g].key for g in range(len(tr))}
    kva = {va[g].key for g in range(len(va))}
    assert ktr.isdisjoint(kva) and len(ktr | kva) == 20 and 0 < len(kva) < 20
    va2 = ShardDataset(shards, split="val", val_fraction=0.3)
    assert [va2[g].key for g in range(len(va2))] == [va[g].key for g in range(len(va))]


def test_missing_column_is_one_clear_error(tmp_path):
    d = write_shards(tmp_path, n=4, drop_columns=["depth"])
    with pytest.raises(DataError, match=r"part-00000\.parquet: missing shard column\(s\) depth"):
        ShardDataset(d)
    d2 = write_shards(tmp_path / "b", n=4)
    with pytest.raises(DataError, match="raw_lidar_hdl16"):
        ShardDataset(d2, raw_columns=["raw_lidar_hdl16"])


def test_nan_depth_rejected(tmp_path):
    import pyarrow.parquet as pq

    d = write_shards(tmp_path, n=2, per_shard=2)
    f = d / "part-00000.parquet"
    t = pq.read_table(f)
    bad = np.full((48, 64), np.nan, np.float32).tobytes()
    import pyarrow as pa

    col = pa.array([bad, bad], pa.binary())
    t = t.set_column(t.schema.get_field_index("depth"), "depth", col)
    pq.write_table(t, f)
    with pytest.raises(DataError, match="NaN"):
        ShardDataset(d, split="all")[0]


def test_epoch_order_is_a_permutation_and_pure():
    sizes = [3, 0, 5, 2, 4]
    a = epoch_order(sizes, seed=1, epoch=0, buffer=4)
    assert sorted(a.tolist()) == list(range(14))
    np.testing.assert_array_equal(a, epoch_order(sizes, seed=1, epoch=0, buffer=4))
    assert not np.array_equal(a, epoch_order(sizes, seed=1, epoch=1, buffer=4))
    # a buffer of one unit keeps each row group contiguous (streaming locality)
    b = epoch_order([3, 3, 3], seed=0, epoch=0, buffer=1)
    assert all(len({int(x) // 3 for x in b[i:i + 3]}) == 1 for i in range(0, 9, 3))


def test_ranks_get_disjoint_equal_slices():
    sizes = [3, 4, 2, 5]
    parts = [StreamOrder(sizes, 0, 4, rank=r, world=3) for r in range(3)]
    seen = [set(p.epoch_slice(2).tolist()) for p in parts]
    assert all(len(s) == 14 // 3 for s in seen)
    assert not (seen[0] & seen[1]) and not (seen[1] & seen[2]) and not (seen[0] & seen[2])
    p = parts[1]
    assert p.locate(len(p) * 2 + 1) == (2, int(p.epoch_slice(2)[1]))


def test_mixing_matches_weights_and_counts():
    m = SourceMix([3.0, 1.0], seed=4, chunk=64)
    got = [m.locate(k) for k in range(1000)]
    counts = [0, 0]
    for s, j in got:
        assert j == counts[s]
        counts[s] += 1
    assert 0.7 < counts[0] / 1000 < 0.8
    m2 = SourceMix([3.0, 1.0], seed=4, chunk=64)
    assert m2.locate(999) == got[999]  # random access without replay


def test_hypersim_planar_depth_tonemap_and_split(tmp_path):
    root = write_hypersim(tmp_path / "hs", frames=2)
    tr = HypersimDataset(root, split="train")
    va = HypersimDataset(root, split="val")
    assert len(tr) == 2 and len(va) == 2
    assert {tr[i].key for i in range(2)}.isdisjoint({va[i].key for i in range(2)})
    s = tr[1]
    ref = synthetic_frame(48, 64, np.random.default_rng([1, 0, 1]))
    valid = ref["depth"] > 0
    np.testing.assert_array_equal(s.depth > 0, valid)
    # float16 storage of the distance: ~1e-3 relative
    np.testing.assert_allclose(s.depth[valid], ref["depth"][valid], rtol=2e-3)
    f = 32 / math.tan(math.pi / 6)
    np.testing.assert_allclose(s.K, [[f, 0, 32], [0, f, 24], [0, 0, 1]], atol=1e-6)
    assert s.rgb.dtype == np.uint8 and s.semantic is not None and s.semantic.min() >= 0


def test_hypersim_camera_metadata_matches_default(tmp_path):
    a = HypersimDataset(write_hypersim(tmp_path / "a", frames=1), split="all")
    b = HypersimDataset(write_hypersim(tmp_path / "b", frames=1, camera_csv=True), split="all")
    assert b.cameras
    np.testing.assert_allclose(b[0].depth, a[0].depth, rtol=1e-5)
    np.testing.assert_allclose(b[0].K, a[0].K, rtol=1e-6, atol=1e-6)


def test_hypersim_factor_is_cosine_of_ray_angle():
    fac = planar_factor(None, 1024, 768)
    f = 512 / math.tan(math.pi / 6)
    assert abs(f - 886.81) < 0.01
    # corner pixel centre (0, 0): x = -511.5, y = 383.5
    assert fac[0, 0] == pytest.approx(f / math.sqrt(511.5**2 + 383.5**2 + f**2), rel=1e-6)
    K = intrinsics(np.diag([0.5774, 0.4330, -1.0]), 1024, 768)
    assert K[0, 0] == pytest.approx(512 / 0.5774, rel=1e-6) and K[1, 2] == pytest.approx(384, abs=1e-6)


def test_tonemap_follows_hypersim():
    rng = np.random.default_rng(0)
    c = rng.uniform(0, 5, (8, 8, 3)).astype(np.float32)
    out = tonemap(c)
    b = 0.3 * c[..., 0] + 0.59 * c[..., 1] + 0.11 * c[..., 2]
    scale = 0.8**2.2 / np.percentile(b, 90)
    ref = np.clip((scale * c) ** (1 / 2.2), 0, 1)
    np.testing.assert_allclose(out / 255.0, ref, atol=1 / 255)
    assert tonemap(np.zeros((4, 4, 3))).max() == 0


def test_hypersim_without_depth_files_is_an_error(tmp_path):
    root = write_hypersim(tmp_path / "hs", frames=1, skip_depth=True)
    with pytest.raises(DataError, match=r"depth_meters\.hdf5: depth file missing"):
        HypersimDataset(root)
    with pytest.raises(DataError, match="not found"):
        HypersimDataset(tmp_path / "nope")


def test_geometry_augmentation_keeps_projection():
    fr = synthetic_frame(48, 64, np.random.default_rng(3))
    raw = np.zeros((48, 64), np.float32)
    raw[10, 20] = 2.5
    s = Sample("k", fr["rgb"], fr["depth"], fr["K"], fr["instance"], fr["semantic"], {"raw_x": raw})
    aug = AugmentConfig(hflip=True, scale_min=1.2, scale_max=1.6)
    for seed in range(6):
        out = random_geometry(s, (56, 70), aug, np.random.default_rng(seed))
        assert out.rgb.shape == (56, 70, 3) and out.depth.shape == (56, 70)
        assert np.count_nonzero(out.raw["raw_x"]) <= 1
        # the point (20.5, 10.5) in pixels: its ray x/z, y/z must survive the transform via K
        r, c = np.nonzero(out.raw["raw_x"])
        if r.size:
            ray0 = np.linalg.solve(s.K, [20.5, 10.5, 1.0])
            ray1 = np.linalg.solve(out.K, [c[0] + 0.5, r[0] + 0.5, 1.0])
            sx = abs(ray1[0]) if out.K[0, 2] != 0 else 0
            assert abs(sx - abs(ray0[0])) < 0.03 and abs(ray1[1] - ray0[1]) < 0.03


def test_resize_sparse_keeps_points_and_nearest_wins():
    raw = np.zeros((10, 10), np.float32)
    raw[2, 3], raw[7, 7] = 1.5, 4.0
    up = resize_sparse(raw, 20, 20)
    assert np.count_nonzero(up) == 2 and sorted(up[up > 0].tolist()) == [1.5, 4.0]
    raw[2, 2] = 3.0  # lands on the same pixel as (2, 3) when halving
    down = resize_sparse(raw, 5, 5)
    assert down[1, 1] == 1.5


def test_color_jitter_is_seeded_and_bounded():
    rgb = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    a = color_jitter(rgb, 0.4, 0.05, np.random.default_rng(1))
    b = color_jitter(rgb, 0.4, 0.05, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and not np.array_equal(a, rgb)
    np.testing.assert_array_equal(color_jitter(rgb, 0.0, 0.0, np.random.default_rng(1)), rgb)


def test_dataloader_workers_do_not_change_the_stream(shards):
    """Batch b is the same whether 0 or 2 workers make it (batch-level round robin)."""
    from trainer.data.batches import SourceStream, TrainStream, worker_init

    class Dense:  # raw input without the sensors package: the baked ToF column
        column = "raw_tof_ds77c"

        def __call__(self, sample, rng):
            return sample.raw[self.column]

    def stream():
        ds = ShardDataset(shards, split="train", val_fraction=0.2, raw_columns=["raw_tof_ds77c"])
        src = SourceStream(ds, ds.stream_order(7, 4), Dense(), "s")
        return TrainStream([src], [1.0], (42, 56), AugmentConfig(), micro_batch=3, seed=7, start_batch=2)

    def take(nw, n=4):
        dl = torch.utils.data.DataLoader(stream(), batch_size=None, num_workers=nw, worker_init_fn=worker_init)
        it = iter(dl)
        return [next(it) for _ in range(n)]

    a, b = take(0), take(2)
    for x, y in zip(a, b):
        assert x["key"] == y["key"]
        assert torch.equal(x["rgb"], y["rgb"]) and torch.equal(x["raw"], y["raw"])
    assert a[0]["rgb"].shape == (3, 42, 56, 3) and a[0]["depth"].shape == (3, 1, 42, 56)
