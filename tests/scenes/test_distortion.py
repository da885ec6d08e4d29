"""scenes.distortion: OpenCV's Brown-Conrady model, its inverse, and bad coefficients."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from scenes import distortion as lens

K = np.array([[520.0, 0.0, 321.3], [0.0, 515.0, 242.7], [0.0, 0.0, 1.0]])
COEFFS = [
    (-0.28, 0.09, 0.0008, -0.0004),  # typical ToF / webcam barrel, 4 terms
    (-0.25, 0.08, 0.001, -0.0005, -0.012),  # + k3
    (0.12, -0.05, -0.002, 0.001, 0.01, 0.3, -0.02, 0.004),  # rational model
    (0.05, 0.01, 0.0, 0.0),  # pincushion
]


def _rays(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    # directions within a 80 x 65 deg field of view
    x = rng.uniform(-np.tan(np.radians(40)), np.tan(np.radians(40)), n)
    y = rng.uniform(-np.tan(np.radians(32)), np.tan(np.radians(32)), n)
    z = rng.uniform(0.3, 6.0, n)
    return np.stack([x * z, y * z, z], axis=1)


@pytest.mark.parametrize("coeffs", COEFFS)
def test_project_then_undistort_gives_back_the_rays(coeffs):
    pts = _rays()
    uv, z = lens.project(pts, K, coeffs)
    back = lens.unproject(uv, K, coeffs)
    np.testing.assert_allclose(back[:, :2], pts[:, :2] / pts[:, 2:3], rtol=0, atol=1e-6)
    # and the other way: pixel -> ray -> pixel
    uv2, _ = lens.project(back * 2.5, K, coeffs)
    np.testing.assert_allclose(uv2, uv, rtol=0, atol=1e-6)


@pytest.mark.parametrize("coeffs", COEFFS)
def test_model_is_opencvs(coeffs):
    """Same pixels as cv2.projectPoints, once the pixel-centre convention is converted."""
    pts = _rays(500, 1)
    K_cv = K.copy()
    K_cv[0, 2] -= 0.5
    K_cv[1, 2] -= 0.5
    uv_cv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K_cv, np.asarray(coeffs, np.float64))
    uv, _ = lens.project(pts, lens.k_from_opencv(K_cv), coeffs)
    # OpenCV's pixel centres are at integers, this project's at +0.5
    np.testing.assert_allclose(uv - 0.5, uv_cv.reshape(-1, 2), rtol=0, atol=1e-7)


def test_no_distortion_is_the_pinhole():
    pts = _rays(100)
    uv, _ = lens.project(pts, K, ())
    np.testing.assert_allclose(uv[:, 0], K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2])
    assert lens.check_distortion([0.0, 0.0, 0.0, 0.0]) == ()
    x, y = lens.pixel_ray_grid(K, 8, 6, ())
    assert x.shape == (6, 8) and np.isclose(x[0, 0], (0.5 - K[0, 2]) / K[0, 0])


def test_pixel_grid_rays_hit_their_pixel_centres():
    c = COEFFS[1]
    x, y = lens.pixel_ray_grid(K, 64, 48, c)
    uv, _ = lens.project(np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1), K, c)
    u = np.arange(64) + 0.5
    v = np.arange(48) + 0.5
    uu, vv = np.meshgrid(u, v)
    np.testing.assert_allclose(uv[:, 0], uu.ravel(), atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], vv.ravel(), atol=1e-6)


@pytest.mark.parametrize("coeffs,match", [
    ((0.1, 0.2, 0.3), "0, 4, 5 or 8 entries"),
    ((0.1, float("nan"), 0.0, 0.0), "finite"),
])
def test_bad_coefficients_give_one_clear_error(coeffs, match):
    with pytest.raises(ValueError, match=match):
        lens.check_distortion(coeffs, "tof_x.yaml: distortion")


def test_folding_distortion_is_reported():
    """k1 = -1.5 folds the image over beyond r ~ 0.47: those pixels have no ray."""
    with pytest.raises(ValueError, match="does not converge"):
        lens.unproject(np.array([[900.0, 240.0]]), K, (-1.5, 0.0, 0.0, 0.0))


def test_distorted_points_make_a_pinhole_splat_distorted():
    pts = _rays(200, 2)
    c = COEFFS[0]
    uv, _ = lens.project(pts, K, c)
    q = lens.distorted_points(pts, c)
    uv_pin, _ = lens.project(q, K, ())
    np.testing.assert_allclose(uv_pin, uv, atol=1e-9)


# -- the RGB camera's lens (scenes.Camera.distortion) ---------------------------------------------------
def _camera(distortion=(), w=64, h=48):
    from scenes.scene import Camera

    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looks along world +x
    T[:3, 3] = (0.2, -0.1, 1.3)
    Kc = np.array([[52.0, 0.0, 32.4], [0.0, 51.5, 24.3], [0.0, 0.0, 1.0]])
    return Camera("rgb", Kc, T, w, h, distortion=tuple(distortion))


def test_camera_json_unchanged_without_distortion_and_round_trips_with_it():
    import json

    from scenes.scene import Camera

    plain = _camera()
    assert "distortion" not in plain.to_dict()
    assert json.dumps(plain.to_dict(), sort_keys=True) == json.dumps(
        {k: v for k, v in Camera.from_dict(plain.to_dict()).to_dict().items()}, sort_keys=True)
    lensed = _camera(COEFFS[1])
    d = lensed.to_dict()
    assert d["distortion"] == list(COEFFS[1])
    back = Camera.from_dict(json.loads(json.dumps(d)))
    assert back.distortion == COEFFS[1] and back.to_dict() == d


@pytest.mark.parametrize("coeffs", COEFFS)
def test_camera_rays_project_back_to_their_pixel_centres(coeffs):
    """pixel -> undistorted world ray (scenes.geometry.camera_rays, what the renderer casts) -> the
    camera's distorted projection gives the pixel centre back within 1e-6 px."""
    from scenes.geometry import camera_rays, rotate

    cam = _camera(coeffs)
    cam.validate()
    o, d = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height, cam.distortion)
    pts_cam = rotate(cam.T_world_cam[:3, :3].T, d * 3.7)  # a point on each ray, in the camera frame
    uv, z = lens.project(pts_cam, cam.K, cam.distortion)
    uu, vv = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    assert (z > 0).all()
    np.testing.assert_allclose(uv[:, 0], uu.ravel(), rtol=0, atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], vv.ravel(), rtol=0, atol=1e-6)
    # and the pinhole camera is untouched by the new argument
    o2, d2 = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height)
    o3, d3 = camera_rays(cam.K, cam.T_world_cam, cam.width, cam.height, ())
    assert np.array_equal(d2, d3) and not np.allclose(d2, d)


@pytest.mark.parametrize("coeffs,match", [
    ((0.1, 0.2, 0.3), r"camera 'rgb': distortion: .*0, 4, 5 or 8 entries"),
    ((0.1, float("inf"), 0.0, 0.0), r"camera 'rgb': distortion: .*finite"),
    ((-1.5, 0.0, 0.0, 0.0), r"camera 'rgb': distortion .*does not converge"),
])
def test_bad_camera_distortion_is_one_clear_error(coeffs, match):
    with pytest.raises(ValueError, match=match):
        _camera(coeffs, w=640, h=480).validate()
