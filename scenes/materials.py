"""The material table: visible appearance plus near-infrared (NIR) reflectance, in one place.

Every material a generator puts in a scene is drawn from `MATERIALS` through
`sample_material(name, rng)`. Each entry gives ranges; one draw picks a concrete `Material`.

Quantities
----------
- Visible albedo: **linear** RGB diffuse reflectance in [0, 1] (not sRGB; sRGB 8-bit value c maps to
  linear ((c/255 + 0.055)/1.055)^2.4). A draw picks one palette colour (uniformly) and multiplies it
  by a brightness factor drawn uniformly from `brightness`, then clips to [0, 1].
- NIR reflectance: Lambertian-equivalent reflectance at the active sensor wavelength (ToF 850-940 nm,
  LiDAR 905 nm), uniform in `nir`. It is deliberately independent of the visible albedo: carbon-black
  pigment (black poly mailers, tyres, black plastic) absorbs across visible *and* NIR, while many dyes
  and paints that look dark or saturated in RGB reflect strongly beyond ~700 nm, and chlorophyll has
  the "red edge" (green leaves ~0.05-0.15 visible, ~0.4-0.6 NIR).
- Roughness: GGX roughness (principled-BSDF convention) in [0, 1]; metallic: principled metallic weight.
- NIR roughness (`nir_roughness`, only where set): the GGX roughness the ToF/LiDAR sees at its pixel
  footprint, for thin films whose gloss is visible-band micro-gloss on a wrinkled sheet that the
  meshes do not model (docs/materials.md, "NIR roughness"). It is not a separate random draw: the
  visible roughness's quantile in its range is mapped onto the NIR range, so adding it changes no
  other draw of a scene.

Sources and assumptions for the NIR ranges (the values are engineering estimates for simulation,
not measurements made for this project; treat them as plausible priors, and widen them for
robustness):
- The project's requirements fix the main ranges (docs/materials.md): black poly mailer / black plastic 0.02-0.06,
  black-dyed cardboard 0.05-0.1, brown cardboard 0.5-0.7, white label/paper 0.8-0.9, grey conveyor
  rubber 0.05-0.1, painted wall 0.6-0.8, asphalt 0.1-0.2, vegetation 0.4-0.6, car paint wide.
- Asphalt, concrete, brick, vegetation, bark: consistent with the shape of the spectra in the USGS
  Spectral Library v7 and the ECOSTRESS (ex-ASTER) spectral library at 850-905 nm (asphalt ~0.1-0.2
  rising with age, concrete ~0.3-0.45, red brick ~0.4-0.55, green leaves ~0.45-0.55).
- Kraft cardboard / paper: cellulose fibre is bright in NIR (~0.6-0.9); white paper ~0.8-0.9.
- Carbon black (tyres, black poly, black ABS/PP, black rubber belts): ~0.02-0.06, typical for
  carbon-loaded polymers across 400-1000 nm.
- Metals (steel, aluminium): specular; the diffuse-equivalent NIR return of brushed steel is taken as
  0.3-0.6 and of aluminium 0.5-0.8 (*unverified*; the actual return depends strongly on angle).
- Glass: mostly transmits NIR, so a window returns little (0.03-0.1, *unverified*).
- Car paint: 0.05 (carbon-black-pigmented black) to 0.8 (white/silver), uniform across the range
  because the visible colour is a poor predictor of NIR for automotive pigments.
- Wood, fabric, furniture plastics: 0.3-0.7 (*unverified*, wide on purpose).

Procedural textures
-------------------
`Material.texture` is None or a dict with exactly these keys (the whole vocabulary the renderer
must support):

    {"kind": "checker" | "stripes" | "noise",
     "scale": float,            # metres: checker square edge, stripe period, noise feature size
     "albedo2": [r, g, b],      # linear RGB of the second colour; `Material.albedo` is the first
     "seed": int}               # noise only: lattice seed of the value noise

or, for imported meshes with their own texture coordinates (`Shape.uv`),

    {"kind": "image", "path": str}   # a textured GLB; `scenes.assets.texture_image(path)` is its linear RGB

The pattern is a function of surface coordinates (u, v) in metres; `evaluate_texture` is the
reference implementation (numpy) that a renderer can bake into a bitmap. Surface coordinates per
shape kind (object frame): box faces normal to z use (x, y), normal to x use (y, z), normal to y use
(x, z); rectangle (x, y); cylinder (radius * azimuth, z); sphere (radius * azimuth, radius * polar);
mesh (x, y). NIR reflectance is per material (not textured).
"""

