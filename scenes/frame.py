"""Renderer output types shared by `datagen/` (producer) and `sensors/` (consumer).

Nothing here imports a renderer: `sensors/` reads a `Frame` and casts new rays through the
`RayCaster` protocol, which `datagen/` implements with Mitsuba and tests implement with trimesh or
analytic geometry (`scenes.raycast`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from scenes.geometry import pixel_rays, project_points  # noqa: F401 - re-exported: their home is scenes.geometry


@dataclass
class RayHits:
    """Result of casting N rays.

    range: (N,) float32 distance in metres from the ray origin to the hit along the (unit)
        direction; 0 where `hit` is False.
    hit: (N,) bool.
    instance: (N,) int32 instance id, 0 where nothing was hit.
    semantic: (N,) int32 semantic class, 0 where nothing was hit.
    normal: (N, 3) float32 unit geometric normal in world coordinates, facing the ray origin
        (dot(normal, direction) <= 0); zeros where nothing was hit.
    nir_reflectance: (N,) float32 NIR reflectance of the hit material; 0 where nothing was hit.
    roughness, metallic: (N,) float32 of the hit material (its NIR-band roughness,
        `Material.sensor_roughness`), or None when the caster does not know them (then a sensor looks
        them up in the scene behind the caster, `sensors.tof_radiometry`).
    """

    range: np.ndarray
    hit: np.ndarray
    instance: np.ndarray
    semantic: np.ndarray
    normal: np.ndarray
    nir_reflectance: np.ndarray
    roughness: np.ndarray | None = None
    metallic: np.ndarray | None = None


class RayCaster(Protocol):
    """Casts rays into the scene a `Frame` was rendered from."""

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """origins, directions: (N, 3) float world coordinates; directions need not be
        normalized (implementations normalize them). Returns one `RayHits` of length N."""
        ...


@dataclass
class Frame:
    """One rendered view (camera `camera` of a `Scene`).

    rgb: (H, W, 3) uint8 sRGB.
    depth: (H, W) float32 planar z along the optical axis in metres through the pixel centre;
        0 = no hit (background / beyond far clip).
    normal: (H, W, 3) float32 unit normal in the camera (OpenCV) frame, facing the camera.
    instance: (H, W) int32, 0 = background.
    semantic: (H, W) int32, 0 = background.
    nir_reflectance: (H, W) float32 in [0, 1].
    K: (3, 3) float64 intrinsics (pixel-centre convention of scenes.scene).
    T_world_cam: (4, 4) float64 camera -> world (OpenCV camera frame).
    raycaster: casts new rays in the same scene (world coordinates).
    rig: sensor name -> 4x4 T_world_sensor, copied from the scene.
    distortion: camera 0's Brown-Conrady coefficients (OpenCV order, `scenes.distortion`), () for a
        pinhole; sensors project into camera 0 through them.
    roughness, metallic: (H, W) float32 of each pixel's material (roughness is the NIR-band
        `Material.sensor_roughness`), or None: then sensors look them up in the scene behind
        `raycaster` (a frame rebuilt from a shard carries them when the shard stores them).
    """

    rgb: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    instance: np.ndarray
    semantic: np.ndarray
    nir_reflectance: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    raycaster: RayCaster | None = None
    rig: dict[str, np.ndarray] = field(default_factory=dict)
    scene_name: str = ""
    roughness: np.ndarray | None = None
    metallic: np.ndarray | None = None
    distortion: tuple[float, ...] = ()

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])
