"""`scenes.Scene` -> a loaded Mitsuba 3 scene, kept alive and edited in place between frames.

Why a pool: Dr.Jit compiles one LLVM kernel per scene *structure* (which shapes, BSDFs and emitters
exist, and their registry ids). Loading a fresh scene whose object count differs from the last one
recompiles every frame (0.5-0.7 s, shared/reference/mitsuba.md sec. 10.2). So a `LoadedScene` is
built for a `StructureKey` (a number of shape *slots* of each kind and emitters of each light kind),
and each new `Scene` is written into it with `mi.traverse` parameter updates, which do not recompile.
Unused slots are parked: a 1 mm triangle / sphere 10 km below the origin, and their registry ids
map to "no object" in the id tables, so no query ever reports them.

Capacities are tight on purpose. Dr.Jit dispatches BSDF/shape calls over every live instance, so
pool size costs time on every frame (measured at 640x480, spp 4: 0.32 s CPU with 32 slots, 0.63 s
with 256, 1.8 s with 1024, and 2x slower with a second idle copy of the scene alive). Hence
`_bucket` (next power of two >= n + 1, at least 8), one live structure per `ScenePool` by default,
reuse while a scene fits and the pool has at most 3x (+ 16) the slots the scene would get alone,
and growth to the union of the old and new capacities (hysteresis: over 150 generated frames this
rebuilt 7 times for warehouse_black, 12 for indoor_room, once for street). A frame rendered into a larger
pool is bit-identical to one rendered into a tight pool (tests/test_render.py).

Slots (one BSDF and one texture each):
- "mesh": boxes (24 vertices, flat faces), rectangles (2 triangles) and triangle meshes, all as
  `mi.Mesh` written in world coordinates; exact planar geometry for boxes and rectangles.
- "sphere": Mitsuba's analytic sphere.
- "cylinder": Mitsuba's analytic (open) cylinder plus two analytic disks as end caps.

Every slot's BSDF is a one-sided `principled` with a `bitmap` base colour of fixed resolution
`TEXTURE_RES` (so texture edits never change the kernel); `Material.roughness` and `.metallic` map
to the principled parameters of the same name. Procedural textures (scenes/materials.py: checker,
stripes, noise; pattern in metres on the surface) are baked into one repeating tile and mapped with
mesh texture coordinates = surface coordinates / tile size; analytic shapes bake their whole
surface into the bitmap (Mitsuba's uv parametrization). Imported meshes with an image texture (a GLB's
base colour, `scenes.assets`) use their own `Shape.uv` and the image area-averaged to the slot bitmap.

Lights: area -> an emitting `rectangle` (emits along its +z); point; constant -> `constant` env;
directional -> `directional` along the pose's +z. Emitters are pooled per kind as well; unused ones
are black with sampling weight 0, so they take no emitter samples (verified: identical image to a
scene without them). Area-light panels are flagged "pass-through" for the G-buffer: geometry
queries look through them (they are not part of `Scene.shapes`, so no ground-truth consumer knows
them).

Registry ids (JIT variants) or shape ids (scalar) map to slots, and slots to the current scene's
instance id, semantic class and NIR reflectance (`id_tables`), as the reference recommends
(sec. 6): `scene.shapes()` order is not dict order.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from scenes.scene import Camera, Light, Material, Scene, Shape

TEXTURE_RES = 64  # texels per side of every slot's base-colour bitmap
PARK_POINT = np.array([0.0, 0.0, -1.0e4])  # where unused slots wait (metres, world)
PARK_SIZE = 1.0e-3  # metres
CREASE_COS = math.cos(math.radians(45.0))  # meshes: shading normals are smoothed below this angle
MIN_ROUGHNESS = 0.02  # principled GGX with alpha ~ 0 is a near-delta lobe: noisy and slow to converge
MAX_DEPTH = 6  # path length; 6 bounces as in the reference benchmark (sec. 10.1)

MESH_KINDS = ("box", "rectangle", "mesh")
SLOT_KINDS = ("mesh", "sphere", "cylinder")
CLS_NONE, CLS_OBJECT, CLS_PASS = 0, 1, 2  # per-shape query class: miss, scene object, look through


def slot_kind(shape_kind: str) -> str:
    if shape_kind in MESH_KINDS:
        return "mesh"
    if shape_kind in ("sphere", "cylinder"):
        return shape_kind
    raise ValueError(f"shape kind {shape_kind!r} is not supported by the Mitsuba renderer "
                     f"(supported: {', '.join(MESH_KINDS + ('sphere', 'cylinder'))})")


def _bucket(n: int) -> int:
    """Slot capacity for n shapes: 0 for none, else the next power of two >= max(n + 1, 8), so that
    nearby counts share one compiled structure."""
    return 0 if n == 0 else max(8, 1 << int(math.ceil(math.log2(n + 1))))


def _light_bucket(n: int) -> int:
    """Emitter capacity for n lights of one kind: 0, 1, 2, 4, 8, ... (parked ones get sampling weight 0)."""
    return 0 if n == 0 else 1 << int(math.ceil(math.log2(n)))


LIGHT_KINDS = ("area", "point", "directional", "constant")


@dataclass(frozen=True)
class StructureKey:
    """What a compiled kernel depends on: slot capacities per shape kind and emitter capacities per
    light kind (`needs` gives a scene's exact counts, `for_scene` the capacities to build)."""

    n_mesh: int
    n_sphere: int
    n_cylinder: int
    n_area: int
    n_point: int
    n_directional: int
    n_constant: int

    @staticmethod
    def needs(scene: Scene) -> StructureKey:
        counts = dict.fromkeys(SLOT_KINDS + LIGHT_KINDS, 0)
        for s in scene.shapes:
            counts[slot_kind(s.kind)] += 1
        for light in scene.lights:
            if light.kind not in LIGHT_KINDS:
                raise ValueError(f"scene {scene.name!r}: light kind {light.kind!r} is not supported "
                                 f"({', '.join(LIGHT_KINDS)})")
            counts[light.kind] += 1
        if counts["constant"] > 1:
            raise ValueError(f"scene {scene.name!r}: at most one 'constant' (environment) light, "
                             f"got {counts['constant']}")
        if not scene.lights:
            raise ValueError(f"scene {scene.name!r} has no lights; its RGB would be black")
        return StructureKey(*(counts[k] for k in SLOT_KINDS + LIGHT_KINDS))

    @staticmethod
    def for_scene(scene: Scene) -> StructureKey:
        n = StructureKey.needs(scene)
        return StructureKey(_bucket(n.n_mesh), _bucket(n.n_sphere), _bucket(n.n_cylinder), _light_bucket(n.n_area),
                            _light_bucket(n.n_point), _light_bucket(n.n_directional), n.n_constant)

    def fits(self, need: StructureKey) -> bool:
        return all(a >= b for a, b in zip(self._counts(), need._counts()))

    def slots(self) -> int:
        return self.n_mesh + self.n_sphere + self.n_cylinder

    def wasteful_for(self, target: StructureKey) -> bool:
        """True when this structure holds more than three times the shape slots (+ 16) of `target` (the
        capacities a scene would get on its own): dispatch cost grows with every live shape/BSDF
        instance (Dr.Jit vcalls), so oversized pools slow every frame."""
        return self.slots() > 3 * target.slots() + 16

    def union(self, other: StructureKey) -> StructureKey:
        return StructureKey(*(max(a, b) for a, b in zip(self._counts(), other._counts())))

    def _counts(self) -> tuple[int, ...]:
        return (self.n_mesh, self.n_sphere, self.n_cylinder, self.n_area, self.n_point, self.n_directional,
                self.n_constant)


# --------------------------------------------------------------------------------------------------
# numpy geometry and textures (renderer-independent helpers)
# --------------------------------------------------------------------------------------------------

@dataclass
class MeshData:
    """Triangles in world coordinates: positions (V, 3), shading normals (V, 3), uv (V, 2), faces (F, 3)."""

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    faces: np.ndarray


def _box_local(size) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """24-vertex box centred at the origin: positions, normals, surface coordinates (metres, the
    scenes/materials.py convention: faces normal to z use (x, y), to x use (y, z), to y use (x, z)),
    faces wound counter-clockwise seen from outside."""
    half = np.asarray(size, np.float64) / 2.0
    pos, nrm, st, faces = [], [], [], []
    uv_axes = {0: (1, 2), 1: (0, 2), 2: (0, 1)}
    for ax in range(3):
        a, b = uv_axes[ax]
        for sgn in (-1.0, 1.0):
            base = len(pos)
            for ca, cb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[ax] = sgn * half[ax]
                p[a] = ca * half[a]
                p[b] = cb * half[b]
                pos.append(p)
                n = np.zeros(3)
                n[ax] = sgn
                nrm.append(n)
                st.append((p[a] + half[a], p[b] + half[b]))
            # (a, b, ax) is right-handed for ax = 0 and 2, left-handed for ax = 1
            ccw = (sgn > 0) == (ax != 1)
            tri = [[0, 1, 2], [0, 2, 3]] if ccw else [[0, 2, 1], [0, 3, 2]]
            faces += [[base + i for i in t] for t in tri]
    return np.array(pos), np.array(nrm), np.array(st), np.array(faces, np.int64)


def _rectangle_local(size):
    hx, hy = size[0] / 2.0, size[1] / 2.0
    pos = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], np.float64)
    nrm = np.tile([0.0, 0.0, 1.0], (4, 1))
    st = pos[:, :2] + [hx, hy]
    return pos, nrm, st, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def _orient_faces(v: np.ndarray, f: np.ndarray, eye_obj: np.ndarray) -> np.ndarray:
    """Faces wound so that their front side is the visible one (Mitsuba's principled BSDF is
    one-sided): closed meshes (every edge shared by exactly two faces) get outward winding by the sign
    of their enclosed volume; open sheets turn each face toward camera 0's centre."""
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    tri = v[f]
    if (counts == 2).all():
        volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
        return f[:, [0, 2, 1]] if volume < 0 else f
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    away = np.einsum("ij,ij->i", fn, eye_obj - tri.mean(axis=1)) < 0
    return np.where(away[:, None], f[:, [0, 2, 1]], f)


