"""Shared sensor geometry: intrinsics, pixel rays, the min z-buffer."""

from __future__ import annotations

import numpy as np
import pytest

from sensors import geometry


def test_intrinsics_from_fov():
    K = geometry.intrinsics_from_fov(640, 480, 90.0, 60.0)
    assert K[0, 0] == pytest.approx(320.0)
    assert K[1, 1] == pytest.approx(240 / np.tan(np.radians(30)))
    assert (K[0, 2], K[1, 2]) == (320, 240)


def test_scaled_intrinsics_keep_the_field_of_view():
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    K2, w, h = geometry.scaled_intrinsics(K, 640, 480, 0.5)
    assert (w, h) == (320, 240)
    # the image border maps to the same ray
    np.testing.assert_allclose(np.linalg.inv(K2) @ [320, 240, 1], np.linalg.inv(K) @ [640, 480, 1])


def test_zbuffer_keeps_the_nearest_point_in_the_containing_pixel():
    K = np.array([[10.0, 0, 2], [0, 10.0, 2], [0, 0, 1]])
    # pixel (c=2, r=2) spans u in [2, 3): u = 2.5 is its centre, 2.99 still inside, 3.0 is the next pixel
    pts = np.array([[0.05, 0.05, 1.0], [0.198, 0.1, 2.0], [0.025, 0.025, 0.5], [0.1, 0.05, 1.0], [0, 0, -1.0]])
    depth, win, pix = geometry.zbuffer_splat(pts, K, 4, 4)
    assert depth[2, 2] == pytest.approx(0.5) and depth[2, 3] == pytest.approx(1.0)
    assert (depth > 0).sum() == 2
    assert set(win.tolist()) == {2, 3}
    assert set(pix.tolist()) == {2 * 4 + 2, 2 * 4 + 3}
    empty, w2, _ = geometry.zbuffer_splat(np.zeros((0, 3)), K, 4, 4)
    assert not empty.any() and w2.size == 0


def test_ray_grid_matches_the_frame_contract():
    from scenes.frame import pixel_rays

    K = np.array([[300.0, 0.5, 101], [0, 280.0, 77], [0, 0, 1]])
    x, y = geometry.ray_grid(K, 200, 150)
    dirs = np.stack(np.broadcast_arrays(x, y, np.ones_like(x)), axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(dirs, pixel_rays(K, 200, 150).reshape(-1, 3), atol=1e-6)
