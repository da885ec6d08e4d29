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


def _zbuffer_reference(pts, K, w, h):
    """Per point in order: floor of the projection, keep the strictly nearer float32 z (first wins ties)."""
    depth = np.zeros((h, w), np.float32)
    owner = {}
    for i, (x, y, z) in enumerate(pts):
        if not z > 1e-6:
            continue
        with np.errstate(all="ignore"):
            inv_z = 1.0 / z  # the z-buffer's own arithmetic, so border cases round alike
            u, v = (K[0, 0] * x + K[0, 1] * y) * inv_z + K[0, 2], K[1, 1] * y * inv_z + K[1, 2]
        if not (np.isfinite(u) and np.isfinite(v)) or not (0 <= np.floor(u) < w and 0 <= np.floor(v) < h):
            continue
        p = int(np.floor(v)) * w + int(np.floor(u))
        if p not in owner or np.float32(z) < depth.flat[p]:
            owner[p] = i
            depth.flat[p] = np.float32(z)
    pix = np.array(sorted(owner), np.int64)
    return depth, np.array([owner[p] for p in pix], np.int64), pix


@pytest.mark.parametrize("n", [5, 400, 3000])
def test_zbuffer_equals_a_per_point_reference(n):
    """Shared pixels (only those are sorted), exact float32 ties (the first point wins), points behind the
    camera, outside the image, exactly on pixel borders, NaN and inf: the same depth, winners and pixels
    (in pixel order) as a point-by-point min z-buffer."""
    rng = np.random.default_rng(n)
    K = np.array([[20.0, 0.3, 8.0], [0, 18.0, 6.0], [0, 0, 1]])
    w, h = 16, 12
    z = rng.uniform(-0.5, 4.0, n)
    pts = np.stack([rng.uniform(-0.6, 0.6, n) * z, rng.uniform(-0.5, 0.5, n) * z, z], axis=1)
    pts[::7] = pts[::7][::-1]  # same pixels and z again, later in the list: exact ties
    pts[3::11, 2] = np.nextafter(pts[3::11, 2], np.inf)  # the same float32 depth, another float64 one
    pts[1::13, 0] = (np.floor(rng.uniform(0, w, len(pts[1::13]))) - K[0, 2]) / K[0, 0] * pts[1::13, 2]  # u on a border
    pts[2::17] = [np.nan, 0.0, 1.0]
    pts[5::19] = [np.inf, 0.0, 1.0]
    got = geometry.zbuffer_splat(pts, K, w, h)
    ref = _zbuffer_reference(pts, K, w, h)
    for a, b in zip(got, ref):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    inside = geometry.zbuffer_splat(pts[(pts[:, 2] > 0.5) & (np.abs(pts[:, 0]) < 0.3 * pts[:, 2])
                                        & (np.abs(pts[:, 1]) < 0.3 * pts[:, 2])], K, w, h)
    assert inside[1].size > 0  # every point inside the view (the no-gather branch)


def test_ray_grid_matches_the_frame_contract():
    from scenes.frame import pixel_rays

    K = np.array([[300.0, 0.5, 101], [0, 280.0, 77], [0, 0, 1]])
    x, y = geometry.ray_grid(K, 200, 150)
    dirs = np.stack(np.broadcast_arrays(x, y, np.ones_like(x)), axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(dirs, pixel_rays(K, 200, 150).reshape(-1, 3), atol=1e-6)
