"""`Sensor`: a named model with its parameters, called on a frame; `make` and `from_dict` build one.

`Sensor` dispatches to the model function `sensors.registry` names, so it sits above the registry
(and the models under it); presets (`sensors.presets`) build on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sensors.base import RawDepth
from sensors.errors import SensorConfigError
from sensors.params import build_params, params_to_dict
from sensors.registry import frame_reads, is_source_model, model_function, model_spec


@dataclass(frozen=True)
class Sensor:
    """A named, parameterised sensor model (a preset from `configs/sensors/` or built by hand).

    name: preset name (becomes the shard column `raw_<name>`).
    model: model name in the registry ("tof", "lidar", "range", ...).
    params: the model's frozen parameter dataclass.
    """

    name: str
    model: str
    params: Any

    def __call__(self, frame: Any, rng: np.random.Generator, depth: np.ndarray | None = None) -> RawDepth:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"sensor {self.name!r}: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        return model_function(self.model)(frame, self.params, rng, depth=depth)

    @property
    def is_source(self) -> bool:
        """True for models that measure the scene themselves (ToF, LiDAR, Mixed) and need the
        frame's geometry; False for image-space models that act on a depth map."""
        return is_source_model(self.model)

    @property
    def reads(self) -> tuple[str, ...]:
        """The `Frame` fields this sensor reads beyond rgb, depth and K (`sensors.base.FRAME_READS`),
        so a loader decodes only what it needs and can name what a sample lacks."""
        return frame_reads(self.model, self.params)

    def to_dict(self) -> dict:
        """{"model": str, "params": {...}}: JSON-able and exact (floats keep their repr), so
        `sensors.from_dict(s.to_dict())` rebuilds an equal sensor."""
        return {"model": self.model, "params": params_to_dict(self.params)}


def make(model: str, name: str | None = None, **params: Any) -> Sensor:
    """A sensor from a model name and parameters (defaults for the rest)."""
    spec = model_spec(model)
    return Sensor(name=name or model, model=model, params=build_params(spec.params, params, f"model {model!r}"))


def from_dict(d: dict, name: str = "") -> Sensor:
    """Inverse of `Sensor.to_dict()`."""
    if not isinstance(d, dict) or "model" not in d:
        raise SensorConfigError("sensor dict must have keys 'model' and 'params'")
    spec = model_spec(d["model"])
    where = f"sensor {name!r}" if name else f"model {d['model']!r}"
    return Sensor(name=name or d["model"], model=d["model"], params=build_params(spec.params, d.get("params"), where))
