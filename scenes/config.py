"""Scene configs: `configs/scenes/<name>.yaml` loading, override merging and value checks.

Overrides are config keys; nested dicts merge key by key. An override must name an existing key
and keep its type: int for int (bool is not an int here), int or float for float, str for str,
bool for bool, a list of the same length with numeric entries for a numeric list (ranges
`[lo, hi]`), any list of strings for a list of strings or an empty list (`assets.folders`), a
dict for a dict. Anything else raises `SceneConfigError` naming the dotted key.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from scenes.config_check import check_type
from scenes.errors import SceneConfigError

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs" / "scenes"


def builtin_names() -> list[str]:
    """The built-in scenes: the stems of `configs/scenes/*.yaml`, sorted."""
    if not CONFIG_DIR.is_dir():
        return []
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def names() -> list[str]:
    """Scene names: the built-in ones plus those of installed plugins (`scenes.plugins`), sorted."""
    from scenes import plugins

    return sorted(set(builtin_names()) | set(plugins.entry_points()))


def config_path(name: str) -> Path:
    from scenes import plugins

    builtin = builtin_names()
    if isinstance(name, str) and name in plugins.entry_points():
        if name in builtin:
            raise SceneConfigError(f"scene plugin {name!r} ({plugins.entry_points()[name].value}) clashes with the "
                                   f"built-in scene of that name; rename the entry point")
        return plugins.config_path(name)
    if not isinstance(name, str) or name not in builtin:
        valid = names()
        listing = ", ".join(valid) if valid else f"(no *.yaml found in {CONFIG_DIR})"
        raise SceneConfigError(f"unknown scene {name!r}; valid scene names: {listing}")
    return CONFIG_DIR / f"{name}.yaml"


_CACHE: dict[str, tuple[tuple[int, int], Any]] = {}


def _read_yaml(path: Path) -> Any:
    """Parsed YAML, cached per file (keyed by mtime and size: parsing costs more than a scene)."""
    st = path.stat()
    key = (st.st_mtime_ns, st.st_size)
    hit = _CACHE.get(str(path))
    if hit is None or hit[0] != key:
        try:
            hit = (key, yaml.safe_load(path.read_text()))
        except yaml.YAMLError as e:
            raise SceneConfigError(f"{path}: not valid YAML: {e}") from e
        _CACHE[str(path)] = hit
    return copy.deepcopy(hit[1])


def load_config(name: str) -> dict:
    """The config dict of scene `name` as written in its YAML file (a fresh copy)."""
    path = config_path(name)
    cfg = _read_yaml(path)
    if not isinstance(cfg, dict):
        raise SceneConfigError(f"{path}: top level must be a mapping, got {type(cfg).__name__}")
    for key, typ in (("generator", str), ("width", int), ("height", int)):
        if not isinstance(cfg.get(key), typ) or isinstance(cfg.get(key), bool):
            raise SceneConfigError(f"{path}: missing or non-{typ.__name__} top-level key {key!r}")
    if "spp" in cfg:
        raise SceneConfigError(f"{path}: 'spp' is a render setting, not a scene key")
    return copy.deepcopy(cfg)


def _type_name(v: Any) -> str:
    return "bool" if isinstance(v, bool) else type(v).__name__


def _is_number(v: Any) -> bool:  # for the range checks below (the type checks are config_check's)
    return isinstance(v, int | float) and not isinstance(v, bool)


def _merge_value(base: Any, new: Any, key: str, scene: str) -> Any:
    """`new` merged over the default `base`: mappings key by key (unknown keys rejected), lists of
    the same length element-wise, leaves checked against the default's type (`scenes.config_check`)."""
    if isinstance(base, dict):
        if not isinstance(new, dict):
            raise SceneConfigError(f"{scene}: {key}: expected mapping, got {_type_name(new)} {new!r}")
        out = dict(base)
        for k in new:
            sub = f"{key}.{k}"
            if k not in base:
                raise SceneConfigError(f"{scene}: unknown config key {sub!r}; valid keys under {key!r}: "
                                       f"{', '.join(sorted(map(str, base)))}")
            out[k] = _merge_value(base[k], new[k], sub, scene)
        return out
    if isinstance(base, list) and all(isinstance(b, str) for b in base):
        # a list of names / paths (or an empty one, e.g. assets.folders): replaced as a whole
        if not isinstance(new, list | tuple) or not all(isinstance(n, str) for n in new):
            raise SceneConfigError(f"{scene}: {key}: expected list of strings, got {_type_name(new)} {new!r}")
        return list(new)
    if isinstance(base, list):
        if not isinstance(new, list | tuple) or len(new) != len(base):
            raise SceneConfigError(f"{scene}: {key}: expected list of {len(base)} values, "
                                   f"got {_type_name(new)} {new!r}")
        return [_merge_value(b, n, f"{key}[{i}]", scene) for i, (b, n) in enumerate(zip(base, new))]
    if isinstance(base, bool | int | float | str):
        return check_type(new, type(base), key, scene, SceneConfigError)
    raise SceneConfigError(f"{scene}: config key {key!r} has an unsupported type {_type_name(base)}")


