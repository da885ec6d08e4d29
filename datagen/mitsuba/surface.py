"""Surface attributes of hits computed in numpy from what a `LoadedScene` last wrote, without
Mitsuba's surface-interaction and BSDF virtual calls (whose fixed cost grows with the number of live
shapes; see `datagen.mitsuba.raycaster`).

- `surface`: geometric normals and texture coordinates from (registry id, primitive index, hit point,
  barycentrics): mesh face normals from the same float32 vertices Mitsuba holds, analytic sphere /
  cylinder / disk normals and uv from the object-space hit point.
- `albedo`: the principled BSDF's base-colour bitmap looked up bilinearly at uv, as Mitsuba's
  `bitmap` texture does.
- `facing` / `facing_sign`: normals turned toward the ray origin (every hit's normal in the G-buffer
  and the ray casts, Mitsuba's own and the analytic proxies' alike).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from datagen.mitsuba.constants import CLS_MERGED, CLS_OBJECT, MERGED, SLOT_KINDS

if TYPE_CHECKING:
    from datagen.mitsuba.loaded import LoadedScene

PART_MESH, PART_SPHERE, PART_CYLINDER, PART_DISK = 0, 1, 2, 3  # how a registry id's surface is evaluated


def geometry(loaded: LoadedScene) -> dict[str, np.ndarray]:
    """Registry-id indexed geometry of the current scene for `datagen.mitsuba.raycaster`, cached per
    generation: per mesh face its unit geometric normal (cross(p1 - p0, p2 - p0), the winding Mitsuba's
    mesh uses for `si.n`, from the same float32 vertices) and its corners' texture coordinates, each
    mesh slot's first face in those tables, and for analytic shapes the world-to-object affine map
    (A, b) and the part kind."""
    cache = getattr(loaded, "_geom_cache", None)
    if cache is not None and cache[0] == loaded.generation:
        return cache[1]
    cls = loaded.id_tables()["cls"]
    names = list(loaded.slot_names["mesh"])
    live = [cls[i] == CLS_OBJECT for i in range(len(names))]
    if loaded.key.merge:  # the merged mesh's faces come last
        names.append(MERGED)
        live.append(cls[loaded.n_flat - 1] == CLS_MERGED)
    tris, tri_uvs, first = [], [], np.zeros(len(names) + 1, np.int64)
    for i, name in enumerate(names):
        count = 0
        if live[i]:
            pos, faces, uv = loaded.mesh_geometry[name]
            tris.append(pos[faces])
            tri_uvs.append(uv[faces])
            count = len(faces)
        first[i + 1] = first[i] + count
    if tris:
        tri = np.concatenate(tris).astype(np.float64)
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        tri_uv = np.concatenate(tri_uvs).astype(np.float64)
    else:
        fn, tri_uv = np.zeros((1, 3)), np.zeros((1, 3, 2))
    flat = loaded.rid_flat
    n_rid = len(flat)
    part = np.zeros(n_rid, np.int8)
    face0 = np.zeros(n_rid, np.int64)
    A = np.zeros((n_rid, 3, 3))
    b = np.zeros((n_rid, 3))
    rids, mats = [], []
    last = np.zeros(n_rid, np.int64)
    for rid, (kind, i) in loaded.shape_slot.items():
        if kind in ("mesh", "merged"):
            j = i if kind == "mesh" else len(names) - 1
            face0[rid] = first[j]
            last[rid] = max(first[j + 1] - first[j] - 1, 0)
        elif kind in ("sphere", "cylinder"):
            name = loaded.shape_name[rid]
            part[rid] = PART_SPHERE if kind == "sphere" else (
                PART_CYLINDER if name == loaded.slot_names["cylinder"][i] else PART_DISK)
            rids.append(rid)
            mats.append(loaded.to_world[name + ".to_world"])
    if rids:
        inv = np.linalg.inv(np.stack(mats))
        A[rids] = inv[:, :3, :3]
        b[rids] = inv[:, :3, 3]
    out = {"face_normal": fn, "face_uv": tri_uv, "face0": face0, "last_face": last, "part": part,
           "A": A, "b": b}
    loaded._geom_cache = (loaded.generation, out)
    return out


def _base_colors(loaded: LoadedScene) -> dict[str, np.ndarray]:
    """Per flat slot of the current scene: a uniform base colour (N_slots, 3) or an index into a stack of
    the textured slots' bitmaps (N_tex, H, W, 3) float32 (-1: uniform), cached per generation."""
    cache = getattr(loaded, "_color_cache", None)
    if cache is not None and cache[0] == loaded.generation:
        return cache[1]
    cls = loaded.id_tables()["cls"]
    names = [n for kind in SLOT_KINDS for n in loaded.slot_names[kind]]  # flat slot order
    const = np.zeros((loaded.n_flat, 3), np.float32)  # (+ the merged mesh, last: colours per face)
    tex = np.full(loaded.n_flat, -1, np.int64)
    stack = []
    for f, name in enumerate(names):
        if cls[f] != CLS_OBJECT:
            continue
        tile, uniform = loaded.base_color[name]
        if uniform:
            const[f] = tile[0, 0]
        else:
            tex[f] = len(stack)
            stack.append(tile)
    out = {"const": const, "tex": tex, "tiles": np.stack(stack) if stack else np.zeros((1, 1, 1, 3), np.float32)}
    loaded._color_cache = (loaded.generation, out)
    return out


