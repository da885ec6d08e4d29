"""Scene generators from other packages, registered through the `any2full.scenes` entry-point group.

A team keeps its cell layout in its own package and declares, in that package's pyproject.toml,

    [project.entry-points."any2full.scenes"]
    their_cell = "their_package.cell"

The entry-point name is the scene name (`datagen render --scene their_cell`). The module (or object) it
points to provides what a built-in generator module provides:

    CONFIG: path of the scene's YAML config (top-level `generator`, `width`, `height` as in
            configs/scenes/*.yaml; `generator` names this entry point or another registered generator)
    validate(cfg, scene) -> None                 raise scenes.SceneConfigError for bad values
    max_shapes(cfg) -> {kind: bound}             as the built-in generators (`Scene.max_shapes`)
    generate(name, seed, cfg) -> scenes.Scene    a pure function of (name, seed, cfg)

It may use everything in `scenes` (SceneBuilder, sample_material, assets.library, ...). A plugin whose name is
taken by a built-in scene, that fails to import, or that lacks one of these raises `SceneConfigError` naming
the entry point and its module.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import metadata
from pathlib import Path

from scenes.errors import SceneConfigError

GROUP = "any2full.scenes"
REQUIRED = ("CONFIG", "validate", "max_shapes", "generate")


@lru_cache(maxsize=1)
def entry_points() -> dict:
    """name -> EntryPoint of every installed scene plugin, read once per process from the installed
    distributions (a scan of ~2 ms, and scene configs are resolved for every sample);
    `entry_points.cache_clear()` re-reads them."""
    return {ep.name: ep for ep in metadata.entry_points(group=GROUP)}


def load(name: str):
    """The generator object of plugin `name` (checked for the required attributes)."""
    eps = entry_points()
    if name not in eps:
        raise SceneConfigError(f"no scene plugin {name!r} in entry-point group {GROUP!r}")
    ep = eps[name]
    try:
        obj = ep.load()
    except Exception as e:  # any import-time failure of a third-party module
        raise SceneConfigError(f"scene plugin {name!r} ({ep.value}): cannot be imported: "
                               f"{type(e).__name__}: {e}") from None
    missing = [a for a in REQUIRED if not hasattr(obj, a)]
    if missing:
        raise SceneConfigError(f"scene plugin {name!r} ({ep.value}): missing {', '.join(missing)} "
                               f"(a scene generator provides {', '.join(REQUIRED)})")
    return obj


def config_path(name: str) -> Path:
    """The YAML config file plugin `name` declares (`CONFIG`)."""
    p = Path(str(load(name).CONFIG))
    if not p.is_file():
        raise SceneConfigError(f"scene plugin {name!r}: its CONFIG file {p} does not exist")
    return p
