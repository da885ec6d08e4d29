"""Scene shapes as triangle meshes in world coordinates (trimesh), for ray casting and export.

Tessellation (object frame, then `shape.pose` applied):
- box: 12 triangles, exact.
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
import trimesh

from scenes.scene import Scene, Shape

CYLINDER_SECTIONS = 48
SPHERE_SUBDIVISIONS = 3

_BOX_V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
# outward-facing (counter-clockwise seen from outside) triangles of the unit cube above
_BOX_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                   [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int64)
_RECT_V = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
_RECT_F = np.array([[0, 1, 2], [0, 2, 3]], np.int64)


@lru_cache(maxsize=8)
def _unit_cylinder(sections: int) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=sections)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


@lru_cache(maxsize=8)
def _unit_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


def shape_object_mesh(shape: Shape, sections: int = CYLINDER_SECTIONS,
                      subdivisions: int = SPHERE_SUBDIVISIONS) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) object frame, faces (F, 3)) of one shape."""
    sx, sy, sz = shape.size
    if shape.kind == "box":
        return _BOX_V * np.array([sx, sy, sz]), _BOX_F
    if shape.kind == "rectangle":
        return _RECT_V * np.array([sx, sy, 0.0]), _RECT_F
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


def _world(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ np.asarray(T, np.float64)[:3, :3].T + np.asarray(T, np.float64)[:3, 3]


def shape_to_trimesh(shape: Shape, sections: int = CYLINDER_SECTIONS,
                     subdivisions: int = SPHERE_SUBDIVISIONS) -> trimesh.Trimesh:
    """One shape as a `trimesh.Trimesh` in WORLD coordinates (faces in a fixed order, unprocessed)."""
    v, f = shape_object_mesh(shape, sections, subdivisions)
    return trimesh.Trimesh(vertices=_world(shape.pose, v), faces=f, process=False)


def scene_to_trimesh(scene: Scene, sections: int = CYLINDER_SECTIONS,
                     subdivisions: int = SPHERE_SUBDIVISIONS) -> trimesh.Trimesh:
    """All shapes concatenated into one world-space `trimesh.Trimesh` (lights are not geometry).

    `mesh.face_attributes["shape_index"]` is the index into `scene.shapes` of each face and
    `mesh.face_attributes["instance"]` its instance id.
    """
    verts, faces, owner = [], [], []
    base = 0
    for i, s in enumerate(scene.shapes):
        v, f = shape_object_mesh(s, sections, subdivisions)
        verts.append(_world(s.pose, v))
        faces.append(f + base)
        owner.append(np.full(len(f), i, np.int64))
        base += len(v)
    if not verts:
        return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int64), process=False)
    shape_index = np.concatenate(owner)
    inst = np.array([s.instance_id for s in scene.shapes], np.int64)[shape_index]
    return trimesh.Trimesh(vertices=np.concatenate(verts), faces=np.concatenate(faces), process=False,
                           face_attributes={"shape_index": shape_index, "instance": inst})
