"""The merged mesh: every untextured box, rectangle and triangle mesh of a scene as ONE Mitsuba mesh.

Why: Dr.Jit dispatches shape and BSDF calls over every live Mitsuba shape and BSDF instance, so a
frame's cost grows with their number (a generated street had ~1,300 Mitsuba shapes, most of them
untextured boxes: car bodies, windows, kerbs). Merging them keeps the shape count near the number
of textured and analytic shapes. Mitsuba's own `merge` shape and `optimize=True` merge only meshes
that share one BSDF; here every face keeps its own material instead:

- one `principled` BSDF whose base colour, roughness and metallic are `mesh_attribute` textures of
  per-face attributes (`face_color`, `face_roughness`, `face_metallic`: the faces of a shape carry its
  material; face attributes are looked up without interpolation, which per-vertex ones would need);
- per-face tables (instance id, semantic class, NIR reflectance, base colour) indexed by Mitsuba's
  `prim_index`: face k of the merged mesh is face k of the concatenation of the shapes' triangles in
  scene order, so the G-buffer recovers the same ids as with one Mitsuba shape per object.

The triangles are exactly those an unmerged slot holds (`scenes.mesh.mesh_data`, the same float32
vertices and winding), so depth and normals are unchanged; only the order of triangles in the
acceleration structure differs, which can change path-traced RGB noise, not the G-buffer.
Textured materials keep their own slot (their bitmap tiles repeat over each surface, which an atlas
cannot reproduce).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mitsuba as mi
import numpy as np

from scenes.mesh import MeshData, mesh_data
from scenes.scene import Shape

if TYPE_CHECKING:
    from datagen.mitsuba.loaded import LoadedScene

ATTRIBUTES = (("face_color", 3), ("face_roughness", 1), ("face_metallic", 1))


def merged_mesh() -> mi.Mesh:
    """An empty merged mesh (one triangle) with its attribute-driven principled BSDF."""
    from datagen.mitsuba.loaded import MERGED

    bsdf = mi.load_dict({"type": "principled", "specular": 0.5,
                         "base_color": {"type": "mesh_attribute", "name": "face_color"},
                         "roughness": {"type": "mesh_attribute", "name": "face_roughness"},
                         "metallic": {"type": "mesh_attribute", "name": "face_metallic"}})
    props = mi.Properties()
    props["bsdf"] = bsdf
    mesh = mi.Mesh(MERGED, 3, 1, props, True, True)
    buffer = type(mesh.vertex_positions_buffer())  # mi.Float in JIT variants, a dynamic array in scalar ones
    for name, channels in ATTRIBUTES:
        mesh.add_attribute(name, channels, buffer(np.full(channels, 0.5, np.float32)))  # one face
    return mesh


def empty_face_tables() -> dict[str, np.ndarray]:
    return {"instance": np.zeros(0, np.int32), "semantic": np.zeros(0, np.int32), "nir": np.zeros(0, np.float32),
            "color": np.zeros((0, 3), np.float32)}


def _set_attributes(loaded: LoadedScene, values: dict[str, np.ndarray]) -> None:
    from datagen.mitsuba.loaded import MERGED

    for name, _ in ATTRIBUTES:
        loaded._set_buffer(f"{MERGED}.{name}", loaded._float(np.ascontiguousarray(values[name], np.float32).ravel()))


def park(loaded: LoadedScene) -> None:
    """No merged faces: one 1 mm triangle far below the scene, reported as a miss."""
    from datagen.mitsuba.loaded import MERGED

    loaded._park_mesh(MERGED)
    _set_attributes(loaded, {"face_color": np.full((1, 3), 0.5), "face_roughness": np.full(1, 0.5),
                             "face_metallic": np.zeros(1)})
    loaded.merged_faces = empty_face_tables()


def write(loaded: LoadedScene, shapes: list[Shape], eye: np.ndarray) -> bool:
    """Write the untextured mesh-kind `shapes` into the merged mesh (parked when there are none) and
    fill `loaded.merged_faces`; True when it holds faces."""
    from datagen.mitsuba.loaded import MERGED, MIN_ROUGHNESS

    if not shapes:
        park(loaded)
        return False
    pos, nrm, uv, faces = [], [], [], []
    rough, metal = [], []
    inst, sem, nir, fcolor = [], [], [], []
    base = 0
    for s in shapes:
        m = mesh_data(s, 1.0, eye)  # untextured: the tile size only scales unused texture coordinates
        nv, nf = len(m.positions), len(m.faces)
        mat = s.material
        c = np.asarray(mat.albedo, np.float64).astype(np.float32)
        pos.append(m.positions)
        nrm.append(m.normals)
        uv.append(m.uv)
        faces.append(m.faces + base)
        rough.append(np.full(nf, np.clip(mat.roughness, MIN_ROUGHNESS, 1.0), np.float32))
        metal.append(np.full(nf, np.clip(mat.metallic, 0.0, 1.0), np.float32))
        inst.append(np.full(nf, s.instance_id, np.int32))
        sem.append(np.full(nf, s.semantic, np.int32))
        nir.append(np.full(nf, mat.nir_reflectance, np.float32))
        fcolor.append(np.broadcast_to(c, (nf, 3)))
        base += nv
    loaded._set_mesh(MERGED, MeshData(np.concatenate(pos), np.concatenate(nrm), np.concatenate(uv),
                                      np.concatenate(faces)))
    fcolor = np.ascontiguousarray(np.concatenate(fcolor))
    _set_attributes(loaded, {"face_color": fcolor, "face_roughness": np.concatenate(rough),
                             "face_metallic": np.concatenate(metal)})
    loaded.merged_faces = {"instance": np.concatenate(inst), "semantic": np.concatenate(sem),
                           "nir": np.concatenate(nir), "color": fcolor}
    return True


def resolve(loaded: LoadedScene, cls: np.ndarray, prim: np.ndarray, out: dict[str, np.ndarray]) -> None:
    """Hits on the merged mesh (cls == CLS_MERGED): take instance / semantic / NIR from its face tables
    at `prim` and mark them CLS_OBJECT, in place."""
    from datagen.mitsuba.loaded import CLS_MERGED, CLS_OBJECT

    m = np.flatnonzero(cls == CLS_MERGED)
    if len(m) == 0:
        return
    ft = loaded.merged_faces
    # a stale prim index cannot occur (Mitsuba and the table hold the same faces); clip for safety
    f = np.minimum(np.asarray(prim, np.int64)[m], len(ft["instance"]) - 1)
    for key in ("instance", "semantic", "nir"):
        out[key][m] = ft[key][f]
    cls[m] = CLS_OBJECT