def resolve_config(name: str, overrides: dict, defaults: dict | None = None) -> dict:
    """Config of `name` with `overrides` merged in (type-checked; `generator` cannot be overridden).
    `defaults` replaces the scene's YAML as the base: the defaults a dataset recorded in its manifest,
    so that resuming it generates its scenes as they were (keys added to the YAML since are absent there,
    and every generator treats an absent added key as the behaviour before it)."""
    if defaults is not None and defaults.get("generator") != load_config(name).get("generator"):
        raise SceneConfigError(f"{name}: recorded defaults name generator {defaults.get('generator')!r}, the scene's "
                               f"is {load_config(name).get('generator')!r}")
    cfg = copy.deepcopy(defaults) if defaults is not None else load_config(name)
    for k in overrides:
        if k == "generator":
            raise SceneConfigError(f"{name}: 'generator' cannot be overridden")
        if k not in cfg:
            raise SceneConfigError(f"{name}: unknown config key {k!r}; valid keys: {', '.join(sorted(cfg))}")
        cfg[k] = _merge_value(cfg[k], overrides[k], k, name)
    return cfg


# --- value checks used by the generators ------------------------------------------------------------


def get(cfg: dict, key: str) -> Any:
    cur: Any = cfg
    for part in key.split("."):
        cur = cur[part]
    return cur


def check_range(cfg: dict, key: str, lo: float, hi: float, scene: str) -> tuple[float, float]:
    """`key` holds [a, b] with lo <= a <= b <= hi."""
    a, b = get(cfg, key)
    if not (lo <= a <= b <= hi):
        raise SceneConfigError(f"{scene}: config key {key!r} must be [lo, hi] with {lo} <= lo <= hi <= {hi}, "
                               f"got {[a, b]}")
    return a, b


def check_value(cfg: dict, key: str, lo: float, hi: float, scene: str) -> float:
    v = get(cfg, key)
    if not (lo <= v <= hi):
        raise SceneConfigError(f"{scene}: config key {key!r} must be in [{lo}, {hi}], got {v!r}")
    return v


def check_weights(cfg: dict, key: str, scene: str, valid: tuple[str, ...] | None = None) -> dict[str, float]:
    """Non-negative weights with a positive sum, keyed by names from `valid` (when given)."""
    w = get(cfg, key)
    if any((not _is_number(v)) or v < 0 for v in w.values()) or sum(w.values()) <= 0:
        raise SceneConfigError(f"{scene}: config key {key!r} must map names to non-negative weights with a "
                               f"positive sum, got {w!r}")
    bad = sorted(set(w) - set(valid)) if valid is not None else []
    if bad:
        raise SceneConfigError(f"{scene}: config key {key!r} has unknown name(s) {bad}; valid: {list(valid)}")
    return w


def check_resolution(cfg: dict, scene: str) -> tuple[int, int]:
    w, h = cfg["width"], cfg["height"]
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise SceneConfigError(f"{scene}: config keys 'width'/'height' must be in [1, 16384], got {w}x{h}")
    return w, h


def check_intrinsics(cfg: dict, key: str, scene: str) -> dict:
    k = get(cfg, key)
    if not (k["fx"] > 0 and k["fy"] > 0 and k["width"] > 0 and k["height"] > 0):
        raise SceneConfigError(f"{scene}: config key {key!r} needs positive fx, fy, width, height, got {k!r}")
    return k


def check_camera(cfg: dict, scene: str, height: tuple[float, float]) -> None:
    """The camera keys every generator shares: resolution, `camera.intrinsics`, `camera.focal_jitter`
    (0-0.5), `camera.principal_jitter_px` (0-100 px), the `camera.height` range (metres, within
    `height`) and 0 < `camera.near` < `camera.far`."""
    check_resolution(cfg, scene)
    check_intrinsics(cfg, "camera.intrinsics", scene)
    check_value(cfg, "camera.focal_jitter", 0.0, 0.5, scene)
    check_value(cfg, "camera.principal_jitter_px", 0.0, 100.0, scene)
    check_range(cfg, "camera.height", height[0], height[1], scene)
    near, far = cfg["camera"]["near"], cfg["camera"]["far"]
    if not 0 < near < far:
        raise SceneConfigError(f"{scene}: config keys 'camera.near'/'camera.far' need 0 < near < far, "
                               f"got {near}, {far}")
