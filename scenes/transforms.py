"""Rigid transforms and camera poses (world: right-handed, +z up; cameras: OpenCV x right, y down, z forward)."""

from __future__ import annotations

import numpy as np


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def pose(t=(0.0, 0.0, 0.0), R: np.ndarray | None = None) -> np.ndarray:
    """4x4 T_world_obj from a rotation (3x3, default identity) and translation (metres)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def camera_look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam (OpenCV axes) of a camera at `eye` looking at `target`; image "up" is as close
    to world `up` as possible (camera -y toward `up`). `up` must not be parallel to the view."""
    eye = np.asarray(eye, np.float64)
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, np.float64))  # right = forward x up
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("camera_look_at: up vector parallel to the viewing direction")
    x /= n
    y = np.cross(z, x)  # down
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def camera_top_down(eye, yaw: float = 0.0, tilt_x: float = 0.0, tilt_y: float = 0.0) -> np.ndarray:
    """T_world_cam of a camera at `eye` looking straight down (-z world), image x along world
    (cos yaw, sin yaw, 0), then tilted by small angles about its own x and y axes (radians)."""
    # Looking down: cam z = -world z, cam x = world x, cam y = -world y (right-handed: x cross y = z).
    R0 = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    R = rot_z(yaw) @ R0 @ rot_x(tilt_x) @ rot_y(tilt_y)
    return pose(eye, R)


def camera_forward(eye, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """T_world_cam of a camera at `eye` looking horizontally along world (cos yaw, sin yaw, 0),
    then pitched (positive = down) and rolled about its optical axis (radians)."""
    # Level camera looking along world +x: cam z = +x, cam x = -y (right), cam y = -z (down).
    R0 = np.array([[0.0, 0, 1], [-1.0, 0, 0], [0, -1.0, 0]])
    R = rot_z(yaw) @ R0 @ rot_x(-pitch) @ rot_z(roll)
    return pose(eye, R)
