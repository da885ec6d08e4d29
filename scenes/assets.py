"""Your own meshes and materials in generated scenes: asset folders (user material files: `scenes.material_files`).

An asset folder holds OBJ / PLY / STL / GLB / glTF files and one `assets.yaml` beside them:

    units: mm              # default for every asset: m, cm, mm, in or ft (or `scale:` metres per file unit)
    up: z                  # default up axis of the files: z or y (glTF is y-up by its spec: default y there)
    materials:             # optional user materials, same schema as a material file (scenes/material_files.py)
      sku_black_tote: {albedo: [0.02, 0.02, 0.025], nir: [0.02, 0.05], roughness: 0.6,
                       note: "carbon-loaded PP, our measurement at 940 nm"}
    assets:
      - file: tote.obj
        semantic: tote                 # a class of scenes.semantic_classes.SEMANTIC_CLASSES
        material: sku_black_tote       # a built-in (scenes/builtin_materials.py) or user material name
        units: mm                      # or scale: 0.001 (overrides the folder default)
        size_limits: [0.05, 1.2]       # metres, allowed longest edge after scaling (default: by use)
        weight: 2.0                    # relative draw weight within the folder (default 1)
        stackable: false               # packages: may others rest on its top (default false)
        texture: true                  # GLB: use the embedded base-colour texture for RGB (default true)

Each file becomes one rigid object: vertices in metres, the up axis turned to +z, the bounding box centred
in x and y with its bottom at z = 0 (what the generators place). Per use (`ROLES`): warehouse packages must
be closed manifold solids (the packer stacks them; a ToF sees them from every side) inside [0.02, 1.5] m;
indoor furniture may be open surfaces inside [0.05, 4.0] m. The NIR reflectance, roughness and metallic come
from the named material; RGB from the material's albedo / texture, or from a GLB's embedded base-colour
texture (texture x baseColorFactor, sRGB decoded to linear) mapped by the file's texture coordinates.

A material file (scene config key `assets.materials`, or the `materials:` section above) has the schema of
`scenes.material_files`; its entries are merged over the built-in table while the scene is generated. Every
bad asset or material raises `AssetError` (a `SceneConfigError`) naming the file and the problem.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from scenes.errors import AssetError, SceneConfigError
from scenes.material_files import (
    check_entry,
    load_material_file,
    parse_materials,
    parse_range,
    read_yaml,
    user_materials,
)
from scenes.mesh_files import embedded_uv, load_trimesh, solid_problem, texture_image
from scenes.scene import Material

ASSET_YAML = "assets.yaml"
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
# Per use: does the generator need a closed solid, and the default allowed longest edge (metres).
ROLES = {"package": {"solid": True, "size": (0.02, 1.5)}, "furniture": {"solid": False, "size": (0.05, 4.0)}}
ASSET_KEYS = {"file", "semantic", "material", "units", "scale", "up", "size_limits", "weight", "stackable", "texture"}
FOLDER_KEYS = {"units", "scale", "up", "materials", "assets"}


@dataclass(frozen=True)
class Asset:
    """One loaded asset: object-frame geometry in metres (+z up, bbox centred in x, y, bottom at z = 0)."""

    name: str
    file: str  # absolute path
    semantic: str
    material: str
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray | None  # (V, 2) texture coordinates in the renderer's bitmap convention (v = row / height)
    texture: bool  # the embedded GLB texture gives the RGB
    weight: float
    stackable: bool
    solid: bool

    @property
    def extent(self) -> tuple[float, float, float]:
        e = self.vertices.max(axis=0) - self.vertices.min(axis=0)
        return float(e[0]), float(e[1]), float(e[2])

    def draw_material(self, rng: np.random.Generator) -> Material:
        """A concrete material for one instance (built-in / user table; the GLB texture for RGB)."""
        from scenes.materials import sample_material

        m = sample_material(self.material, rng)
        if not self.texture:
            return m
        mean = texture_image(self.file).reshape(-1, 3).mean(axis=0)
        return Material(name=m.name, albedo=tuple(round(float(c), 6) for c in mean),
                        nir_reflectance=m.nir_reflectance, roughness=m.roughness, metallic=m.metallic,
                        texture={"kind": "image", "path": self.file}, nir_roughness=m.nir_roughness)


def load_asset(folder: Path, entry, defaults: dict, role: str, materials: set[str], where: str) -> Asset:
    from scenes.semantic_classes import SEMANTIC_IDS

    if not isinstance(entry, dict) or "file" not in entry:
        raise AssetError(f"{where}: each asset is a mapping with at least 'file', got {entry!r}")
    unknown = sorted(set(entry) - ASSET_KEYS)
    if unknown:
        raise AssetError(f"{where}: asset {entry['file']!r}: unknown key(s) {unknown}; valid: {sorted(ASSET_KEYS)}")
    path = (folder / str(entry["file"])).resolve()
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise AssetError(f"{path}: unsupported mesh format {path.suffix!r}; use {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise AssetError(f"{path}: asset file not found (named in {where})")
    sem = entry.get("semantic")
    if sem not in SEMANTIC_IDS or sem == "background":
        raise AssetError(f"{path}: unknown semantic class {sem!r} (in {where}); valid: "
                         f"{', '.join(k for k in SEMANTIC_IDS if k != 'background')}")
    mat = entry.get("material")
    if mat not in materials:
        raise AssetError(f"{path}: unknown material {mat!r} (in {where}); valid: built-in or user materials "
                         f"{', '.join(sorted(materials))}")
    if "units" in entry and "scale" in entry:
        raise AssetError(f"{path}: give 'units' or 'scale', not both (in {where})")
    # the asset's own units / scale win over the folder default
    unit_src = entry if ("units" in entry or "scale" in entry) else defaults
    if "scale" in unit_src:
        scale = check_entry(unit_src["scale"], float, "scale", str(path))
        if not scale > 0:
            raise AssetError(f"{path}: scale: expected metres per file unit > 0, got {scale!r}")
        unit_txt = f"scale {scale}"
    else:
        units = check_entry(unit_src.get("units", "m"), Literal[tuple(UNITS)], "units", str(path))
        scale, unit_txt = UNITS[units], f"units {units}"
    up = check_entry(entry.get("up", defaults.get("up", "y" if path.suffix.lower() in (".glb", ".gltf") else "z")),
                Literal["y", "z"], "up", str(path))

    mesh, n_geoms = load_trimesh(path)
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64).reshape(-1, 3) if mesh.faces is not None else np.zeros((0, 3), np.int64)
    if len(f) == 0:
        raise AssetError(f"{path}: no faces (a point cloud or an empty mesh?)")
    if not np.isfinite(v).all():
        raise AssetError(f"{path}: vertices contain NaN or inf")
    used = v[np.unique(f)]
    ext = used.max(axis=0) - used.min(axis=0)
    if not (ext > 0).sum() >= 2:
        raise AssetError(f"{path}: empty: all faces are degenerate (extent {', '.join(f'{e:.4g}' for e in ext)} "
                         f"in file units)")
    need_solid = ROLES[role]["solid"]
    if need_solid:
        why = solid_problem(mesh)
        if why:
            raise AssetError(f"{path}: {why}; a {role} must be a closed solid")
    v = v * float(scale)
    if up == "y":  # (x, y, z) y-up -> (x, -z, y) z-up: a right-handed quarter turn about x
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    lo, hi = v[np.unique(f)].min(axis=0), v[np.unique(f)].max(axis=0)
    v = v - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    longest = float((hi - lo).max())
    limits = entry.get("size_limits", ROLES[role]["size"])
    smin, smax = parse_range(limits, f"{path}", "size_limits", 0.0, 1e4)
    if not smin <= longest <= smax:
        raise AssetError(f"{path}: {longest:.4g} m long after scaling ({unit_txt}): outside the size limits "
                         f"[{smin}, {smax}] m for a {role}; wrong units? (set 'units' or 'scale' in {where})")
    uv = embedded_uv(mesh, n_geoms) if check_entry(entry.get("texture", True), bool, "texture", str(path)) else None
    weight = check_entry(entry.get("weight", 1.0), float, "weight", str(path))
    if weight < 0:
        raise AssetError(f"{path}: weight: expected a non-negative number, got {weight!r}")
    stackable = check_entry(entry.get("stackable", False), bool, "stackable", str(path))
    return Asset(name=path.stem, file=str(path), semantic=sem, material=mat, vertices=v, faces=f, uv=uv,
                 texture=uv is not None, weight=float(weight), stackable=stackable, solid=need_solid)


@dataclass(frozen=True)
class AssetLibrary:
    """The assets of one or more folders for one use, with the user materials they define."""

    assets: tuple[Asset, ...]
    materials: dict

    def choose(self, rng: np.random.Generator) -> Asset:
        w = np.array([a.weight for a in self.assets], np.float64)
        return self.assets[int(rng.choice(len(self.assets), p=w / w.sum()))]

    @property
    def max_vertices(self) -> int:
        return max(len(a.vertices) for a in self.assets)

    @property
    def max_faces(self) -> int:
        return max(len(a.faces) for a in self.assets)


_FOLDERS: dict[tuple, tuple[tuple[Asset, ...], dict]] = {}


def _folder_key(folder: Path) -> tuple:
    st = [(p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in sorted(folder.iterdir()) if p.is_file()]
    return (str(folder),) + tuple(st)


def load_folder(folder, role: str, extra_materials: dict | None = None) -> tuple[tuple[Asset, ...], dict]:
    """(assets, user materials) of one asset folder; cached per folder contents and use."""
    from scenes.builtin_materials import MATERIALS

    folder = Path(folder).resolve()
    if not folder.is_dir():
        raise AssetError(f"{folder}: asset folder not found")
    meta = folder / ASSET_YAML
    if not meta.is_file():
        raise AssetError(f"{folder}: no {ASSET_YAML} beside the meshes (it names each asset's class and material)")
    key = (_folder_key(folder), role, tuple(sorted((extra_materials or {}).keys())))
    if key in _FOLDERS:
        return _FOLDERS[key]
    data = read_yaml(meta)
    if not isinstance(data, dict) or not isinstance(data.get("assets"), list) or not data["assets"]:
        raise AssetError(f"{meta}: needs a non-empty 'assets:' list")
    unknown = sorted(set(data) - FOLDER_KEYS)
    if unknown:
        raise AssetError(f"{meta}: unknown top-level key(s) {unknown}; valid: {sorted(FOLDER_KEYS)}")
    own = parse_materials(data.get("materials"), str(meta))
    known = set(MATERIALS) | set(extra_materials or {}) | set(own)
    defaults = {k: data[k] for k in ("units", "scale", "up") if k in data}
    if "units" in defaults and "scale" in defaults:
        raise AssetError(f"{meta}: give 'units' or 'scale', not both")
    assets = tuple(load_asset(folder, e, defaults, role, known, str(meta)) for e in data["assets"])
    if sum(a.weight for a in assets) <= 0:
        raise AssetError(f"{meta}: asset weights must have a positive sum")
    _FOLDERS[key] = (assets, own)
    return assets, own


def config_materials(cfg: dict, scene: str) -> dict:
    """User materials of a scene config: its `assets.materials` files, then every asset folder's own."""
    a = cfg.get("assets")
    if not isinstance(a, dict):
        return {}
    out: dict = {}
    for f in _str_list(a, "materials", scene):
        out.update(load_material_file(f))
    return out


