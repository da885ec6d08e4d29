"""User material files: YAML tables of material names -> ranges, parsed into `MaterialSpec`s.

A material file (scene config key `assets.materials`, or the `materials:` section of an asset folder's
`assets.yaml`, `scenes.assets`) maps names to

    albedo: [r, g, b] linear RGB in [0, 1], or a list of such colours (a palette, one drawn per use)
    brightness: [lo, hi]     uniform multiplier on the colour (default [1, 1])
    nir: [lo, hi] or value   NIR (ToF / LiDAR band) reflectance in [0, 1]  (required)
    roughness, metallic      value or [lo, hi] in [0, 1] (defaults 0.8, 0)
    texture: {kind: checker | stripes | noise, scale: [lo, hi] metres, contrast: [lo, hi]}  (optional)
    note: the source of the numbers (required)

and is merged over the built-in table while the scene is generated (`user_materials`): a user entry with a
built-in name replaces it. Every bad material raises `AssetError` (a `SceneConfigError`) naming the file and
the problem.
"""

from __future__ import annotations

import copy
from contextlib import contextmanager
from pathlib import Path

import yaml

from scenes.errors import AssetError

MATERIAL_KEYS = {"albedo", "brightness", "nir", "roughness", "metallic", "texture", "note"}
RGB = tuple[float, float, float]


def check_entry(value, tp, key: str, where: str):
    """`scenes.config_check.check_type` with this module's error type."""
    from scenes.config_check import check_type

    return check_type(value, tp, key, where, AssetError)


def parse_range(v, where: str, key: str, lo: float = 0.0, hi: float = 1.0) -> tuple[float, float]:
    """A value or [lo, hi] (the form of the built-in table's ranges) inside [lo, hi]."""
    if isinstance(v, list | tuple):
        a, b = check_entry(v, tuple[float, float], key, where)
    else:
        a = b = check_entry(v, float, key, where)
    if not (lo <= a <= b <= hi):
        raise AssetError(f"{where}: {key}: expected {lo} <= lo <= hi <= {hi}, got {[a, b]}")
    return a, b


def parse_material(name: str, d, where: str):
    """One user material entry -> `scenes.materials.MaterialSpec`."""
    from scenes.builtin_materials import MaterialSpec
    from scenes.texture_kinds import TEXTURE_KINDS

    where = f"{where}: material {name!r}"
    if not isinstance(d, dict):
        raise AssetError(f"{where}: must be a mapping of {sorted(MATERIAL_KEYS)}, got {type(d).__name__}")
    unknown = sorted(set(d) - MATERIAL_KEYS)
    if unknown:
        raise AssetError(f"{where}: unknown key(s) {unknown}; valid: {sorted(MATERIAL_KEYS)}")
    for req in ("albedo", "nir", "note"):
        if req not in d:
            raise AssetError(f"{where}: missing '{req}'" + (" (say where the numbers come from)" if req == "note"
                                                            else ""))
    alb = d["albedo"]
    nested = isinstance(alb, list) and bool(alb) and isinstance(alb[0], list | tuple)
    palette = (check_entry(alb, tuple[RGB, ...], "albedo", where) if nested
               else (check_entry(alb, RGB, "albedo", where),))
    if not palette or not all(0 <= x <= 1 for c in palette for x in c):
        raise AssetError(f"{where}: albedo: expected [r, g, b] linear RGB in [0, 1] or a list of them, got {alb!r}")
    if not check_entry(d["note"], str, "note", where).strip():
        raise AssetError(f"{where}: note: expected the source of the numbers, got an empty string")
    tex, tex_scale, tex_contrast = None, (0.01, 0.01), (0.1, 0.1)
    if d.get("texture") is not None:
        t = d["texture"]
        if not isinstance(t, dict) or t.get("kind") not in TEXTURE_KINDS or set(t) - {"kind", "scale", "contrast"}:
            raise AssetError(f"{where}: 'texture' must be {{kind: {'|'.join(TEXTURE_KINDS)}, scale: [lo, hi] m, "
                             f"contrast: [lo, hi]}}, got {t!r}")
        tex = t["kind"]
        tex_scale = parse_range(t.get("scale", 0.05), where, "texture.scale", 1e-4, 100.0)
        if tex_scale[0] <= 0:
            raise AssetError(f"{where}: 'texture.scale' must be > 0")
        tex_contrast = parse_range(t.get("contrast", 0.2), where, "texture.contrast")
    return MaterialSpec(
        palette=tuple(palette),
        brightness=parse_range(d.get("brightness", 1.0), where, "brightness", 0.0, 10.0),
        nir=parse_range(d["nir"], where, "nir"),
        roughness=parse_range(d.get("roughness", 0.8), where, "roughness"),
        metallic=parse_range(d.get("metallic", 0.0), where, "metallic"),
        texture=tex, texture_scale=tex_scale, texture_contrast=tex_contrast, note=d["note"].strip())


def parse_materials(table, where: str) -> dict:
    if table is None:
        return {}
    if not isinstance(table, dict):
        raise AssetError(f"{where}: materials must be a mapping name -> material, got {type(table).__name__}")
    return {str(k): parse_material(str(k), v, where) for k, v in table.items()}


_YAML: dict[str, tuple[tuple[int, int], object]] = {}


def read_yaml(path: Path):
    """Parsed YAML, cached per file modification time and size (configs are resolved for every sample)."""
    try:
        st = path.stat()
        hit = _YAML.get(str(path))
        if hit is None or hit[0] != (st.st_mtime_ns, st.st_size):
            hit = ((st.st_mtime_ns, st.st_size), yaml.safe_load(path.read_text()))
            _YAML[str(path)] = hit
        return copy.deepcopy(hit[1])
    except FileNotFoundError:
        raise AssetError(f"{path}: file not found") from None
    except (OSError, yaml.YAMLError) as e:
        raise AssetError(f"{path}: not readable YAML ({str(e).splitlines()[0]})") from None


def load_material_file(path) -> dict:
    """A user material YAML file (top level: name -> material, or {materials: {...}})."""
    path = Path(path)
    data = read_yaml(path)
    if isinstance(data, dict) and set(data) == {"materials"}:
        data = data["materials"]
    if not isinstance(data, dict) or not data:
        raise AssetError(f"{path}: a material file maps names to materials; found {type(data).__name__}")
    return parse_materials(data, str(path))


@contextmanager
def user_materials(specs: dict):
    """Within the block, `scenes.materials.sample_material` sees `specs` merged over the built-in table."""
    from scenes import materials

    token = materials.OVERLAY.set({**(materials.OVERLAY.get() or {}), **specs})
    try:
        yield
    finally:
        materials.OVERLAY.reset(token)
