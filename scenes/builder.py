"""`SceneBuilder`: collects shapes with consecutive instance ids, lights and cameras into a `Scene`."""

from __future__ import annotations

import numpy as np

from scenes.errors import SceneConfigError
from scenes.scene import SHAPE_KINDS, Camera, Light, Material, Scene, Shape
from scenes.semantic_classes import SEMANTIC_IDS
from scenes.transforms import pose


class SceneBuilder:
    """Appends shapes in call order (ids 1, 2, ... in that order), so a fixed sequence of calls
    (driven by one rng) gives an identical scene."""

    def __init__(self, name: str, seed: int):
        self.name = name
        self.seed = int(seed)
        self.shapes: list[Shape] = []
        self.lights: list[Light] = []
        self.cameras: list[Camera] = []
        self.rig: dict[str, np.ndarray] = {}

    def add(self, kind: str, T: np.ndarray, size, material: Material, semantic: str, name: str = "",
            vertices: np.ndarray | None = None, faces: np.ndarray | None = None, parent: int = 0,
            uv: np.ndarray | None = None) -> int:
        if kind not in SHAPE_KINDS:
            raise ValueError(f"unknown shape kind {kind!r}")
        if semantic not in SEMANTIC_IDS:
            raise ValueError(f"unknown semantic class {semantic!r}")
        iid = len(self.shapes) + 1
        self.shapes.append(Shape(kind=kind, pose=np.asarray(T, np.float64), size=tuple(float(s) for s in size),
                                 material=material, instance_id=iid, semantic=SEMANTIC_IDS[semantic],
                                 vertices=vertices, faces=faces, name=name or f"{semantic}_{iid}", parent_id=parent,
                                 uv=None if uv is None else np.asarray(uv, np.float64)))
        return iid

    def box(self, center, size, material, semantic, R=None, **kw) -> int:
        return self.add("box", pose(center, R), size, material, semantic, **kw)

    def cylinder(self, center, radius, height, material, semantic, R=None, **kw) -> int:
        return self.add("cylinder", pose(center, R), (radius, radius, height), material, semantic, **kw)

    def sphere(self, center, radius, material, semantic, **kw) -> int:
        return self.add("sphere", pose(center), (radius, radius, radius), material, semantic, **kw)

    def rectangle(self, center, size_xy, material, semantic, R=None, **kw) -> int:
        return self.add("rectangle", pose(center, R), (size_xy[0], size_xy[1], 0.0), material, semantic, **kw)

    def mesh(self, T, vertices, faces, material, semantic, **kw) -> int:
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        ext = v.max(axis=0) - v.min(axis=0)
        return self.add("mesh", T, tuple(ext), material, semantic, vertices=v, faces=f, **kw)

    def light(self, kind: str, T, radiance, size=(1.0, 1.0), weight: float = 1.0, nir=()) -> None:
        self.lights.append(Light(kind=kind, pose=np.asarray(T, np.float64), radiance=tuple(float(x) for x in radiance),
                                 size=tuple(float(s) for s in size), weight=float(weight),
                                 nir=tuple(float(x) for x in nir)))

    def camera(self, name: str, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
               near: float, far: float) -> None:
        self.cameras.append(Camera(name, np.asarray(K, np.float64), np.asarray(T_world_cam, np.float64),
                                   int(width), int(height), float(near), float(far)))

    def kind_counts(self) -> dict[str, int]:
        counts = dict.fromkeys(SHAPE_KINDS, 0)
        for s in self.shapes:
            counts[s.kind] += 1
        return counts

    def build(self, params: dict, max_shapes: dict[str, int]) -> Scene:
        """Finish the scene; checks the per-kind pool bound so a renderer's fixed pools never overflow."""
        counts = self.kind_counts()
        for kind, n in counts.items():
            if n > max_shapes.get(kind, 0):
                raise SceneConfigError(f"{self.name}: generated {n} {kind} shapes, over the configured bound "
                                       f"{max_shapes.get(kind, 0)} (internal bound error; report it)")
        for s in self.shapes:
            if s.kind == "mesh" and (len(s.vertices) > max_shapes.get("mesh_vertices", 0)
                                     or len(s.faces) > max_shapes.get("mesh_faces", 0)):
                raise SceneConfigError(f"{self.name}: mesh {s.name!r} has {len(s.vertices)} vertices / {len(s.faces)} "
                                       "faces, over the configured bound (internal bound error; report it)")
        bound = {**dict.fromkeys(SHAPE_KINDS, 0), **{k: int(v) for k, v in max_shapes.items()}}
        return Scene(name=self.name, seed=self.seed, shapes=self.shapes, lights=self.lights, cameras=self.cameras,
                     rig=self.rig, params=params, max_shapes=bound)
