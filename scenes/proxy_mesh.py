"""Circumscribed triangle proxies of spheres and cylinders for the renderer.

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
from functools import lru_cache

import numpy as np

from scenes.geometry import transform_many
from scenes.render_mesh import MeshData, unit_normals_many
from scenes.scene import Shape
from scenes.tessellation import unit_cylinder, unit_sphere

PROXY_SECTIONS = 32  # circumscribed cylinder proxies: faces at r, corners at r / cos(pi / 32) = 1.0048 r
PROXY_SUBDIVISIONS = 3  # circumscribed icosphere proxies: faces at >= r, corners at 1.0045 r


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
        v, f = unit_sphere(subdivisions)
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
    v, f = unit_cylinder(sections)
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
    return pos, unit_normals_many(nmat, nrm), corner, uv.reshape(-1, 2)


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
