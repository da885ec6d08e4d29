"""The material table: visible appearance plus near-infrared (NIR) reflectance, in one place.

Every material a generator puts in a scene is drawn from `MATERIALS` through
`scenes.materials.sample_material(name, rng)`. Each entry gives ranges; one draw picks a concrete
`Material`.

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
"""

from __future__ import annotations

from dataclasses import dataclass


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
