"""The merged mesh's BSDF: the two lobes of the principled model that our materials use, in one plugin.

Model (Mitsuba's `principled` with `specular` 0.5 and no clearcoat, sheen, transmission, flatness or
anisotropy: Burley 2015; per face: base colour c from the atlas, roughness r and metallic m from the
mesh attributes). One-sided: zero unless both directions lie above the surface. With wi toward
the viewer, wo toward the light, cosines against the shading normal and h = normalize(wi + wo):

    f(wi, wo) cos_o = (1 - m) c / pi cos_o [(1 - F_o/2)(1 - F_i/2) + R (F_o + F_i + F_o F_i (R - 1))]
                      + F(wi.h) D(h) G(wi, wo) / (4 cos_i)

- F_o = (1 - cos_o)^5, F_i = (1 - cos_i)^5, R = 2 r (wo.h)^2: Burley's diffuse, whose retro-reflection
  brightens rough surfaces at grazing angles;
- D, G: GGX (Trowbridge-Reitz) with alpha = r^2 (at least 1e-4), separable Smith masking-shadowing
  G = G1(wi) G1(wo);
- F = (1 - m) F_dielectric(wi.h, eta 1.5) + m Schlick(c, wi.h): the dielectric coat of `specular` 0.5
  (eta = 2 / (1 - sqrt(0.08 x 0.5)) - 1 = 1.5), tinted by the base colour for metals.

Sampling: the specular lobe (GGX visible normals) with probability p_s, else the cosine-weighted
hemisphere; the pdf is the one-sample mixture p_s pdf_spec + (1 - p_s) pdf_cos, so `sample` returns
f cos / pdf exactly. p_s = Fs / (Fs + (1 - m) lum(c)), clamped to [0.05, 1], with Fs the luminance
of Schlick's Fresnel at cos_i (F0 = 0.04 for the coat, c for metals): about the share of reflected
light that is specular, so glossy black plastics sample their highlight and matte cardboard its
diffuse lobe (any p_s in (0, 1] is unbiased; this one only sets the noise).

Why not `principled` itself: it evaluates and samples the general model (lobe weights, the tinted
Fresnel blend, anisotropic roughness) at every path vertex. `eval` here equals `principled`'s to
float rounding; only the sampling differs. Measured in docs/mitsuba.md sec. 12 ("The merged mesh's
BSDF"): path tracing ~8 % faster at spp 4, and less noise per sample (two 128-spp indoor renders
differ by 25.9 dB instead of 24.1 dB).

`eval_diffuse_reflectance` is the base colour (as `principled`'s), which the G-buffer gives OIDN
as its albedo guide. The ToF model's own GGX radiometry (`sensors.tof_radiometry`) uses the same
alpha = r^2 convention.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

ETA = 1.5  # dielectric coat of principled's specular 0.5
F0_COAT = ((ETA - 1.0) / (ETA + 1.0)) ** 2  # its reflectance at normal incidence, 0.04
MIN_ALPHA = 1e-4
MIN_SPECULAR_PROBABILITY = 0.05
PLUGIN = "merged_principled"


def _pow5(x):
    x2 = x * x
    return x2 * x2 * x


def _luminance(c):
    return 0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z


def _smith_g1(cos, a2):
    """GGX Smith masking of a direction at cos(theta) > 0 to the normal: 2 / (1 + sqrt(1 + a^2 tan^2))."""
    c2 = cos * cos
    return 2.0 / (1.0 + dr.sqrt(1.0 + a2 * (1.0 - c2) / c2))


_CLASSES: dict[str, type] = {}


def load(base_color, roughness, metallic):
    """The BSDF of the current Mitsuba variant over these textures (`mi.BSDF` differs per variant).
    Scalar variants get Mitsuba's `principled` itself: the same reflectance, and there a Python
    plugin would be called once per ray (measured 1.7x the scalar path-tracing time)."""
    if not dr.is_jit_v(mi.Float):
        return mi.load_dict({"type": "principled", "specular": 0.5, "base_color": base_color, "roughness": roughness,
                             "metallic": metallic})
    variant = mi.variant()
    if variant not in _CLASSES:
        _CLASSES[variant] = _bsdf_class()
        mi.register_bsdf(PLUGIN, lambda props, cls=_CLASSES[variant]: cls(props))
    return mi.load_dict({"type": PLUGIN, "base_color": base_color, "roughness": roughness, "metallic": metallic})


def _bsdf_class() -> type:
    flags = mi.BSDFFlags

    class MergedPrincipled(mi.BSDF):
        """Mitsuba BSDF plugin of the module docstring's model."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.base_color = props.get_texture("base_color")
            self.roughness = props.get_texture("roughness")
            self.metallic = props.get_texture("metallic")
            diffuse = flags.DiffuseReflection | flags.FrontSide
            glossy = flags.GlossyReflection | flags.FrontSide
            self.m_components = [diffuse, glossy]
            self.m_flags = diffuse | glossy

        def _lobes(self, si, active):
            """Per-vertex parameters: (c, r, m, p_s, alpha, cos_i)."""
            c = self.base_color.eval(si, active)
            r = self.roughness.eval_1(si, active)
            m = self.metallic.eval_1(si, active)
            cos_i = mi.Frame3f.cos_theta(si.wi)
            # a sampling probability only (any value in (0, 1] is unbiased): Schlick's Fresnel from F0_COAT
            weight = _pow5(1.0 - dr.clip(cos_i, 0.0, 1.0))
            w_s = _luminance(dr.lerp(mi.Color3f(F0_COAT), c, m) * (1.0 - weight) + weight)
            p_s = dr.clip(w_s / dr.maximum(w_s + (1.0 - m) * _luminance(c), 1e-6), MIN_SPECULAR_PROBABILITY, 1.0)
            return c, r, m, p_s, dr.maximum(r * r, MIN_ALPHA), cos_i

        def _value_pdf(self, si, wo, lobes, active):
            """(f cos_o, pdf) of direction wo (zero below either side)."""
            c, r, m, p_s, alpha, cos_i = lobes
            cos_o = mi.Frame3f.cos_theta(wo)
            active = active & (cos_i > 0) & (cos_o > 0)
            h = dr.normalize(si.wi + wo)
            i_h = dr.dot(si.wi, h)  # = wo.h, > 0 for two directions above the surface
            a2 = alpha * alpha
            cos_h = h.z
            t = cos_h * cos_h * (a2 - 1.0) + 1.0
            d = a2 / (dr.pi * t * t)  # GGX D(h)
            # visible-normal sampling: pdf(wo) = G1(wi) D / (4 cos_i); the BRDF's D G1(wi) G1(wo) / (4 cos_i cos_o)
            # times cos_o is that times F G1(wo)
            pdf_spec = _smith_g1(cos_i, a2) * d / (4.0 * cos_i)
            f_coat = mi.fresnel(i_h, ETA)[0]
            f_metal = c + (1.0 - c) * _pow5(1.0 - i_h)
            spec = dr.lerp(mi.Color3f(f_coat), f_metal, m) * (_smith_g1(cos_o, a2) * pdf_spec)
            f_o, f_i = _pow5(1.0 - cos_o), _pow5(1.0 - cos_i)
            retro = 2.0 * r * i_h * i_h
            k = (1.0 - 0.5 * f_o) * (1.0 - 0.5 * f_i) + retro * (f_o + f_i + f_o * f_i * (retro - 1.0))
            value = spec + c * ((1.0 - m) * dr.inv_pi * cos_o * k)
            pdf = p_s * pdf_spec + (1.0 - p_s) * dr.inv_pi * cos_o
            return dr.select(active, value, 0.0), dr.select(active, pdf, 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            lobes = self._lobes(si, active)
            p_s, alpha = lobes[3], lobes[4]
            specular = sample1 < p_s
            normal, _ = mi.MicrofacetDistribution(mi.MicrofacetType.GGX, alpha, True).sample(si.wi, sample2)
            wo = dr.select(specular, mi.reflect(si.wi, normal), mi.warp.square_to_cosine_hemisphere(sample2))
            value, pdf = self._value_pdf(si, wo, lobes, active)
            bs = mi.BSDFSample3f()
            bs.wo = wo
            bs.pdf = pdf
            bs.eta = 1.0
            bs.sampled_type = dr.select(specular, mi.UInt32(+flags.GlossyReflection),
                                        mi.UInt32(+flags.DiffuseReflection))
            bs.sampled_component = dr.select(specular, mi.UInt32(1), mi.UInt32(0))
            return bs, dr.select(active & (pdf > 0), value / dr.maximum(pdf, 1e-20), 0.0)

        def eval(self, ctx, si, wo, active=True):
            return self._value_pdf(si, wo, self._lobes(si, active), active)[0]

        def pdf(self, ctx, si, wo, active=True):
            return self._value_pdf(si, wo, self._lobes(si, active), active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._value_pdf(si, wo, self._lobes(si, active), active)

        def eval_diffuse_reflectance(self, si, active=True):
            return self.base_color.eval(si, active)

        def traverse(self, callback):
            pass  # the atlas is updated through its `set`, roughness and metallic as mesh attributes

        def to_string(self):
            return "MergedPrincipled[]"

    return MergedPrincipled
