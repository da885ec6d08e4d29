"""Losses (zero for identical, positive otherwise, invariances, gradients only into the SAPE), metrics on
known values, least-squares alignment (exact recovery, degenerate inputs) and the MDE + LS baseline."""

from __future__ import annotations

import math

import pytest
import torch

from trainer.model.alignment import fit_scale_shift
from trainer.model.any2full import Any2Full, is_sape_key
from trainer.model.preprocess import normalize_rgb
from trainer.scoring.metrics import align_least_squares, depth_metrics, mde_ls_baseline
from trainer.training.losses import AnchorL1Loss, Any2FullLoss, GradientMatchingLoss, RelativeSSIMLoss, SSIL1Loss


def scene(b=2, h=24, w=30, seed=0):
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    gt = (1.0 + 3.0 * yy + torch.sin(6 * xx))[None, None].repeat(b, 1, 1, 1) + 0.1 * torch.rand(b, 1, h, w, generator=g)
    gt[:, :, :3, :4] = 0  # invalid ground truth
    sparse = gt * (torch.rand(b, 1, h, w, generator=g) < 0.15)
    return gt, sparse


def affine_disparity(gt, s=2.5, b=0.3):
    return torch.where(gt > 0, s / gt.clamp(min=1e-6) + b, torch.full_like(gt, 123.0))  # junk where invalid


TWO_ARG = [SSIL1Loss(), GradientMatchingLoss(), GradientMatchingLoss(scales=3), RelativeSSIMLoss()]


@pytest.mark.parametrize("loss", TWO_ARG, ids=lambda m: f"{type(m).__name__}{getattr(m, 'scales', '')}")
def test_two_argument_losses_zero_for_identical_positive_otherwise(loss):
    gt, _ = scene()
    assert abs(float(loss(affine_disparity(gt), gt))) < 1e-5
    assert abs(float(loss(affine_disparity(gt, s=0.2, b=-1.5), gt))) < 1e-5  # scale and shift invariant
    noisy = affine_disparity(gt) + 0.3 * torch.rand(gt.shape, generator=torch.Generator().manual_seed(1))
    assert float(loss(noisy, gt)) > 1e-3


def test_anchor_loss_uses_sparse_points():
    gt, sparse = scene()
    anchor = AnchorL1Loss()
    assert abs(float(anchor(affine_disparity(gt), sparse, gt))) < 1e-5
    wrong = affine_disparity(gt) + 0.5 * torch.rand(gt.shape, generator=torch.Generator().manual_seed(2))
    assert float(anchor(wrong, sparse, gt)) > 1e-3
    one = torch.zeros_like(sparse)
    one[:, :, 10, 10] = 2.0  # fewer than 2 anchors: no contribution, no NaN
    assert float(anchor(wrong, one, gt)) == 0.0


def test_any2full_loss_terms_weights_and_zero():
    gt, sparse = scene()
    total, terms = Any2FullLoss()(affine_disparity(gt), gt, sparse)
    assert set(terms) == {"ssi", "gm", "anchor", "rssim", "total"}
    assert abs(float(total)) < 1e-5
    pred = torch.rand(gt.shape, generator=torch.Generator().manual_seed(3)) + 0.1
    total, terms = Any2FullLoss()(pred, gt, sparse)
    assert all(float(terms[k]) > 0 for k in ("ssi", "gm", "anchor", "rssim"))
    expect = 0.5 * sum(float(terms[k]) for k in ("ssi", "gm", "anchor", "rssim"))
    assert math.isclose(float(total), expect, rel_tol=1e-5)
    only_ssi, _ = Any2FullLoss(weights=(1, 0, 0, 0))(pred, gt, sparse)
    assert math.isclose(float(only_ssi), float(terms["ssi"]), rel_tol=1e-6)
    with pytest.raises(ValueError, match="no valid ground-truth"):
        Any2FullLoss()(pred, torch.zeros_like(gt), sparse)


def test_backward_reaches_only_sape_parameters():
    torch.manual_seed(0)
    model = Any2Full("vitt", mode="fixed", input_size=42)
    g = torch.Generator().manual_seed(0)
    rgb = normalize_rgb(torch.rand(2, 3, 40, 48, generator=g))
    gt = torch.rand(2, 1, 40, 48, generator=g) * 3 + 1
    sparse = gt * (torch.rand(2, 1, 40, 48, generator=g) < 0.1)
    out = model(rgb, sparse)
    total, _ = Any2FullLoss()(out["disparity"], gt, sparse)
    total.backward()
    with_grad = {n for n, p in model.named_parameters() if p.grad is not None}
    assert with_grad and all(is_sape_key(n) for n in with_grad)
    assert with_grad == {n for n, p in model.named_parameters() if p.requires_grad}
    assert any(float(model.get_parameter(n).grad.abs().sum()) > 0 for n in with_grad)


