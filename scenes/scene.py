"""Renderer-free scene description: shapes, materials, lights, cameras and sensor rigs.

Everything here is plain data (numpy arrays and Python scalars) so that a scene serializes to
JSON exactly and deterministically (`Scene.to_json`), and so that `sensors/` and `trainer/` can
use it without any renderer.

Conventions (see DESIGN.md):
- Units are metres; world frame is right-handed with +z up.
- Poses are 4x4 homogeneous `T_world_obj` matrices (object -> world).
- Cameras use OpenCV's frame (x right, y down, z forward). `K` is in pixels with the pixel-centre
  convention "pixel (u, v) covers [u, u+1) x [v, v+1) and its centre is at (u + 0.5, v + 0.5)",
  i.e. a ray through pixel column c, row r has image coordinates (c + 0.5, r + 0.5).
- Primitive shapes are centred at their object origin:
    box        size = (sx, sy, sz) full edge lengths along the object's x, y, z
    cylinder   size = (radius, radius, height), axis along object z
    sphere     size = (radius, radius, radius)
    rectangle  size = (sx, sy, 0), lies in the object's z = 0 plane, normal +z
    mesh       vertices (V, 3) float64 and faces (F, 3) int64 in object coordinates; optional `uv` (V, 2)
               texture coordinates for an image texture (u along bitmap columns, v along rows from the top)
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scenes.texture_kinds import IMAGE_TEXTURE, TEXTURE_KINDS

SHAPE_KINDS = ("box", "cylinder", "sphere", "rectangle", "mesh")
LIGHT_KINDS = ("area", "point", "directional", "constant")
NIR_BANDS_NM = (850.0, 940.0)  # the ToF bands a Light's `nir` gives (the two LED / VCSEL lines ToFs use)


def _tolist(a: Any) -> Any:
    if isinstance(a, np.ndarray):
        return a.tolist()
    return a


@dataclass(frozen=True)
class Material:
    """Surface appearance in the visible band plus the sensor-band reflectance.

    albedo: linear-RGB diffuse reflectance in [0, 1] (base colour).
    roughness: GGX roughness in [0, 1] (principled BSDF convention).
    metallic: principled metallic weight in [0, 1].
    nir_reflectance: diffuse (Lambertian-equivalent) reflectance at the active sensor's
        wavelength (ToF ~850-940 nm, LiDAR ~905 nm), in [0, 1]. This is what a ToF/LiDAR sees and
        is deliberately independent of `albedo`: black dyes may be black in RGB and still bright in
        NIR (carbon-free dyes) or black in both (carbon black). See scenes/builtin_materials.py.
    texture: optional procedural texture, a dict with "kind" in {"checker", "noise", "stripes"}
        plus its parameters (e.g. {"kind": "checker", "scale": 0.05, "albedo2": [r, g, b]}).
    name: material-table entry this was drawn from (for provenance).
    nir_roughness: GGX roughness the active sensor (ToF/LiDAR, NIR) sees at its pixel footprint,
        when it differs from the visible `roughness` (docs/materials.md, "NIR roughness"); None =
        same as `roughness`. Serialized only when set, so other materials' JSON is unchanged.
    """

    name: str
    albedo: tuple[float, float, float]
    nir_reflectance: float
    roughness: float = 0.8
    metallic: float = 0.0
    texture: dict | None = None
    nir_roughness: float | None = None

    @property
    def sensor_roughness(self) -> float:
        """The roughness an NIR active sensor sees: `nir_roughness` when set, else `roughness`."""
        return self.roughness if self.nir_roughness is None else self.nir_roughness

    def to_dict(self) -> dict:
        # written out rather than `dataclasses.asdict` (its recursive deep copy was ~3 ms of a warehouse
        # scene's JSON per frame); the same keys and values, and the texture dict is still a copy
        d = {"name": self.name, "albedo": list(self.albedo), "nir_reflectance": self.nir_reflectance,
             "roughness": self.roughness, "metallic": self.metallic,
             "texture": None if self.texture is None else copy.deepcopy(self.texture)}
        if self.nir_roughness is not None:
            d["nir_roughness"] = self.nir_roughness
        return d

    @staticmethod
    def from_dict(d: dict) -> Material:
        return Material(
            name=d["name"],
            albedo=tuple(float(x) for x in d["albedo"]),
            nir_reflectance=float(d["nir_reflectance"]),
            roughness=float(d.get("roughness", 0.8)),
            metallic=float(d.get("metallic", 0.0)),
            texture=d.get("texture"),
            nir_roughness=None if d.get("nir_roughness") is None else float(d["nir_roughness"]),
        )


@dataclass
class Shape:
    """One object instance.

    instance_id: >= 1, unique within the scene (0 is reserved for background / no hit).
    semantic: integer class id, see scenes/semantic_classes.py SEMANTIC_CLASSES.
    """

    kind: str
    pose: np.ndarray  # (4, 4) T_world_obj
    size: tuple[float, float, float]
    material: Material
    instance_id: int
    semantic: int
    vertices: np.ndarray | None = None  # mesh only, (V, 3) object coordinates
    faces: np.ndarray | None = None  # mesh only, (F, 3)
    name: str = ""
    # Instance id of the object this shape is a part of (a label or tape strip on a package, a
    # wheel of a car), 0 = standalone. Lets consumers merge part masks into object masks.
    parent_id: int = 0
    uv: np.ndarray | None = None  # mesh only, (V, 2): texture coordinates of an imported mesh (image texture)

    def to_dict(self) -> dict:
        d = {
            "kind": self.kind,
            "name": self.name,
            "parent_id": int(self.parent_id),
            "pose": _tolist(np.asarray(self.pose, dtype=np.float64)),
            "size": [float(s) for s in self.size],
            "material": self.material.to_dict(),
            "instance_id": int(self.instance_id),
            "semantic": int(self.semantic),
            "vertices": None if self.vertices is None else _tolist(np.asarray(self.vertices, np.float64)),
            "faces": None if self.faces is None else _tolist(np.asarray(self.faces, np.int64)),
        }
        if self.uv is not None:  # only imported meshes carry it: procedural scenes serialize as before
            d["uv"] = _tolist(np.asarray(self.uv, np.float64))
        return d

    @staticmethod
    def from_dict(d: dict) -> Shape:
        return Shape(
            kind=d["kind"],
            name=d.get("name", ""),
            pose=np.asarray(d["pose"], dtype=np.float64),
            size=tuple(float(s) for s in d["size"]),
            material=Material.from_dict(d["material"]),
            instance_id=int(d["instance_id"]),
            semantic=int(d["semantic"]),
            vertices=None if d.get("vertices") is None else np.asarray(d["vertices"], np.float64),
            faces=None if d.get("faces") is None else np.asarray(d["faces"], np.int64),
            parent_id=int(d.get("parent_id", 0)),
            uv=None if d.get("uv") is None else np.asarray(d["uv"], np.float64),
        )

    def validate(self) -> None:
        """Raise ValueError naming the shape when it cannot be rendered: an unknown texture kind (image
        textures only on meshes), a
        non-finite or singular pose, a non-positive size (rectangles: x, y; meshes: none), an
        instance id < 1, or mesh vertices / faces that are missing, mis-shaped, out of range or
        non-finite."""
        tex = self.material.texture
        kinds = TEXTURE_KINDS + ((IMAGE_TEXTURE,) if self.kind == "mesh" else ())
        if tex and tex.get("kind") not in kinds:
            raise ValueError(f"shape {self.name!r}: unknown texture kind {tex.get('kind')!r} "
                             f"for a {self.kind} ({', '.join(kinds)})")
        T = np.asarray(self.pose, np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"shape {self.name!r} (instance {self.instance_id}): pose must be a finite 4x4 matrix")
        if abs(np.linalg.det(T[:3, :3])) < 1e-12:
            raise ValueError(f"shape {self.name!r} (instance {self.instance_id}): pose rotation is singular")
        size = np.asarray(self.size, np.float64)
        need = 2 if self.kind == "rectangle" else (0 if self.kind == "mesh" else 3)
        if not np.isfinite(size).all() or (need and (size[:need] <= 0).any()):
            raise ValueError(f"shape {self.name!r} (instance {self.instance_id}) of kind {self.kind!r}: "
                             f"size must be positive, got {tuple(self.size)}")
        if self.instance_id < 1:
            raise ValueError(f"shape {self.name!r}: instance_id must be >= 1 (0 is background), "
                             f"got {self.instance_id}")
        if self.kind == "mesh":
            self._validate_mesh()

    def _validate_mesh(self) -> None:
        where = f"shape {self.name!r} (instance {self.instance_id})"
        if self.vertices is None or self.faces is None:
            raise ValueError(f"{where}: kind 'mesh' needs vertices and faces")
        v = np.asarray(self.vertices, np.float64)
        f = np.asarray(self.faces, np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"{where}: mesh vertices must be (V, 3) and faces (F, 3) with F >= 1, "
                             f"got {v.shape} and {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"{where}: face index out of range [0, {len(v)})")
        if not np.isfinite(v).all():
            raise ValueError(f"{where}: mesh vertices contain NaN/inf")


@dataclass
class Light:
    """Light source, radiometric quantities in linear RGB.

    area: a rectangle emitter, `pose` places a rectangle of `size` (sx, sy) emitting along its +z
        normal; `radiance` in W/(m^2 sr) per channel.
    point: at pose translation, `intensity` in W/sr per channel.
    constant: uniform environment, `radiance`.
    directional: along the pose's +z axis, `irradiance` stored in `radiance`.

    weight: this light's share of the renderer's light samples relative to the scene's other lights
        (Mitsuba's emitter `sampling_weight`; > 0). It changes only the Monte Carlo noise, never the
        image's expectation: generators give bright lights more samples (e.g. weights proportional to
        the emitted power, radiance x area for panels).
    nir: the light in the ToF bands, at NIR_BANDS_NM (850 and 940 nm), in physical spectral units
        whatever the scene's visible scale: W/(m^2 sr nm) for area and constant lights, W/(m^2 nm)
        (irradiance) for directional, W/(sr nm) for point; () = no emission there known (scenes made
        before it; the renderer's ambient pass then sees no light from it). The generators set it from
        their config's `lights.nir` (docs/tof.md, "Ambient light", gives the values and sources). Only
        the RGB path tracer ignores it; written to JSON only when set.
    """

    kind: str
    pose: np.ndarray
    radiance: tuple[float, float, float]
    size: tuple[float, float] = (1.0, 1.0)
    weight: float = 1.0
    nir: tuple[float, ...] = ()

    def __post_init__(self):
        if self.nir and (len(self.nir) != len(NIR_BANDS_NM) or not all(np.isfinite(x) and x >= 0 for x in self.nir)):
            raise ValueError(f"light nir must be () or {len(NIR_BANDS_NM)} finite values >= 0 (at "
                             f"{', '.join(f'{b:g}' for b in NIR_BANDS_NM)} nm), got {self.nir}")

    def nir_at(self, wavelength_nm: float) -> float:
        """This light's `nir` value at one of NIR_BANDS_NM (0 when it has none)."""
        if not self.nir:
            return 0.0
        return float(self.nir[NIR_BANDS_NM.index(float(wavelength_nm))])

    def to_dict(self) -> dict:
        d = {
            "kind": self.kind,
            "pose": _tolist(np.asarray(self.pose, np.float64)),
            "radiance": [float(x) for x in self.radiance],
            "size": [float(x) for x in self.size],
            "weight": float(self.weight),
        }
        if self.nir:
            d["nir"] = [float(x) for x in self.nir]
        return d

    @staticmethod
    def from_dict(d: dict) -> Light:
        return Light(
            kind=d["kind"],
            pose=np.asarray(d["pose"], np.float64),
            radiance=tuple(float(x) for x in d["radiance"]),
            size=tuple(float(x) for x in d["size"]),
            weight=float(d.get("weight", 1.0)),  # scenes stored before lights had weights sampled uniformly
            nir=tuple(float(x) for x in d.get("nir", ())),  # scenes stored before it: none
        )


@dataclass
class Camera:
    """Pinhole camera in OpenCV convention, optionally with a Brown-Conrady lens.

    K: (3, 3) intrinsics in pixels (pixel-centre convention in the module docstring).
    distortion: Brown-Conrady coefficients in OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6]]) with
        this project's K (`scenes.distortion`, whose `k_from_opencv` converts a calibrated OpenCV K);
        () = an ideal pinhole. Pixel (c, r) then looks along the undistorted ray of (c + 0.5, r + 0.5).
        Serialized only when set, so pinhole cameras' JSON is unchanged.
    T_world_cam: (4, 4) camera -> world; the camera looks along its +z, image x along +x,
        image y (rows, downward) along +y.
    width, height: resolution in pixels.
    near, far: clip distances in metres used by the renderer.
    """

    name: str
    K: np.ndarray
    T_world_cam: np.ndarray
    width: int
    height: int
    near: float = 0.01
    far: float = 1000.0
    distortion: tuple[float, ...] = ()

    def to_dict(self) -> dict:
        d = {
            "name": self.name,
            "K": _tolist(np.asarray(self.K, np.float64)),
            "T_world_cam": _tolist(np.asarray(self.T_world_cam, np.float64)),
            "width": int(self.width),
            "height": int(self.height),
            "near": float(self.near),
            "far": float(self.far),
        }
        if self.distortion:  # only a lens with distortion writes the key (pinhole JSON unchanged)
            d["distortion"] = [float(c) for c in self.distortion]
        return d

    @staticmethod
    def from_dict(d: dict) -> Camera:
        return Camera(
            name=d["name"],
            K=np.asarray(d["K"], np.float64),
            T_world_cam=np.asarray(d["T_world_cam"], np.float64),
            width=int(d["width"]),
            height=int(d["height"]),
            near=float(d.get("near", 0.01)),
            far=float(d.get("far", 1000.0)),
            distortion=tuple(float(c) for c in d.get("distortion", ())),
        )

    def validate(self) -> None:
        """Raise ValueError naming the camera unless K is a finite intrinsic matrix (fx, fy > 0,
        K[2, 2] = 1), T_world_cam a finite pose with an orthonormal right-handed rotation, the
        resolution at least 1 x 1, and `distortion` 0, 4, 5 or 8 finite coefficients that are
        invertible over the image (checked along its outer edge, where a fold-over shows first)."""
        K = np.asarray(self.K, np.float64)
        T = np.asarray(self.T_world_cam, np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1:
            raise ValueError(f"camera {self.name!r}: K must be a finite 3x3 intrinsic matrix with fx, fy > 0 and "
                             f"K[2,2] = 1, got {K.tolist()}")
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"camera {self.name!r}: T_world_cam must be a finite 4x4 matrix")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError(f"camera {self.name!r}: T_world_cam rotation must be orthonormal and right-handed")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"camera {self.name!r}: resolution must be >= 1x1, got {self.width}x{self.height}")
        if self.distortion:
            from scenes import distortion as lens

            try:
                lens.check_distortion(self.distortion, "distortion")
                lens.unproject(lens.image_border(int(self.width), int(self.height)), K, self.distortion)
            except ValueError as e:
                raise ValueError(f"camera {self.name!r}: {e}") from None