from __future__ import annotations

import dataclasses
import math
from contextvars import ContextVar
from dataclasses import dataclass

import numpy as np

from scenes.errors import SceneConfigError
from scenes.scene import Material
from scenes.semantic_classes import SEMANTIC_CLASSES, SEMANTIC_IDS  # noqa: F401 - re-exported: their home
from scenes.texture_kinds import IMAGE_TEXTURE, TEXTURE_KEYS, TEXTURE_KINDS  # noqa: F401 - re-exported: their home


@dataclass(frozen=True)
class MaterialSpec:
    """Ranges for one material-table entry (see the module docstring for units and sources)."""

    palette: tuple[tuple[float, float, float], ...]  # linear RGB base colours, one drawn uniformly
    brightness: tuple[float, float]  # uniform multiplier on the palette colour
    nir: tuple[float, float]  # uniform NIR reflectance range
    roughness: tuple[float, float]
    metallic: tuple[float, float] = (0.0, 0.0)
    texture: str | None = None  # one of TEXTURE_KINDS or None
    texture_scale: tuple[float, float] = (0.01, 0.01)  # metres, uniform
    texture_contrast: tuple[float, float] = (0.1, 0.1)  # albedo2 = albedo * (1 - contrast), uniform
    note: str = ""
    nir_roughness: tuple[float, float] | None = None  # sensor-band roughness range; None = the visible one


def _spec(palette, brightness, nir, roughness, metallic=(0.0, 0.0), texture=None, texture_scale=(0.01, 0.01),
          texture_contrast=(0.1, 0.1), note="", nir_roughness=None):
    return MaterialSpec(tuple(tuple(float(c) for c in p) for p in palette), tuple(brightness), tuple(nir),
                        tuple(roughness), tuple(metallic), texture, tuple(texture_scale), tuple(texture_contrast), note,
                        None if nir_roughness is None else tuple(float(v) for v in nir_roughness))