def _bilinear_repeat(tiles: np.ndarray, k: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup in bitmaps `tiles[k]` (H, W, 3) at texture coordinates uv (N, 2) with repeat
    wrapping, texel centres at (i + 0.5) / W: Mitsuba's `bitmap` (filter_type bilinear, wrap_mode
    repeat; row index = v). Returns (N, 3) float32."""
    Hh, Ww = tiles.shape[1:3]
    flat = tiles.reshape(-1, 3)
    x = uv[:, 0] * Ww - 0.5
    y = uv[:, 1] * Hh - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    wx = (x - x0).astype(np.float32)[:, None]
    wy = (y - y0).astype(np.float32)[:, None]
    x0, y0 = x0.astype(np.int64) % Ww, y0.astype(np.int64) % Hh
    x1, y1 = (x0 + 1) % Ww, (y0 + 1) % Hh
    r0, r1 = k * (Hh * Ww) + y0 * Ww, k * (Hh * Ww) + y1 * Ww
    top = np.take(flat, r0 + x0, axis=0) * (1.0 - wx) + np.take(flat, r0 + x1, axis=0) * wx
    bottom = np.take(flat, r1 + x0, axis=0) * (1.0 - wx) + np.take(flat, r1 + x1, axis=0) * wx
    return top * (1.0 - wy) + bottom * wy


def surface(loaded: LoadedScene, rid: np.ndarray, prim: np.ndarray, p: np.ndarray,
             prim_uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Geometric normals (N, 3) float64, unit, not yet turned toward the ray, and with `prim_uv` the
    texture coordinates (N, 2), of hits on scene objects: registry ids `rid`, primitive index `prim`,
    world hit points `p`, barycentrics `prim_uv` (Mitsuba's preliminary intersection: b1, b2).

    Meshes: the face normal; uv = b0 uv0 + b1 uv1 + b2 uv2. Analytic shapes (object space: unit sphere,
    cylinder x^2 + y^2 = 1 for z in [0, 1], unit disk in z = 0) from the object-space hit point
    q = A p + b: local normal q, (q_x, q_y, 0) or (0, 0, 1), taken to world with the inverse transpose
    A^T (exact for Mitsuba's scaled to_world matrices); uv as Mitsuba parametrizes them, with
    phi = atan2(q_y, q_x) in [0, 2 pi): sphere (phi / 2 pi, theta / pi), cylinder (phi / 2 pi, q_z),
    disk (|q_xy|, phi / 2 pi)."""
    g = geometry(loaded)
    part = g["part"][rid]
    n = np.zeros((len(rid), 3))
    uv = None if prim_uv is None else np.zeros((len(rid), 2))
    m = part == PART_MESH
    all_mesh = bool(m.all())  # the common case: skip the boolean-mask copies
    if m.any():
        rm = rid if all_mesh else rid[m]
        pm = prim if all_mesh else prim[m]
        # a stale prim index cannot occur (Mitsuba and the table hold the same faces); clip for safety
        face = g["face0"][rm] + np.minimum(pm, g["last_face"][rm])
        fn = np.take(g["face_normal"], face, axis=0)
        if uv is not None:
            bu = prim_uv if all_mesh else prim_uv[m]
            c = np.take(g["face_uv"], face, axis=0)
            muv = c[:, 0] + (c[:, 1] - c[:, 0]) * bu[:, 0:1] + (c[:, 2] - c[:, 0]) * bu[:, 1:2]
        if all_mesh:
            return fn, (muv if uv is not None else None)
        n[m] = fn
        if uv is not None:
            uv[m] = muv
    a = ~m
    if a.any():
        ra = rid[a]
        A = g["A"][ra]
        q = np.einsum("nij,nj->ni", A, p[a]) + g["b"][ra]
        pa = part[a]
        if uv is not None:
            phi = np.arctan2(q[:, 1], q[:, 0])
            u = np.where(phi < 0, phi + 2.0 * np.pi, phi) / (2.0 * np.pi)
            theta = np.arccos(np.clip(q[:, 2] / np.maximum(np.linalg.norm(q, axis=1), 1e-300), -1.0, 1.0))
            uv[a, 0] = np.where(pa == PART_DISK, np.hypot(q[:, 0], q[:, 1]), u)
            uv[a, 1] = np.where(pa == PART_SPHERE, theta / np.pi, np.where(pa == PART_CYLINDER, q[:, 2], u))
        q[pa == PART_CYLINDER, 2] = 0.0
        q[pa == PART_DISK] = (0.0, 0.0, 1.0)
        w = np.einsum("nji,nj->ni", A, q)  # A^T q
        n[a] = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
    return n, uv


