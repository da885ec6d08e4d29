"""Shapes as triangles in their object frame: the one tessellation of each shape kind.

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
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from scenes.scene import Shape

CYLINDER_SECTIONS = 48
SPHERE_SUBDIVISIONS = 3


@lru_cache(maxsize=1)
def box_template() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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


def box_faces() -> np.ndarray:
    """The (12, 3) faces of a box's 24 vertices (`box_local`, `box_mesh_many`), read-only."""
    return box_template()[3]


def box_local(size) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """24-vertex box centred at the origin: positions, normals, surface coordinates (metres, the
    scenes/textures.py convention: faces normal to z use (x, y), to x use (y, z), to y use (x, z)),
    faces wound counter-clockwise seen from outside."""
    half = np.asarray(size, np.float64) / 2.0
    sign, nrm, axes, faces = box_template()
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


@lru_cache(maxsize=8)
def unit_cylinder(sections: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=sections)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


@lru_cache(maxsize=8)
def unit_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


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
        v, f = unit_cylinder(sections)
        return v * np.array([sx, sx, sz]), f
    if shape.kind == "sphere":
        v, f = unit_sphere(subdivisions)
        return v * sx, f
    if shape.kind == "mesh":
        if shape.vertices is None or shape.faces is None:
            raise ValueError(f"mesh shape {shape.name!r} (instance {shape.instance_id}) has no vertices/faces")
        return np.asarray(shape.vertices, np.float64), np.asarray(shape.faces, np.int64)
    raise ValueError(f"unknown shape kind {shape.kind!r} (instance {shape.instance_id})")