def _str_list(a: dict, key: str, scene: str) -> list[str]:
    v = a.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise SceneConfigError(f"{scene}: config key 'assets.{key}' must be a list of paths, got {v!r}")
    return v


def library(cfg: dict, scene: str, role: str) -> AssetLibrary | None:
    """The asset library a scene config names (`assets.folders`) for `role`; None when it names none."""
    a = cfg.get("assets")
    if not isinstance(a, dict):
        return None
    folders = _str_list(a, "folders", scene)
    if not folders:
        return None
    user = config_materials(cfg, scene)
    assets, mats = [], dict(user)
    for f in folders:
        got, own = load_folder(f, role, user)
        assets.extend(got)
        mats.update(own)
    return AssetLibrary(tuple(assets), mats)


@contextmanager
def scene_materials(cfg: dict, scene: str):
    """The user materials of a scene config (files and asset folders) active for one `generate` call."""
    specs = config_materials(cfg, scene)
    a = cfg.get("assets")
    if isinstance(a, dict):
        for f in _str_list(a, "folders", scene):
            folder = Path(f).resolve()
            meta = folder / ASSET_YAML
            if meta.is_file():
                data = read_yaml(meta)
                if isinstance(data, dict):
                    specs.update(parse_materials(data.get("materials"), str(meta)))
    with user_materials(specs):
        yield
