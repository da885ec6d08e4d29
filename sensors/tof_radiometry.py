"""ToF return amplitude: diffuse NIR term plus a microfacet specular term (docs/tof.md, "Amplitude").

The emitter sits next to the lens, so light leaves and returns along the same direction: the
half vector equals the viewing direction and the microfacet lobe is seen at the incidence angle
theta itself. With a point-like emitter of intensity I the irradiance is I cos(theta) / R^2 and the
returned radiance f(w, w) I cos(theta) / R^2; normalising so that a Lambertian rho = 1 target at
normal incidence, on axis, at R = 1 m gives A = exposure:

    A = exposure * cos(alpha)^n / R^2 * [ (1 - m) rho_d cos(theta)  +  pi F0 D(theta) G(theta) / (4 cos(theta)) ]

- diffuse: rho = the material's NIR reflectance (`Frame.nir_reflectance`), m = metallic weight;
  rho is the total reflectance (what a spectrometer measures, surface reflection included), so
  with the specular term on, the diffuse body is rho_d = max(rho - F0, 0): a carbon-black film (rho ~ F0)
  reflects only at its surface;
- specular (GGX / Trowbridge-Reitz, Walter et al. 2007; Smith masking-shadowing; the principled
  BSDF's alpha = roughness^2, Burley 2012, as Mitsuba's `principled` uses it):
      D = a^2 / (pi cos^4 theta (a^2 + tan^2 theta)^2),   G = G1^2,
      G1 = 2 / (1 + sqrt(1 + a^2 tan^2 theta)),
  F0 = (1 - m) specular_f0 + m rho (a dielectric reflects ~4 % at normal incidence, n ~ 1.5; a
  metal's NIR reflectance is its Fresnel F0), and a^2 = roughness^4 + ifov^2: a lobe narrower
  than one pixel's angular pitch (ifov, radians) is spread over the pixel (D is normalised, so
  this keeps the lobe's energy);
- cos(alpha)^n: residual emitter profile x lens vignetting at off-axis angle alpha.

So a matte surface keeps its Lambertian return; a glossy one returns strongly only near the
mirror (normal-incidence) direction and loses the specular part elsewhere, and a metal (m = 1)
returns only near that direction. Without roughness (a G-buffer that does not carry it) the
specular term is left out and A is the diffuse term alone.

Roughness and metallic per pixel come from, in order: `frame.roughness` / `frame.metallic`
((H, W) arrays, when the Frame carries them: a frame rebuilt from a shard's `roughness` /
`metallic` columns, which datagen fills from `instance_materials`), else the scene behind the frame's ray caster
(`frame.raycaster.scene`, a `scenes.scene.Scene`: each instance id's material); likewise for cast
rays, `RayHits.roughness` / `.metallic` if present, else the scene's table by `RayHits.instance`.
"""

from __future__ import annotations

import numpy as np

PI = np.float32(np.pi)


def scene_material_table(scene) -> tuple[np.ndarray, np.ndarray] | None:
    """(roughness, metallic) float32 lookup tables indexed by instance id (0 = background: matte,
    non-metal) of a `scenes.scene.Scene`; roughness is each material's NIR-band `sensor_roughness`.
    None when the scene has no shapes."""
    shapes = getattr(scene, "shapes", None)
    if not shapes:
        return None
    n = max(int(s.instance_id) for s in shapes) + 1
    rough = np.ones(n, np.float32)
    metal = np.zeros(n, np.float32)
    for s in shapes:
        rough[s.instance_id] = float(s.material.sensor_roughness)  # the NIR-band value where one is set
        metal[s.instance_id] = float(s.material.metallic)
    return rough, metal


