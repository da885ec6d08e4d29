"""Geometry shared by the active sensors: intrinsics, sensor poses, ray grids and the z-buffer.

Conventions (DESIGN.md, scenes/scene.py): metres; camera frames are OpenCV (x right, y down,
z forward); a pixel (c, r) covers [c, c+1) x [r, r+1) and its ray goes through (c + 0.5, r + 0.5).
"""

from __future__ import annotations

import math

import numpy as np


def intrinsics_from_fov(width: int, height: int, hfov_deg: float, vfov_deg: float) -> np.ndarray:
    """Pinhole K (pixels) with the principal point at the image centre and the given full
    horizontal / vertical fields of view (degrees): fx = (W/2) / tan(hfov/2)."""
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    fy = 0.5 * height / math.tan(math.radians(vfov_deg) / 2)
    return np.array([[fx, 0.0, width / 2], [0.0, fy, height / 2], [0.0, 0.0, 1.0]])


def scaled_intrinsics(K: np.ndarray, width: int, height: int, scale: float) -> tuple[np.ndarray, int, int]:
    """Camera K resampled to a grid `scale` times as fine (same field of view): returns (K', W', H')."""
    w2 = max(1, int(round(width * scale)))
    h2 = max(1, int(round(height * scale)))
    sx, sy = w2 / width, h2 / height
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[0, :] *= sx
    K2[1, :] *= sy
    return K2, w2, h2


def translation(offset: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = offset
    return T


def ray_grid(K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel unit-z ray components (x, y) as float32 arrays broadcastable to (H, W):
    x is (H, W) when K has skew, else (1, W); y is (H, 1). The full ray is (x, y, 1)."""
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    u = (np.arange(width, dtype=np.float64) + 0.5)[None, :]
    v = (np.arange(height, dtype=np.float64) + 0.5)[:, None]
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx if s != 0 else (u - cx) / fx
    return x.astype(np.float32), y.astype(np.float32)


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R @ v for (N, 3) vectors, written out per component: a skinny (N, 3) x (3, 3) matmul goes
    through multithreaded OpenBLAS, which costs ~15x more CPU here than this (measured 118 ms vs
    8 ms for 307k vectors on a shared 2-core machine)."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return np.stack([R[0, 0] * x + R[0, 1] * y + R[0, 2] * z,
                     R[1, 0] * x + R[1, 1] * y + R[1, 2] * z,
                     R[2, 0] * x + R[2, 1] * y + R[2, 2] * z], axis=1)


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (N, 3) points."""
    return rotate(T, pts) + T[:3, 3]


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
    # the pinhole projection of scenes.frame.project_points, per component (see `rotate`)
    x, y, z = points_cam[:, 0], points_cam[:, 1], points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = 1.0 / z
        u = (K[0, 0] * x + K[0, 1] * y) * inv_z + K[0, 2]
        v = K[1, 1] * y * inv_z + K[1, 2]
        ok = (z > z_min) & np.isfinite(u) & np.isfinite(v)
        col = np.floor(u)
        row = np.floor(v)
        ok &= (col >= 0) & (col < width) & (row >= 0) & (row < height)
    idx = np.nonzero(ok)[0]
    if len(idx) == 0:
        return depth, np.zeros(0, np.int64), np.zeros(0, np.int64)
    pix = row[idx].astype(np.int64) * width + col[idx].astype(np.int64)
    zf = z[idx].astype(np.float32)
    # One sort on a composite key (pixel, depth): positive float32 bit patterns order like the
    # floats, so the first entry of each pixel run is its nearest point.
    key = (pix << 32) | zf.view(np.uint32).astype(np.int64)
    order = np.argsort(key, kind="stable")
    pix_s = pix[order]
    first = np.ones(len(order), bool)
    first[1:] = pix_s[1:] != pix_s[:-1]
    winners = idx[order[first]]
    wpix = pix_s[first]
    depth.ravel()[wpix] = zf[order[first]]
    return depth, winners, wpix
