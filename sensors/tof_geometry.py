"""The ToF's pixel grid, lens and pose, its rays, and the reprojection of its points into camera 0.

- grid: (K_tof, W_tof, H_tof) from `ToFParams.grid` ("camera", "native" or "scaled"), K in pixels
  with this project's pixel-centre convention; the lens is Brown-Conrady (scenes.distortion).
- pose: T_world_tof (4x4, metres; OpenCV axes), `frame.rig["tof"]` or camera 0 shifted by offset_m.
- rays: unit-z ray components (x, y) through every pixel centre, so a pixel's ray is (x, y, 1) in the
  ToF frame and |(x, y, 1)| turns range into planar depth; cached per (K, W, H, lens).
- reprojection (step 7 of sensors.tof): planar ToF depth z -> points z R (x, y, 1) + t in camera 0.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from scenes import distortion as lens
from sensors import geometry
from sensors.tof_params import ToFParams


def tof_grid(frame, p: ToFParams) -> tuple[np.ndarray, int, int]:
    """(K_tof, W_tof, H_tof) of the ToF pixel grid."""
    if p.grid == "camera":
        return np.asarray(frame.K, np.float64), frame.width, frame.height
    if p.grid == "scaled":
        return geometry.scaled_intrinsics(frame.K, frame.width, frame.height, p.grid_scale)
    if p.intrinsics:
        fx, fy, cx, cy = p.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), p.width, p.height
    return geometry.intrinsics_from_fov(p.width, p.height, p.hfov_deg, p.vfov_deg), p.width, p.height


def tof_distortion(frame, p: ToFParams) -> tuple[float, ...]:
    return geometry.camera_distortion(frame) if p.grid == "camera" else lens.check_distortion(p.distortion)


def tof_pose(frame, p: ToFParams) -> np.ndarray:
    """T_world_tof: `frame.rig["tof"]` if present (and `use_rig`), else camera 0 shifted by offset_m."""
    if p.use_rig and "tof" in (frame.rig or {}):
        return np.asarray(frame.rig["tof"], np.float64)
    return np.asarray(frame.T_world_cam, np.float64) @ geometry.translation(p.offset_m)


def is_fast_path(frame, p: ToFParams, K_t: np.ndarray, w: int, h: int, T_wt: np.ndarray) -> bool:
    """True when the ToF samples exactly camera 0's pixels (same K and lens) from camera 0's centre."""
    return (w == frame.width and h == frame.height and np.allclose(K_t, frame.K, rtol=0, atol=1e-9)
            and np.allclose(T_wt, frame.T_world_cam, rtol=0, atol=1e-9)
            and tof_distortion(frame, p) == geometry.camera_distortion(frame))


@functools.lru_cache(maxsize=16)
def _distorted_rays(K_bytes: bytes, w: int, h: int, dist: tuple[float, ...]):
    x, y = lens.pixel_ray_grid(np.frombuffer(K_bytes, np.float64).reshape(3, 3), w, h, dist)
    return x.astype(np.float32), y.astype(np.float32)


def rays(K: np.ndarray, w: int, h: int, dist: tuple[float, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Unit-z ray components (x, y) through every pixel centre, broadcastable to (H, W) float32."""
    if not dist:
        return geometry.ray_grid(K, w, h)
    return _distorted_rays(np.ascontiguousarray(K, np.float64).tobytes(), w, h, tuple(dist))


@dataclass(frozen=True)
class _RayGrid:
    """The ToF's rays (x, y, 1) in its own frame, one per pixel; read-only, cached per grid. On a pinhole
    grid x and y are separable, a (1, W) row and an (H, 1) column; a distorted lens gives (H, W) each."""

    x: np.ndarray  # float64 (the float32 values of the `rays` grid), broadcastable to (H, W)
    y: np.ndarray
    norm64: np.ndarray  # (H, W) float64 |(x, y, 1)|
    norm: np.ndarray  # (H, W) float32 |(x, y, 1)|


@functools.lru_cache(maxsize=2)  # a ToF and a Mixed grid; ~4 MB an entry at 640x480 (a jittered K misses)
def _ray_grid_cached(K_bytes: bytes, w: int, h: int, dist: tuple[float, ...]) -> _RayGrid:
    x, y = rays(np.frombuffer(K_bytes, np.float64).reshape(3, 3), w, h, dist)
    # squares on the separable (1, W) / (H, 1) grids of a pinhole, then broadcast: the same values per pixel
    x64, y64 = x.astype(np.float64), y.astype(np.float64)
    norm = np.broadcast_to(np.sqrt(x64 * x64 + y64 * y64 + 1.0), (h, w))
    grid = _RayGrid(x=x64, y=y64, norm64=norm, norm=norm.astype(np.float32))
    for a in (grid.x, grid.y, grid.norm, grid.norm64):
        a.flags.writeable = False
    return grid


def ray_grid(K: np.ndarray, w: int, h: int, dist: tuple[float, ...] = ()) -> _RayGrid:
    """The ToF grid's rays (`_RayGrid`), cached per (K, W, H, lens): a rig whose K is fixed reuses
    them on every frame (scene generators that vary K per frame recompute them, ~2 ms at 640x480)."""
    return _ray_grid_cached(np.ascontiguousarray(K, np.float64).tobytes(), int(w), int(h), tuple(dist))


def rotated_rays(R: np.ndarray, grid: _RayGrid) -> np.ndarray:
    """R (x, y, 1) for every pixel of `grid`: (3, H, W) float64, per component (R[k,0] x + R[k,1] y) + R[k,2],
    `geometry.rotate`'s arithmetic bit for bit. On a pinhole grid the two products are a (1, W) row and an
    (H, 1) column, so each (H, W) plane costs one broadcast add and one add (18 passes over 300k pixels
    fewer than rotating precomputed unit vectors)."""
    h, w = grid.norm.shape
    out = np.empty((3, h, w), np.float64)
    for k in range(3):
        np.add(R[k, 0] * grid.x, R[k, 1] * grid.y, out=out[k])
        out[k] += R[k, 2]
    return out


def to_camera0(T: np.ndarray, grid: _RayGrid, z: np.ndarray) -> np.ndarray:
    """Points z (x, y, 1) of the ToF grid (z: (H, W) planar depth in the ToF frame, float64) in the
    frame T maps them to: z R (x, y, 1) + t, per component (`rotated_rays`), as the (N, 3) transpose of
    a (3, N) buffer so the z-buffer reads contiguous columns (no (N, 3) stacks of 300k rows)."""
    out = rotated_rays(T, grid)
    out *= z
    out += T[:3, 3, None, None]
    return out.reshape(3, -1).T