def _mesh_local(shape: Shape, eye_obj: np.ndarray):
    """Unindexed triangles (3 vertices per face) with crease-aware shading normals: a corner takes the
    area-weighted vertex normal unless that deviates more than 45 degrees from its face normal (then
    the face normal), so deformed bags shade smoothly while folds stay sharp."""
    if shape.vertices is None or shape.faces is None:
        raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}): kind 'mesh' needs vertices and faces")
    v = np.asarray(shape.vertices, np.float64)
    f = np.asarray(shape.faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}): mesh vertices must be (V, 3) and "
                         f"faces (F, 3) with F >= 1, got {v.shape} and {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}): face index out of range [0, {len(v)})")
    if not np.isfinite(v).all():
        raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}): mesh vertices contain NaN/inf")
    f = _orient_faces(v, f, eye_obj)
    tri = v[f]  # (F, 3, 3)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-30)
    fnu = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
    corner_n = vn[f]  # (F, 3, 3)
    sharp = np.einsum("fkc,fc->fk", corner_n, fnu) < CREASE_COS
    corner_n = np.where(sharp[..., None], fnu[:, None, :], corner_n)
    pos = tri.reshape(-1, 3)
    nrm = corner_n.reshape(-1, 3)
    tex = shape.material.texture
    if tex and tex.get("kind") == "image":  # an imported mesh's own texture coordinates
        if shape.uv is None or np.shape(shape.uv) != (len(v), 2):
            raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}): an image texture needs uv (V, 2)")
        st = np.asarray(shape.uv, np.float64)[f].reshape(-1, 2)
    else:
        st = pos[:, :2].copy()  # materials.py convention: meshes use object (x, y)
    faces = np.arange(len(pos), dtype=np.int64).reshape(-1, 3)
    return pos, nrm, st, faces