# ---- metrics --------------------------------------------------------------------------------------------
def test_depth_metrics_known_values():
    gt = torch.tensor([[1.0, 2.0], [4.0, 0.0]])
    pred = torch.tensor([[1.1, 2.0], [4.0, 9.0]])  # the 0-gt pixel is ignored
    m = depth_metrics(pred, gt)
    assert math.isclose(m["absrel"], 0.1 / 3, rel_tol=1e-6)
    assert math.isclose(m["rmse"], math.sqrt(0.01 / 3), rel_tol=1e-5)
    assert math.isclose(m["mae"], 0.1 / 3, rel_tol=1e-5)
    assert math.isclose(m["irmse"], math.sqrt((1000 / 1.1 - 1000) ** 2 / 3), rel_tol=1e-5)
    assert m["d125"] == 1.0 and math.isclose(m["d105"], 2 / 3)
    per = depth_metrics(torch.stack([pred, pred]), torch.stack([gt, torch.zeros_like(gt)]), reduction="none")
    assert math.isnan(per["rmse"][1])
    with pytest.raises(ValueError, match="no valid"):
        depth_metrics(pred, torch.zeros_like(gt))


def test_metrics_mask_and_nonpositive_prediction():
    gt = torch.full((4, 4), 2.0)
    pred = gt.clone()
    pred[0, 0] = 0.0
    assert depth_metrics(pred, gt)["d125"] == 15 / 16
    valid = torch.ones(4, 4, dtype=torch.bool)
    valid[0, 0] = False
    assert depth_metrics(pred, gt, valid=valid)["rmse"] == 0.0


# ---- least squares --------------------------------------------------------------------------------------
def test_least_squares_recovers_metric_depth_exactly_for_affine_prediction():
    gt, sparse = scene()
    rel = 0.4 / gt.clamp(min=1e-6) - 0.05  # affine in disparity (positive scale)
    rel = torch.where(gt > 0, rel, torch.zeros_like(rel))
    depth = align_least_squares(rel, sparse, 1e-3, 1e3)
    valid = gt > 0
    assert torch.allclose(depth[valid], gt[valid], rtol=1e-5)
    # the release's solver gets the same answer
    from trainer.model.alignment import align_to_metric
    ref, _, _ = align_to_metric(rel, sparse, 1e-3, 1e3, solver="reference", generator=torch.Generator().manual_seed(0))
    assert torch.allclose(ref[valid], gt[valid], rtol=1e-4)


def test_least_squares_clamps_to_depth_range():
    gt, sparse = scene()
    rel = torch.where(gt > 0, 1.0 / gt.clamp(min=1e-6), torch.zeros_like(gt))
    depth = align_least_squares(rel, sparse, min_depth=1.5, max_depth=3.0)
    assert float(depth.min()) >= 1.5 and float(depth.max()) <= 3.0


@pytest.mark.parametrize("solver", ["reference", "fixed"])
def test_least_squares_degenerate_inputs_are_finite(solver):
    pred = torch.rand(1, 1, 8, 8, generator=torch.Generator().manual_seed(0)) + 0.5
    target = torch.zeros(1, 1, 8, 8)
    target[0, 0, 2, 3] = 0.5
    s, b, _ = fit_scale_shift(pred, target, target > 0, solver=solver, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(s).all() and torch.isfinite(b).all()
    assert torch.allclose(s * pred[0, 0, 2, 3] + b, torch.tensor([0.5]), atol=1e-5)  # goes through the point
    flat = torch.full_like(pred, 2.0)  # no spread in the prediction
    s, b, _ = fit_scale_shift(flat, (pred > 0) * 0.25, pred > 0, solver=solver,
                              generator=torch.Generator().manual_seed(0))
    assert torch.allclose(s * 2.0 + b, torch.tensor([0.25]), atol=1e-5)


def test_mde_ls_baseline_is_aligned_relative_prediction():
    torch.manual_seed(0)
    model = Any2Full("vitt", input_size=42, max_depth=50.0)
    g = torch.Generator().manual_seed(0)
    rgb = normalize_rgb(torch.rand(1, 3, 40, 48, generator=g))
    sparse = (torch.rand(1, 1, 40, 48, generator=g) * 3 + 1) * (torch.rand(1, 1, 40, 48, generator=g) < 0.1)
    base = mde_ls_baseline(model, rgb, sparse)
    expect = align_least_squares(model.forward_relative(rgb), sparse, model.min_depth, 50.0)
    assert torch.equal(base, expect) and base.shape == (1, 1, 40, 48) and torch.isfinite(base).all()
    with pytest.raises(ValueError, match="no valid point"):
        mde_ls_baseline(model, rgb, torch.zeros_like(sparse))
