"""Image-space patterns: range, random, holes, SfM, noise/outliers (no geometry needed)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from shard_fixtures import shard_frame

import sensors
from sensors import holes as H


@pytest.fixture(scope="module")
def frame():
    return shard_frame()


def test_range_percentile_keeps_exactly_the_band(frame):
    raw = sensors.get("range_20_80")(frame, np.random.default_rng(0))
    v = frame.depth[frame.depth > 0]
    lo, hi = np.percentile(v, [20, 80])
    keep = (frame.depth > 0) & (frame.depth >= lo) & (frame.depth <= hi)
    np.testing.assert_array_equal(raw.depth > 0, keep)
    np.testing.assert_array_equal(raw.depth[keep], frame.depth[keep])
    assert abs(keep.sum() / (frame.depth > 0).sum() - 0.6) < 0.01
    np.testing.assert_allclose(raw.extras["band"], [lo, hi], rtol=1e-6)


def test_range_metric_band(frame):
    raw = sensors.make("range", mode="metric", low=2.0, high=3.5)(frame, np.random.default_rng(0))
    keep = (frame.depth >= 2.0) & (frame.depth <= 3.5)
    np.testing.assert_array_equal(raw.depth > 0, keep)


@pytest.mark.parametrize("kw,problem", [
    ({"low": 80.0, "high": 20.0}, "out of order"),
    ({"low": -5.0}, "'low' must be >= 0"),
    ({"high": 120.0}, "<= 100"),
    ({"mode": "log"}, "'mode'"),
])
def test_range_bad_parameters(kw, problem):
    with pytest.raises(sensors.SensorConfigError, match=problem):
        sensors.get("range_20_80", **kw)


def test_random_exact_count_on_valid_pixels(frame):
    raw = sensors.get("random_500")(frame, np.random.default_rng(0))
    m = raw.depth > 0
    assert m.sum() == 500
    assert (frame.depth[m] > 0).all()
    np.testing.assert_array_equal(raw.depth[m], frame.depth[m])
    np.testing.assert_array_equal(raw.extras["mask"], m)


def test_random_range_fraction_and_density_matching(frame):
    counts = {int((sensors.make("random", n_points=100, n_max=2000)(frame, np.random.default_rng(k)).depth > 0).sum())
              for k in range(5)}
    assert len(counts) > 1 and all(100 <= c <= 2000 for c in counts)
    n_valid = int((frame.depth > 0).sum())
    frac = sensors.make("random", fraction=0.01)(frame, np.random.default_rng(0))
    assert (frac.depth > 0).sum() == round(0.01 * n_valid)
    md = sensors.make("random", n_points=1000, match_density=True)(frame, np.random.default_rng(0))
    assert (md.depth > 0).sum() == round(n_valid * 1000 / frame.depth.size)


def test_highlight_and_black_masks_follow_their_rules(frame):
    rgb = frame.rgb.astype(np.float64)
    e = 0.2989 * rgb[..., 0] + 0.5870 * rgb[..., 1] + 0.1140 * rgb[..., 2]
    hl = H.highlight_mask(frame.rgb, 210)
    np.testing.assert_array_equal(hl, (e > 210) & (rgb[..., 1] > 0) & (rgb[..., 2] > 0))
    assert hl[10:20, 100:130].all() and hl.sum() == 300
    bl = H.black_mask(frame.rgb, 5)
    np.testing.assert_array_equal(bl, (frame.rgb <= 5).all(-1))
    assert bl[30:40, 100:110].all() and not bl[30:40, 120:125].any()


def test_spatter_is_blobby_with_the_requested_fraction():
    m = H.spatter_mask((240, 320), np.random.default_rng(0), granularity=8.0, fraction=0.05)
    assert abs(m.mean() - 0.05) < 0.002
    n, _ = cv2.connectedComponents(m.astype(np.uint8))
    assert n - 1 < m.sum() / 30  # blobs, not salt-and-pepper


def test_blocks_are_k_non_overlapping_rectangles():
    rng = np.random.default_rng(1)
    rects = H.block_rects((120, 160), rng, 4, 0.1, 0.25)
    assert len(rects) == 4
    for i, a in enumerate(rects):
        assert 12 <= a[2] - a[0] <= 30 and 16 <= a[3] - a[1] <= 40
        for b in rects[i + 1:]:
            assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1]
    m = H.blocks_mask((120, 160), np.random.default_rng(1), 4, 0.1, 0.25)
    assert m.sum() == sum((r[2] - r[0]) * (r[3] - r[1]) for r in rects)


def test_semantic_mask_removes_whole_objects(frame):
    only = sensors.get("holes", p_highlight=0, p_black=0, p_spatter=0, p_blocks=0, p_semantic=1.0)
    raw = only(frame, np.random.default_rng(0))
    removed = (frame.depth > 0) & (raw.depth == 0)
    ids = set(np.unique(frame.instance[removed]).tolist())
    assert len(ids) == 2 and 1 not in ids  # the floor (instance 1, > 25 % of the image) is never picked
    for i in ids:
        assert (raw.depth[frame.instance == i] == 0).all()
    fixed = sensors.get("holes", p_highlight=0, p_black=0, p_spatter=0, p_blocks=0, p_semantic=1.0,
                        semantic_by="class", semantic_classes=[13], semantic_random=0)(frame, np.random.default_rng(0))
    np.testing.assert_array_equal(fixed.depth == 0, (frame.semantic == 13) | (frame.depth == 0))


def test_hole_composition_is_the_union_and_keeps_the_rest(frame):
    s = sensors.get("holes")
    kinds_seen = set()
    for k in range(20):
        raw = s(frame, np.random.default_rng(k))
        kinds = raw.extras["kinds"]
        assert kinds.any()  # min_masks: at least one mask
        kinds_seen.update(np.flatnonzero(kinds).tolist())
        m = raw.extras["mask"]
        np.testing.assert_array_equal(raw.depth, np.where(m, 0, frame.depth))
        if kinds[0]:
            assert m[H.highlight_mask(frame.rgb)].all()
        if kinds[1]:
            assert m[H.black_mask(frame.rgb)].all()
    assert kinds_seen == set(range(5))
    hole = sensors.parse_pattern("hole(blocks)")(frame, np.random.default_rng(0))
    assert hole.extras["kinds"].tolist() == [False, False, False, True, False]


def test_sfm_points_sit_on_keypoints_with_valid_depth(frame):
    raw = sensors.get("sfm_orb", noise_rel=0.0)(frame, np.random.default_rng(0))
    m = raw.depth > 0
    assert 50 < m.sum() <= 500
    np.testing.assert_array_equal(raw.depth[m], frame.depth[m])
    gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
    kps = cv2.ORB_create(nfeatures=2000).detect(gray, None)
    kp_pix = {(int(round(k.pt[1])), int(round(k.pt[0]))) for k in kps}
    assert {tuple(p) for p in np.argwhere(m)} <= kp_pix
    assert not raw.extras["fallback"]
    for det in ("sift", "fast"):
        r = sensors.make("sfm", detector=det, n_points=150)(frame, np.random.default_rng(0))
        assert 20 < (r.depth > 0).sum() <= 150


def test_sfm_noise_and_textureless_fallback(frame):
    noisy = sensors.get("sfm_orb", noise_rel=0.05)(frame, np.random.default_rng(0))
    m = noisy.depth > 0
    rel = np.log(noisy.depth[m] / frame.depth[m])
    assert 0.03 < rel.std() < 0.07
    import dataclasses

    flat = dataclasses.replace(frame, rgb=np.full_like(frame.rgb, 128))
    fb = sensors.get("sfm_orb", fallback_points=300)(flat, np.random.default_rng(0))
    assert fb.extras["fallback"] and (fb.depth > 0).sum() == 300


def test_outliers_replace_the_given_fraction_within_p10_p90(frame):
    raw = sensors.make("noise", outlier_p=0.1)(frame, np.random.default_rng(0))
    o = raw.extras["outliers"]
    v = frame.depth > 0
    assert abs(o.sum() / v.sum() - 0.1) < 0.01
    lo, hi = np.percentile(frame.depth[v], [10, 90])
    assert (raw.depth[o] >= lo).all() and (raw.depth[o] <= hi).all()
    np.testing.assert_array_equal(raw.depth[v & ~o], frame.depth[v & ~o])
    np.testing.assert_array_equal(raw.depth[~v], 0)


def test_gaussian_noise_sigma(frame):
    raw = sensors.make("noise", sigma_m=0.01, sigma_rel=0.01)(frame, np.random.default_rng(0))
    v = frame.depth > 0
    r = (raw.depth[v] - frame.depth[v]) / (0.01 + 0.01 * frame.depth[v])
    assert abs(r.std() - 1) < 0.02
    assert (raw.depth[v] > 0).all()


def test_chaining_range_then_random_then_outliers(frame):
    pat = sensors.parse_pattern("range(20~80)|random(300)|outliers(0.1)")
    raw = pat(frame, np.random.default_rng(0))
    assert (raw.depth > 0).sum() == 300
    lo, hi = raw.extras["band"]
    inside = (raw.depth >= lo) & (raw.depth <= hi)
    assert inside[raw.depth > 0].mean() > 0.85  # outliers may leave the band


@pytest.mark.parametrize("name", ["range_20_80", "random_500", "random_omnidc", "holes", "sfm_orb", "sfm_void150",
                                  "outliers_omnidc"])
def test_image_space_presets_are_deterministic_and_need_no_geometry(frame, name):
    s = sensors.get(name)
    assert not s.is_source
    a, b = s(frame, np.random.default_rng(7)), s(frame, np.random.default_rng(7))
    np.testing.assert_array_equal(a.depth, b.depth)
    assert a.depth.dtype == np.float32 and a.depth.shape == frame.depth.shape
    assert np.isfinite(a.depth).all() and (a.depth >= 0).all()