def mesh_data(shape: Shape, tile_m: float, eye: np.ndarray | None = None) -> MeshData:
    """World-space triangles of a box / rectangle / mesh shape; uv = surface coordinates / tile_m.
    Boxes are wound outward; rectangles and open meshes turn their front side toward `eye` (camera
    0's centre, world) because the BSDFs are one-sided."""
    _check_shape(shape)
    T = np.asarray(shape.pose, np.float64)
    eye_obj = (np.linalg.inv(T) @ np.append(np.zeros(3) if eye is None else np.asarray(eye, np.float64), 1.0))[:3]
    if shape.kind == "box":
        pos, nrm, st, faces = _box_local(shape.size)
    elif shape.kind == "rectangle":
        pos, nrm, st, faces = _rectangle_local(shape.size)
        if eye_obj[2] < 0:  # the camera is behind the +z face
            nrm, faces = -nrm, faces[:, [0, 2, 1]]
    else:
        pos, nrm, st, faces = _mesh_local(shape, eye_obj)
    R, t = T[:3, :3], T[:3, 3]
    nmat = np.linalg.inv(R).T  # normals transform with the inverse transpose (poses may carry scale)
    wn = nrm @ nmat.T
    wn /= np.maximum(np.linalg.norm(wn, axis=1, keepdims=True), 1e-30)
    return MeshData(pos @ R.T + t, wn, st / tile_m, faces)


def _check_shape(shape: Shape) -> None:
    T = np.asarray(shape.pose, np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}): pose must be a finite 4x4 matrix")
    if abs(np.linalg.det(T[:3, :3])) < 1e-12:
        raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}): pose rotation is singular")
    size = np.asarray(shape.size, np.float64)
    need = 2 if shape.kind == "rectangle" else (0 if shape.kind == "mesh" else 3)
    if not np.isfinite(size).all() or (need and (size[:need] <= 0).any()):
        raise ValueError(f"shape {shape.name!r} (instance {shape.instance_id}) of kind {shape.kind!r}: "
                         f"size must be positive, got {tuple(shape.size)}")
    if shape.instance_id < 1:
        raise ValueError(f"shape {shape.name!r}: instance_id must be >= 1 (0 is background), got {shape.instance_id}")


def texture_tile_metres(material: Material) -> float:
    """Edge (metres) of the square tile that one slot bitmap holds for mesh shapes."""
    tex = material.texture
    if not tex or tex.get("kind") == "image":  # image: uv already span the bitmap
        return 1.0
    s = float(tex["scale"])
    if not s > 0:
        raise ValueError(f"material {material.name!r}: texture scale must be > 0, got {tex['scale']!r}")
    return {"checker": 2.0 * s, "stripes": s}.get(tex["kind"], 8.0 * s)