MATERIALS: dict[str, MaterialSpec] = {
    # --- warehouse: packages -------------------------------------------------------------------
    "brown_cardboard": _spec([(0.42, 0.25, 0.12), (0.47, 0.31, 0.16), (0.36, 0.22, 0.11)], (0.8, 1.15), (0.5, 0.7),
                             (0.75, 0.95), texture="noise", texture_scale=(0.02, 0.08), texture_contrast=(0.05, 0.15),
                             note="kraft corrugated board; cellulose is bright in NIR"),
    "white_cardboard": _spec([(0.75, 0.74, 0.70)], (0.85, 1.05), (0.7, 0.85), (0.7, 0.9), texture="noise",
                             texture_scale=(0.03, 0.1), texture_contrast=(0.03, 0.08), note="bleached / coated board"),
    "black_cardboard": _spec([(0.020, 0.020, 0.022), (0.030, 0.026, 0.024)], (0.7, 1.3), (0.05, 0.1), (0.7, 0.9),
                             texture="noise", texture_scale=(0.03, 0.1), texture_contrast=(0.1, 0.3),
                             note="black-dyed / printed board (docs/materials.md)"),
    # films: visible gloss on a wrinkled sheet; at the ToF footprint the wrinkle slopes widen the lobe
    # (docs/materials.md, "NIR roughness")
    "black_poly_mailer": _spec([(0.018, 0.018, 0.020), (0.025, 0.024, 0.026)], (0.7, 1.3), (0.02, 0.06), (0.25, 0.5),
                               note="carbon-black LDPE mailer, glossy", nir_roughness=(0.8, 0.95)),
    "black_plastic_wrap": _spec([(0.015, 0.015, 0.017)], (0.8, 1.4), (0.02, 0.05), (0.15, 0.35),
                                note="black stretch film / garbage-bag film", nir_roughness=(0.8, 0.95)),
    "grey_poly_mailer": _spec([(0.45, 0.46, 0.48), (0.60, 0.60, 0.62)], (0.85, 1.1), (0.6, 0.8), (0.3, 0.5),
                              note="grey/white co-extruded mailer: white inner layer is NIR-bright"),
    "colored_poly_mailer": _spec([(0.60, 0.05, 0.25), (0.05, 0.20, 0.55), (0.65, 0.45, 0.03), (0.05, 0.35, 0.12)],
                                 (0.8, 1.1), (0.4, 0.75), (0.3, 0.5),
                                 note="dyed mailers; most organic dyes are NIR-transparent -> bright"),
    # print (barcode, text) as stripes of 3-8 mm period: near the 3-5 mm pixel footprint of a
    # 640x480 camera at 1.2-2.5 m, so it is resolved or averages to light grey rather than aliasing
    "white_label": _spec([(0.80, 0.80, 0.78)], (0.95, 1.05), (0.8, 0.9), (0.4, 0.7), texture="stripes",
                         texture_scale=(0.003, 0.008), texture_contrast=(0.4, 0.7),
                         note="thermal label paper with print / barcode (stripes)"),
    "packing_tape": _spec([(0.35, 0.19, 0.07), (0.45, 0.28, 0.12)], (0.85, 1.1), (0.4, 0.6), (0.1, 0.25),
                          note="brown BOPP tape, glossy"),
    "white_tape": _spec([(0.75, 0.75, 0.73)], (0.9, 1.05), (0.7, 0.85), (0.15, 0.3), note="printed white tape"),
    "black_tape": _spec([(0.02, 0.02, 0.02)], (0.8, 1.2), (0.03, 0.07), (0.15, 0.3), note="black PVC tape"),
    # --- warehouse: cell ---------------------------------------------------------------------------
    "conveyor_rubber": _spec([(0.05, 0.05, 0.055), (0.07, 0.07, 0.07)], (0.8, 1.2), (0.05, 0.1), (0.6, 0.85),
                             texture="noise", texture_scale=(0.01, 0.04), texture_contrast=(0.05, 0.2),
                             note="grey PVC/rubber belt (docs/materials.md)"),
    "steel_frame": _spec([(0.55, 0.56, 0.57)], (0.85, 1.05), (0.3, 0.6), (0.25, 0.5), (1.0, 1.0),
                         note="brushed / galvanised steel; NIR diffuse-equivalent (unverified)"),
    "painted_metal": _spec([(0.70, 0.50, 0.03), (0.05, 0.18, 0.45), (0.25, 0.26, 0.27)], (0.8, 1.1), (0.35, 0.7),
                           (0.35, 0.6), note="powder-coated machine guards, yellow/blue/grey"),
    "aluminium": _spec([(0.85, 0.86, 0.88)], (0.9, 1.0), (0.5, 0.8), (0.2, 0.45), (1.0, 1.0),
                       note="anodised aluminium profile (unverified)"),
    "tote_plastic": _spec([(0.03, 0.12, 0.40), (0.35, 0.36, 0.38), (0.55, 0.25, 0.02), (0.02, 0.02, 0.025)],
                          (0.85, 1.1), (0.05, 0.6), (0.4, 0.65),
                          note="PP tote; wide NIR range because black totes are carbon-loaded"),
    "pallet_wood": _spec([(0.50, 0.36, 0.22), (0.42, 0.30, 0.18)], (0.8, 1.1), (0.5, 0.65), (0.75, 0.95),
                         texture="noise", texture_scale=(0.02, 0.06), texture_contrast=(0.1, 0.25),
                         note="pine pallet boards"),
    "concrete": _spec([(0.30, 0.30, 0.29), (0.38, 0.37, 0.35)], (0.8, 1.15), (0.3, 0.45), (0.8, 0.95),
                      texture="noise", texture_scale=(0.05, 0.3), texture_contrast=(0.05, 0.15),
                      note="sealed warehouse floor (USGS/ECOSTRESS concrete ~0.3-0.45)"),
    "floor_paint_yellow": _spec([(0.75, 0.50, 0.02)], (0.85, 1.05), (0.6, 0.75), (0.5, 0.7),
                                note="safety floor marking"),
    # --- indoor ----------------------------------------------------------------------------------
    "painted_wall": _spec([(0.80, 0.78, 0.72), (0.70, 0.68, 0.60), (0.55, 0.62, 0.66), (0.75, 0.66, 0.55)],
                          (0.85, 1.05), (0.6, 0.8), (0.8, 0.95), note="matte interior paint (docs/materials.md)"),
    "ceiling_paint": _spec([(0.85, 0.85, 0.83)], (0.9, 1.03), (0.7, 0.85), (0.85, 0.95), note="white ceiling"),
    "wood_floor": _spec([(0.40, 0.24, 0.12), (0.55, 0.38, 0.22), (0.25, 0.15, 0.08)], (0.85, 1.1), (0.4, 0.6),
                        (0.35, 0.6), texture="stripes", texture_scale=(0.12, 0.25), texture_contrast=(0.08, 0.2),
                        note="varnished boards (stripes = board seams)"),
    "floor_tile": _spec([(0.55, 0.54, 0.50), (0.30, 0.30, 0.30)], (0.85, 1.1), (0.45, 0.7), (0.2, 0.4),
                        texture="checker", texture_scale=(0.3, 0.6), texture_contrast=(0.05, 0.2),
                        note="ceramic tile (unverified NIR)"),
    "furniture_wood": _spec([(0.35, 0.20, 0.10), (0.55, 0.40, 0.25), (0.20, 0.12, 0.07)], (0.85, 1.1), (0.35, 0.6),
                            (0.4, 0.7), note="stained / laminated wood (unverified)"),
    "white_laminate": _spec([(0.78, 0.78, 0.76)], (0.9, 1.03), (0.65, 0.85), (0.3, 0.5), note="melamine board"),
    "fabric": _spec([(0.15, 0.20, 0.35), (0.45, 0.40, 0.35), (0.30, 0.08, 0.08), (0.12, 0.12, 0.12),
                     (0.20, 0.30, 0.18)], (0.8, 1.15), (0.3, 0.7), (0.85, 1.0), texture="noise",
                    texture_scale=(0.005, 0.02), texture_contrast=(0.05, 0.15), note="upholstery (unverified)"),
    "plastic": _spec([(0.70, 0.10, 0.08), (0.10, 0.35, 0.65), (0.80, 0.80, 0.78), (0.05, 0.05, 0.05),
                      (0.85, 0.65, 0.05)], (0.85, 1.1), (0.05, 0.8), (0.2, 0.5),
                     note="household plastic; black is carbon-loaded, hence the wide NIR range"),
    "ceramic": _spec([(0.80, 0.80, 0.78), (0.30, 0.45, 0.55)], (0.9, 1.05), (0.6, 0.85), (0.05, 0.2),
                     note="glazed mugs / vases"),
    "book_paper": _spec([(0.60, 0.10, 0.08), (0.08, 0.20, 0.45), (0.70, 0.68, 0.60), (0.10, 0.30, 0.12)],
                        (0.8, 1.1), (0.6, 0.85), (0.6, 0.85), note="printed covers on paper stock"),
    "lamp_shade": _spec([(0.85, 0.82, 0.72)], (0.9, 1.05), (0.7, 0.85), (0.85, 0.95), note="fabric / paper shade"),
    "glass_dark": _spec([(0.05, 0.06, 0.07)], (0.8, 1.2), (0.03, 0.1), (0.02, 0.08),
                        note="window glass seen from outside/inside; transmits NIR (unverified)"),
    "picture": _spec([(0.50, 0.40, 0.30), (0.20, 0.35, 0.50), (0.60, 0.55, 0.20)], (0.7, 1.1), (0.4, 0.8),
                     (0.3, 0.6), texture="checker", texture_scale=(0.05, 0.15), texture_contrast=(0.3, 0.7),
                     note="framed print"),
    # --- street ----------------------------------------------------------------------------------
    "asphalt": _spec([(0.06, 0.06, 0.065), (0.09, 0.09, 0.09)], (0.8, 1.2), (0.1, 0.2), (0.85, 0.98),
                     texture="noise", texture_scale=(0.2, 1.0), texture_contrast=(0.1, 0.3),
                     note="road surface (docs/materials.md; USGS asphalt)"),
    "sidewalk_concrete": _spec([(0.30, 0.30, 0.28), (0.40, 0.39, 0.36)], (0.85, 1.1), (0.3, 0.45), (0.85, 0.95),
                               texture="checker", texture_scale=(0.6, 1.2), texture_contrast=(0.03, 0.1),
                               note="paving slabs"),
    "curb_stone": _spec([(0.40, 0.40, 0.38)], (0.85, 1.1), (0.3, 0.45), (0.8, 0.95), note="granite / concrete curb"),
    "road_paint": _spec([(0.80, 0.80, 0.78), (0.80, 0.65, 0.10)], (0.9, 1.05), (0.6, 0.8), (0.5, 0.7),
                        note="lane marking paint with glass beads"),
    "facade_plaster": _spec([(0.70, 0.66, 0.58), (0.62, 0.55, 0.45), (0.75, 0.74, 0.72), (0.55, 0.45, 0.40)],
                            (0.8, 1.1), (0.5, 0.75), (0.8, 0.95), texture="noise", texture_scale=(0.3, 1.0),
                            texture_contrast=(0.03, 0.1), note="rendered facade"),
    "brick": _spec([(0.35, 0.12, 0.07), (0.30, 0.15, 0.10)], (0.8, 1.15), (0.4, 0.55), (0.85, 0.95),
                   texture="checker", texture_scale=(0.07, 0.08), texture_contrast=(0.1, 0.25),
                   note="red brick (ECOSTRESS brick ~0.4-0.55 at 900 nm)"),
    "car_paint": _spec([(0.02, 0.02, 0.02), (0.80, 0.80, 0.80), (0.50, 0.52, 0.55), (0.45, 0.03, 0.03),
                        (0.03, 0.08, 0.35), (0.25, 0.25, 0.27), (0.60, 0.55, 0.40)], (0.85, 1.1), (0.05, 0.8),
                       (0.05, 0.25), (0.0, 0.6), note="automotive clear-coat; NIR spread wide (docs/materials.md)"),
    "tyre_rubber": _spec([(0.02, 0.02, 0.02)], (0.8, 1.3), (0.02, 0.05), (0.7, 0.9), note="carbon-black rubber"),
    "car_glass": _spec([(0.03, 0.035, 0.04)], (0.8, 1.2), (0.03, 0.1), (0.02, 0.06), note="tinted automotive glass"),
    "tree_bark": _spec([(0.20, 0.14, 0.09), (0.28, 0.22, 0.16)], (0.8, 1.15), (0.3, 0.45), (0.85, 0.98),
                       texture="stripes", texture_scale=(0.03, 0.08), texture_contrast=(0.1, 0.3), note="bark"),
    "vegetation": _spec([(0.05, 0.12, 0.03), (0.08, 0.15, 0.04), (0.10, 0.13, 0.05)], (0.75, 1.2), (0.4, 0.6),
                        (0.8, 0.95), texture="noise", texture_scale=(0.1, 0.4), texture_contrast=(0.2, 0.4),
                        note="foliage: red edge makes it NIR-bright (docs/materials.md)"),
    "pole_metal": _spec([(0.30, 0.31, 0.32), (0.10, 0.25, 0.15)], (0.85, 1.1), (0.25, 0.5), (0.3, 0.6), (0.0, 0.8),
                        note="painted / galvanised street furniture"),
}


