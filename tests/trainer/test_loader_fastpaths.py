"""The loader's fast paths equal the plain rules they replace (trainer/data/augment.py, sensors/holes.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sensors import holes as H
from trainer.data.augment import resize_sparse


def _literal_highlight(rgb: np.ndarray, t1: float) -> np.ndarray:
    """RDF-GAN's highlight rule written out literally (docs/depth_models.md §5)."""
    c = rgb.astype(np.float64)
    e = 0.2989 * c[..., 0] + 0.5870 * c[..., 1] + 0.1140 * c[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        g_ok = c[..., 1] > (c[..., 1] / e) * t1
        b_ok = c[..., 2] > (c[..., 2] / e) * t1
    return g_ok & b_ok & (e > t1)


@pytest.mark.parametrize("t1", [150.0, 210.0, 250.0])
def test_highlight_fast_path_equals_literal_rule(t1):
    rng = np.random.default_rng(0)
    rand = rng.integers(0, 256, (200_000, 3))
    bright = rng.integers(180, 256, (200_000, 3))
    edges = np.array([[255, 0, 255], [255, 255, 0], [0, 255, 255], [211, 211, 211], [210, 210, 210], [255, 255, 255]])
    rgb = np.concatenate([rand, bright, edges]).astype(np.uint8).reshape(-1, 1, 3)
    np.testing.assert_array_equal(H.highlight_mask(rgb, t1), _literal_highlight(rgb, t1))


@pytest.mark.parametrize("out_hw", [(120, 160), (480, 640), (300, 410)])
@pytest.mark.parametrize("flip", [False, True])
def test_windowed_sparse_resize_equals_crop_of_full_resize(out_hw, flip):
    rng = np.random.default_rng(1)
    raw = np.where(rng.random((240, 320)) < 0.05, rng.uniform(0.5, 9.0, (240, 320)), 0).astype(np.float32)
    oh, ow = out_hw
    full = resize_sparse(raw, oh, ow)
    y0, x0, ch, cw = oh // 5, ow // 7, oh // 2, ow // 2
    crop = full[y0:y0 + ch, x0:x0 + cw]
    if flip:
        crop = crop[:, ::-1]
    np.testing.assert_array_equal(resize_sparse(raw, oh, ow, window=(y0, x0, ch, cw), flip=flip), crop)
    # no valid point is lost when the map grows; when it shrinks each output holds the nearest of its inputs
    if oh >= 240:
        assert (full > 0).sum() == (raw > 0).sum()


def test_spatter_fraction_and_blobs_at_full_resolution():
    for seed in range(5):
        m = H.spatter_mask((480, 640), np.random.default_rng(seed), granularity=8.0, fraction=0.05)
        assert abs(m.mean() - 0.05) < 0.002
        n, _ = cv2.connectedComponents(m.astype(np.uint8))
        assert n - 1 < m.sum() / 50  # irregular blobs of tens of pixels or more, not speckle
    a = H.spatter_mask((480, 640), np.random.default_rng(3))
    b = H.spatter_mask((480, 640), np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