def _weights(tex: dict, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    from scenes.materials import texture_weight  # reference pattern (the scenes package owns it)

    return texture_weight(tex, u, v)


def bake_tile(material: Material) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) float32 linear RGB holding one repeating tile of the material's
    pattern (texel centres). Checker and stripes tiles are exact periods; value noise is made
    seamless by the four-copy bilinear cross-fade w(u,v) = sum_{i,j} n(u - iT, v - jT) * weights,
    which equals the pattern's statistics away from the tile centre and tiles without seams."""
    a1 = np.asarray(material.albedo, np.float64)
    if not material.texture:
        return np.broadcast_to(a1.astype(np.float32), (TEXTURE_RES, TEXTURE_RES, 3)).copy()
    tex = material.texture
    T = texture_tile_metres(material)
    c = (np.arange(TEXTURE_RES) + 0.5) * T / TEXTURE_RES
    u, v = np.meshgrid(c, c)  # row index = v, column = u, as Mitsuba's bitmap lookup
    if tex["kind"] == "noise":
        w = (_weights(tex, u, v) * (T - u) * (T - v) + _weights(tex, u - T, v) * u * (T - v)
             + _weights(tex, u - T, v - T) * u * v + _weights(tex, u, v - T) * (T - u) * v) / (T * T)
    else:
        w = _weights(tex, u, v)
    a2 = np.asarray(tex["albedo2"], np.float64)
    return (a1 * (1.0 - w[..., None]) + a2 * w[..., None]).astype(np.float32)


def image_tile(material: Material) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) float32 linear RGB of an imported mesh's image texture (area-averaged
    down to the slot's fixed bitmap size, so the kernel never changes)."""
    import cv2

    from scenes.assets import texture_image

    img = texture_image(material.texture["path"])
    return cv2.resize(img, (TEXTURE_RES, TEXTURE_RES), interpolation=cv2.INTER_AREA).astype(np.float32)


def bake_surface(material: Material, extent_u: float, extent_v: float) -> np.ndarray:
    """Bitmap of the whole (u, v) in [0, extent_u] x [0, extent_v] metres surface (analytic shapes)."""
    a1 = np.asarray(material.albedo, np.float64)
    if not material.texture:
        return np.broadcast_to(a1.astype(np.float32), (TEXTURE_RES, TEXTURE_RES, 3)).copy()
    c = (np.arange(TEXTURE_RES) + 0.5) / TEXTURE_RES
    u, v = np.meshgrid(c * extent_u, c * extent_v)
    w = _weights(material.texture, u, v)[..., None]
    a2 = np.asarray(material.texture["albedo2"], np.float64)
    return (a1 * (1.0 - w) + a2 * w).astype(np.float32)


def camera_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World-space pinhole rays through every pixel centre of `camera` (row-major, H*W):
    origin (3,) float64 and unit directions (H*W, 3) float64, d = R K^-1 [c + 0.5, r + 0.5, 1]."""
    from scenes.frame import pixel_rays

    K = np.asarray(camera.K, np.float64)
    T = np.asarray(camera.T_world_cam, np.float64)
    check_camera(camera)
    d_cam = pixel_rays(K, camera.width, camera.height).reshape(-1, 3)
    d = rotate_rows(d_cam, T[:3, :3])
    d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    return T[:3, 3].copy(), d


def rotate_rows(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rows of v (N, 3) multiplied by the 3x3 matrix R (R @ v_i), element-wise: a BLAS matmul with an
    inner dimension of 3 is slower and its worker threads compete with Dr.Jit's."""
    return v[:, 0:1] * R[:, 0] + v[:, 1:2] * R[:, 1] + v[:, 2:3] * R[:, 2]


def check_camera(camera: Camera) -> None:
    K = np.asarray(camera.K, np.float64)
    T = np.asarray(camera.T_world_cam, np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1:
        raise ValueError(f"camera {camera.name!r}: K must be a finite 3x3 intrinsic matrix with fx, fy > 0 and "
                         f"K[2,2] = 1, got {K.tolist()}")
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"camera {camera.name!r}: T_world_cam must be a finite 4x4 matrix")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"camera {camera.name!r}: T_world_cam rotation must be orthonormal and right-handed")
    if int(camera.width) < 1 or int(camera.height) < 1:
        raise ValueError(f"camera {camera.name!r}: resolution must be >= 1x1, got {camera.width}x{camera.height}")


