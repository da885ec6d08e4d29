"""One texture for the whole merged mesh: every face's base colour from a shared texel atlas.

Why: each Mitsuba `bitmap` is its own texture, so each textured object needed its own BSDF, and
Dr.Jit traces every live BSDF instance at every BSDF call site of every frame (measured: ~190 ms a
frame for the 18 textured objects of a warehouse, ~500 ms for a street). With one atlas, the scene
has one BSDF.

Layout: `texels` is a flat float32 array of linear-RGB texels; a face f reads the square cell of
side `res[f]` texels starting at texel `offset[f]` (row-major, row index = v). A textured face's cell
is its material's repeating tile (`scenes.materials.bake_tile`, or the whole-surface bitmap of an
analytic shape); an untextured face reads a 1 x 1 cell holding its albedo.

Lookup, for face f at texture coordinates (u, v): x = frac(u) res - 1/2, y = frac(v) res - 1/2,
bilinear between texels (floor(x) + {0, 1}) mod res and (floor(y) + {0, 1}) mod res: exactly
Mitsuba's `bitmap` (filter_type bilinear, wrap_mode repeat) inside each cell, so a tile repeats over
a surface without splitting its triangles. `AtlasTexture` is that lookup as a Mitsuba texture plugin
(a Python `mi.Texture`, traced into the path tracer's kernel like a built-in one; a numpy branch
serves the scalar variants) and `lookup` the
same in numpy for the G-buffer's albedo.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


class Atlas:
    """Cells of texels: `cell(key, make)` -> (offset, res); `texels()` -> the flat texel array."""

    def __init__(self):
        self._cells: list[np.ndarray] = []
        self._n = 0
        self._keyed: dict = {}

    def cell(self, key, make) -> tuple[int, int]:
        """(texel offset, side) of the cell stored under the hashable `key`; the first time, `make()` gives
        its square (res, res, 3) tile (so a tile shared by many faces is baked once per scene)."""
        if key in self._keyed:
            return self._keyed[key]
        tile = np.asarray(make(), np.float32)
        if tile.ndim != 3 or tile.shape[0] != tile.shape[1] or tile.shape[2] != 3:
            raise ValueError(f"atlas cells are square RGB tiles, got shape {tile.shape}")
        cell = self._keyed[key] = (self._n, int(tile.shape[0]))
        self._cells.append(tile.reshape(-1, 3))
        self._n += tile.shape[0] * tile.shape[1]
        return cell

    def texels(self) -> np.ndarray:
        """(N_texels, 3) float32."""
        return np.concatenate(self._cells) if self._cells else np.full((1, 3), 0.5, np.float32)


def lookup(texels: np.ndarray, offset: np.ndarray, res: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, per-cell repeating lookup (module docstring): texels (N_t, 3), per query cell offset and
    res (N,), uv (N, 2). Returns (N, 3) float32."""
    res = np.asarray(res, np.int64)
    off = np.asarray(offset, np.int64)
    rf = res.astype(np.float64)
    x = (uv[:, 0] - np.floor(uv[:, 0])) * rf - 0.5
    y = (uv[:, 1] - np.floor(uv[:, 1])) * rf - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    wx = (x - x0).astype(np.float32)[:, None]
    wy = (y - y0).astype(np.float32)[:, None]
    x0, y0 = x0.astype(np.int64) % res, y0.astype(np.int64) % res
    x1, y1 = (x0 + 1) % res, (y0 + 1) % res
    r0, r1 = off + y0 * res, off + y1 * res
    top = np.take(texels, r0 + x0, axis=0) * (1.0 - wx) + np.take(texels, r0 + x1, axis=0) * wx
    bottom = np.take(texels, r1 + x0, axis=0) * (1.0 - wx) + np.take(texels, r1 + x1, axis=0) * wx
    return (top * (1.0 - wy) + bottom * wy).astype(np.float32)


_CLASSES: dict[str, type] = {}


def make_texture():
    """A new `AtlasTexture` of the current Mitsuba variant (`mi.Texture` is a different class in each
    variant). Keep the Python object: `set` on it feeds the next frame."""
    variant = mi.variant()
    if variant not in _CLASSES:
        _CLASSES[variant] = _texture_class()
    return _CLASSES[variant](mi.Properties())