def albedo(loaded: LoadedScene, rid: np.ndarray, uv: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """The principled BSDF's diffuse reflectance = its bitmap base colour at uv (Mitsuba's
    `eval_diffuse_reflectance` of `principled` returns base_color regardless of metallic,
    docs/mitsuba.md sec. 9), (N, 3) float32; on the merged mesh face `prim`'s atlas cell at uv."""
    c = _base_colors(loaded)
    flat = loaded.rid_flat[rid]
    k = c["tex"][flat]
    out = np.take(c["const"], flat, axis=0)
    t = k >= 0
    if t.all():
        return _bilinear_repeat(c["tiles"], k, uv)
    if t.any():
        out[t] = _bilinear_repeat(c["tiles"], k[t], uv[t])
    if loaded.key.merge:
        m = flat == loaded.n_flat - 1
        if m.any():
            out[m] = loaded.atlas_texture.lookup(prim[m], uv[m])
    return out


def facing_sign(nx: np.ndarray, ny: np.ndarray, nz: np.ndarray, d: np.ndarray) -> np.ndarray:
    """float32 -1 for every ray whose normal points away from its origin (dot(n, d) > 0), else +1, so
    that n * sign faces the ray; zero normals stay zero. The test is in float64 (a float32 normal is
    widened exactly; d is float64), per ray as (n_x d_x + n_y d_y) + n_z d_z: the same sum whatever
    the layout of the caller's arrays (one pass per component, ~4x faster than a row-wise einsum
    over (N, 3))."""
    dot = nx * d[:, 0]
    dot += ny * d[:, 1]
    dot += nz * d[:, 2]
    return np.where(dot > 0, np.float32(-1), np.float32(1))


def facing(n: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, 3) float32 normals flipped so that dot(n, d) <= 0 (they face the ray origin), `facing_sign`."""
    sign = facing_sign(n[:, 0], n[:, 1], n[:, 2], d)
    return n.astype(np.float32) * sign[:, None]
