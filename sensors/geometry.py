"""Geometry shared by the active sensors: intrinsics from a field of view, sensor offsets and the z-buffer.

Pixel rays, rotations, point transforms and intrinsics scaling live in `scenes.geometry` (one home for
the camera geometry of generators, sensors and renderer); they are re-exported here for the sensors.

Conventions (DESIGN.md, scenes/scene.py): metres; camera frames are OpenCV (x right, y down,
z forward); a pixel (c, r) covers [c, c+1) x [r, r+1) and its ray goes through (c + 0.5, r + 0.5).
"""

from __future__ import annotations

import math

import numpy as np

from scenes import distortion as lens
from scenes.geometry import nearest_per_pixel, ray_grid, rotate, scaled_intrinsics, transform

__all__ = ["camera_distortion", "intrinsics_from_fov", "ray_grid", "rotate", "scaled_intrinsics", "transform",
           "translation", "zbuffer_splat", "zbuffer_camera0"]


def camera_distortion(frame) -> tuple[float, ...]:
    """Camera 0's Brown-Conrady coefficients when the Frame carries them (`frame.distortion`), else ()."""
    return lens.check_distortion(getattr(frame, "distortion", None) or (), "frame.distortion")


def zbuffer_camera0(points_cam: np.ndarray, frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`zbuffer_splat` of camera-0-frame points into camera 0's image, through its lens: each point
    lands in the pixel its distorted projection falls in (`scenes.distortion.distorted_points`;
    planar z is unchanged), so reprojection into a distorted camera 0 stays exact."""
    pts = lens.distorted_points(points_cam, camera_distortion(frame))
    return zbuffer_splat(pts, np.asarray(frame.K, np.float64), frame.width, frame.height)


def intrinsics_from_fov(width: int, height: int, hfov_deg: float, vfov_deg: float) -> np.ndarray:
    """Pinhole K (pixels) with the principal point at the image centre and the given full
    horizontal / vertical fields of view (degrees): fx = (W/2) / tan(hfov/2)."""
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    fy = 0.5 * height / math.tan(math.radians(vfov_deg) / 2)
    return np.array([[fx, 0.0, width / 2], [0.0, fy, height / 2], [0.0, 0.0, 1.0]])


def translation(offset: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = offset
    return T


def zbuffer_splat(points_cam: np.ndarray, K: np.ndarray, width: int, height: int,
                  z_min: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project camera-frame points into a (H, W) image keeping, per pixel, the nearest point
    (a min z-buffer, as KITTI's depth maps are made from Velodyne scans).

    Each point lands in the pixel that contains its projection (floor of the continuous pixel
    coordinate, pixel-centre convention). Returns (depth (H, W) float32 planar z, 0 = empty;
    winners: indices into `points_cam` of the kept points; pix: their flat pixel indices).
    Ties are broken by point order, so the result is deterministic.
    """
    depth = np.zeros((height, width), np.float32)
    if len(points_cam) == 0:
        return depth, np.zeros(0, np.int64), np.zeros(0, np.int64)
    # the pinhole projection of scenes.geometry.project_points, per component (see `rotate`)
    x, y, z = points_cam[:, 0], points_cam[:, 1], points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = 1.0 / z
        # without skew, K01 y = 0 adds nothing to K00 x (at most the sign of a zero, which * inv_z + cx drops)
        u = ((K[0, 0] * x + K[0, 1] * y) if K[0, 1] != 0 else K[0, 0] * x) * inv_z + K[0, 2]
        v = K[1, 1] * y * inv_z + K[1, 2]
        # 0 <= floor(u) < W  <=>  0 <= u < W (W an integer); NaN fails every comparison, inf the bound
        ok = z > z_min
        ok &= u >= 0
        ok &= u < width
        ok &= v >= 0
        ok &= v < height
    if ok.all():  # the usual case (a sensor inside camera 0's view): no gathers
        idx, zs = None, z
    else:
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return depth, np.zeros(0, np.int64), np.zeros(0, np.int64)
        u, v, zs = u[idx], v[idx], z[idx]
    # truncation is floor on these non-negative coordinates
    pix = v.astype(np.int64)
    pix *= width
    pix += u.astype(np.int64)
    zf = zs.astype(np.float32)
    winners, wpix = nearest_per_pixel(pix, zf, width * height)
    depth.ravel()[wpix] = zf[winners]
    return depth, (winners if idx is None else idx[winners]), wpix


