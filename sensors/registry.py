"""Model registry and presets: `names()`, `get(name, **overrides)`, `from_dict(d)`.

Presets are YAML files `configs/sensors/<name>.yaml` of the form
    model: tof            # a registered model name (MODELS)
    description: ...      # optional, free text
    params: {...}         # the model's parameters (sensors.params rules; missing keys = defaults)
The preset directory is `<repo>/configs/sensors`, or `$ANY2FULL_SENSOR_CONFIGS` when set.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from sensors.base import ModelFn, Sensor
from sensors.errors import SensorConfigError
from sensors.holes import HoleParams, label_maps_read, simulate_holes
from sensors.lidar import LidarParams, simulate_lidar
from sensors.mixed import MixedParams, simulate_mixed
from sensors.noise import NoiseParams, simulate_noise
from sensors.params import build_params
from sensors.random_sparse import RandomParams, simulate_random
from sensors.range import RangeParams, simulate_range
from sensors.sfm import SfmParams, simulate_sfm
from sensors.tof import ToFParams, simulate_tof

# What a model reads of a `Frame` beyond rgb, depth and K (which every model may read): label
# maps, geometry (normal, nir_reflectance), the sensor rig, a ray caster for its own rays, and the
# material maps a ToF's specular term reads (roughness, metallic).
FRAME_READS = ("instance", "semantic", "normal", "nir_reflectance", "rig", "raycaster", "roughness", "metallic")
_GEOMETRY = ("normal", "nir_reflectance", "rig", "raycaster")


def _reads_nothing(_params: Any) -> tuple[str, ...]:
    return ()


def _reads_geometry(_params: Any) -> tuple[str, ...]:
    return _GEOMETRY


def _reads_tof(params: Any) -> tuple[str, ...]:
    return _GEOMETRY + (("roughness", "metallic") if getattr(params, "specular", False) else ())


@dataclass(frozen=True)
class ModelSpec:
    params: type
    fn: ModelFn
    source: bool  # measures the scene itself (needs geometry), cannot follow another model
    reads: Callable[[Any], tuple[str, ...]] = _reads_nothing  # params -> Frame fields read (FRAME_READS)


MODELS: dict[str, ModelSpec] = {
    "tof": ModelSpec(ToFParams, simulate_tof, True, _reads_tof),
    "mixed": ModelSpec(MixedParams, simulate_mixed, True, _reads_tof),
    "lidar": ModelSpec(LidarParams, simulate_lidar, True, _reads_geometry),
    "range": ModelSpec(RangeParams, simulate_range, False),
    "random": ModelSpec(RandomParams, simulate_random, False),
    "holes": ModelSpec(HoleParams, simulate_holes, False, label_maps_read),
    "sfm": ModelSpec(SfmParams, simulate_sfm, False),
    "noise": ModelSpec(NoiseParams, simulate_noise, False),
}


def _model(model: str) -> ModelSpec:
    try:
        return MODELS[model]
    except KeyError:
        raise SensorConfigError(f"unknown sensor model {model!r}; valid: {', '.join(sorted(MODELS))}") from None


def model_function(model: str) -> ModelFn:
    return _model(model).fn


def is_source_model(model: str) -> bool:
    return _model(model).source


def frame_reads(model: str, params: Any) -> tuple[str, ...]:
    """The `Frame` fields (of `FRAME_READS`) model `model` reads with `params`, beyond rgb, depth, K."""
    return tuple(_model(model).reads(params))


def config_dir() -> Path:
    env = os.environ.get("ANY2FULL_SENSOR_CONFIGS")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "configs" / "sensors"


def names() -> list[str]:
    """Sorted preset names (YAML stems in the preset directory)."""
    d = config_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


@functools.lru_cache(maxsize=256)
def _load_preset(path: str, mtime_ns: int) -> tuple[str, Any]:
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
    return model, build_params(MODELS[model].params, doc.get("params") or {}, where)


def get(name: str, **overrides: Any) -> Sensor:
    """The preset `name`, with parameter `overrides` (same validation as the YAML)."""
    if not isinstance(name, str):
        raise SensorConfigError(f"sensor preset name must be a string, got {type(name).__name__}")
    path = config_dir() / f"{name}.yaml"
    if not path.is_file():
        raise SensorConfigError(f"unknown sensor preset {name!r}; valid: {', '.join(names())}")
    model, params = _load_preset(str(path), path.stat().st_mtime_ns)
    if overrides:
        params = build_params(MODELS[model].params, overrides, f"sensor {name!r}", base=params)
    return Sensor(name=name, model=model, params=params)


def make(model: str, name: str | None = None, **params: Any) -> Sensor:
    """A sensor from a model name and parameters (defaults for the rest)."""
    spec = _model(model)
    return Sensor(name=name or model, model=model, params=build_params(spec.params, params, f"model {model!r}"))


def from_dict(d: dict, name: str = "") -> Sensor:
    """Inverse of `Sensor.to_dict()`."""
    if not isinstance(d, dict) or "model" not in d:
        raise SensorConfigError("sensor dict must have keys 'model' and 'params'")
    spec = _model(d["model"])
    where = f"sensor {name!r}" if name else f"model {d['model']!r}"
    return Sensor(name=name or d["model"], model=d["model"], params=build_params(spec.params, d.get("params"), where))