def perspective_sensor_dict(camera: Camera, spp: int, jitter: bool = True) -> dict:
    """A Mitsuba `perspective` sensor matching an OpenCV camera (used by the scalar fallback, which
    cannot trace rays it builds itself fast enough).

    Mitsuba cameras look along local +z with +y up and image x toward local -x, so
    to_world = T_world_cam @ diag(-1, -1, 1) (a 180-degree turn about z). The horizontal field of
    view comes from fx; the principal point enters as `principal_point_offset_x/y` in units of the
    film size, (W/2 - cx)/W and (H/2 - cy)/H (signs checked against our own rays in
    tests/test_render.py). Mitsuba has square pixels: when fy != fx, the vertical axis follows fx (error
    |fx/fy - 1| in the vertical scale; the caller warns).
    """
    W, H = int(camera.width), int(camera.height)
    K = np.asarray(camera.K, np.float64)
    fx, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    import mitsuba as mi

    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    to_world = mi.ScalarTransform4f(np.asarray(camera.T_world_cam, np.float64) @ flip)
    sampler = {"type": "independent", "sample_count": int(spp)} if jitter else \
        {"type": "stratified", "sample_count": 1, "jitter": False}
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": math.degrees(2.0 * math.atan(W / (2.0 * fx))),
        "principal_point_offset_x": -(cx - W / 2.0) / W,
        "principal_point_offset_y": -(cy - H / 2.0) / H,
        "near_clip": float(min(camera.near, 1e-3)),
        "far_clip": float(camera.far),
        "to_world": to_world,
        "sampler": sampler,
        "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}, "pixel_format": "rgb",
                 "component_format": "float32"},
    }


# --------------------------------------------------------------------------------------------------
# the loaded Mitsuba scene
# --------------------------------------------------------------------------------------------------

def _rigid_scale(T: np.ndarray, sx: float, sy: float, sz: float) -> np.ndarray:
    return T @ np.diag([sx, sy, sz, 1.0])


def _translate(x: float, y: float, z: float) -> np.ndarray:
    M = np.eye(4)
    M[:3, 3] = (x, y, z)
    return M


