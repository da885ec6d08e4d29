"""Scene shapes as triangles: the renderer's world-space meshes and trimesh meshes for ray casting and export.

Tessellation (object frame, then `shape.pose` applied):
- box: 6 faces of 2 triangles each, exact (`box_local`, the one box tessellation: the renderer uses
  its 24 flat-shaded vertices with surface coordinates, trimesh the 8 welded corners).
- rectangle: 2 triangles in z = 0, normal +z, exact.
- cylinder: closed solid (side + both caps), `sections` segments; vertices lie on the true
  surface, so the mesh is inscribed: deviation <= r (1 - cos(pi / sections)) (0.2 % of r at 48).
- sphere: icosphere with `subdivisions` (vertices on the sphere; deviation ~0.3 % of r at 3).
- mesh: the shape's own vertices/faces.
`scenes.raycast.TrimeshRayCaster` refines cylinder sides and spheres analytically, so its ranges
do not carry the tessellation error.

`mesh_data` gives a renderer what it needs for a box, rectangle or mesh shape: world positions,
shading normals, texture coordinates (surface coordinates of scenes/materials.py divided by the
texture tile size) and faces wound so that the visible side is the front (one-sided BSDFs).

`proxy_mesh_data` tessellates a sphere or cylinder the other way round: a circumscribed solid
(every face plane at least r from the axis / centre), so every ray that meets the analytic surface
meets the proxy first; a renderer finds candidates on the proxy and takes the exact hit from
`scenes.quadric`. Its shading normals are the analytic ones and its uv Mitsuba's parametrization
of the analytic shape, so it path-traces like the analytic shape up to the proxy's silhouette
(corners within 0.48 % of r beyond the surface for cylinders at 32 sections, 0.45 % for spheres at
subdivision 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from scenes.geometry import rotate, rotate_many, transform, transform_many
from scenes.scene import Scene, Shape
from scenes.texture_kinds import TEXTURE_KINDS

if TYPE_CHECKING:
    import trimesh

CYLINDER_SECTIONS = 48
SPHERE_SUBDIVISIONS = 3
PROXY_SECTIONS = 32  # circumscribed cylinder proxies: faces at r, corners at r / cos(pi / 32) = 1.0048 r
PROXY_SUBDIVISIONS = 3  # circumscribed icosphere proxies: faces at >= r, corners at 1.0045 r
CREASE_COS = math.cos(math.radians(45.0))  # meshes: shading normals are smoothed below this angle


@dataclass
class MeshData:
    """Triangles in world coordinates: positions (V, 3), shading normals (V, 3), uv (V, 2), faces (F, 3)."""

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    faces: np.ndarray


@lru_cache(maxsize=1)
def _box_template() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The unit box's corner signs (24, 3), normals (24, 3), surface axes (24, 2) and faces (12, 3):
    faces normal to z use (x, y), to x use (y, z), to y use (x, z)."""
    sign, nrm, axes, faces = [], [], [], []
    uv_axes = {0: (1, 2), 1: (0, 2), 2: (0, 1)}
    for ax in range(3):
        a, b = uv_axes[ax]
        for sgn in (-1.0, 1.0):
            base = len(sign)
            for ca, cb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[ax], p[a], p[b] = sgn, ca, cb
                sign.append(p)
                n = np.zeros(3)
                n[ax] = sgn
                nrm.append(n)
                axes.append((a, b))
            # (a, b, ax) is right-handed for ax = 0 and 2, left-handed for ax = 1
            ccw = (sgn > 0) == (ax != 1)
            tri = [[0, 1, 2], [0, 2, 3]] if ccw else [[0, 2, 1], [0, 3, 2]]
            faces += [[base + i for i in t] for t in tri]
    out = (np.array(sign), np.array(nrm), np.array(axes, np.int64), np.array(faces, np.int64))
    for a in out:
        a.setflags(write=False)
    return out