# User materials (scenes.assets.user_materials) merged over MATERIALS while a scene is generated. A context
# variable, not a module global: it is scoped to one `generate` call and never leaks into another scene.
OVERLAY: ContextVar[dict[str, MaterialSpec] | None] = ContextVar("scenes_user_materials", default=None)


def material_table() -> dict[str, MaterialSpec]:
    """The active table: the built-in MATERIALS with any user materials merged over them."""
    over = OVERLAY.get()
    return {**MATERIALS, **over} if over else MATERIALS


def material_names() -> list[str]:
    return sorted(material_table())


def _nir_roughness(spec: MaterialSpec, roughness: float) -> float | None:
    """The entry's NIR roughness for a drawn visible `roughness`: the same quantile of its range (no
    extra random draw, module docstring); None when the entry has no NIR-band value."""
    if spec.nir_roughness is None:
        return None
    lo, hi = spec.roughness
    q = min(max((roughness - lo) / (hi - lo), 0.0), 1.0) if hi > lo else 0.5
    return round(spec.nir_roughness[0] + q * (spec.nir_roughness[1] - spec.nir_roughness[0]), 6)


def with_nir_roughness(material: Material) -> Material:
    """`material` with the NIR roughness this table gives its entry, when it has none yet (a scene
    serialized before the entry had one); unchanged otherwise or for a name not in the table."""
    spec = material_table().get(material.name)
    if material.nir_roughness is not None or spec is None or spec.nir_roughness is None:
        return material
    return dataclasses.replace(material, nir_roughness=_nir_roughness(spec, material.roughness))


