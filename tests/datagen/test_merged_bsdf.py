"""The merged mesh's BSDF (datagen.mitsuba.bsdf): the same reflectance as Mitsuba's `principled` for
our materials, importance sampling that matches its own pdf (chi-square), and sample weights that
equal f cos / pdf."""

from __future__ import annotations

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")

# (base colour, roughness, metallic): matte cardboard, glossy black film, rough metal, a half-metal
MATERIALS = [((0.6, 0.3, 0.2), 0.5, 0.0), ((0.05, 0.05, 0.05), 0.2, 0.0), ((0.9, 0.6, 0.3), 0.35, 1.0),
             ((0.5, 0.5, 0.8), 0.9, 0.3)]


@pytest.fixture(scope="module", autouse=True)
def llvm():
    from datagen.mitsuba import select_variant

    if select_variant(None) != "llvm_ad_rgb":
        pytest.skip("needs the llvm_ad_rgb variant")
    mi.set_variant("llvm_ad_rgb")


def _textures(colour, rough, metal):
    return ({"type": "rgb", "value": list(colour)}, {"type": "uniform", "value": rough},
            {"type": "uniform", "value": metal})


def _hemisphere(rng, n):
    v = rng.standard_normal((n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 1e-3
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _interaction(wi: np.ndarray):
    si = dr.zeros(mi.SurfaceInteraction3f, len(wi))
    si.wi = mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2])
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    return si


@pytest.mark.parametrize("colour,rough,metal", MATERIALS)
def test_reflectance_equals_principled(colour, rough, metal):
    from datagen.mitsuba import bsdf

    c, r, m = _textures(colour, rough, metal)
    ours = bsdf.load(c, r, m)
    theirs = mi.load_dict({"type": "principled", "specular": 0.5, "base_color": c, "roughness": rough,
                           "metallic": metal})
    rng = np.random.default_rng(7)
    wi, wo = _hemisphere(rng, 20000), _hemisphere(rng, 20000)
    si, ctx = _interaction(wi), mi.BSDFContext()
    d = mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])
    a, b = np.array(ours.eval(ctx, si, d)), np.array(theirs.eval(ctx, si, d))
    assert (b > 0).mean() > 0.99
    np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-7)
    # below the surface (one-sided, like principled): nothing
    below = mi.Vector3f(wo[:, 0], wo[:, 1], -wo[:, 2])
    assert np.array(ours.eval(ctx, si, below)).max() == 0.0
    # the G-buffer's albedo guide is the base colour
    np.testing.assert_allclose(np.array(ours.eval_diffuse_reflectance(si))[:, 0], colour, rtol=1e-6)


# chi-square: lobes no sharper than alpha = 0.35^2 (the test's 101 x 101 sphere histogram under-resolves
# sharper ones: Mitsuba's own GGX `roughconductor` fails it at alpha 0.04 as well)
@pytest.mark.parametrize("colour,rough,metal", [((0.6, 0.3, 0.2), 0.5, 0.0), ((0.05, 0.05, 0.05), 0.35, 0.0),
                                                ((0.9, 0.6, 0.3), 0.35, 1.0)])
@pytest.mark.parametrize("theta_deg", [10.0, 70.0])
def test_sampling_matches_its_pdf_chi_square(colour, rough, metal, theta_deg, tmp_path, monkeypatch):
    from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain

    from datagen.mitsuba import bsdf

    monkeypatch.chdir(tmp_path)  # a rejected test writes its histograms to ./chi2_data.py
    c, r, m = _textures(colour, rough, metal)
    bsdf.load(c, r, m)  # registers the plugin in this variant
    t = np.radians(theta_deg)
    sample, pdf = BSDFAdapter(bsdf.PLUGIN, {"type": bsdf.PLUGIN, "base_color": c, "roughness": r, "metallic": m},
                              wi=[float(np.sin(t)), 0.0, float(np.cos(t))])
    chi2 = ChiSquareTest(domain=SphericalDomain(), sample_func=sample, pdf_func=pdf, sample_dim=3,
                         sample_count=200_000, res=101)
    assert chi2.run(), chi2.messages


def test_sample_weight_is_value_over_pdf():
    from datagen.mitsuba import bsdf

    c, r, m = _textures((0.7, 0.5, 0.3), 0.3, 0.4)
    ours = bsdf.load(c, r, m)
    rng = np.random.default_rng(3)
    n = 20000
    wi = _hemisphere(rng, n)
    si, ctx = _interaction(wi), mi.BSDFContext()
    s1 = mi.Float(rng.random(n).astype(np.float32))
    s2 = mi.Point2f(rng.random(n).astype(np.float32), rng.random(n).astype(np.float32))
    bs, weight = ours.sample(ctx, si, s1, s2)
    value, pdf = ours.eval_pdf(ctx, si, bs.wo)
    ok = np.array(bs.pdf) > 1e-3
    assert ok.mean() > 0.9
    np.testing.assert_allclose(np.array(bs.pdf)[ok], np.array(pdf)[ok], rtol=1e-4)
    expect = np.array(value)[:, ok] / np.array(pdf)[ok]
    np.testing.assert_allclose(np.array(weight)[:, ok], expect, rtol=1e-4, atol=1e-6)
    # a little energy is lost to masking and to the coat, none is created (white furnace bound)
    assert np.array(weight).mean(axis=1).max() < 1.0
