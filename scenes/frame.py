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


PASS_KINDS = ("ambient", "multipath")


@dataclass(frozen=True)
class SensorPass:
    """A light-transport image a sensor model asks the renderer for (declared by the model's
    `sensors.base.ModelSpec.passes`, rendered with the frame, carried in `Frame.passes`).

    kind: "ambient" = the scene's own emitters seen in the sensor's band, without the sensor's
        illuminator: per pixel, the in-band spectral irradiance E (W m^-2 nm^-1) on the surface seen
        through the pixel centre, as the radiance a white Lambertian surface there would send back,
        E / pi (W m^-2 sr^-1 nm^-1); the sensor multiplies by the reflectance it sees (datagen.mitsuba.passes
        gives the estimator); 0 where the pixel sees no surface.
    K: the sensor grid's 3x3 intrinsics, row-major (9 floats, this project's pixel-centre convention);
    width, height: the grid; distortion: its Brown-Conrady lens (OpenCV order), () = pinhole;
    T_world_sensor: the sensor's pose, row-major 4x4 (16 floats, OpenCV axes);
    wavelength_nm: the band's centre (the emitters' `scenes.scene.Light.nir` entry it reads);
    "multipath" = the light of the sensor's own illuminator (a point source at the sensor's centre, unit
        intensity in the band) that reaches the surface seen through the pixel after one other surface:
        per modulation frequency f of `modulation_mhz`, the phasor sum over those paths of rho_Q cos(theta_Q)
        / |Q - O|^2 exp(i 2 pi f L / c) (L the whole path length, O -> Q -> P -> O), real and imaginary
        parts as channels (2 per frequency, image (2 K, rows, cols)); the sensor scales it by its exposure
        and the reflectance it sees (datagen.mitsuba.passes).
    spp: samples per pixel of each emitter (a directional light is exact with one), or of bounce
        directions (multipath);
    stride: the pass is rendered at every stride-th pixel of the grid in each direction (the centre pixel
        of each stride x stride block), an image of `shape`; a sensor spreads each value over its block.
    The request is its own key in `Frame.passes`: a model recomputes it from its parameters and the
    frame and looks the image up; two sensors asking the same get one render.
    """

    kind: str
    K: tuple[float, ...]
    width: int
    height: int
    T_world_sensor: tuple[float, ...]
    distortion: tuple[float, ...] = ()
    wavelength_nm: float = 940.0
    spp: int = 4
    stride: int = 1
    modulation_mhz: tuple[float, ...] = ()

    def __post_init__(self):
        if self.kind not in PASS_KINDS:
            raise ValueError(f"sensor pass kind must be one of {PASS_KINDS}, got {self.kind!r}")
        if len(self.K) != 9 or len(self.T_world_sensor) != 16:
            raise ValueError("sensor pass: K must have 9 values and T_world_sensor 16 (row-major)")
        if self.kind == "multipath" and not self.modulation_mhz:
            raise ValueError("sensor pass: a multipath pass needs the sensor's modulation frequencies")
        if self.width < 1 or self.height < 1 or self.spp < 1 or self.stride < 1:
            raise ValueError(f"sensor pass: width, height, spp and stride must be >= 1, got {self.width}, "
                             f"{self.height}, {self.spp}, {self.stride}")

    @staticmethod
    def make(kind: str, K, width: int, height: int, T_world_sensor, distortion=(), **settings) -> SensorPass:
        """A request from arrays (K (3, 3), T (4, 4)); floats are kept exactly, so equal poses give equal keys."""
        return SensorPass(kind, tuple(float(x) for x in np.asarray(K, np.float64).ravel()), int(width), int(height),
                          tuple(float(x) for x in np.asarray(T_world_sensor, np.float64).ravel()),
                          tuple(float(x) for x in distortion), **settings)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the pass image: the grid sampled every `stride` pixels."""
        return -(-self.height // self.stride), -(-self.width // self.stride)

    def sample_pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices of the grid pixels the pass samples (the centre of each block, clipped)."""
        s = self.stride
        return (np.minimum(np.arange(self.shape[0]) * s + s // 2, self.height - 1),
                np.minimum(np.arange(self.shape[1]) * s + s // 2, self.width - 1))

    def spread(self, image: np.ndarray) -> np.ndarray:
        """A pass image (`shape`) on the full grid: each value over its stride x stride block."""
        s = self.stride
        if s == 1:
            return image
        return np.repeat(np.repeat(image, s, axis=0), s, axis=1)[:self.height, :self.width]

    @property
    def K_matrix(self) -> np.ndarray:
        return np.array(self.K, np.float64).reshape(3, 3)

    @property
    def pose(self) -> np.ndarray:
        return np.array(self.T_world_sensor, np.float64).reshape(4, 4)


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
    passes: `SensorPass` -> float32 image of that pass (its `shape`, or (channels, *shape) for a multipath
        pass), what the renderer made for the
        sensors that asked (`datagen.sample.SampleMaker`); empty when none was asked for or the
        frame was not rendered (a frame rebuilt from a shard, a test's analytic frame): a model then
        runs without it and its docstring says what it omits.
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
    passes: dict[SensorPass, np.ndarray] = field(default_factory=dict)

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])