def sample_material(name: str, rng: np.random.Generator) -> Material:
    """Draw one concrete `Material` from table entry `name`.

    Draw order (fixed, so a seed reproduces it): palette index, brightness, NIR, roughness,
    metallic, then texture scale, contrast and noise seed if the entry has a texture.
    """
    spec = material_table().get(name)
    if spec is None:
        raise SceneConfigError(f"unknown material {name!r}; valid materials: {', '.join(material_names())}")
    base = np.asarray(spec.palette[int(rng.integers(len(spec.palette)))])
    albedo = np.clip(base * rng.uniform(*spec.brightness), 0.0, 1.0)
    nir = float(rng.uniform(*spec.nir))
    rough = float(rng.uniform(*spec.roughness))
    nir_rough = _nir_roughness(spec, rough)
    metal = float(rng.uniform(*spec.metallic))
    texture = None
    if spec.texture is not None:
        scale = float(rng.uniform(*spec.texture_scale))
        contrast = float(rng.uniform(*spec.texture_contrast))
        albedo2 = np.clip(albedo * (1.0 - contrast), 0.0, 1.0)
        texture = {"kind": spec.texture, "scale": round(scale, 6), "albedo2": [round(float(c), 6) for c in albedo2]}
        if spec.texture == "noise":
            texture["seed"] = int(rng.integers(0, 2**31 - 1))
    return Material(name=name, albedo=tuple(round(float(c), 6) for c in albedo), nir_reflectance=round(nir, 6),
                    roughness=round(rough, 6), metallic=round(metal, 6), texture=texture, nir_roughness=nir_rough)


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
