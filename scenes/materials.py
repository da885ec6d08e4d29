"""Drawing concrete materials from the built-in material table, with the user materials merged over it.

`sample_material(name, rng)` draws one `Material` from the entry `name` of the active table
(`material_table`): the built-in `MATERIALS` (`scenes.builtin_materials`, where the units and sources of
the ranges are) with any user materials of the scene being generated (`OVERLAY`) over them.

The table, the semantic class ids, the texture vocabulary and the texture evaluation and bakes have
their own modules (`scenes.builtin_materials`, `scenes.semantic_classes`, `scenes.texture_kinds`,
`scenes.textures`); their names stay importable from here.
"""

from __future__ import annotations

import dataclasses
from contextvars import ContextVar

import numpy as np

from scenes.builtin_materials import MATERIALS, MaterialSpec
from scenes.errors import SceneConfigError
from scenes.scene import Material
from scenes.semantic_classes import SEMANTIC_CLASSES, SEMANTIC_IDS  # noqa: F401 - re-exported: their home
from scenes.texture_kinds import IMAGE_TEXTURE, TEXTURE_KEYS, TEXTURE_KINDS  # noqa: F401 - re-exported: their home
from scenes.textures import (  # noqa: F401 - re-exported: their home is scenes.textures
    bake_surface,
    bake_surfaces,
    bake_texture,
    bake_tile,
    bake_tiles,
    evaluate_texture,
    image_tile,
    texture_tile_metres,
    texture_weight,
)

# User materials (scenes.material_files.user_materials) merged over MATERIALS while a scene is generated. A context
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
