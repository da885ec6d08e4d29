"""Scene shapes as triangles: the renderer's world-space meshes and trimesh meshes for ray casting and export.

The shapes' object-frame tessellation is `scenes.tessellation` (`shape_object_mesh`); this module turns it
into trimesh meshes in world coordinates. The renderer's world-space meshes (`scenes.render_mesh`) and
circumscribed sphere / cylinder proxies (`scenes.proxy_mesh`) have their own modules; their names stay
importable from here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from scenes.geometry import transform
from scenes.proxy_mesh import proxy_corners_many, proxy_mesh_data, proxy_mesh_many  # noqa: F401 - re-exported
from scenes.render_mesh import MeshData, box_mesh_many, mesh_data, primitive_arrays  # noqa: F401 - re-exported
from scenes.scene import Scene, Shape
from scenes.tessellation import (  # noqa: F401 - box_faces, box_local, rectangle_local re-exported
    CYLINDER_SECTIONS,
    SPHERE_SUBDIVISIONS,
    box_faces,
    box_local,
    rectangle_local,
    shape_object_mesh,
)

if TYPE_CHECKING:
    import trimesh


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
