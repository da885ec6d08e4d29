"""The keep rule's model-agreement test (`trainer.model.keep_rule`, docs/completion.md "The keep rule"): the
eroded ring a black package leaves in a ToF frame (edge pixels that read the bright floor behind it) is
dropped and filled from the model, returns the model agrees with stay bit for bit, "far" keeps a return that
reads nearer than the model, and a sparse input loses nothing."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.model.completion import complete_depth
from trainer.model.keep_rule import DEFAULT_RULE, KeepRule, disagrees_with_model, keep_mask

H, W = 60, 80
TOP, FLOOR = 1.7, 2.0
Y0, Y1, X0, X1 = 15, 45, 20, 60  # the package's top face


def black_package_scene():
    """Planar depth of a floor with a box top on it, the camera's raw ToF frame of it (the black top returns
    only on a label strip; its outline, one pixel wide, reads the floor: the amplitude-weighted mixed pixel of
    a dim top and a bright floor, except at the bright label's ends, which read the label), and a model with
    the right shape, 3 % too far. `ring`: the outline pixels that read the floor."""
    gt = np.full((H, W), FLOOR, np.float32)
    gt[Y0:Y1, X0:X1] = TOP
    raw = gt.copy()
    raw[Y0 + 1:Y1 - 1, X0 + 1:X1 - 1] = 0.0  # the black top: no return ...
    raw[Y0 + 12:Y0 + 18, X0 + 1:X1 - 1] = TOP  # ... but the white label strip across it
    ring = np.zeros((H, W), bool)
    ring[Y0:Y1, X0:X1] = True
    ring[Y0 + 1:Y1 - 1, X0 + 1:X1 - 1] = False
    raw[ring] = FLOOR
    for x in (X0, X1 - 1):  # the label's ends: the bright label outweighs the floor
        raw[Y0 + 12:Y0 + 18, x] = TOP
        ring[Y0 + 12:Y0 + 18, x] = False
    model = (gt * 1.03).astype(np.float32)
    return gt, raw, model, ring


def test_the_ring_that_reads_the_floor_is_dropped_and_the_top_comes_out_flat():
    gt, raw, model, ring = black_package_scene()
    rule = KeepRule(model_rel=0.015)
    kept = keep_mask(raw, rule, model)
    assert not kept[ring].any()
    # the floor and the label strip agree with the model: kept
    floor = (gt == FLOOR) & (raw > 0)
    label = (raw == TOP)
    assert kept[floor].all() and kept[label].all()
    out = complete_depth(model, raw, keep=rule)
    top = np.zeros((H, W), bool)
    top[Y0:Y1, X0:X1] = True
    assert np.abs(out[top] - TOP).max() < 0.01  # within 1 cm everywhere on the top, the ring included
    # without the test the ring is kept as it reads: 30 cm off on the top's outline
    plain = complete_depth(model, raw, keep=KeepRule())
    assert np.allclose(plain[ring], FLOOR)
    np.testing.assert_array_equal(out[kept], raw[kept])


def test_far_keeps_a_return_nearer_than_the_model_and_both_drops_it():
    gt, raw, model, _ = black_package_scene()
    raw = raw.copy()
    raw[5:8, 5:8] = FLOOR * 0.95  # a 3x3 patch of floor 10 cm nearer than the model says
    patch = np.zeros((H, W), bool)
    patch[5:8, 5:8] = True
    # the patch is amid returns, so only a rule that tests every return (not only those next to a hole) sees it
    far = keep_mask(raw, KeepRule(model_rel=0.015, model_side="far", model_near_hole=None), model)
    both = keep_mask(raw, KeepRule(model_rel=0.015, model_side="both", model_near_hole=None), model)
    assert far[patch].all()
    assert not both[patch].any()
    assert keep_mask(raw, KeepRule(model_rel=0.015, model_side="both"), model)[patch].all()


def test_exact_returns_next_to_a_blurred_models_step_are_kept():
    """The paper's Hole pattern: exact depth with a hole in it, and a model that blurs a package's step (a
    224-pixel model upsampled). The floor by the step reads farther than the blurred model says; tested
    everywhere, those right returns are dropped; tested next to holes only (the default), none is."""
    import cv2

    gt = np.full((H, W), FLOOR, np.float32)
    gt[Y0:Y1, X0:X1] = TOP
    raw = gt.copy()
    raw[2:8, 2:10] = 0.0  # a hole far from the package
    model = cv2.blur(gt, (7, 7), borderType=cv2.BORDER_REPLICATE)
    everywhere = keep_mask(raw, KeepRule(model_rel=0.03, model_near_hole=None), model)
    assert (~everywhere & (raw > 0)).sum() > 20
    assert keep_mask(raw, DEFAULT_RULE, model).sum() == (raw > 0).sum()
    np.testing.assert_array_equal(complete_depth(model, raw)[raw > 0], raw[raw > 0])


def test_a_constant_scale_error_of_the_model_drops_nothing():
    """The test compares each return with its window's offset, not with the model's absolute depth."""
    y, x = np.mgrid[:H, :W]
    gt = (1.5 + 0.002 * x - 0.001 * y).astype(np.float32)
    for scale in (0.8, 1.0, 1.25):
        assert not disagrees_with_model(gt, gt > 0, gt * scale, KeepRule(model_rel=0.01)).any()


def test_a_sparse_input_keeps_every_point():
    """Points 3 % of the pixels, up to 10 % off the model and two or three to a window: none is dropped."""
    rng = np.random.default_rng(3)
    gt, _, model, _ = black_package_scene()
    raw = np.zeros((H, W), np.float32)
    pick = rng.choice(H * W, 150, replace=False)
    raw.flat[pick] = gt.flat[pick] * rng.uniform(0.9, 1.1, 150)  # up to 10 % off the model, each alone
    rule = KeepRule(model_rel=0.01, model_side="both")
    assert keep_mask(raw, rule, model).sum() == 150
    out = complete_depth(model, raw, keep=rule)  # completion applies the rule the same way
    np.testing.assert_array_equal(out[raw > 0], raw[raw > 0])


def test_without_a_model_or_model_rel_the_rule_is_the_plain_one():
    _, raw, model, _ = black_package_scene()
    plain = keep_mask(raw, KeepRule())
    np.testing.assert_array_equal(keep_mask(raw, KeepRule(model_rel=0.015)), plain)
    np.testing.assert_array_equal(keep_mask(raw, KeepRule(), model), plain)


def test_the_default_rule_is_what_complete_depth_uses():
    _, raw, model, _ = black_package_scene()
    np.testing.assert_array_equal(complete_depth(model, raw), complete_depth(model, raw, keep=DEFAULT_RULE))


@pytest.mark.parametrize("kw", [dict(model_side="near"), dict(model_window=4), dict(model_window=1),
                                dict(model_rel=0.0), dict(model_rel=-0.1), dict(model_near_hole=0),
                                dict(model_near_hole=1.5)])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        KeepRule(**kw)


def test_a_model_of_another_size_is_refused():
    _, raw, model, _ = black_package_scene()
    with pytest.raises(ValueError, match="one \\(H, W\\) size"):
        keep_mask(raw, KeepRule(model_rel=0.01), model[:, :-1])
