"""Procedural textures: the reference evaluation of `Material.texture` (vocabulary: `scenes.texture_kinds`)
and the bitmaps a renderer bakes from it.

The pattern is a function of surface coordinates (u, v) in metres; `evaluate_texture` is the
reference implementation (numpy) that a renderer can bake into a bitmap. Surface coordinates per
shape kind (object frame): box faces normal to z use (x, y), normal to x use (y, z), normal to y use
(x, z); rectangle (x, y); cylinder (radius * azimuth, z); sphere (radius * azimuth, radius * polar);
mesh (x, y). NIR reflectance is per material (not textured).
"""

from __future__ import annotations

import math

import numpy as np

from scenes.errors import SceneConfigError
from scenes.scene import Material
from scenes.texture_kinds import IMAGE_TEXTURE, TEXTURE_KINDS


def _hash_lattice(ix: np.ndarray, iy: np.ndarray, seed) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer lattice point (integer hash, no RNG state)."""
    salt = seed * 2246822519 if isinstance(seed, np.ndarray) else int(seed) * 2246822519  # int64 seeds < 2^31
    h = (ix.astype(np.int64) * 374761393 + iy.astype(np.int64) * 668265263 + salt) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF).astype(np.float64) / float(0x1000000)


def _corner_values(iu: np.ndarray, iv: np.ndarray, seed: int) -> tuple[np.ndarray, ...]:
    """Lattice values at the four corners (iu, iv), (iu + 1, iv), (iu, iv + 1), (iu + 1, iv + 1) of each
    query's cell (iu, iv broadcast against each other). A texture bake queries thousands of points in a few
    cells, so the values are hashed once per lattice point of the covered block and gathered (the same
    numbers as hashing each query)."""
    shape = np.broadcast_shapes(np.shape(iu), np.shape(iv))  # a bake passes a row of u and a column of v
    if math.prod(shape) == 0:
        z = np.zeros(shape)
        return z, z, z, z
    lo_u, lo_v = iu.min(), iv.min()
    nu, nv = int(iu.max() - lo_u) + 2, int(iv.max() - lo_v) + 2
    if nu * nv > math.prod(shape):  # scattered queries: hash them directly
        return (_hash_lattice(iu, iv, seed), _hash_lattice(iu + 1, iv, seed), _hash_lattice(iu, iv + 1, seed),
                _hash_lattice(iu + 1, iv + 1, seed))
    lattice = _hash_lattice(lo_u + np.arange(nu)[None, :], lo_v + np.arange(nv)[:, None], seed)
    ju, jv = (iu - lo_u).astype(np.int64), (iv - lo_v).astype(np.int64)
    return lattice[jv, ju], lattice[jv, ju + 1], lattice[jv + 1, ju], lattice[jv + 1, ju + 1]


def _noise_grid(iu: np.ndarray, iv: np.ndarray, fu: np.ndarray, fv: np.ndarray, seed) -> np.ndarray:
    """The value noise of `texture_weight` on K separable grids (bakes' texels), (K, M, N): lattice cells
    iu and smoothed fractions fu (K, 1, N) along u, iv and fv (K, M, 1) along v. The lattice values of the
    rows and columns in use are hashed in one block, and the interpolation along u, which depends on a
    texel's row only through its lattice row, is done once per lattice row and gathered: every texel gets
    the same operations on the same numbers as the general formula. `seed`: an int, or (K, 1, 1) int64."""
    lo_u, lo_v = iu.min(axis=2, keepdims=True), iv.min(axis=1, keepdims=True)
    span_u, span_v = iu.max(axis=2, keepdims=True) - lo_u + 2, iv.max(axis=1, keepdims=True) - lo_v + 2
    if (span_u > 2 * iu.shape[2]).any() or (span_v > 2 * iv.shape[1]).any():
        # features much smaller than a texel: hash only the distinct cells, one grid at a time
        seeds = np.broadcast_to(seed, (len(iu), 1, 1))[:, 0, 0] if isinstance(seed, np.ndarray) else [seed] * len(iu)
        return np.stack([_noise_grid_sparse(iu[k, 0], iv[k, :, 0], fu[k], fv[k], int(seeds[k]))
                         for k in range(len(iu))])
    # a bake's coordinates increase along each axis, so the dense block of cells is short
    K, R, C, N = len(iu), int(span_v.max()), int(span_u.max()), iu.shape[2]
    lattice = _hash_lattice(lo_u + np.arange(C), lo_v + np.arange(R)[:, None], seed).ravel()  # (K, R, C) flat
    at = (np.arange(K * R).reshape(K, R, 1) * C) + (iu - lo_u).astype(np.int64)  # cell (k, r, iu) of each column
    along_u = (np.take(lattice, at) * (1 - fu) + np.take(lattice, at + 1) * fu).reshape(K * R, N)
    r0 = ((iv - lo_v).astype(np.int64) + R * np.arange(K).reshape(K, 1, 1)).reshape(-1)  # row (k, iv) of each row
    return (np.take(along_u, r0, axis=0).reshape(K, -1, N) * (1 - fv)
            + np.take(along_u, r0 + 1, axis=0).reshape(K, -1, N) * fv)


def _noise_grid_sparse(iu: np.ndarray, iv: np.ndarray, fu: np.ndarray, fv: np.ndarray, seed: int) -> np.ndarray:
    """`_noise_grid` of one grid (iu (N,), iv (M,), fu (1, N), fv (M, 1)) over its distinct lattice cells."""
    cols, rows = np.unique(np.concatenate([iu, iu + 1])), np.unique(np.concatenate([iv, iv + 1]))
    lattice = _hash_lattice(cols[None, :], rows[:, None], seed)
    c0, c1 = np.searchsorted(cols, iu), np.searchsorted(cols, iu + 1)
    along_u = np.take(lattice, c0, axis=1) * (1 - fu) + np.take(lattice, c1, axis=1) * fu
    return (np.take(along_u, np.searchsorted(rows, iv), axis=0) * (1 - fv)
            + np.take(along_u, np.searchsorted(rows, iv + 1), axis=0) * fv)


def _separable(u: np.ndarray, v: np.ndarray) -> bool:
    """u (1, N) and v (M, 1), or u (K, 1, N) and v (K, M, 1): a bake's texel grid(s), non-empty."""
    if u.ndim != v.ndim or u.ndim not in (2, 3) or u.size * v.size == 0:
        return False
    return u.shape[-2] == 1 and v.shape[-1] == 1 and (u.ndim == 2 or u.shape[0] == v.shape[0])


def texture_weight(texture: dict, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Weight w in [0, 1] of `albedo2` at surface coordinates (u, v) in metres (u and v broadcast against
    each other; stripes depend on u alone and keep u's shape).

    checker: w = 1 on squares of edge `scale` where floor(u/s) + floor(v/s) is odd.
    stripes: w = 1 on the second half of each period `scale` along u (bands parallel to v).
    noise: bilinear-smoothstep value noise with feature size `scale` on the integer lattice hashed
        from `seed`.
    """
    kind = texture["kind"]
    s = float(texture["scale"])
    return _weight(kind, u, v, s, int(texture.get("seed", 0)) if kind == "noise" else 0)


def _weight(kind: str, u: np.ndarray, v: np.ndarray, s, seed) -> np.ndarray:
    """`texture_weight` with the scale s and noise seed as numbers, or as (K, 1, 1) arrays for K separable
    grids u (K, 1, N), v (K, M, 1) of K materials of one texture kind (`bake_tiles`)."""
    u = np.asarray(u, np.float64) / s
    v = np.asarray(v, np.float64) / s
    if kind == "checker":
        return ((np.floor(u) + np.floor(v)) % 2 == 1).astype(np.float64)
    if kind == "stripes":
        return ((u - np.floor(u)) >= 0.5).astype(np.float64)
    if kind == "noise":
        iu, iv = np.floor(u), np.floor(v)
        fu, fv = u - iu, v - iv
        fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
        if _separable(u, v):
            if u.ndim == 2:
                return _noise_grid(iu[None], iv[None], fu[None], fv[None], seed)[0]
            return _noise_grid(iu, iv, fu, fv, seed)
        a, b, c, d = _corner_values(iu, iv, seed)
        return (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv
    raise SceneConfigError(f"unknown texture kind {kind!r}; valid kinds: {', '.join(TEXTURE_KINDS)}")


def _blend(albedo, albedo2, w: np.ndarray, dtype=np.float64) -> np.ndarray:
    """albedo (1 - w) + albedo2 w for texture weights w, linear RGB of shape w.shape + (3,): computed in
    float64 and stored as `dtype`. albedo, albedo2: (3,), or (K, 3) for weights w (K, ...) of K materials.
    One colour channel at a time: a broadcast over a trailing axis of 3 runs numpy's inner loop once
    per texel."""
    a1, a2 = np.asarray(albedo, np.float64), np.asarray(albedo2, np.float64)
    w = np.asarray(w, np.float64)
    out = np.empty(w.shape + (3,), dtype)
    w1 = 1.0 - w
    lead = a1.shape[:-1] + (1,) * (w.ndim - a1.ndim + 1)
    for c in range(3):
        out[..., c] = a1[..., c].reshape(lead) * w1 + a2[..., c].reshape(lead) * w
    return out


def evaluate_texture(material: Material, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Linear-RGB albedo of `material` at surface coordinates (u, v) in metres, shape u.shape + (3,)."""
    if material.texture is None:
        return np.broadcast_to(np.asarray(material.albedo, np.float64), np.shape(u) + (3,)).copy()
    return _blend(material.albedo, material.texture["albedo2"], texture_weight(material.texture, u, v))


def texture_tile_metres(material: Material) -> float:
    """Edge (metres) of the square tile that repeats the material's pattern (`bake_tile`): two checker
    squares, one stripe period, eight noise features (noise is made seamless by the cross-fade)."""
    tex = material.texture
    if not tex or tex.get("kind") == IMAGE_TEXTURE:  # image: uv already span the bitmap
        return 1.0
    s = float(tex["scale"])
    if not s > 0:
        raise ValueError(f"material {material.name!r}: texture scale must be > 0, got {tex['scale']!r}")
    return {"checker": 2.0 * s, "stripes": s}.get(tex["kind"], 8.0 * s)


def bake_tile(material: Material, res: int) -> np.ndarray:
    """(res, res, 3) float32 linear RGB holding one repeating tile of the material's pattern
    (`texture_tile_metres` on a side, texel centres; row index = v, column = u). Checker and stripes
    tiles are exact periods; value noise is made seamless by the four-copy bilinear cross-fade
    w(u,v) = sum_{i,j} n(u - iT, v - jT) * weights, which equals the pattern's statistics away from the
    tile centre and tiles without seams."""
    if not material.texture:
        T = texture_tile_metres(material)
        c = (np.arange(res) + 0.5) * T / res
        u, v = np.meshgrid(c, c)
        return evaluate_texture(material, u, v).astype(np.float32)
    return bake_tiles([material], res)[0]


def bake_tiles(materials: list[Material], res: int) -> np.ndarray:
    """`bake_tile` of K materials with procedural textures at once, (K, res, res, 3) float32: each the same
    tile as its own `bake_tile` call (one vectorised pass per texture kind)."""
    out = np.empty((len(materials), res, res, 3), np.float32)
    by_kind: dict = {}
    for k, m in enumerate(materials):
        by_kind.setdefault(m.texture["kind"], []).append(k)
    for kind, ks in by_kind.items():
        mats = [materials[k] for k in ks]
        T = np.array([texture_tile_metres(m) for m in mats], np.float64).reshape(-1, 1, 1)
        s = np.array([float(m.texture["scale"]) for m in mats], np.float64).reshape(-1, 1, 1)
        seed = np.array([int(m.texture.get("seed", 0)) if kind == "noise" else 0 for m in mats],
                        np.int64).reshape(-1, 1, 1)
        # each texel grid is separable (u along columns, v along rows, as np.meshgrid(c, c)): whatever
        # depends on one coordinate is computed once per row or column, the same numbers as on the full grid
        u = (np.arange(res) + 0.5) * T / res  # (K, 1, res)
        v = u.transpose(0, 2, 1)
        if kind != "noise":
            w = _weight(kind, u, v, s, seed)
        else:
            # the four shifted copies n(u - iT, v - jT) are the quadrants of one (2 res, 2 res) grid
            n = _weight(kind, np.concatenate([u, u - T], axis=2), np.concatenate([v, v - T], axis=1), s, seed)
            w00, w10, w11, w01 = n[:, :res, :res], n[:, :res, res:], n[:, res:, res:], n[:, res:, :res]
            w = (w00 * (T - u) * (T - v) + w10 * u * (T - v) + w11 * u * v + w01 * (T - u) * v) / (T * T)
        out[ks] = _blend([m.albedo for m in mats], [m.texture["albedo2"] for m in mats],
                         np.broadcast_to(w, (len(ks), res, res)), np.float32)
    return out


def image_tile(material: Material, res: int) -> np.ndarray:
    """(res, res, 3) float32 linear RGB of an imported mesh's image texture, area-averaged down to a
    fixed bitmap size (so a renderer's kernel never changes)."""
    import cv2

    from scenes.mesh_files import texture_image

    img = texture_image(material.texture["path"])
    return cv2.resize(img, (res, res), interpolation=cv2.INTER_AREA).astype(np.float32)


def bake_surface(material: Material, extent_u: float, extent_v: float, res: int) -> np.ndarray:
    """(res, res, 3) float32 bitmap of the whole surface (u, v) in [0, extent_u] x [0, extent_v] metres
    at texel centres (analytic shapes, whose uv parametrization covers the surface once)."""
    return bake_surfaces(material, [extent_u], [extent_v], res)[0]


def bake_surfaces(material: Material, extent_u, extent_v, res: int) -> np.ndarray:
    """`bake_surface` of one material for K surfaces of extents extent_u, extent_v (K,) metres at once:
    (K, res, res, 3) float32, each the same bitmap as its own `bake_surface` call."""
    eu, ev = np.asarray(extent_u, np.float64).reshape(-1), np.asarray(extent_v, np.float64).reshape(-1)
    c = (np.arange(res) + 0.5) / res
    if not material.texture:
        return np.broadcast_to(np.asarray(material.albedo, np.float64), (len(eu), res, res, 3)).astype(np.float32)
    # separable texel grids, as in `bake_tile`: u = c extent_u along columns, v = c extent_v along rows
    w = texture_weight(material.texture, (c * eu[:, None])[:, None, :], (c * ev[:, None])[:, :, None])
    return _blend(material.albedo, material.texture["albedo2"], np.broadcast_to(w, (len(eu), res, res)), np.float32)


def bake_texture(material: Material, extent_u: float, extent_v: float, pixels_per_metre: float = 200.0,
                 max_pixels: int = 1024) -> np.ndarray:
    """Bitmap (H, W, 3) float32 linear RGB of the pattern over [0, extent_u] x [0, extent_v] metres,
    sampled at texel centres; row r covers v, column c covers u. For renderers without procedural
    textures (map it with uv = (u / extent_u, v / extent_v))."""
    w = int(np.clip(np.ceil(extent_u * pixels_per_metre), 1, max_pixels))
    h = int(np.clip(np.ceil(extent_v * pixels_per_metre), 1, max_pixels))
    uu, vv = np.meshgrid((np.arange(w) + 0.5) * extent_u / w, (np.arange(h) + 0.5) * extent_v / h)
    return evaluate_texture(material, uu, vv).astype(np.float32)