def _unit_normals_many(nmat: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """World shading normals (N, M, 3): object normals nrm (M, 3) through the stacked normal matrices
    nmat (N, 3, 3), normalized."""
    wn = rotate_many(nmat, nrm)
    wn /= np.maximum(np.linalg.norm(wn, axis=-1, keepdims=True), 1e-30)
    return wn


def box_mesh_many(poses: np.ndarray, sizes: np.ndarray, tile_m: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                       np.ndarray]:
    """World-space triangles of N boxes at once (`mesh_data` of each box, bit for bit): positions (N, 24, 3),
    shading normals (N, 24, 3) and uv (N, 24, 2) for poses (N, 4, 4), sizes (N, 3) and texture tile edges
    tile_m (N,) metres; every box uses the faces of `box_faces()`."""
    half = np.asarray(sizes, np.float64) / 2.0
    sign, nrm, axes, _ = _box_template()
    pos = sign * half[:, None, :]  # exact: a sign times a half-extent
    st = pos[:, np.arange(len(sign))[:, None], axes] + half[:, axes]
    nmat = np.linalg.inv(poses[:, :3, :3]).transpose(0, 2, 1)  # normals: inverse transpose (poses may carry scale)
    return transform_many(poses, pos), _unit_normals_many(nmat, nrm), st / np.asarray(tile_m, np.float64)[:, None, None]


def box_faces() -> np.ndarray:
    """The (12, 3) faces of a box's 24 vertices (`box_local`, `box_mesh_many`), read-only."""
    return _box_template()[3]


def box_local(size) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """24-vertex box centred at the origin: positions, normals, surface coordinates (metres, the
    scenes/materials.py convention: faces normal to z use (x, y), to x use (y, z), to y use (x, z)),
    faces wound counter-clockwise seen from outside."""
    half = np.asarray(size, np.float64) / 2.0
    sign, nrm, axes, faces = _box_template()
    pos = sign * half  # exact: a sign times a half-extent
    rows = np.arange(len(pos))[:, None]
    st = pos[rows, axes] + half[axes]
    return pos, nrm.copy(), st, faces.copy()


def rectangle_local(size):
    """4-vertex rectangle in z = 0 centred at the origin, normal +z: positions, normals, surface
    coordinates (x, y) from the corner, faces."""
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
    v = np.asarray(shape.vertices, np.float64)
    f = np.asarray(shape.faces, np.int64)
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
        st = pos[:, :2].copy()  # scenes/materials.py convention: meshes use object (x, y)
    faces = np.arange(len(pos), dtype=np.int64).reshape(-1, 3)
    return pos, nrm, st, faces


def mesh_data(shape: Shape, tile_m: float, eye: np.ndarray | None = None) -> MeshData:
    """World-space triangles of a box / rectangle / mesh shape; uv = surface coordinates / tile_m.
    Boxes are wound outward; rectangles and open meshes turn their front side toward `eye` (camera
    0's centre, world) because the BSDFs are one-sided."""
    shape.validate()
    T = np.asarray(shape.pose, np.float64)
    if shape.kind == "box":
        pos, nrm, uv = box_mesh_many(T[None], np.asarray(shape.size, np.float64)[None], np.array([tile_m], np.float64))
        return MeshData(pos[0], nrm[0], uv[0], box_faces().copy())
    eye_obj = (np.linalg.inv(T) @ np.append(np.zeros(3) if eye is None else np.asarray(eye, np.float64), 1.0))[:3]
    if shape.kind == "rectangle":
        pos, nrm, st, faces = rectangle_local(shape.size)
        if eye_obj[2] < 0:  # the camera is behind the +z face
            nrm, faces = -nrm, faces[:, [0, 2, 1]]
    else:
        pos, nrm, st, faces = _mesh_local(shape, eye_obj)
    nmat = np.linalg.inv(T[:3, :3]).T  # normals transform with the inverse transpose (poses may carry scale)
    wn = rotate(nmat, nrm)
    wn /= np.maximum(np.linalg.norm(wn, axis=1, keepdims=True), 1e-30)
    return MeshData(transform(T, pos), wn, st / tile_m, faces)


@lru_cache(maxsize=8)
def _unit_cylinder(sections: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=sections)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


@lru_cache(maxsize=8)
def _unit_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


def _periodic_unwrap(c: np.ndarray, undefined: np.ndarray) -> np.ndarray:
    """Per-corner periodic coordinate c (F, 3) in [0, 1): shift corners by +1 so that no triangle spans
    the seam (max - min < 0.5); corners where c is undefined (a pole or disk centre) take the mean
    of the triangle's other corners."""
    c = c.copy()
    c = np.where((c.max(axis=1, keepdims=True) - c.min(axis=1, keepdims=True) > 0.5) & (c < 0.5), c + 1.0, c)
    if undefined.any():
        known = np.where(undefined, 0.0, c)
        n_known = np.maximum((~undefined).sum(axis=1, keepdims=True), 1)
        c = np.where(undefined, known.sum(axis=1, keepdims=True) / n_known, c)
    return c


@lru_cache(maxsize=8)
def _unit_proxy(kind: str, sections: int, subdivisions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circumscribed proxy of the unit sphere (radius 1) or unit cylinder (radius 1, height 1, centred):
    unindexed corners (F, 3, 3), analytic shading normals (F, 3, 3) and Mitsuba uv (F, 3, 2)."""
    if kind == "sphere":
        v, f = _unit_sphere(subdivisions)
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=2 if n.ndim == 3 else 1, keepdims=True)
        plane = np.einsum("fi,fi->f", n, tri[:, 0])  # distance of each face plane from the centre
        tri = tri / plane.min()
        nrm = tri / np.linalg.norm(tri, axis=2, keepdims=True)
        phi = np.arctan2(nrm[..., 1], nrm[..., 0])
        u = np.where(phi < 0, phi + 2 * np.pi, phi) / (2 * np.pi)
        pole = np.hypot(nrm[..., 0], nrm[..., 1]) < 1e-9
        uv = np.stack([_periodic_unwrap(u, pole), np.arccos(np.clip(nrm[..., 2], -1, 1)) / np.pi], axis=-1)
        return tri, nrm, uv
    v, f = _unit_cylinder(sections)
    tri = v[f] * np.array([1.0 / math.cos(math.pi / sections), 1.0 / math.cos(math.pi / sections), 1.0])
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    cap = np.abs(fn[:, 2]) > 0.9 * np.linalg.norm(fn, axis=1)
    radial = tri * np.array([1.0, 1.0, 0.0])
    rho = np.linalg.norm(radial, axis=2)
    nrm = np.where(cap[:, None, None], np.sign(fn[:, 2])[:, None, None] * np.array([0.0, 0.0, 1.0]),
                   radial / np.maximum(rho, 1e-300)[..., None])
    phi = np.arctan2(tri[..., 1], tri[..., 0])
    ang = np.where(phi < 0, phi + 2 * np.pi, phi) / (2 * np.pi)
    centre = rho < 1e-9
    ang = _periodic_unwrap(ang, centre)
    # side: (phi / 2 pi, z + 1/2); caps: Mitsuba's disk (radius in [0, 1], phi / 2 pi)
    uv = np.where(cap[:, None, None], np.stack([np.minimum(rho, 1.0), ang], axis=-1),
                  np.stack([ang, tri[..., 2] + 0.5], axis=-1))
    return tri, nrm, uv


@lru_cache(maxsize=8)
def _unit_proxy_corners(kind: str, sections: int, subdivisions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct (position, normal) corners of `_unit_proxy` (U, 3) and (U, 3), and for each of its
    unindexed corners (F * 3) its row among them (byte-exact rows: an icosphere's corner is shared by ~6
    triangles). Per-shape work on U corners instead of F * 3 gives the same numbers, gathered."""
    tri, nrm, _ = _unit_proxy(kind, sections, subdivisions)
    both = np.ascontiguousarray(np.concatenate([tri.reshape(-1, 3), nrm.reshape(-1, 3)], axis=1))
    _, first, corner = np.unique(both.view(np.dtype((np.void, both.shape[1] * both.itemsize))).ravel(),
                                 return_index=True, return_inverse=True)
    out = (both[first, :3].copy(), both[first, 3:].copy(), corner.reshape(-1).astype(np.int64))
    for a in out:
        a.setflags(write=False)
    return out


def proxy_corners_many(kind: str, poses: np.ndarray, sizes: np.ndarray, sections: int = PROXY_SECTIONS,
                       subdivisions: int = PROXY_SUBDIVISIONS) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                          np.ndarray]:
    """Circumscribed proxies of N spheres or N cylinders at once, on their distinct corners: world positions
    (N, U, 3) and shading normals (N, U, 3), the row (F * 3,) of each unindexed corner among them, and the
    uv (F * 3, 2) every shape shares; `proxy_mesh_many` gathers them into triangles. Poses (N, 4, 4),
    sizes (N, 3)."""
    if kind not in ("sphere", "cylinder"):
        raise ValueError(f"proxy_mesh_many: kind {kind!r} is not a sphere or cylinder")
    tri, nrm, corner = _unit_proxy_corners(kind, int(sections), int(subdivisions))
    sizes = np.asarray(sizes, np.float64)
    r = sizes[:, 0]
    scale = np.stack([r, r, r if kind == "sphere" else sizes[:, 2]], axis=1)  # (N, 3)
    pos = transform_many(poses, tri * scale[:, None, :])
    diag = np.zeros((len(scale), 3, 3))
    diag[:, [0, 1, 2], [0, 1, 2]] = scale
    nmat = np.linalg.inv(poses[:, :3, :3] @ diag).transpose(0, 2, 1)  # inverse transpose of the scaled rotation
    uv = _unit_proxy(kind, int(sections), int(subdivisions))[2]
    return pos, _unit_normals_many(nmat, nrm), corner, uv.reshape(-1, 2)


def proxy_mesh_many(kind: str, poses: np.ndarray, sizes: np.ndarray, sections: int = PROXY_SECTIONS,
                    subdivisions: int = PROXY_SUBDIVISIONS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circumscribed proxies of N spheres or N cylinders at once (`proxy_mesh_data` of each): world positions
    (N, V, 3), shading normals (N, V, 3) and the uv (V, 2) they all share, for poses (N, 4, 4) and sizes
    (N, 3); faces are consecutive vertex triples."""
    pos, nrm, corner, uv = proxy_corners_many(kind, poses, sizes, sections, subdivisions)
    return pos[:, corner], nrm[:, corner], uv


def proxy_mesh_data(shape: Shape, sections: int = PROXY_SECTIONS, subdivisions: int = PROXY_SUBDIVISIONS) -> MeshData:
    """World-space circumscribed proxy of a sphere / cylinder shape (see the module docstring): outward
    winding, analytic shading normals, uv of the analytic shape's parametrization (whole surface once)."""
    shape.validate()
    if shape.kind not in ("sphere", "cylinder"):
        raise ValueError(f"proxy_mesh_data: shape {shape.name!r} is a {shape.kind}, not a sphere or cylinder")
    pos, wn, uv = proxy_mesh_many(shape.kind, np.asarray(shape.pose, np.float64)[None],
                                  np.asarray(shape.size, np.float64)[None], sections, subdivisions)
    return MeshData(pos[0], wn[0], uv, np.arange(pos.shape[1], dtype=np.int64).reshape(-1, 3))


def primitive_arrays(shapes: list[Shape]) -> tuple[np.ndarray, np.ndarray]:
    """Poses (N, 4, 4) and sizes (N, 3) float64 of box / cylinder / sphere shapes, checked in one vectorised
    pass for what `Shape.validate` refuses (non-finite or singular pose, non-positive size, instance id < 1,
    unknown texture kind); the first bad shape's own `validate` raises its error."""
    n = len(shapes)
    try:
        poses = np.asarray([s.pose for s in shapes], np.float64).reshape(n, 4, 4)
        sizes = np.asarray([s.size for s in shapes], np.float64).reshape(n, 3)
    except (TypeError, ValueError):  # a mis-shaped pose or size: find it the slow way
        for s in shapes:
            s.validate()
            if np.shape(s.size) != (3,):
                raise ValueError(f"shape {s.name!r} (instance {s.instance_id}) of kind {s.kind!r}: size must have "
                                 f"3 entries, got {s.size!r}") from None
        raise
    finite = np.isfinite(poses).all(axis=(1, 2))
    det = np.linalg.det(np.where(finite[:, None, None], poses[:, :3, :3], np.eye(3)))
    bad = ~finite | (np.abs(det) < 1e-12) | ~(np.isfinite(sizes).all(axis=1) & (sizes > 0).all(axis=1))
    bad |= np.array([s.instance_id < 1 or s.kind not in ("box", "cylinder", "sphere") for s in shapes], bool)
    bad |= np.array([bool(t) and t.get("kind") not in TEXTURE_KINDS for t in (s.material.texture for s in shapes)],
                    bool)
    for i in np.flatnonzero(bad):
        shapes[i].validate()
        s = shapes[i]
        raise ValueError(f"shape {s.name!r} (instance {s.instance_id}): a {s.kind!r} is not a box, cylinder or sphere")
    return poses, sizes


def _welded(pos: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly equal vertices (sorted lexicographically) and re-index the faces."""
    v, inv = np.unique(pos, axis=0, return_inverse=True)
    return v, inv.reshape(-1)[faces]


def shape_object_mesh(shape: Shape, sections: int = CYLINDER_SECTIONS,
                      subdivisions: int = SPHERE_SUBDIVISIONS) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) object frame, faces (F, 3)) of one shape; boxes and rectangles are closed /
    welded (8 and 4 vertices), faces wound counter-clockwise seen from outside (rectangles: from +z)."""
    sx, sy, sz = shape.size
    if shape.kind == "box":
        pos, _, _, faces = box_local((sx, sy, sz))
        return _welded(pos, faces)
    if shape.kind == "rectangle":
        pos, _, _, faces = rectangle_local((sx, sy))
        return pos, faces
    if shape.kind == "cylinder":
        v, f = _unit_cylinder(sections)
        return v * np.array([sx, sx, sz]), f
    if shape.kind == "sphere":
        v, f = _unit_sphere(subdivisions)
        return v * sx, f
    if shape.kind == "mesh":
        if shape.vertices is None or shape.faces is None:
            raise ValueError(f"mesh shape {shape.name!r} (instance {shape.instance_id}) has no vertices/faces")
        return np.asarray(shape.vertices, np.float64), np.asarray(shape.faces, np.int64)
    raise ValueError(f"unknown shape kind {shape.kind!r} (instance {shape.instance_id})")


def shape_to_trimesh(shape: Shape, sections: int = CYLINDER_SECTIONS,
                     subdivisions: int = SPHERE_SUBDIVISIONS) -> trimesh.Trimesh:
    """One shape as a `trimesh.Trimesh` in WORLD coordinates (faces in a fixed order, unprocessed)."""
    import trimesh

    v, f = shape_object_mesh(shape, sections, subdivisions)
    return trimesh.Trimesh(vertices=transform(np.asarray(shape.pose, np.float64), v), faces=f, process=False)


def scene_to_trimesh(scene: Scene, sections: int = CYLINDER_SECTIONS,
                     subdivisions: int = SPHERE_SUBDIVISIONS) -> trimesh.Trimesh:
    """All shapes concatenated into one world-space `trimesh.Trimesh` (lights are not geometry).

    `mesh.face_attributes["shape_index"]` is the index into `scene.shapes` of each face and
    `mesh.face_attributes["instance"]` its instance id.
    """
    import trimesh

    verts, faces, owner = [], [], []
    base = 0
    for i, s in enumerate(scene.shapes):
        v, f = shape_object_mesh(s, sections, subdivisions)
        verts.append(transform(np.asarray(s.pose, np.float64), v))
        faces.append(f + base)
        owner.append(np.full(len(f), i, np.int64))
        base += len(v)
    if not verts:
        return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int64), process=False)
    shape_index = np.concatenate(owner)
    inst = np.array([s.instance_id for s in scene.shapes], np.int64)[shape_index]
    return trimesh.Trimesh(vertices=np.concatenate(verts), faces=np.concatenate(faces), process=False,
                           face_attributes={"shape_index": shape_index, "instance": inst})
