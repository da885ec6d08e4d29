"""`LoadedScene`: one loaded Mitsuba 3 scene of fixed structure, rewritten in place for each `Scene`.

A `LoadedScene` is built for a `datagen.mitsuba.pool.StructureKey` (shape slots per kind, emitters
per light kind) and `apply(scene)` writes a `scenes.Scene` into it through `mi.traverse` parameter
updates, which do not recompile (docs/mitsuba.md sec. 10). Unused slots are parked: a
1 mm triangle / sphere 10 km below the origin, and their registry ids map to "no object" in the id
tables, so no query ever reports them.

With `merge` (the default) every shape goes into the one merged mesh (`datagen.mitsuba.merged`) and
the structure has no shape slots at all, only the pooled emitters; the slots below serve
`merge=False`, one Mitsuba shape per object (the reference the merged mesh is tested against).

Slots (one BSDF and one texture each):
- "mesh": boxes (24 vertices, flat faces), rectangles (2 triangles) and triangle meshes, all as
  `mi.Mesh` written in world coordinates (`scenes.mesh.mesh_data`); exact planar geometry for boxes
  and rectangles.
- "sphere": Mitsuba's analytic sphere.
- "cylinder": Mitsuba's analytic (open) cylinder plus two analytic disks as end caps.

Every slot's BSDF is a one-sided `principled` with a `bitmap` base colour of fixed resolution
`TEXTURE_RES` (so texture edits never change the kernel); `Material.roughness` and `.metallic` map
to the principled parameters of the same name. Procedural textures (scenes/materials.py: checker,
stripes, noise; pattern in metres on the surface) are baked into one repeating tile
(`scenes.materials.bake_tile`) and mapped with mesh texture coordinates = surface coordinates / tile
size; analytic shapes bake their whole surface into the bitmap (`bake_surface`, Mitsuba's uv
parametrization). Imported meshes with an image texture (a GLB's base colour, `scenes.assets`) use
their own `Shape.uv` and the image area-averaged to the slot bitmap (`image_tile`).

Lights: area -> an emitting `rectangle` (emits along its +z); point; constant -> `constant` env;
directional -> `directional` along the pose's +z. Emitters are pooled per kind as well; unused ones
are black with sampling weight 0, so they take no emitter samples (verified: identical image to a
scene without them). Area-light panels are flagged "pass-through" for the G-buffer: geometry
queries look through them (they are not part of `Scene.shapes`, so no ground-truth consumer knows
them).

Registry ids (JIT variants) or shape ids (scalar) map to slots, and slots to the current scene's
instance id, semantic class and NIR reflectance (`id_tables`), as the reference recommends
(sec. 6): `scene.shapes()` order is not dict order.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import drjit as dr
import mitsuba as mi
import numpy as np

from datagen.mitsuba import emitters, merged
from datagen.mitsuba.constants import (
    CLS_MERGED,
    CLS_OBJECT,
    MAX_DEPTH,
    MERGED,
    MESH_KINDS,
    MIN_ROUGHNESS,
    PARK_POINT,
    PARK_SIZE,
    RR_DEPTH,
    SLOT_KINDS,
    TEXTURE_RES,
    UPDATE_CHUNK,
)
from scenes.materials import IMAGE_TEXTURE, bake_surface, bake_tile, image_tile, texture_tile_metres
from scenes.mesh import MeshData, mesh_data
from scenes.scene import LIGHT_KINDS, Material, Scene, Shape

if TYPE_CHECKING:
    from datagen.mitsuba.pool import StructureKey


def path_integrator(rr_depth: int = RR_DEPTH) -> dict:
    """Our `path` integrator's Mitsuba dict: MAX_DEPTH bounces, Russian roulette at depths above rr_depth
    (rr_depth = MAX_DEPTH: none, as no path goes deeper)."""
    return {"type": "path", "max_depth": MAX_DEPTH, "rr_depth": rr_depth}


def slot_kind(shape_kind: str) -> str:
    if shape_kind in MESH_KINDS:
        return "mesh"
    if shape_kind in ("sphere", "cylinder"):
        return shape_kind
    raise ValueError(f"shape kind {shape_kind!r} is not supported by the Mitsuba renderer "
                     f"(supported: {', '.join(MESH_KINDS + ('sphere', 'cylinder'))})")


def _rigid_scale(T: np.ndarray, sx: float, sy: float, sz: float) -> np.ndarray:
    return T @ np.diag([sx, sy, sz, 1.0])


def _translate(x: float, y: float, z: float) -> np.ndarray:
    M = np.eye(4)
    M[:3, 3] = (x, y, z)
    return M


class LoadedScene:
    """One Mitsuba scene of a fixed `StructureKey`, rewritten for each `Scene` by `apply`."""

    def __init__(self, key: StructureKey, variant: str):
        self.key = key
        self.variant = variant
        self.current: Scene | None = None
        self.generation = 0  # bumps on every apply; MitsubaRayCaster uses it to notice reuse
        mi.set_variant(variant)
        park_tile = np.full((TEXTURE_RES, TEXTURE_RES, 3), 0.5, np.float32)
        d: dict = {"type": "scene", "integrator": path_integrator()}
        self.slot_names: dict[str, list[str]] = {k: [] for k in SLOT_KINDS}
        self.cap_names: list[tuple[str, str]] = []  # cylinder caps (bottom, top), parallel to slots

        def bsdf():
            tex = {"type": "bitmap", "data": mi.TensorXf(park_tile), "raw": True, "wrap_mode": "repeat"}
            # one-sided principled: twosided() costs ~50 % more per frame (a nested BSDF call); surfaces are
            # oriented toward camera 0 instead (see mesh_data)
            return mi.load_dict({"type": "principled", "base_color": tex, "roughness": 0.5, "metallic": 0.0,
                                 "specular": 0.5})

        for i in range(key.n_mesh):
            name = f"mesh_{i:04d}"
            props = mi.Properties()
            props["bsdf"] = bsdf()
            d[name] = mi.Mesh(name, 3, 1, props, True, True)
            self.slot_names["mesh"].append(name)
        for i in range(key.n_sphere):
            name = f"sphere_{i:04d}"
            d[name] = {"type": "sphere", "bsdf": bsdf(), "to_world": self._park_transform()}
            self.slot_names["sphere"].append(name)
        for i in range(key.n_cylinder):
            name = f"cylinder_{i:04d}"
            b = bsdf()
            d[name] = {"type": "cylinder", "bsdf": b, "to_world": self._park_transform()}
            d[name + "_cap0"] = {"type": "disk", "bsdf": b, "to_world": self._park_transform()}
            d[name + "_cap1"] = {"type": "disk", "bsdf": b, "to_world": self._park_transform()}
            self.slot_names["cylinder"].append(name)
            self.cap_names.append((name + "_cap0", name + "_cap1"))
        self.atlas_texture = None
        if key.merge:
            d[MERGED], self.atlas_texture = merged.merged_mesh()
        self.light_names: dict[str, list[str]] = {k: [] for k in LIGHT_KINDS}
        caps = {"area": key.n_area, "point": key.n_point, "directional": key.n_directional, "constant": key.n_constant}
        for kind in LIGHT_KINDS:
            for i in range(caps[kind]):
                name = f"{kind}_light_{i:02d}"
                self.light_names[kind].append(name)
                d[name] = emitters.emitter_dict(kind, self._park_transform())
        self.mi_scene = mi.load_dict(d, optimize=False)  # optimize=True would merge equal meshes (sec. 7)
        self.params = mi.traverse(self.mi_scene)
        any_mesh = ([MERGED] if key.merge else []) + self.slot_names["mesh"][:1]
        self._float = type(self.params[any_mesh[0] + ".vertex_positions"]) if any_mesh else None
        self._uint = type(self.params[any_mesh[0] + ".faces"]) if any_mesh else None
        self._tensor = mi.TensorXf
        self._used = dict.fromkeys(SLOT_KINDS, 0)
        self.jit = not variant.startswith("scalar")
        # what was last written per Mitsuba shape, for normals and albedo computed without Mitsuba's
        # surface-interaction and BSDF vcalls (datagen.mitsuba.raycaster): mesh name -> (float32 world positions
        # (V, 3), faces (F, 3), float32 texture coordinates (V, 2)); `<shape>.to_world` key -> 4x4 float64
        # object-to-world of analytic shapes; slot name -> (base-colour bitmap, True if it is uniform)
        self.mesh_geometry: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.to_world: dict[str, np.ndarray] = {}
        self.base_color: dict[str, tuple[np.ndarray, bool]] = {}
        for kind in ("sphere", "cylinder"):
            for name in self.slot_names[kind]:
                self.to_world[name + ".to_world"] = self._park_matrix()
        for pair in self.cap_names:
            for name in pair:
                self.to_world[name + ".to_world"] = self._park_matrix()
        for name in self.slot_names["mesh"]:
            self._park_mesh(name)
        self.n_flat = key.n_mesh + key.n_sphere + key.n_cylinder + int(key.merge)  # flat slots (merged last)
        self.merged_faces: dict[str, np.ndarray] = merged.empty_face_tables()
        self.merged_quadrics: dict[str, np.ndarray] = {}
        if key.merge:
            merged.park(self)
        self.params.update()
        self._build_id_maps()

    # -- id maps ---------------------------------------------------------------------------------
    def _build_id_maps(self) -> None:
        """shape key -> (slot kind, slot index) or a light panel; keys are registry ids (JIT) or
        `Shape.id()` strings (scalar)."""
        index = {}
        for kind in SLOT_KINDS:
            for i, name in enumerate(self.slot_names[kind]):
                index[name] = (kind, i)
        for i, (c0, c1) in enumerate(self.cap_names):
            index[c0] = ("cylinder", i)
            index[c1] = ("cylinder", i)
        for name in self.light_names["area"]:
            index[name] = ("light", -1)
        if self.key.merge:
            index[MERGED] = ("merged", 0)
        self.shape_slot: dict = {}
        self.shape_name: dict = {}  # same keys -> the Mitsuba shape's id (cylinder caps have their own)
        for s in self.mi_scene.shapes():
            sid = s.id()
            if sid not in index:
                raise RuntimeError(f"Mitsuba shape {sid!r} has no slot (renderer bug)")
            k = int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) if self.jit else sid
            self.shape_slot[k] = index[sid]
            self.shape_name[k] = sid
        self.n_slots = {k: len(v) for k, v in self.slot_names.items()}
        self._slot_offset = {"mesh": 0, "sphere": self.key.n_mesh, "cylinder": self.key.n_mesh + self.key.n_sphere,
                             "merged": self.key.n_mesh + self.key.n_sphere + self.key.n_cylinder}
        if self.jit:
            max_rid = max(self.shape_slot) if self.shape_slot else 0
            self.rid_flat = np.full(max_rid + 1, -1, np.int64)  # rid -> flat slot index, -2 = light panel
            for rid, (kind, i) in self.shape_slot.items():
                self.rid_flat[rid] = -2 if kind == "light" else self._slot_offset[kind] + i
        else:
            self.sid_flat = {sid: (-2 if kind == "light" else self._slot_offset[kind] + i)
                             for sid, (kind, i) in self.shape_slot.items()}

    def id_tables(self) -> dict[str, np.ndarray]:
        """Per flat slot: class (CLS_*), instance, semantic, NIR reflectance of the current scene (the
        merged mesh, last, has CLS_MERGED and its ids per face in `merged_faces`)."""
        n = self.n_flat
        return {"cls": self._cls[:n], "instance": self._inst[:n], "semantic": self._sem[:n], "nir": self._nir[:n]}

    # -- writing a scene -----------------------------------------------------------------------
    @staticmethod
    def _park_matrix() -> np.ndarray:
        return _rigid_scale(_translate(*PARK_POINT), PARK_SIZE, PARK_SIZE, PARK_SIZE)

    @staticmethod
    def _park_transform():
        return mi.ScalarTransform4f(LoadedScene._park_matrix())

    def _park_mesh(self, name: str) -> None:
        p = PARK_POINT + np.array([[0, 0, 0], [PARK_SIZE, 0, 0], [0, PARK_SIZE, 0]])
        self._set_mesh(name, MeshData(p, np.tile([0.0, 0.0, 1.0], (3, 1)), np.zeros((3, 2)),
                                      np.array([[0, 1, 2]], np.int64)))

    def _set_buffer(self, key: str, value) -> None:
        """Assign a vertex/face buffer. In scalar variants `SceneParameters.__setitem__` compares the
        old and new buffers element-wise first and fails when their lengths differ, so mark the key
        dirty and set it directly (what __setitem__ does after that comparison)."""
        if self.jit:
            self.params[key] = value
            return
        cur, value_type, _node, _flags = self.params.properties[key]
        self.params.set_dirty(key)
        if value_type is None:
            self.params.set_property(cur, value)
        else:
            self.params.set_property(cur, value_type, value)

    def _set_mesh(self, name: str, m: MeshData) -> None:
        pos32 = np.ascontiguousarray(m.positions, np.float32)
        uv32 = np.ascontiguousarray(m.uv, np.float32)
        self.mesh_geometry[name] = (pos32, np.asarray(m.faces, np.int64), uv32)
        self._set_buffer(name + ".vertex_positions", self._float(pos32.ravel()))
        self._set_buffer(name + ".vertex_normals", self._float(np.ascontiguousarray(m.normals, np.float32).ravel()))
        self._set_buffer(name + ".vertex_texcoords", self._float(uv32.ravel()))
        self._set_buffer(name + ".faces", self._uint(np.ascontiguousarray(m.faces, np.uint32).ravel()))

    def _set_material(self, name: str, material: Material, tile: np.ndarray) -> None:
        P = self.params
        prefix = name + ".bsdf."
        self.base_color[name] = (tile, not material.texture)
        P[prefix + "base_color.data"] = self._tensor(tile)
        P[prefix + "roughness.value"] = float(np.clip(material.roughness, MIN_ROUGHNESS, 1.0))
        P[prefix + "metallic.value"] = float(np.clip(material.metallic, 0.0, 1.0))

    def _commit_children(self) -> None:
        """What `params.update()` does for the objects below the scene (shapes, BSDFs, textures,
        emitters) changed since the last commit: `parameters_changed` bottom-up, then one `dr.eval`.
        The scene itself (acceleration structure) stays pending for the final `update()`, so it is
        rebuilt once per `apply`, and the keys of all parameters are not re-scheduled each time."""
        pending = self.params.nodes_to_update
        for dn in sorted((dn for dn in pending if dn[0] > 0), key=lambda dn: -dn[0]):
            dn[1].parameters_changed(list(pending.pop(dn)))
        dr.eval()

    def _set_transform(self, key: str, M: np.ndarray) -> None:
        M = np.array(M, np.float64)
        self.params[key] = mi.Transform4f(M)
        self.to_world[key] = M

    def apply(self, scene: Scene) -> None:
        """Write `scene` (shapes, materials, lights) into the slots and rebuild the id tables."""
        if not self.key.fits(type(self.key).needs(scene, self.key.merge)):
            raise ValueError("scene does not fit this loaded structure (renderer bug)")
        cams = scene.cameras
        eye = np.asarray(cams[0].T_world_cam, np.float64)[:3, 3] if cams else np.zeros(3)
        by_kind: dict[str, list[Shape]] = {k: [] for k in SLOT_KINDS}
        to_merge: list[Shape] = []
        for s in scene.shapes:
            kind = slot_kind(s.kind)
            if self.key.merge:
                to_merge.append(s)
            else:
                by_kind[kind].append(s)
        ids = [s.instance_id for s in scene.shapes]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"scene {scene.name!r}: instance ids must be unique, duplicated: {dup[:10]}")
        n_total = self.n_flat
        self._cls = np.zeros(n_total, np.int32)
        self._inst = np.zeros(n_total, np.int32)
        self._sem = np.zeros(n_total, np.int32)
        self._nir = np.zeros(n_total, np.float32)

        for kind in SLOT_KINDS:
            shapes = by_kind[kind]
            names = self.slot_names[kind]
            for i, shape in enumerate(shapes):
                self._write_shape(kind, i, names[i], shape, eye)
                if kind != "mesh" and i % UPDATE_CHUNK == UPDATE_CHUNK - 1:
                    self._commit_children()
                flat = self._slot_offset[kind] + i
                self._cls[flat] = CLS_OBJECT
                self._inst[flat] = shape.instance_id
                self._sem[flat] = shape.semantic
                self._nir[flat] = shape.material.nir_reflectance
            for i in range(len(shapes), self._used[kind]):  # park what the previous scene used
                self._park(kind, i)
                if kind != "mesh" and i % UPDATE_CHUNK == UPDATE_CHUNK - 1:
                    self._commit_children()
            self._used[kind] = len(shapes)
        if self.key.merge:
            if merged.write(self, to_merge, eye):
                self._cls[self._slot_offset["merged"]] = CLS_MERGED
        for kind in LIGHT_KINDS:
            lights = [x for x in scene.lights if x.kind == kind]
            for i, name in enumerate(self.light_names[kind]):
                if i < len(lights):
                    emitters.write_light(self, name, lights[i])
                else:
                    emitters.park_light(self, name, kind)
        self.params.update()
        self.current = scene
        self.generation += 1

    def _write_shape(self, kind: str, i: int, name: str, shape: Shape, eye: np.ndarray) -> None:
        mat = shape.material
        if kind == "mesh":  # mesh_data validates the shape
            self._set_mesh(name, mesh_data(shape, texture_tile_metres(mat), eye))
            image = mat.texture and mat.texture.get("kind") == IMAGE_TEXTURE
            self._set_material(name, mat, image_tile(mat, TEXTURE_RES) if image else bake_tile(mat, TEXTURE_RES))
            return
        shape.validate()
        T = np.asarray(shape.pose, np.float64)
        r = float(shape.size[0])
        if kind == "sphere":
            self._set_transform(name + ".to_world", _rigid_scale(T, r, r, r))
            self._set_material(name, mat, bake_surface(mat, 2 * math.pi * r, math.pi * r, TEXTURE_RES))
            return
        h = float(shape.size[2])
        # Mitsuba's cylinder runs from z = 0 to z = 1 with radius 1; ours is centred with height h
        self._set_transform(name + ".to_world", _rigid_scale(T @ _translate(0, 0, -h / 2), r, r, h))
        flip = np.diag([1.0, -1.0, -1.0, 1.0])  # bottom cap faces -z
        c0, c1 = self.cap_names[i]
        self._set_transform(c0 + ".to_world", _rigid_scale(T @ _translate(0, 0, -h / 2) @ flip, r, r, 1.0))
        self._set_transform(c1 + ".to_world", _rigid_scale(T @ _translate(0, 0, h / 2), r, r, 1.0))
        self._set_material(name, mat, bake_surface(mat, 2 * math.pi * r, h, TEXTURE_RES))

    def _park(self, kind: str, i: int) -> None:
        name = self.slot_names[kind][i]
        if kind == "mesh":
            self._park_mesh(name)
            return
        park = _rigid_scale(_translate(*PARK_POINT), PARK_SIZE, PARK_SIZE, PARK_SIZE)
        self._set_transform(name + ".to_world", park)
        if kind == "cylinder":
            for c in self.cap_names[i]:
                self._set_transform(c + ".to_world", park)