def instance_materials(scene, instance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (roughness, metallic) float32 of an instance-id map over `scene` (what datagen
    stores in a shard); a scene without shapes gives matte non-metal (1, 0) everywhere."""
    table = scene_material_table(scene)
    if table is None:
        return np.ones(np.shape(instance), np.float32), np.zeros(np.shape(instance), np.float32)
    rough, metal = _lookup(table, instance)
    return rough, (np.zeros_like(rough) if metal is None else metal)


def material_table(frame) -> tuple[np.ndarray, np.ndarray] | None:
    """`scene_material_table` of the scene behind `frame.raycaster` (cached on the frame), or None
    when there is no such scene."""
    cache = getattr(frame, "_tof_material_table", None)
    if cache is not None:
        return cache
    table = scene_material_table(getattr(getattr(frame, "raycaster", None), "scene", None))
    if table is None:
        return None
    try:
        frame._tof_material_table = table  # per-frame cache; a Frame is a plain dataclass
    except AttributeError:
        pass
    return table


def _lookup(table, instance: np.ndarray):
    """Per-pixel (roughness, metallic) by instance id; metallic None when no material is metallic."""
    rough, metal = table
    idx = np.asarray(instance)
    mode = "clip"  # ids outside the table (not in the scene) take the last entry instead of failing
    return rough.take(idx, mode=mode), (metal.take(idx, mode=mode) if metal.any() else None)


def _materials(src, instance, frame) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(roughness, metallic) carried by `src` itself, else looked up for its `instance` ids in the
    frame's material table; (None, None) when neither is known."""
    r = getattr(src, "roughness", None)
    if r is not None:
        m = getattr(src, "metallic", None)
        return np.asarray(r, np.float32), (None if m is None else np.asarray(m, np.float32))
    table = material_table(frame)
    if table is None:
        return None, None
    return _lookup(table, instance)


def frame_materials(frame) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Per-pixel (roughness, metallic) of camera 0's G-buffer, or (None, None) when unknown."""
    return _materials(frame, frame.instance, frame)


def hit_materials(frame, hits) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Per-ray (roughness, metallic) of a `RayHits`, or (None, None) when unknown."""
    return _materials(hits, hits.instance, frame)


def small_pow(x: np.ndarray, n: float) -> np.ndarray:
    """x**n, by repeated multiplication for small integer n (np.power with a float exponent is
    several times slower and this runs on every pixel)."""
    if n == 1:
        return x  # 1 * x is x, bit for bit (the DS77C presets' exponent); callers never write into it
    if float(n).is_integer() and 0 <= n <= 8:
        out = np.ones_like(x)
        for _ in range(int(n)):
            out = out * x
        return out
    return np.power(x, np.float32(n))


def specular_factor(cos_inc: np.ndarray, roughness: np.ndarray, metallic: np.ndarray | None, rho: np.ndarray,
                    f0: float, ifov: float) -> np.ndarray:
    """pi F0 D G / (4 cos theta), the specular term of the bracket in the module docstring, written
    as F0 G1^2 / (4 a^2 c^5 q^2) with c = cos theta, q = 1 + tan^2 theta / a^2 (the same GGX D),
    with in-place float32 arithmetic (it runs on every pixel)."""
    c = np.maximum(cos_inc, np.float32(1e-4))
    c2 = c * c
    t2 = np.float32(1) / c2
    t2 -= np.float32(1)  # tan^2 theta
    a2 = roughness * roughness
    a2 *= a2
    a2 += np.float32(ifov * ifov)
    g = a2 * t2  # G1 = 2 / (1 + sqrt(1 + a^2 tan^2))
    g += np.float32(1)
    np.sqrt(g, out=g)
    g += np.float32(1)
    q = t2
    q /= a2
    q += np.float32(1)
    den = q * q
    den *= a2
    den *= c2
    den *= c2
    den *= c
    den *= g
    den *= g  # a^2 c^5 q^2 (1 + sqrt(.))^2; G1^2 = 4 / (1 + sqrt(.))^2 cancels the 4
    if metallic is None:
        return np.float32(f0) / den
    F0 = metallic * (rho - np.float32(f0))
    F0 += np.float32(f0)
    F0 /= den
    return F0


def return_amplitude(rho: np.ndarray, cos_inc: np.ndarray, cos_off: np.ndarray, R: np.ndarray, hit: np.ndarray,
                     p, roughness: np.ndarray | None = None, metallic: np.ndarray | None = None,
                     ifov: float = 0.0) -> np.ndarray:
    """Noise-free amplitude A (module docstring), float32, 0 where nothing was hit or the surface
    faces away. `roughness` None (or p.specular false) = diffuse term only."""
    c = np.maximum(cos_inc, np.float32(0))
    if p.specular and roughness is not None:
        # rho is the material's total NIR reflectance; its surface (Fresnel) part is the specular
        # lobe, so the diffuse body keeps rho - F0 (not counted twice)
        body = np.maximum(rho - np.float32(p.specular_f0), np.float32(0))
        diffuse = body * c if metallic is None else (np.float32(1) - metallic) * body * c
        spec = specular_factor(cos_inc, roughness, metallic, rho, p.specular_f0, ifov)
        spec *= cos_inc > 0
        brdf = diffuse + spec
    else:
        brdf = rho * c
    r2 = np.maximum(R * R, np.float32(1e-12))  # no-hit pixels have R = 0 and brdf = 0: keeps 0 / 0 out
    brdf *= np.float32(p.exposure)
    brdf *= small_pow(cos_off, p.falloff_exponent)
    brdf /= r2
    brdf *= hit
    return brdf.astype(np.float32, copy=False)
