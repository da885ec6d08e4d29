"""Which loaded Mitsuba scene a `scenes.Scene` is written into: `StructureKey` and `ScenePool`.

Why a pool: Dr.Jit compiles one LLVM kernel per scene *structure* (which shapes, BSDFs and emitters
exist, and their registry ids). Loading a fresh scene whose object count differs from the last one
recompiles every frame (0.5-0.7 s, docs/mitsuba.md sec. 10). So a `LoadedScene` is
built for a `StructureKey` (a number of shape *slots* of each kind and emitters of each light kind),
and each new `Scene` is written into it with `mi.traverse` parameter updates, which do not recompile.

Capacities are tight on purpose. Dr.Jit dispatches BSDF/shape calls over every live instance, so
pool size costs time on every frame (measured at 640x480, spp 4: 0.32 s CPU with 32 slots, 0.63 s
with 256, 1.8 s with 1024, and 2x slower with a second idle copy of the scene alive). Hence
`_bucket` (next power of two >= n + 1, at least 8), one live structure per `ScenePool` by default,
reuse while a scene fits and the pool has at most 3x (+ 16) the slots the scene would get alone,
and growth to the union of the old and new capacities (hysteresis: over 150 generated frames this
rebuilt 7 times for warehouse_black, 12 for indoor_room, once for street). A frame rendered into a larger
pool is bit-identical to one rendered into a tight pool (tests/datagen/test_renderer.py).

With `merge` (the default) a structure has no shape slots: every shape is in the one merged mesh,
so only the emitter counts (a few light kinds) decide the structure, and a new layout practically
never needs a new one.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

from datagen.mitsuba.constants import SLOT_KINDS
from datagen.mitsuba.loaded import LoadedScene, slot_kind
from scenes.scene import LIGHT_KINDS, Scene

# Emitter capacities a merged structure starts with. Its structure is nothing but its emitters, so without
# these a generator that draws 1-3 ceiling lamps, a window and 0-2 floor lamps (indoor_room) built a new Mitsuba
# scene (~1-2 s) on several of its first frames, in every worker. Parked emitters are never sampled (weight 0).
MERGED_MIN_LIGHTS = {"area": 6, "point": 2, "directional": 1, "constant": 1}


def _bucket(n: int) -> int:
    """Slot capacity for n shapes: 0 for none, else the next power of two >= max(n + 1, 8), so that
    nearby counts share one compiled structure."""
    return 0 if n == 0 else max(8, 1 << int(math.ceil(math.log2(n + 1))))


def _light_bucket(n: int) -> int:
    """Emitter capacity for n lights of one kind: 0, 1, 2, 4, 8, ... (parked ones get sampling weight 0)."""
    return 0 if n == 0 else 1 << int(math.ceil(math.log2(n)))


@dataclass(frozen=True)
class StructureKey:
    """What a compiled kernel depends on: slot capacities per shape kind and emitter capacities per
    light kind (`needs` gives a scene's exact counts, `for_scene` the capacities to build)."""

    n_mesh: int
    n_sphere: int
    n_cylinder: int
    n_area: int
    n_point: int
    n_directional: int
    n_constant: int
    merge: bool = True  # every shape is in one merged mesh (no shape slots)

    @staticmethod
    def needs(scene: Scene, merge: bool = True) -> StructureKey:
        counts = dict.fromkeys(SLOT_KINDS + LIGHT_KINDS, 0)
        for s in scene.shapes:
            kind = slot_kind(s.kind)
            if not merge:  # merged: every shape is in the one merged mesh
                counts[kind] += 1
        for light in scene.lights:
            if light.kind not in LIGHT_KINDS:
                raise ValueError(f"scene {scene.name!r}: light kind {light.kind!r} is not supported "
                                 f"({', '.join(LIGHT_KINDS)})")
            counts[light.kind] += 1
        if counts["constant"] > 1:
            raise ValueError(f"scene {scene.name!r}: at most one 'constant' (environment) light, "
                             f"got {counts['constant']}")
        if not scene.lights:
            raise ValueError(f"scene {scene.name!r} has no lights; its RGB would be black")
        return StructureKey(**{f"n_{k}": counts[k] for k in SLOT_KINDS + LIGHT_KINDS}, merge=bool(merge))

    @staticmethod
    def for_scene(scene: Scene, merge: bool = True) -> StructureKey:
        n = StructureKey.needs(scene, merge)
        kinds = ("area", "point", "directional", "constant")
        lights = [_light_bucket(c) for c in (n.n_area, n.n_point, n.n_directional, n.n_constant)]
        if merge:  # emitters are the whole structure: start with room for the usual light rigs
            lights = [max(c, MERGED_MIN_LIGHTS[k]) for c, k in zip(lights, kinds)]
        return StructureKey(_bucket(n.n_mesh), _bucket(n.n_sphere), _bucket(n.n_cylinder), *lights, n.merge)

    def fits(self, need: StructureKey) -> bool:
        return self.merge == need.merge and all(a >= b for a, b in zip(self._counts(), need._counts()))

    def slots(self) -> int:
        return self.n_mesh + self.n_sphere + self.n_cylinder

    def wasteful_for(self, target: StructureKey) -> bool:
        """True when this structure holds more than three times the shape slots (+ 16) of `target` (the
        capacities a scene would get on its own): dispatch cost grows with every live shape/BSDF
        instance (Dr.Jit vcalls), so oversized pools slow every frame."""
        return self.slots() > 3 * target.slots() + 16

    def union(self, other: StructureKey) -> StructureKey:
        return StructureKey(*(max(a, b) for a, b in zip(self._counts(), other._counts())), merge=self.merge)

    def _counts(self) -> tuple[int, ...]:
        return (self.n_mesh, self.n_sphere, self.n_cylinder, self.n_area, self.n_point, self.n_directional,
                self.n_constant)


def choose_structure(current: StructureKey | None, target: StructureKey) -> StructureKey:
    """Capacities for a new structure: the union of the current one and `target` (so scenes that
    alternate between needing spheres and point lights, say, converge to one structure), unless that
    union would be wasteful for `target`."""
    if current is None or current.merge != target.merge:
        return target
    merged = current.union(target)
    return target if merged.wasteful_for(target) else merged


class ScenePool:
    """The loaded Mitsuba scene(s), reused while a new `Scene` fits and the pool is not oversized.

    By default only one structure is kept alive: Dr.Jit dispatches over every live shape and BSDF
    instance in the process, so a second loaded scene slows the first one's kernels (measured 2x at
    640x480 with two idle copies alive). Frames keep their scene alive through their ray caster;
    drop old Frames to release it."""

    def __init__(self, variant: str, max_structures: int = 1, merge: bool = True):
        if int(max_structures) < 1:
            raise ValueError(f"max_structures must be >= 1, got {max_structures!r}")
        self.variant = variant
        self.merge = bool(merge)
        self.max_structures = int(max_structures)
        self._loaded: OrderedDict[StructureKey, LoadedScene] = OrderedDict()

    def get(self, scene: Scene) -> tuple[LoadedScene, bool]:
        """The loaded scene now holding `scene` (applied); second value: True if it was built now."""
        need = StructureKey.needs(scene, self.merge)
        target = StructureKey.for_scene(scene, self.merge)
        built = False
        loaded = None
        for key in reversed(self._loaded):  # most recently used first
            if key.fits(need) and not key.wasteful_for(target):
                loaded = self._loaded[key]
                break
        if loaded is None:
            new_key = choose_structure(list(self._loaded)[-1] if self._loaded else None, target)
            while len(self._loaded) >= self.max_structures:
                self._loaded.popitem(last=False)
            import gc

            gc.collect()  # release the evicted Mitsuba objects before creating new registry entries
            loaded = LoadedScene(new_key, self.variant)
            self._loaded[loaded.key] = loaded
            built = True
        self._loaded.move_to_end(loaded.key)
        loaded.apply(scene)  # always: a Scene is mutable, and re-writing costs only ~10-50 ms
        return loaded, built
