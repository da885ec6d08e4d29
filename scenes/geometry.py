"""Camera and rigid-body geometry, in one place: pixel rays, rotations, point transforms, projection
and intrinsics scaling. Used by the scene generators, `sensors/` and the renderer backend.

Conventions (DESIGN.md, scenes/scene.py): metres; camera frames are OpenCV's (x right, y down,
z forward); a pixel (c, r) covers [c, c+1) x [r, r+1) and its ray goes through (c + 0.5, r + 0.5).

Rotations and transforms of (N, 3) row vectors are written out per component rather than as a
matmul: a skinny (N, 3) x (3, 3) product goes through multithreaded OpenBLAS, which costs ~15x more
CPU here (118 ms vs 8 ms for 307k vectors on a shared 2-core machine) and whose threads compete
with the renderer's.
"""

from __future__ import annotations

import numpy as np


def pixel_xy(K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-z camera-frame ray components (x, y) through the pixel centres, float64, broadcastable to
    (H, W): x = (u - cx - s y) / fx, y = (v - cy) / fy with u = c + 0.5, v = r + 0.5, skew s = K[0, 1].
    x is (H, W) when K has skew, else (1, W); y is (H, 1)."""
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    u = (np.arange(width, dtype=np.float64) + 0.5)[None, :]
    v = (np.arange(height, dtype=np.float64) + 0.5)[:, None]
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx if s != 0 else (u - cx) / fx
    return x, y


def pixel_rays(K: np.ndarray, width: int, height: int, distortion=()) -> np.ndarray:
    """Unit-z camera-frame ray directions through every pixel centre, (H, W, 3) float64:
    d = K^-1 [c + 0.5, r + 0.5, 1]^T, so d.z == 1 and planar depth z scales it to the hit. With
    Brown-Conrady `distortion` (scenes.distortion), the undistorted direction each pixel looks along."""
    if distortion:
        from scenes.distortion import pixel_ray_grid

        x, y = pixel_ray_grid(np.asarray(K, np.float64), width, height, distortion)
    else:
        x, y = np.broadcast_arrays(*pixel_xy(K, width, height))
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def ray_grid(K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """`pixel_xy` as float32 (the sensors' working precision); the full ray is (x, y, 1)."""
    x, y = pixel_xy(K, width, height)
    return x.astype(np.float32), y.astype(np.float32)


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R @ v_i for every row v_i of v (N, 3); R is 3x3 or the top-left block of a 4x4."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return np.stack([R[0, 0] * x + R[0, 1] * y + R[0, 2] * z,
                     R[1, 0] * x + R[1, 1] * y + R[1, 2] * z,
                     R[2, 0] * x + R[2, 1] * y + R[2, 2] * z], axis=1)


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 affine transform (rigid, or with scale) to (N, 3) points."""
    return rotate(T, pts) + T[:3, 3]


def rotate_many(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R_i @ v_ij for a stack of matrices R (N, 3, 3) (or the top-left blocks of (N, 4, 4)) and vectors v
    (N, M, 3), or (M, 3) shared by every matrix: (N, M, 3). The same per-component arithmetic as `rotate`,
    so row i is `rotate(R[i], v[i])` bit for bit, in one numpy pass instead of N."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    r = R[:, :3, :3, None]  # (N, 3, 3, 1): broadcasts against the M vectors of each matrix
    return np.stack([r[:, 0, 0] * x + r[:, 0, 1] * y + r[:, 0, 2] * z,
                     r[:, 1, 0] * x + r[:, 1, 1] * y + r[:, 1, 2] * z,
                     r[:, 2, 0] * x + r[:, 2, 1] * y + r[:, 2, 2] * z], axis=-1)


def transform_many(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """`transform` for a stack of 4x4 transforms T (N, 4, 4) and points (N, M, 3) or (M, 3): (N, M, 3)."""
    return rotate_many(T, pts) + T[:, None, :3, 3]


def project_points(K: np.ndarray, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points (N, 3) to pixel coordinates (N, 2) (continuous, pixel-centre
    convention: a point on the ray through pixel (c, r)'s centre lands at (c + 0.5, r + 0.5)) and
    return (uv, z)."""
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = points_cam @ K.T
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, z


def camera_rays(K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
                distortion=()) -> tuple[np.ndarray, np.ndarray]:
    """World-space rays through every pixel centre (row-major, H*W): origin (3,) float64 and unit
    directions (H*W, 3) float64, d = R K^-1 [c + 0.5, r + 0.5, 1] / |.| for a pinhole, or through the
    undistorted pixel centres with Brown-Conrady `distortion` (`pixel_rays`)."""
    K = np.asarray(K, np.float64)
    T = np.asarray(T_world_cam, np.float64)
    d = rotate(T[:3, :3], pixel_rays(K, width, height, distortion).reshape(-1, 3))
    d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    return T[:3, 3].copy(), d


def resize_intrinsics(K: np.ndarray, width: int, height: int, new_width: int, new_height: int) -> np.ndarray:
    """K of the same camera imaged at new_width x new_height instead of width x height (same field of
    view). With the pixel-centre convention, image coordinates map exactly by u' = sx u, v' = sy v with
    (sx, sy) = (W'/W, H'/H), so the first row of K scales by sx and the second by sy."""
    sx, sy = new_width / width, new_height / height
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[0, :] *= sx
    K2[1, :] *= sy
    return K2


def scaled_intrinsics(K: np.ndarray, width: int, height: int, scale: float) -> tuple[np.ndarray, int, int]:
    """Camera K resampled to a grid `scale` times as fine (same field of view): returns (K', W', H')."""
    w2 = max(1, int(round(width * scale)))
    h2 = max(1, int(round(height * scale)))
    return resize_intrinsics(K, width, height, w2, h2), w2, h2


def nearest_per_pixel(pix: np.ndarray, zf: np.ndarray, n_pix: int) -> tuple[np.ndarray, np.ndarray]:
    """For points at flat pixels `pix` with float32 depths `zf`: (index of each occupied pixel's
    nearest point, ties to the lowest index; those pixels, ascending).

    Used by the z-buffer of `sensors.geometry.zbuffer_splat` and the cells of
    `scenes.gbuffer_raycast`. Most pixels receive one point (a ToF grid no finer than camera 0's, a
    small baseline), so only
    the points sharing a pixel are sorted: one sort on the composite key (pixel, depth) of that subset
    (positive float32 bit patterns order like the floats; a stable sort keeps the lowest index first
    among equal keys), the same winners as sorting every point, at a fraction of the cost."""
    owner = np.full(n_pix, -1, np.int64)
    owner[pix] = np.arange(len(pix))  # right wherever one point lands; shared pixels are set below
    multi = np.flatnonzero(np.bincount(pix, minlength=n_pix)[pix] > 1)
    if len(multi):
        pm = pix[multi]
        key = (pm << 32) | zf[multi].view(np.uint32).astype(np.int64)
        order = np.argsort(key, kind="stable")
        pm_s = pm[order]
        first = np.ones(len(order), bool)
        first[1:] = pm_s[1:] != pm_s[:-1]
        owner[pm_s[first]] = multi[order[first]]
    wpix = np.flatnonzero(owner >= 0)
    return owner[wpix], wpix
