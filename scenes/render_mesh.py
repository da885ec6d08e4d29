"""The renderer's world-space triangles of box, rectangle and mesh shapes.

`mesh_data` gives a renderer what it needs for a box, rectangle or mesh shape: world positions,
shading normals, texture coordinates (surface coordinates of scenes/textures.py divided by the
texture tile size) and faces wound so that the visible side is the front (one-sided BSDFs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scenes.geometry import rotate, rotate_many, transform, transform_many
from scenes.scene import Shape
from scenes.tessellation import box_faces, box_template, rectangle_local
from scenes.texture_kinds import TEXTURE_KINDS

CREASE_COS = math.cos(math.radians(45.0))  # meshes: shading normals are smoothed below this angle


@dataclass
class MeshData:
    """Triangles in world coordinates: positions (V, 3), shading normals (V, 3), uv (V, 2), faces (F, 3)."""

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    faces: np.ndarray


def unit_normals_many(nmat: np.ndarray, nrm: np.ndarray) -> np.ndarray:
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
    sign, nrm, axes, _ = box_template()
    pos = sign * half[:, None, :]  # exact: a sign times a half-extent
    st = pos[:, np.arange(len(sign))[:, None], axes] + half[:, axes]
    nmat = np.linalg.inv(poses[:, :3, :3]).transpose(0, 2, 1)  # normals: inverse transpose (poses may carry scale)
    return transform_many(poses, pos), unit_normals_many(nmat, nrm), st / np.asarray(tile_m, np.float64)[:, None, None]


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
        st = pos[:, :2].copy()  # scenes/textures.py convention: meshes use object (x, y)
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
