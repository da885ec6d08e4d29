"""The atlas texture traced into Mitsuba's kernels gives the numpy lookup's colours (the G-buffer's albedo)."""

from __future__ import annotations

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")

from datagen.mitsuba import atlas  # noqa: E402


@pytest.fixture(scope="module")
def variant():
    for v in ("llvm_ad_rgb", "llvm_rgb"):
        if v in mi.variants():
            mi.set_variant(v)
            return v
    pytest.skip("no LLVM variant of Mitsuba")


def _atlas(rng):
    a = atlas.Atlas()
    cells = [a.cell(k, lambda r=r: rng.random((r, r, 3), dtype=np.float32)) for k, r in enumerate((1, 2, 5, 64))]
    off = np.array([c[0] for c in cells], np.uint32)
    res = np.array([c[1] for c in cells], np.uint32)
    return a.texels(), off, res


def test_traced_lookup_matches_numpy(variant):
    rng = np.random.default_rng(3)
    texels, off, res = _atlas(rng)
    tex = atlas.make_texture()
    tex.set(texels, off, res)
    n = 4000
    faces = rng.integers(0, len(off), n)
    # repeats in both directions, texel centres, cell borders and exact integers
    uv = rng.uniform(-3.0, 3.0, (n, 2))
    uv[:200] = np.round(uv[:200])
    uv[200:400] = (np.floor(uv[200:400] * 8) + 0.5) / 8
    uv = uv.astype(np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.prim_index = mi.UInt32(faces.astype(np.uint32))
    si.uv = mi.Point2f(mi.Float(uv[:, 0]), mi.Float(uv[:, 1]))
    c = tex.eval(si)
    got = np.stack([np.array(c.x), np.array(c.y), np.array(c.z)], axis=1)
    want = tex.lookup(faces, uv.astype(np.float64))
    assert np.abs(got - want).max() < 1e-5


def test_nan_uv_stays_inside_the_atlas(variant):
    rng = np.random.default_rng(4)
    texels, off, res = _atlas(rng)
    tex = atlas.make_texture()
    tex.set(texels, off, res)
    si = dr.zeros(mi.SurfaceInteraction3f, 3)
    si.prim_index = mi.UInt32([3, 3, 2])
    si.uv = mi.Point2f(mi.Float([np.nan, 0.5, np.inf]), mi.Float([0.25, np.nan, 0.5]))
    c = tex.eval(si)
    dr.eval(c)  # must not read outside the texel array (a crash) whatever the value
    assert np.array(c.x).shape == (3,)
