"""Sensor presets: `names()`, `get(name, **overrides)`.

Presets are YAML files `configs/sensors/<name>.yaml` of the form
    model: tof            # a registered model name (MODELS)
    description: ...      # optional, free text
    params: {...}         # the model's parameters (sensors.params rules; missing keys = defaults);
                          # a value may be a range or a choice, drawn per sample (sensors.randomize)
The preset directory is `<repo>/configs/sensors`, or `$ANY2FULL_SENSOR_CONFIGS` when set.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import yaml

from sensors.errors import SensorConfigError
from sensors.params import build_params
from sensors.randomize import ParamSpace, split_params
from sensors.registry import MODELS
from sensors.sensor import Sensor


def config_dir() -> Path:
    env = os.environ.get("ANY2FULL_SENSOR_CONFIGS")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "configs" / "sensors"


def names() -> list[str]:
    """Sorted preset names (YAML stems in the preset directory)."""
    d = config_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


@functools.lru_cache(maxsize=256)
def _load_preset(path: str, mtime_ns: int) -> tuple[str, Any, ParamSpace | None]:
    where = path
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except yaml.YAMLError as e:
        raise SensorConfigError(f"{where}: not valid YAML: {e}") from None
    if not isinstance(doc, dict):
        raise SensorConfigError(f"{where}: must be a mapping with keys 'model' and 'params'")
    extra = sorted(set(doc) - {"model", "params", "description"})
    if extra:
        raise SensorConfigError(f"{where}: unknown top-level key '{extra[0]}' (valid: model, params, description)")
    if "model" not in doc:
        raise SensorConfigError(f"{where}: missing key 'model' (one of {', '.join(sorted(MODELS))})")
    model = doc["model"]
    if model not in MODELS:
        valid = ", ".join(sorted(MODELS))
        raise SensorConfigError(f"{where}: key 'model': unknown sensor model {model!r}; valid: {valid}")
    base, space = split_params(MODELS[model].params, doc.get("params") or {}, where)
    return model, build_params(MODELS[model].params, base, where), space


def get(name: str, **overrides: Any) -> Sensor:
    """The preset `name`, with parameter `overrides` (same validation as the YAML). A preset with
    ranges (`sensors.randomize`) comes back randomized; an override fixes a drawn key."""
    if not isinstance(name, str):
        raise SensorConfigError(f"sensor preset name must be a string, got {type(name).__name__}")
    path = config_dir() / f"{name}.yaml"
    if not path.is_file():
        raise SensorConfigError(f"unknown sensor preset {name!r}; valid: {', '.join(names())}")
    model, params, space = _load_preset(str(path), path.stat().st_mtime_ns)
    if overrides:
        params = build_params(MODELS[model].params, overrides, f"sensor {name!r}", base=params)
        if space is not None:
            kept = tuple(d for d in space.draws if not set(d.keys) & set(overrides))
            space = ParamSpace(space.cls, kept) if kept else None
    return Sensor(name=name, model=model, params=params, space=space)
