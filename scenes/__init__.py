"""Procedural, renderer-free scene descriptions.

    scenes.names()                              -> sorted scene names (configs/scenes/*.yaml)
    scenes.load_config(name)                    -> that YAML as a dict
    scenes.generate(name, seed, **overrides)    -> Scene

`generate` is a pure function of (name, seed, config): every random draw comes from one
`numpy.random.default_rng(seed)` passed down explicitly, so the same inputs give an identical
Scene and identical `Scene.to_json()`. Overrides are config keys (nested dicts merge); an unknown
key, a wrong type or an out-of-range value raises `SceneConfigError` naming the key.

`Scene.params` is the resolved config plus a "derived" entry (what the draw chose, e.g. the
support kind); `Scene.max_shapes` bounds the shape count per kind for the config over all seeds
(plus "mesh_vertices" / "mesh_faces": the largest mesh), for renderers that keep fixed pools.

Geometry helpers that need trimesh live in `scenes.mesh` and `scenes.raycast` (imported on demand).
Your own meshes and materials: `scenes.assets` (asset folders named by a config's `assets` section);
generators of other packages: `scenes.plugins` (entry-point group "any2full.scenes").
"""

from __future__ import annotations

from scenes.config import load_config, names
from scenes.errors import SceneConfigError
from scenes.scene import Camera, Light, Material, Scene, Shape

__all__ = ["Camera", "Light", "Material", "Scene", "SceneConfigError", "Shape", "generate", "generate_from",
           "load_config", "max_shapes", "names"]


def _generator(kind: str, scene: str):
    from scenes import indoor, plugins, street, warehouse

    table = {"warehouse": warehouse, "indoor_room": indoor, "street": street}
    if kind in table:
        return table[kind]
    eps = plugins.entry_points()
    if kind in eps:
        return plugins.load(kind)
    raise SceneConfigError(f"{scene}: config key 'generator' is {kind!r}; valid generators: "
                           f"{', '.join(sorted(set(table) | set(eps)))}")


def generate(name: str, seed: int, **overrides) -> Scene:
    """Scene `name` for `seed` with config `overrides` (see module docstring)."""
    return generate_from(name, seed, None, overrides)


def generate_from(name: str, seed: int, defaults: dict | None, overrides: dict) -> Scene:
    """`generate` over `defaults` instead of the scene's YAML when given: the scene defaults a dataset recorded
    (`scenes.config.resolve_config`), so a dataset made before a config key was added resumes unchanged."""
    import numpy as np

    from scenes.config import resolve_config

    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise SceneConfigError(f"{name}: seed must be a non-negative int, got {seed!r}")
    cfg = resolve_config(name, overrides, defaults)
    gen = _generator(cfg["generator"], name)
    from scenes.assets import scene_materials

    with scene_materials(cfg, name):  # user materials (assets.materials, asset folders) over the built-in table
        return gen.generate(name, int(seed), cfg)


def max_shapes(name: str, **overrides) -> dict[str, int]:
    """Per-kind shape-count bound of scene `name` with `overrides` (equals `Scene.max_shapes`)."""
    from scenes.config import resolve_config

    cfg = resolve_config(name, overrides)
    mod = _generator(cfg["generator"], name)
    mod.validate(cfg, name)
    return mod.max_shapes(cfg)