@dataclass
class Scene:
    """A full scene. `rig` maps sensor names (e.g. "lidar", "tof") to 4x4 `T_world_sensor`
    poses; a sensor without a rig entry is co-located with camera 0."""

    name: str
    seed: int
    shapes: list[Shape]
    lights: list[Light]
    cameras: list[Camera]
    rig: dict[str, np.ndarray] = field(default_factory=dict)
    params: dict = field(default_factory=dict)  # the resolved generator config (provenance)
    # Upper bound on the number of shapes of each kind that this scene's config can ever produce
    # (same for every seed), so a renderer can preallocate fixed pools; {} = unknown.
    max_shapes: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "seed": int(self.seed),
            "shapes": [s.to_dict() for s in self.shapes],
            "lights": [light.to_dict() for light in self.lights],
            "cameras": [c.to_dict() for c in self.cameras],
            "rig": {k: _tolist(np.asarray(v, np.float64)) for k, v in sorted(self.rig.items())},
            "params": self.params,
            "max_shapes": {k: int(v) for k, v in sorted(self.max_shapes.items())},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @staticmethod
    def from_dict(d: dict) -> Scene:
        return Scene(
            name=d["name"],
            seed=int(d["seed"]),
            shapes=[Shape.from_dict(s) for s in d["shapes"]],
            lights=[Light.from_dict(x) for x in d["lights"]],
            cameras=[Camera.from_dict(c) for c in d["cameras"]],
            rig={k: np.asarray(v, np.float64) for k, v in d.get("rig", {}).items()},
            params=d.get("params", {}),
            max_shapes={k: int(v) for k, v in d.get("max_shapes", {}).items()},
        )

    @staticmethod
    def from_json(s: str) -> Scene:
        return Scene.from_dict(json.loads(s))

    def instance_table(self) -> dict[int, Shape]:
        return {s.instance_id: s for s in self.shapes}
