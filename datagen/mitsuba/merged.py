"""The merged mesh: every shape of a scene as ONE Mitsuba mesh with ONE BSDF.

Why: Dr.Jit traces every live Mitsuba shape and BSDF instance at each of their call sites, on every
frame, and Embree calls back into Mitsuba for each analytic shape; a generated street had ~860
Mitsuba shapes (boxes, ~160 analytic cylinders with their caps, spheres) and spent more time
tracing those calls than path tracing. One mesh and one BSDF make a frame's cost independent of the
number of objects. Mitsuba's own `merge` shape and `optimize=True` merge only meshes that share a
BSDF; here every face keeps its own material instead:

- geometry: boxes, rectangles and triangle meshes exactly as `scenes.mesh.mesh_data` gives them
  (the same float32 vertices and winding as one Mitsuba shape per object, so depth and normals are
  unchanged); spheres and cylinders as circumscribed proxies (`scenes.mesh.proxy_mesh_data`) whose
  hits the ray queries replace by the exact analytic ones (`refine`);
- one BSDF, the principled model's diffuse and specular lobes (`datagen.mitsuba.bsdf`): base colour
  from the texel atlas (`datagen.mitsuba.atlas`: each face reads its material's repeating tile, or a
  1 x 1 cell of its albedo), roughness and metallic from per-face `mesh_attribute`s;
- per-face tables (instance id, semantic class, NIR reflectance, atlas cell, analytic shape)
  indexed by Mitsuba's `prim_index`: face k of the merged mesh is face k of the concatenation of the
  shapes' triangles in scene order, so the G-buffer recovers the same ids as with one Mitsuba shape
  per object.

Only the order of triangles in the acceleration structure and the proxies' silhouettes (within
0.5 % of r) differ from one shape per object: they change path-traced RGB noise, not the G-buffer.

Every frame writes a new scene, so `write` is built for ~500 shapes: the triangles of each primitive
kind come from one vectorised call (`scenes.mesh.box_mesh_many`, `proxy_corners_many`), the tables
from whole-array operations, and the texture bakes from `scenes.materials` batched per material;
the arrays are bit-identical to one `mesh_data` / `proxy_mesh_data` call per shape (docs/mitsuba.md
sec. 12 gives the costs; the rest of a frame's scene build is Embree's BVH rebuild).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mitsuba as mi
import numpy as np

from datagen.mitsuba import atlas
from datagen.mitsuba import bsdf as merged_bsdf
from datagen.mitsuba.constants import CLS_MERGED, CLS_OBJECT, CLS_PASS, MERGED, MIN_ROUGHNESS, TEXTURE_RES
from datagen.mitsuba.surface import facing
from scenes import quadric
from scenes.materials import IMAGE_TEXTURE, bake_surfaces, bake_tile, bake_tiles, image_tile, texture_tile_metres
from scenes.mesh import MeshData, box_faces, box_mesh_many, mesh_data, primitive_arrays, proxy_corners_many
from scenes.scene import Shape

if TYPE_CHECKING:
    from datagen.mitsuba.loaded import LoadedScene

ATTRIBUTES = (("face_roughness", 1), ("face_metallic", 1))
_QUADRIC = {"sphere": quadric.SPHERE, "cylinder": quadric.CYLINDER}


def merged_mesh():
    """An empty merged mesh (one triangle) with its BSDF; returns (mesh, atlas texture)."""
    texture = atlas.make_texture()
    bsdf = merged_bsdf.load(texture, {"type": "mesh_attribute", "name": "face_roughness"},
                            {"type": "mesh_attribute", "name": "face_metallic"})
    props = mi.Properties()
    props["bsdf"] = bsdf
    mesh = mi.Mesh(MERGED, 3, 1, props, True, True)
    buffer = type(mesh.vertex_positions_buffer())  # mi.Float in JIT variants, a dynamic array in scalar ones
    for name, channels in ATTRIBUTES:
        mesh.add_attribute(name, channels, buffer(np.full(channels, 0.5, np.float32)))  # one face
    return mesh, texture


def empty_face_tables() -> dict[str, np.ndarray]:
    return {"instance": np.zeros(0, np.int32), "semantic": np.zeros(0, np.int32), "nir": np.zeros(0, np.float32),
            "quadric": np.zeros(0, np.int64)}


def _empty_quadrics() -> dict[str, np.ndarray]:
    return {"kind": np.zeros(0, np.int8), "A": np.zeros((0, 3, 3)), "b": np.zeros((0, 3)),
            "radius": np.zeros(0), "half_height": np.zeros(0)}


def _set_attributes(loaded: LoadedScene, values: dict[str, np.ndarray]) -> None:
    for name, _ in ATTRIBUTES:
        loaded._set_buffer(f"{MERGED}.{name}", loaded._float(np.ascontiguousarray(values[name], np.float32).ravel()))


def park(loaded: LoadedScene) -> None:
    """No merged faces: one 1 mm triangle far below the scene, reported as a miss."""
    loaded._park_mesh(MERGED)
    _set_attributes(loaded, {"face_roughness": np.full(1, 0.5), "face_metallic": np.zeros(1)})
    loaded.atlas_texture.set(np.full((1, 3), 0.5, np.float32), np.zeros(1), np.ones(1))
    loaded.merged_faces = empty_face_tables()
    loaded.merged_quadrics = _empty_quadrics()


def _material_key(mat) -> tuple | str:
    """What a textured material's atlas cell depends on: its name, texture parameters and albedo (a tuple;
    JSON where a texture holds something unhashable)."""
    try:
        tex = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in mat.texture.items()))
        key = (mat.name, tex, tuple(map(float, mat.albedo)))
        hash(key)
        return key
    except TypeError:
        return json.dumps([mat.name, mat.texture, list(map(float, mat.albedo))], sort_keys=True, default=str)


def _tile_cell(cells: atlas.Atlas, mat, res: int, baked: dict) -> tuple[int, int]:
    """The atlas cell of a box's, rectangle's or mesh's base colour: its material's repeating tile (from
    `baked`, id(material) -> tile, when there), or a 1 x 1 cell of its albedo."""
    if not mat.texture:
        c = np.asarray(mat.albedo, np.float64).astype(np.float32)
        return cells.cell(("albedo", c.tobytes()), lambda: c.reshape(1, 1, 3))
    def make():
        if mat.texture.get("kind") == IMAGE_TEXTURE:
            return image_tile(mat, res)
        return baked[id(mat)] if id(mat) in baked else bake_tile(mat, res)

    return cells.cell(("tile", _material_key(mat), res), make)


def _surface(shape: Shape) -> tuple[float, float, float]:
    """(radius, u extent, v extent) in metres of a sphere's or cylinder's whole surface (Mitsuba's uv
    parametrization: u around the axis, v along it or from pole to pole)."""
    r = float(shape.size[0])
    return r, 2 * math.pi * r, (math.pi * r if shape.kind == "sphere" else float(shape.size[2]))


@dataclass(frozen=True)
class _Lookup:
    """What decides a shape's atlas cell: its Material object (shapes that share one share the cell)
    and, for a textured sphere or cylinder, the size of its whole surface (`_surface`; None: the
    material's tile, or its albedo)."""

    material: int  # id() of the Material object
    surface: tuple[float, float, float] | None = None


def _cells(cells: atlas.Atlas, shapes: list[Shape], res: int) -> tuple[np.ndarray, np.ndarray]:
    """Per shape (scene order): atlas cell offset and side. Boxes, rectangles and meshes read their
    material's tile (`_tile_cell`); spheres and cylinders an untextured albedo cell too, or, textured, the
    bitmap of their whole surface, baked for all of one material's surfaces in one `bake_surfaces` call.
    Cells enter the atlas in the order of their first shape, so the texel layout is deterministic."""
    lookups = [_Lookup(id(s.material), _surface(s) if s.material.texture and s.kind in _QUADRIC else None)
               for s in shapes]
    first: dict[_Lookup, Shape] = {}
    for s, lk in zip(shapes, lookups):
        first.setdefault(lk, s)
    surfaces: dict[int, list[_Lookup]] = {}  # material -> its whole-surface lookups
    for lk in first:
        if lk.surface is not None:
            surfaces.setdefault(lk.material, []).append(lk)
    bitmaps: dict[_Lookup, np.ndarray] = {}
    for lks in surfaces.values():
        e = np.array([lk.surface[1:] for lk in lks], np.float64)
        bitmaps.update(zip(lks, bake_surfaces(first[lks[0]].material, e[:, 0], e[:, 1], res)))
    # the procedural tiles of the other textured materials, all in one `bake_tiles` call
    tiled = [lk for lk, s in first.items() if lk.surface is None and s.material.texture
             and s.material.texture.get("kind") != IMAGE_TEXTURE]
    tiles = dict(zip((lk.material for lk in tiled), bake_tiles([first[lk].material for lk in tiled], res))) \
        if tiled else {}
    cell_of: dict[_Lookup, tuple[int, int]] = {}
    for lk, s in first.items():
        if lk.surface is None:
            cell_of[lk] = _tile_cell(cells, s.material, res, tiles)
        else:
            r, _, extent_v = lk.surface
            cell_of[lk] = cells.cell(("surface", _material_key(s.material), r, extent_v, res),
                                     lambda lk=lk: bitmaps[lk])
    offset, side = np.empty(len(shapes), np.int64), np.empty(len(shapes), np.int64)
    for i, lk in enumerate(lookups):
        offset[i], side[i] = cell_of[lk]
    return offset, side


_PRIMITIVES = ("box", "cylinder", "sphere")


def _geometry(shapes: list[Shape], eye: np.ndarray, index_of: dict[str, np.ndarray], poses: np.ndarray,
              sizes: np.ndarray) -> tuple[MeshData, np.ndarray]:
    """The merged triangles of `shapes` in scene order, and the face count of each shape.

    Boxes, spheres and cylinders are computed per kind in one vectorised pass (`scenes.mesh.box_mesh_many`,
    and `proxy_corners_many` on the proxies' distinct corners, gathered: the same numbers as one
    `mesh_data` / `proxy_mesh_data` call per shape); rectangles and triangle meshes (few per scene) one by
    one. Each kind's block is cast to float32 (what the Mitsuba mesh holds; the same values as casting at
    the end) and its shapes' rows are concatenated in scene order. `index_of[kind]`: scene positions of
    that kind's shapes; `poses` / `sizes`: those of the box / cylinder / sphere shapes, in scene order
    (`index_of["primitive"]`)."""
    n = len(shapes)
    prim_pos = np.full(n, -1, np.int64)
    prim_pos[index_of["primitive"]] = np.arange(len(index_of["primitive"]))
    pos, nrm, uv, local_faces = [None] * n, [None] * n, [None] * n, [None] * n  # per shape, float32 / int64
    for kind in _PRIMITIVES:
        idx = index_of[kind]
        if len(idx) == 0:
            continue
        j = prim_pos[idx]
        if kind == "box":
            tile_m = np.array([texture_tile_metres(shapes[i].material) if shapes[i].material.texture else 1.0
                               for i in idx], np.float64)
            p, nr, st = (a.astype(np.float32) for a in box_mesh_many(poses[j], sizes[j], tile_m))
            f = box_faces()
            for k, i in enumerate(idx.tolist()):
                pos[i], nrm[i], uv[i], local_faces[i] = p[k], nr[k], st[k], f
        else:
            p, nr, corner, st = proxy_corners_many(kind, poses[j], sizes[j])
            p = np.take(p.astype(np.float32), corner, axis=1)
            nr = np.take(nr.astype(np.float32), corner, axis=1)
            st, f = st.astype(np.float32), np.arange(len(corner), dtype=np.int64).reshape(-1, 3)
            for k, i in enumerate(idx.tolist()):
                pos[i], nrm[i], uv[i], local_faces[i] = p[k], nr[k], st, f
    for i in index_of["single"].tolist():
        s = shapes[i]  # mesh_data validates the shape
        m = mesh_data(s, texture_tile_metres(s.material) if s.material.texture else 1.0, eye)
        pos[i], nrm[i], uv[i], local_faces[i] = (m.positions.astype(np.float32), m.normals.astype(np.float32),
                                                 m.uv.astype(np.float32), m.faces)
    nv = np.array([len(a) for a in pos], np.int64)
    nf = np.array([len(a) for a in local_faces], np.int64)
    faces = np.concatenate(local_faces) + np.repeat(np.cumsum(nv) - nv, nf)[:, None]  # + its shape's first vertex
    return MeshData(np.concatenate(pos), np.concatenate(nrm), np.concatenate(uv), faces), nf


def write(loaded: LoadedScene, shapes: list[Shape], eye: np.ndarray) -> bool:
    """Write `shapes` (any kinds) into the merged mesh (parked when there are none) and fill
    `loaded.merged_faces` / `merged_quadrics` and the atlas texture; True when it holds faces.

    Per-shape Python is kept to gathering attributes: the triangles of each primitive kind, the per-face
    tables and the quadric tables are built by whole-array numpy operations (a street has ~500 shapes)."""
    if not shapes:
        park(loaded)
        return False
    kinds = np.array([s.kind for s in shapes])
    index_of = {k: np.flatnonzero(kinds == k) for k in _PRIMITIVES}
    index_of["primitive"] = np.flatnonzero(np.isin(kinds, _PRIMITIVES))
    index_of["single"] = np.flatnonzero(~np.isin(kinds, _PRIMITIVES))
    prim = [shapes[i] for i in index_of["primitive"]]
    poses, sizes = primitive_arrays(prim) if prim else (np.zeros((0, 4, 4)), np.zeros((0, 3)))
    mesh, nf = _geometry(shapes, eye, index_of, poses, sizes)  # validates the rectangles and meshes: before baking
    cells = atlas.Atlas()
    offset, side = _cells(cells, shapes, TEXTURE_RES)

    mats = [s.material for s in shapes]
    quadric_of = np.full(len(shapes), -1, np.int64)  # per shape: its row in the quadric tables, or -1
    is_q = np.isin(kinds[index_of["primitive"]], tuple(_QUADRIC))
    quadric_of[index_of["primitive"][is_q]] = np.arange(int(is_q.sum()))

    def per_face(values, dtype):
        return np.repeat(np.asarray(values, dtype), nf)

    loaded._set_mesh(MERGED, mesh)
    rough = np.clip(np.array([m.roughness for m in mats], np.float64), MIN_ROUGHNESS, 1.0)
    metal = np.clip(np.array([m.metallic for m in mats], np.float64), 0.0, 1.0)
    _set_attributes(loaded, {"face_roughness": per_face(rough, np.float32),
                             "face_metallic": per_face(metal, np.float32)})
    loaded.atlas_texture.set(cells.texels(), per_face(offset, np.int64), per_face(side, np.int64))
    loaded.merged_faces = {"instance": per_face([s.instance_id for s in shapes], np.int32),
                           "semantic": per_face([s.semantic for s in shapes], np.int32),
                           "nir": per_face([m.nir_reflectance for m in mats], np.float32),
                           "quadric": per_face(quadric_of, np.int64)}
    if is_q.any():
        inv = np.linalg.inv(poses[is_q])
        qk = kinds[index_of["primitive"]][is_q]
        loaded.merged_quadrics = {"kind": np.where(qk == "sphere", quadric.SPHERE, quadric.CYLINDER).astype(np.int8),
                                  "A": np.ascontiguousarray(inv[:, :3, :3]), "b": np.ascontiguousarray(inv[:, :3, 3]),
                                  "radius": sizes[is_q, 0].copy(), "half_height": sizes[is_q, 2] / 2.0}
    else:
        loaded.merged_quadrics = _empty_quadrics()
    return True


# The ids a hit on the merged mesh takes from its face tables, and their Dr.Jit types: `resolve` (numpy)
# and `resolve_jit` (inside a ray-query kernel) are the two readers of these tables.
FACE_IDS = {"instance": "Int32", "semantic": "Int32", "nir": "Float"}


def jit_column(values: np.ndarray, tp: str):
    """A numpy id column as the Dr.Jit array of type `tp` ("Int32" or "Float", as in FACE_IDS)."""
    return getattr(mi, tp)(np.asarray(values).astype(np.float32 if tp == "Float" else np.int32))


def resolve(loaded: LoadedScene, cls: np.ndarray, prim: np.ndarray, out: dict[str, np.ndarray]) -> tuple:
    """Hits on the merged mesh (cls == CLS_MERGED): take instance / semantic / NIR from its face tables
    at `prim` and mark them CLS_OBJECT, in place. Returns (ray indices, faces) of those hits, for
    `refine`."""
    m = np.flatnonzero(cls == CLS_MERGED)
    if len(m) == 0:
        return m, m
    ft = loaded.merged_faces
    # a stale prim index cannot occur (Mitsuba and the table hold the same faces); clip for safety
    f = np.minimum(np.asarray(prim, np.int64)[m], len(ft["instance"]) - 1)
    for key in FACE_IDS:
        out[key][m] = ft[key][f]
    cls[m] = CLS_OBJECT
    return m, f


def resolve_jit(loaded: LoadedScene, cls, prim, ids: dict) -> tuple:
    """`resolve` as Dr.Jit expressions, for a kernel that already gathered `cls` and the shapes' `ids`
    (`FACE_IDS` keys) per hit: on merged-mesh hits the ids come from the face tables at `prim` and cls
    becomes CLS_OBJECT. Returns (cls, ids, quadric, face): quadric the face's analytic-shape row (-1:
    none), face the (clipped) face index that `refine` takes."""
    import drjit as dr

    ft = _jit_face_tables(loaded)
    on = cls == CLS_MERGED
    face = dr.minimum(prim, ft["last"])  # clipped for safety, as in `resolve`
    ids = {key: dr.select(on, dr.gather(getattr(mi, tp), ft[key], face, on), ids[key]) for key, tp in FACE_IDS.items()}
    quadric_row = dr.select(on, dr.gather(mi.Int32, ft["quadric"], face, on), -1)
    return dr.select(on, CLS_OBJECT, cls), ids, quadric_row, face


def _jit_face_tables(loaded: LoadedScene) -> dict:
    """Dr.Jit copies of the face tables, cached per scene generation; the last face index enters the
    kernel as an opaque value, never as a literal (a new scene must not recompile)."""
    import drjit as dr

    cache = getattr(loaded, "_jit_face_cache", None)
    if cache is not None and cache[0] == loaded.generation:
        return cache[1]
    ft = loaded.merged_faces
    nf = len(ft["instance"])

    # a parked merged mesh has no faces (and no CLS_MERGED hits): one dummy entry
    tabs = {key: jit_column(ft[key] if nf else np.zeros(1, ft[key].dtype), tp)
            for key, tp in {**FACE_IDS, "quadric": "Int32"}.items()}
    tabs["last"] = dr.opaque(mi.UInt32, max(nf - 1, 0))
    loaded._jit_face_cache = (loaded.generation, tabs)
    return tabs


def refine(loaded: LoadedScene, o: np.ndarray, d: np.ndarray, hits: tuple, out: dict[str, np.ndarray]) -> None:
    """Hits on a sphere / cylinder proxy (`hits` from `resolve`): the exact analytic hit of the same ray
    (`scenes.quadric`) replaces range and normal (turned toward the ray); a ray that meets the proxy
    but misses the shape inside it is reported as CLS_PASS (looked through, like a light panel)."""
    m, f = hits
    if len(m) == 0:
        return
    q = loaded.merged_faces["quadric"][f]
    sel = q >= 0
    if not sel.any():
        return
    rays, q = m[sel], q[sel]
    tab = loaded.merged_quadrics
    t, n = quadric.intersect(tab["kind"][q], tab["A"][q], tab["b"][q], tab["radius"][q], tab["half_height"][q],
                             o[rays], d[rays])
    ok = np.isfinite(t)
    hit, miss = rays[ok], rays[~ok]
    out["t"][hit] = t[ok]
    out["normal"][hit] = facing(n[ok], d[hit])
    out["cls"][miss] = CLS_PASS
    out["normal"][miss] = 0.0
    if "albedo" in out:
        out["albedo"][miss] = 0.0