class LoadedScene:
    """One Mitsuba scene of a fixed `StructureKey`, rewritten for each `Scene` by `apply`."""

    def __init__(self, key: StructureKey, variant: str):
        import mitsuba as mi

        self.key = key
        self.variant = variant
        self.current: Scene | None = None
        self.generation = 0  # bumps on every apply; MitsubaRayCaster uses it to notice reuse
        mi.set_variant(variant)
        park_tile = np.full((TEXTURE_RES, TEXTURE_RES, 3), 0.5, np.float32)
        d: dict = {"type": "scene", "integrator": {"type": "path", "max_depth": MAX_DEPTH}}
        self.slot_names: dict[str, list[str]] = {k: [] for k in SLOT_KINDS}
        self.cap_names: list[tuple[str, str]] = []  # cylinder caps (bottom, top), parallel to slots

        def bsdf():
            tex = {"type": "bitmap", "data": mi.TensorXf(park_tile), "raw": True, "wrap_mode": "repeat"}
            # one-sided principled: twosided() costs ~50 % more per frame (a nested BSDF call); surfaces are
            # oriented toward camera 0 instead (see mesh_data)
            return mi.load_dict({"type": "principled", "base_color": tex, "roughness": 0.5, "metallic": 0.0,
                                 "specular": 0.5})

        for i in range(key.n_mesh):
            name = f"mesh_{i:04d}"
            props = mi.Properties()
            props["bsdf"] = bsdf()
            d[name] = mi.Mesh(name, 3, 1, props, True, True)
            self.slot_names["mesh"].append(name)
        for i in range(key.n_sphere):
            name = f"sphere_{i:04d}"
            d[name] = {"type": "sphere", "bsdf": bsdf(), "to_world": self._park_transform()}
            self.slot_names["sphere"].append(name)
        for i in range(key.n_cylinder):
            name = f"cylinder_{i:04d}"
            b = bsdf()
            d[name] = {"type": "cylinder", "bsdf": b, "to_world": self._park_transform()}
            d[name + "_cap0"] = {"type": "disk", "bsdf": b, "to_world": self._park_transform()}
            d[name + "_cap1"] = {"type": "disk", "bsdf": b, "to_world": self._park_transform()}
            self.slot_names["cylinder"].append(name)
            self.cap_names.append((name + "_cap0", name + "_cap1"))
        self.light_names: dict[str, list[str]] = {k: [] for k in LIGHT_KINDS}
        caps = {"area": key.n_area, "point": key.n_point, "directional": key.n_directional, "constant": key.n_constant}
        for kind in LIGHT_KINDS:
            for i in range(caps[kind]):
                name = f"{kind}_light_{i:02d}"
                self.light_names[kind].append(name)
                if kind == "area":
                    d[name] = {"type": "rectangle", "to_world": self._park_transform(),
                               "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                               "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}}
                elif kind == "point":
                    d[name] = {"type": "point", "position": [0.0, 0.0, 0.0],
                               "intensity": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
                elif kind == "constant":
                    d[name] = {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
                else:
                    d[name] = {"type": "directional", "to_world": mi.ScalarTransform4f(),
                               "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
        self.mi_scene = mi.load_dict(d, optimize=False)  # optimize=True would merge equal meshes (sec. 7)
        self.params = mi.traverse(self.mi_scene)
        self._float = type(self.params[self.slot_names["mesh"][0] + ".vertex_positions"]) if key.n_mesh else None
        self._uint = type(self.params[self.slot_names["mesh"][0] + ".faces"]) if key.n_mesh else None
        self._tensor = mi.TensorXf
        self._used = dict.fromkeys(SLOT_KINDS, 0)
        self.jit = not variant.startswith("scalar")
        # what was last written per Mitsuba shape, for normals and albedo computed without Mitsuba's
        # surface-interaction and BSDF vcalls (datagen.raycaster): mesh name -> (float32 world positions
        # (V, 3), faces (F, 3), float32 texture coordinates (V, 2)); `<shape>.to_world` key -> 4x4 float64
        # object-to-world of analytic shapes; slot name -> (base-colour bitmap, True if it is uniform)
        self.mesh_geometry: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.to_world: dict[str, np.ndarray] = {}
        self.base_color: dict[str, tuple[np.ndarray, bool]] = {}
        for kind in ("sphere", "cylinder"):
            for name in self.slot_names[kind]:
                self.to_world[name + ".to_world"] = self._park_matrix()
        for pair in self.cap_names:
            for name in pair:
                self.to_world[name + ".to_world"] = self._park_matrix()
        for name in self.slot_names["mesh"]:
            self._park_mesh(name)
        self.params.update()
        self._build_id_maps()

    # -- id maps ---------------------------------------------------------------------------------
    def _build_id_maps(self) -> None:
        """shape key -> (slot kind, slot index) or a light panel; keys are registry ids (JIT) or
        `Shape.id()` strings (scalar)."""
        import drjit as dr
        import mitsuba as mi

        index = {}
        for kind in SLOT_KINDS:
            for i, name in enumerate(self.slot_names[kind]):
                index[name] = (kind, i)
        for i, (c0, c1) in enumerate(self.cap_names):
            index[c0] = ("cylinder", i)
            index[c1] = ("cylinder", i)
        for name in self.light_names["area"]:
            index[name] = ("light", -1)
        self.shape_slot: dict = {}
        self.shape_name: dict = {}  # same keys -> the Mitsuba shape's id (cylinder caps have their own)
        for s in self.mi_scene.shapes():
            sid = s.id()
            if sid not in index:
                raise RuntimeError(f"Mitsuba shape {sid!r} has no slot (renderer bug)")
            k = int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) if self.jit else sid
            self.shape_slot[k] = index[sid]
            self.shape_name[k] = sid
        self.n_slots = {k: len(v) for k, v in self.slot_names.items()}
        self._slot_offset = {"mesh": 0, "sphere": self.key.n_mesh, "cylinder": self.key.n_mesh + self.key.n_sphere}
        if self.jit:
            max_rid = max(self.shape_slot) if self.shape_slot else 0
            self.rid_flat = np.full(max_rid + 1, -1, np.int64)  # rid -> flat slot index, -2 = light panel
            for rid, (kind, i) in self.shape_slot.items():
                self.rid_flat[rid] = -2 if kind == "light" else self._slot_offset[kind] + i
        else:
            self.sid_flat = {sid: (-2 if kind == "light" else self._slot_offset[kind] + i)
                             for sid, (kind, i) in self.shape_slot.items()}

    def id_tables(self) -> dict[str, np.ndarray]:
        """Per flat slot: class (CLS_*), instance, semantic, NIR reflectance of the current scene."""
        n = self.key.n_mesh + self.key.n_sphere + self.key.n_cylinder
        return {"cls": self._cls[:n], "instance": self._inst[:n], "semantic": self._sem[:n], "nir": self._nir[:n]}

    # -- writing a scene -----------------------------------------------------------------------
    @staticmethod
    def _park_matrix() -> np.ndarray:
        return _rigid_scale(_translate(*PARK_POINT), PARK_SIZE, PARK_SIZE, PARK_SIZE)

    @staticmethod
    def _park_transform():
        import mitsuba as mi

        return mi.ScalarTransform4f(LoadedScene._park_matrix())

    def _park_mesh(self, name: str) -> None:
        p = PARK_POINT + np.array([[0, 0, 0], [PARK_SIZE, 0, 0], [0, PARK_SIZE, 0]])
        self._set_mesh(name, MeshData(p, np.tile([0.0, 0.0, 1.0], (3, 1)), np.zeros((3, 2)),
                                      np.array([[0, 1, 2]], np.int64)))

    def _set_buffer(self, key: str, value) -> None:
        """Assign a vertex/face buffer. In scalar variants `SceneParameters.__setitem__` compares the
        old and new buffers element-wise first and fails when their lengths differ, so mark the key
        dirty and set it directly (what __setitem__ does after that comparison)."""
        if self.jit:
            self.params[key] = value
            return
        cur, value_type, _node, _flags = self.params.properties[key]
        self.params.set_dirty(key)
        if value_type is None:
            self.params.set_property(cur, value)
        else:
            self.params.set_property(cur, value_type, value)

    def _set_mesh(self, name: str, m: MeshData) -> None:
        pos32 = np.ascontiguousarray(m.positions, np.float32)
        uv32 = np.ascontiguousarray(m.uv, np.float32)
        self.mesh_geometry[name] = (pos32, np.asarray(m.faces, np.int64), uv32)
        self._set_buffer(name + ".vertex_positions", self._float(pos32.ravel()))
        self._set_buffer(name + ".vertex_normals", self._float(np.ascontiguousarray(m.normals, np.float32).ravel()))
        self._set_buffer(name + ".vertex_texcoords", self._float(uv32.ravel()))
        self._set_buffer(name + ".faces", self._uint(np.ascontiguousarray(m.faces, np.uint32).ravel()))

    def _set_material(self, name: str, material: Material, tile: np.ndarray) -> None:
        P = self.params
        prefix = name + ".bsdf."
        self.base_color[name] = (tile, not material.texture)
        P[prefix + "base_color.data"] = self._tensor(tile)
        P[prefix + "roughness.value"] = float(np.clip(material.roughness, MIN_ROUGHNESS, 1.0))
        P[prefix + "metallic.value"] = float(np.clip(material.metallic, 0.0, 1.0))

    def _set_transform(self, key: str, M: np.ndarray) -> None:
        import mitsuba as mi

        M = np.array(M, np.float64)
        self.params[key] = mi.Transform4f(M)
        self.to_world[key] = M

    def apply(self, scene: Scene) -> None:
        """Write `scene` (shapes, materials, lights) into the slots and rebuild the id tables."""
        if not self.key.fits(StructureKey.needs(scene)):
            raise ValueError("scene does not fit this loaded structure (renderer bug)")
        cams = scene.cameras
        eye = np.asarray(cams[0].T_world_cam, np.float64)[:3, 3] if cams else np.zeros(3)
        by_kind: dict[str, list[Shape]] = {k: [] for k in SLOT_KINDS}
        for s in scene.shapes:
            by_kind[slot_kind(s.kind)].append(s)
        ids = [s.instance_id for s in scene.shapes]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"scene {scene.name!r}: instance ids must be unique, duplicated: {dup[:10]}")
        n_total = self.key.n_mesh + self.key.n_sphere + self.key.n_cylinder
        self._cls = np.zeros(n_total, np.int32)
        self._inst = np.zeros(n_total, np.int32)
        self._sem = np.zeros(n_total, np.int32)
        self._nir = np.zeros(n_total, np.float32)

        for kind in SLOT_KINDS:
            shapes = by_kind[kind]
            names = self.slot_names[kind]
            for i, shape in enumerate(shapes):
                self._write_shape(kind, i, names[i], shape, eye)
                flat = self._slot_offset[kind] + i
                self._cls[flat] = CLS_OBJECT
                self._inst[flat] = shape.instance_id
                self._sem[flat] = shape.semantic
                self._nir[flat] = shape.material.nir_reflectance
            for i in range(len(shapes), self._used[kind]):  # park what the previous scene used
                self._park(kind, i)
            self._used[kind] = len(shapes)
        for kind in LIGHT_KINDS:
            lights = [x for x in scene.lights if x.kind == kind]
            for i, name in enumerate(self.light_names[kind]):
                if i < len(lights):
                    self._write_light(name, lights[i])
                else:
                    self._park_light(name, kind)
        self.params.update()
        self.current = scene
        self.generation += 1

    def _write_shape(self, kind: str, i: int, name: str, shape: Shape, eye: np.ndarray) -> None:
        mat = shape.material
        kinds = ("checker", "stripes", "noise") + (("image",) if shape.kind == "mesh" else ())
        if mat.texture and mat.texture.get("kind") not in kinds:
            raise ValueError(f"shape {shape.name!r}: unknown texture kind {mat.texture.get('kind')!r} "
                             f"for a {shape.kind} ({', '.join(kinds)})")
        if kind == "mesh":
            self._set_mesh(name, mesh_data(shape, texture_tile_metres(mat), eye))
            image = mat.texture and mat.texture.get("kind") == "image"
            self._set_material(name, mat, image_tile(mat) if image else bake_tile(mat))
            return
        _check_shape(shape)
        T = np.asarray(shape.pose, np.float64)
        r = float(shape.size[0])
        if kind == "sphere":
            self._set_transform(name + ".to_world", _rigid_scale(T, r, r, r))
            self._set_material(name, mat, bake_surface(mat, 2 * math.pi * r, math.pi * r))
            return
        h = float(shape.size[2])
        # Mitsuba's cylinder runs from z = 0 to z = 1 with radius 1; ours is centred with height h
        self._set_transform(name + ".to_world", _rigid_scale(T @ _translate(0, 0, -h / 2), r, r, h))
        flip = np.diag([1.0, -1.0, -1.0, 1.0])  # bottom cap faces -z
        c0, c1 = self.cap_names[i]
        self._set_transform(c0 + ".to_world", _rigid_scale(T @ _translate(0, 0, -h / 2) @ flip, r, r, 1.0))
        self._set_transform(c1 + ".to_world", _rigid_scale(T @ _translate(0, 0, h / 2), r, r, 1.0))
        self._set_material(name, mat, bake_surface(mat, 2 * math.pi * r, h))

    def _park(self, kind: str, i: int) -> None:
        name = self.slot_names[kind][i]
        if kind == "mesh":
            self._park_mesh(name)
            return
        park = _rigid_scale(_translate(*PARK_POINT), PARK_SIZE, PARK_SIZE, PARK_SIZE)
        self._set_transform(name + ".to_world", park)
        if kind == "cylinder":
            for c in self.cap_names[i]:
                self._set_transform(c + ".to_world", park)

    def _write_light(self, name: str, light: Light) -> None:
        import mitsuba as mi

        rad = [float(x) for x in light.radiance]
        if not all(np.isfinite(rad)) or min(rad) < 0:
            raise ValueError(f"light {name}: radiance must be finite and >= 0, got {rad}")
        T = np.asarray(light.pose, np.float64)
        P = self.params
        if light.kind == "area":
            sx, sy = float(light.size[0]), float(light.size[1])
            if not (sx > 0 and sy > 0):
                raise ValueError(f"area light {name}: size must be positive, got {light.size}")
            self._set_transform(name + ".to_world", _rigid_scale(T, sx / 2, sy / 2, 1.0))
            P[name + ".emitter.radiance.value"] = mi.Color3f(*rad)
            P[name + ".emitter.sampling_weight"] = 1.0
        elif light.kind == "point":
            P[name + ".position"] = mi.Point3f(*[float(x) for x in T[:3, 3]])
            P[name + ".intensity.value"] = mi.Color3f(*rad)
            P[name + ".sampling_weight"] = 1.0
        elif light.kind == "constant":
            P[name + ".radiance.value"] = mi.Color3f(*rad)
            P[name + ".sampling_weight"] = 1.0
        else:
            R = T.copy()
            R[:3, 3] = 0.0
            self._set_transform(name + ".to_world", R)
            P[name + ".irradiance.value"] = mi.Color3f(*rad)
            P[name + ".sampling_weight"] = 1.0

    def _park_light(self, name: str, kind: str) -> None:
        """An unused emitter: black, never sampled (sampling weight 0), panel moved out of the way."""
        import mitsuba as mi

        P = self.params
        black = mi.Color3f(0.0, 0.0, 0.0)
        if kind == "area":
            self._set_transform(name + ".to_world", _rigid_scale(_translate(*PARK_POINT), PARK_SIZE, PARK_SIZE, 1.0))
            P[name + ".emitter.radiance.value"] = black
            P[name + ".emitter.sampling_weight"] = 0.0
            return
        P[name + {"point": ".intensity.value", "constant": ".radiance.value"}.get(kind, ".irradiance.value")] = black
        P[name + ".sampling_weight"] = 0.0


def choose_structure(current: StructureKey | None, target: StructureKey) -> StructureKey:
    """Capacities for a new structure: the union of the current one and `target` (so scenes that
    alternate between needing spheres and point lights, say, converge to one structure), unless that
    union would be wasteful for `target`."""
    if current is None:
        return target
    merged = current.union(target)
    return target if merged.wasteful_for(target) else merged


class ScenePool:
    """The loaded Mitsuba scene(s), reused while a new `Scene` fits and the pool is not oversized.

    By default only one structure is kept alive: Dr.Jit dispatches over every live shape and BSDF
    instance in the process, so a second loaded scene slows the first one's kernels (measured 2x at
    640x480 with two idle copies alive). Frames keep their scene alive through their ray caster;
    drop old Frames to release it."""

    def __init__(self, variant: str, max_structures: int = 1):
        if int(max_structures) < 1:
            raise ValueError(f"max_structures must be >= 1, got {max_structures!r}")
        self.variant = variant
        self.max_structures = int(max_structures)
        self._loaded: OrderedDict[StructureKey, LoadedScene] = OrderedDict()

    def get(self, scene: Scene) -> tuple[LoadedScene, bool]:
        """The loaded scene now holding `scene` (applied); second value: True if it was built now."""
        need = StructureKey.needs(scene)
        target = StructureKey.for_scene(scene)
        built = False
        loaded = None
        for key in reversed(self._loaded):  # most recently used first
            if key.fits(need) and not key.wasteful_for(target):
                loaded = self._loaded[key]
                break
        if loaded is None:
            new_key = choose_structure(list(self._loaded)[-1] if self._loaded else None, target)
            while len(self._loaded) >= self.max_structures:
                self._loaded.popitem(last=False)
            import gc

            gc.collect()  # release the evicted Mitsuba objects before creating new registry entries
            loaded = LoadedScene(new_key, self.variant)
            self._loaded[loaded.key] = loaded
            built = True
        self._loaded.move_to_end(loaded.key)
        loaded.apply(scene)  # always: a Scene is mutable, and re-writing costs only ~10-50 ms
        return loaded, built