def _texture_class() -> type:
    class AtlasTexture(mi.Texture):
        """Mitsuba texture: the atlas colour of face `si.prim_index` at `si.uv` (see the module docstring).

        `set(texels, offset, res)` replaces the data; the arrays are read by the next traced kernel, and
        their sizes are not part of the kernel, so a new scene never recompiles."""

        def __init__(self, props):
            mi.Texture.__init__(self, props)
            self._jit = dr.is_jit_v(mi.Float)
            self.set(np.full((1, 3), 0.5, np.float32), np.zeros(1, np.uint32), np.ones(1, np.uint32))

        def set(self, texels: np.ndarray, offset: np.ndarray, res: np.ndarray) -> None:
            self._np = (np.asarray(texels, np.float32).reshape(-1, 3), np.asarray(offset, np.int64),
                        np.asarray(res, np.int64))
            if self._jit:
                self._texels = mi.Float(np.ascontiguousarray(self._np[0].ravel()))
                self._offset = mi.UInt32(np.ascontiguousarray(offset, np.uint32))
                self._res = mi.UInt32(np.ascontiguousarray(res, np.uint32))
                dr.eval(self._texels, self._offset, self._res)

        def lookup(self, faces: np.ndarray, uv: np.ndarray) -> np.ndarray:
            """The same colours in numpy: faces (N,) int, uv (N, 2) -> (N, 3) float32 (the G-buffer's albedo)."""
            tex, off, res = self._np
            f = np.minimum(np.asarray(faces, np.int64), len(off) - 1)
            return lookup(tex, off[f], res[f], np.asarray(uv, np.float64))

        def eval(self, si, active=True):
            if not self._jit:  # scalar variants: one query at a time
                c = self.lookup(np.array([int(si.prim_index)]), np.array([[si.uv[0], si.uv[1]]]))[0]
                return mi.Color3f(float(c[0]), float(c[1]), float(c[2]))
            face = si.prim_index
            off = dr.gather(mi.UInt32, self._offset, face, active)
            # inactive lanes gather 0; an integer remainder by 0 would raise SIGFPE in every lane
            res = dr.maximum(dr.gather(mi.UInt32, self._res, face, active), 1)
            rf = mi.Float(res)
            x = (si.uv.x - dr.floor(si.uv.x)) * rf - 0.5
            y = (si.uv.y - dr.floor(si.uv.y)) * rf - 0.5
            xf, yf = dr.floor(x), dr.floor(y)
            wx, wy = x - xf, y - yf
            # floor(x) lies in [-1, res - 1] (frac(u) in [0, 1)): wrap by selects, not by an integer
            # remainder (no SIMD integer division on x86: LLVM scalarises it)
            xi, yi = mi.Int32(xf), mi.Int32(yf)
            ri = mi.Int32(res)
            # (the clamp keeps a NaN uv's lanes inside the cell: a gather must never leave the array)
            x0 = dr.minimum(mi.UInt32(dr.select(xi < 0, ri - 1, xi)), res - 1)
            y0 = dr.minimum(mi.UInt32(dr.select(yi < 0, ri - 1, yi)), res - 1)
            x1 = dr.select(x0 + 1 >= res, 0, x0 + 1)
            y1 = dr.select(y0 + 1 >= res, 0, y0 + 1)
            r0, r1 = off + y0 * res, off + y1 * res

            def texel(i):
                return mi.Color3f(*(dr.gather(mi.Float, self._texels, 3 * i + c, active) for c in range(3)))

            top = dr.lerp(texel(r0 + x0), texel(r0 + x1), wx)
            bottom = dr.lerp(texel(r1 + x0), texel(r1 + x1), wx)
            return dr.lerp(top, bottom, wy)

        def eval_1(self, si, active=True):
            return dr.mean(self.eval(si, active))

        def mean(self):
            return float(self._np[0].mean())

        def is_spatially_varying(self):
            return True

        def traverse(self, callback):
            pass  # updated through `set`, not through mi.traverse

        def to_string(self):
            return f"AtlasTexture[{len(self._np[0])} texels, {len(self._np[1])} faces]"

    return AtlasTexture
