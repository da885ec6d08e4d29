"""The ToF amplitude's storage codec (schema version 4: 11 significant bits) against the one thing that
reads the amplitude, `sensors.tof_filters.refilter` (calibrate-tof): a shard's decoded amplitude
refilters to the same reason bits as the exact one, up to the bounded difference of docs/shard_codecs.md
(pixels whose amplitude lies within 2^-11 of a threshold: at most 0.05 % of a frame change)."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
from analytic_raycaster import make_frame, warehouse_scene

import sensors
from datagen import schema
from datagen.sample import SampleSpec, build_row
from datagen.writer import ShardWriter
from sensors.tof_filters import refilter

BOUND = 0.0005  # share of a frame's pixels


class _Scene:
    def to_json(self) -> str:
        return "{}"


def test_round_significand_bounds_and_keeps_zeros():
    a = np.array([0.0, 1.0, 1.0 + 2.0**-12, 1.0 + 3 * 2.0**-12, 3.14159, 1e-30, 6e-8, 7e4], np.float32)
    r = schema.round_significand(a, 11)
    assert r[0] == 0 and r[1] == 1 and r[2] == 1.0  # half to even
    assert r[3] == np.float32(1.0 + 2.0**-10)
    assert np.all(np.abs(r - a) <= np.abs(a) * 2.0**-11) and r.dtype == np.float32
    assert np.array_equal(schema.round_significand(r, 11), r)  # idempotent
    assert np.all(r[5:] > 0)  # no float16 underflow or overflow


def test_decoded_amplitude_refilters_to_the_same_reason_bits_within_the_bound(tmp_path):
    objs, K, T = warehouse_scene(320, 240)
    frame = make_frame(objs, K, 320, 240, T)
    tof = sensors.get("tof_ds77c")
    raw = tof(frame, np.random.default_rng(0))
    spec = SampleSpec("synthetic", 0, sensors=("tof_ds77c",))
    row = build_row(spec, 0, _Scene(), frame, {"tof_ds77c": raw}, "{}", {"tof_ds77c": "tof"})
    w = ShardWriter(tmp_path / "part-00000.parquet", {"tof_ds77c": "tof"}, 0, 1)
    w.add(row)
    w.commit()
    back = schema.decode_row(schema.table_rows(pq.read_table(tmp_path / "part-00000.parquet"))[0])
    exact, stored = raw.extras["amplitude"], back["aux"]["amp_tof_ds77c"]
    assert not np.array_equal(exact, stored) and np.array_equal(exact > 0, stored > 0)  # lossy, zeros kept
    assert np.all(np.abs(stored - exact) <= exact * 2.0**-schema.AMP_BITS)
    assert np.array_equal(back["depth"], frame.depth)  # the depth itself is exact
    a = refilter(back["depth"], exact, tof.params, frame.K)
    b = refilter(back["depth"], stored, tof.params, frame.K)
    flips = ((a.depth > 0) != (b.depth > 0)).mean()
    bits = (a.extras["invalid_reasons"] != b.extras["invalid_reasons"]).mean()
    assert flips <= BOUND and bits <= BOUND, (flips, bits)
    # where the valid/missing decision stays, the refiltered depth is the same
    same = (a.depth > 0) == (b.depth > 0)
    assert np.array_equal(a.depth[same], b.depth[same])
